"""The workflow behind :mod:`chairpilot.api` and the command line, one module per task.

:mod:`chairpilot.api` is the workflow as Python functions; the command handlers of
:mod:`chairpilot.commands` parse their options, call these modules (the API re-exports their
public names) and print. Each module imports the runtime, hw_io and the simulation as a command
on the chair needs them, and the design stage and its libraries (casadi, cvxpy, scipy,
python-control, matplotlib) only inside the functions that need them, so that ``run``,
``emulate``, ``check`` and ``excite`` never load them.

=================  ==========================================================================
module             what
=================  ==========================================================================
provenance         the one provenance builder of the artefacts this package writes
calibration        the nominal geometry and its encoder check; calibration from runs and logs
design             derive, train and write a design; its generated C (drive step, NMPC)
drive              simulate and run: the chair, the path, the engine, the tracker, the metrics
emulation          the device emulators served on a pty
excitation         the excite experiments on a backend
identification     the model file identified from excite logs
montecarlo         the Monte Carlo and the design sweep on Dask
artefacts          checking artefacts and model files; plotting a run log; the report
=================  ==========================================================================
"""
