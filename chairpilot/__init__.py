"""chairpilot: path-following control of a smart powered wheelchair.

Two ways in: the ``chairpilot`` command line (:mod:`chairpilot.cli`, one thin handler per
subcommand in :mod:`chairpilot.commands`) and the Python API (:mod:`chairpilot.api`), whose
functions are also available here: ``chairpilot.load_design(...)``,
``chairpilot.derive_design()``, ``chairpilot.simulate(...)``, ... The work lives in the
libraries below: ``runtime`` (the real-time loop, stdlib + numpy), ``hw_io`` (hardware
backends and device emulators), ``simulation`` (the simulated chair, faults, the batch engine
and the harness) and ``design`` (the design stage and its heavy libraries).

Importing ``chairpilot`` is light: the API is imported on first use of one of its names, and
the design stage's libraries (casadi, cvxpy, scipy, python-control) only when a function needs
them (the chair-side commands never load them).

Examples
--------
>>> import chairpilot
>>> chairpilot.load_model().ts                 # the paper's chair: sampling period [s]
0.02
"""

import importlib.util
import sys
from pathlib import Path
from typing import Any


class _CheckoutFolders:
    """Import finder of a source checkout: ``chairpilot.runtime`` is the ``runtime/`` folder beside
    this one (pyproject's package-dir mapping), from the same checkout as this file.

    An installed wheel holds the subpackages inside ``chairpilot/`` and needs no finder; an
    editable install maps them to the checkout it was made from. This finder, first on
    ``sys.meta_path`` only when ``chairpilot/`` has the folders beside it and not inside it, makes
    every checkout (a second clone or a git worktree sharing one environment) import its own
    code, whatever the current directory.
    """

    def __init__(self, folders: dict[str, Path]) -> None:
        self.folders = folders

    def find_spec(self, fullname: str, path: object = None, target: object = None) -> Any:
        folder = self.folders.get(fullname)
        if folder is None:
            return None
        return importlib.util.spec_from_file_location(
            fullname, folder / "__init__.py", submodule_search_locations=[str(folder)])


def _checkout_folders() -> dict[str, Path]:
    here = Path(__file__).resolve().parent
    names = ("runtime", "hw_io", "simulation", "design")
    if (here / "runtime").is_dir() or not (here.parent / "pyproject.toml").is_file():
        return {}
    return {f"{__name__}.{n}": here.parent / n for n in names
            if (here.parent / n / "__init__.py").is_file()}


if _folders := _checkout_folders():
    sys.meta_path.insert(0, _CheckoutFolders(_folders))

from chairpilot.runtime.version import __version__  # noqa: E402  (after the finder)

#: the public API (:mod:`chairpilot.api`), re-exported on first use
_API = ("load_model", "parse_model", "model_from_control", "model_text", "load_design",
        "load_calibration", "load_artefact", "check", "save", "derive_design", "paper_design",
        "to_control", "with_reference_pi", "calibrate_runs", "calibrate_logs",
        "apply_calibration", "simulate_square", "SquareCalibration", "DriveCalibration",
        "read_runs_file", "read_drive_log", "excite", "identify", "ChairIdentifier", "read_experiment",
        "train", "NeuralTrainer", "simulate", "SimulationResult", "simulate_batch",
        "family_plants", "monte_carlo", "MonteCarloResult", "report")

__all__ = ["__version__", "api", *_API]


def __getattr__(name: str) -> Any:
    if name == "api" or name in _API:
        import importlib

        api = importlib.import_module("chairpilot.api")
        return api if name == "api" else getattr(api, name)
    raise AttributeError(f"module 'chairpilot' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
