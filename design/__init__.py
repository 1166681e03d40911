"""chairpilot design stage: derive, verify and export the drive-level design from a nominal model.

Modules: ``rational`` (exact rational-function algebra), ``decoupling`` (triangular decoupler,
precompensator, model reduction), ``discretise``, ``verify``, ``audit`` (paper audit), ``export``
(design artefact), ``calibration`` (bidirectional-square least squares), ``training`` (neural
controllers), ``pid`` (root-locus and robust PID), ``evaluation``, ``report``, ``cli``.

Importing this package is cheap: heavy libraries (casadi, control, cvxpy, matplotlib) are imported
by the modules that need them.
"""

from chairpilot.runtime.version import __version__

__all__ = ["__version__"]
