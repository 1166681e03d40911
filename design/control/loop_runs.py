"""The acceptance's runs of a reference task through the runtime loop on the simulated chair.

The batch engine leaves out what the chair's own loop has (the encoder's counts, the
odometry, the supervisor) and runs Kanayama's law only; the acceptance runs a task once more
through :func:`chairpilot.simulation.harness.simulate_run` (:func:`loop_metrics`: the
nominal chair or a plant of the family, Kanayama's law or another tracker) and reads the
neural drive's fallback off the run's warnings (:func:`nn_fell_back`).
"""

from __future__ import annotations

import warnings

__all__ = ["NN_FALLBACK", "loop_metrics", "nn_fell_back"]

#: the runtime loop's warning when the neural drive fell back to the PID
NN_FALLBACK = "the network fell back to the PID"


def nn_fell_back(metrics: dict) -> bool:
    """Whether a run's warnings say the neural drive fell back to the PID.

    >>> nn_fell_back({"warnings": ["the network fell back to the PID at 3.1 s"]})
    True
    >>> nn_fell_back({"warnings": []}), nn_fell_back({})
    (False, False)
    """
    return any(NN_FALLBACK in w for w in (metrics.get("warnings") or ()))


def loop_metrics(design, traj, *, controller: str, plant=None, tracker_strategy=None) -> dict:
    """The metrics of one run along ``traj`` through the runtime loop (lock-step, its
    warnings silenced: the acceptance reports what counts), on ``plant`` (None: the nominal
    chair), with ``tracker_strategy`` (None: Kanayama's law)."""
    from chairpilot.simulation.harness import simulate_run
    from chairpilot.simulation.sim_chair import SimChair

    chair = None if plant is None else SimChair(
        plant=plant, geometry=design.geometry, ts=design.ts, limits=design.limits, seed=0,
        pose=tuple(traj.start_pose))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        run = simulate_run(design, traj, controller=controller, chair=chair, keep_records=False,
                           tracker_strategy=tracker_strategy)
    return run.metrics
