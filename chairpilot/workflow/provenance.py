"""The one provenance builder of the calibration artefacts: toolbox version, time, the model.

The model a calibration belongs to is named once, by the first of: a model
(:class:`chairpilot.runtime.model.ChairModel`: its source and sha256), a model file path (the
path and the file's sha256), a design (the model its provenance names, when it names one).
"""

from __future__ import annotations

import hashlib
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

from chairpilot.runtime.artefact import DriveDesign
from chairpilot.runtime.model import ChairModel

__all__ = ["provenance", "file_sha256", "now_utc"]


def file_sha256(path: str | Path) -> str:
    """The sha256 of a file's bytes (hex)."""
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def now_utc() -> str:
    """The time now, UTC, as the artefacts record it (``2026-01-31T12:00:00Z``)."""
    return datetime.now(timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ")


def provenance(model: ChairModel | DriveDesign | str | Path | None, **extra: Any) -> dict:
    """``toolbox_version``, ``created_utc``, ``extra`` and the model's ``model_source`` and
    ``model_sha256`` (none when ``model`` is None or a design that names no model).

    Examples
    --------
    >>> from chairpilot.runtime.model import load_model
    >>> p = provenance(load_model(), runs_file="runs.csv")
    >>> p["model_source"], p["runs_file"], sorted(p)[:2]
    ('paper.toml', 'runs.csv', ['created_utc', 'model_sha256'])
    """
    from chairpilot.runtime.version import __version__

    prov: dict[str, Any] = dict(toolbox_version=__version__, created_utc=now_utc(), **extra)
    if isinstance(model, ChairModel):
        prov.update(model_source=model.source, model_sha256=model.sha256)
    elif isinstance(model, DriveDesign):
        prov.update({k: v for k, v in (("model_source", model.provenance.model_source),
                                       ("model_sha256", model.provenance.model_sha256))
                     if v is not None})
    elif model is not None:
        prov.update(model_source=str(model), model_sha256=file_sha256(model))
    return prov
