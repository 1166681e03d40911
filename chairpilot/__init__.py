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

from typing import Any

from chairpilot.runtime.version import __version__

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
