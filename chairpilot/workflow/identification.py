"""The model file identified from excite logs (``chairpilot identify``).

:func:`identify_file` fits the chair's 2x2 model to the logs
(:mod:`chairpilot.design.identification.identifier`) and writes a model file that
``chairpilot design`` accepts as it is, with ``report`` figures and an HTML page
(:mod:`chairpilot.design.report.identification`). The design stage is imported when it runs.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

__all__ = ["Identified", "identify_file"]


@dataclass(frozen=True)
class Identified:
    """An identification written (:func:`identify_file`).

    Attributes
    ----------
    identifier : ChairIdentifier
        the fitted identifier (``plant_``, the per-log fits, ...).
    fits : dict
        fit per output [%] on the validation logs (else the estimation logs), ``kind``.
    summary : str
        the fit in a few lines of text.
    """

    identifier: Any
    fits: dict
    summary: str


def identify_file(logs: Sequence[str], out: str | Path, *, validate: Sequence[str] = (),
                  topics: Sequence[str] | None = None, model: str | None = None,
                  order: int = 2, report: str | Path | None = None) -> Identified:
    """Identify the model from ``logs`` (CSV logs or ROS 2 bags), write the model file
    ``out`` atomically and, with ``report``, the report directory. Without ``model`` the
    identifier takes ts from the logs (never the paper's)."""
    from chairpilot.design.bags import read_experiments
    from chairpilot.design.identification.identifier import ChairIdentifier, format_summary
    from chairpilot.runtime.atomicfile import write_text_atomic
    from chairpilot.runtime.model import load_model

    base = load_model(model, require_plant=False)
    ident = ChairIdentifier(order=order, base=base if model else None)
    read = read_experiments([*logs, *validate], topics=topics, joints=base.bag,
                            geometry=base.geometry)
    exps, val = read[:len(logs)], read[len(logs):]
    ident.fit(exps)
    fits = ident.fit_percent(val or exps)
    fits["kind"] = "validation" if val else "estimation"
    write_text_atomic(out, ident.model_text(validation=fits, out=str(out)))
    if report is not None:
        from chairpilot.design.report.identification import write_report

        write_report(report, ident, val or exps, fits=fits, model_file=str(out))
    return Identified(ident, fits, format_summary(ident, fits))
