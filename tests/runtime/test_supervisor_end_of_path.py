"""S13 at the end of a path on corner chairs of the design's family: the governor's bound while
RUNNING (from ``reverse_speed_path``, without a stop's slope allowance) keeps a chair that
overshoots or lags its model from rolling back before its end-of-path stop and hold.

The bound: the true speed never below -5 mm/s from 2 s before the reference's end on (the
roll-back came before the end: the lead reference brings the chair to rest early), the value the
other never-reverses tests use -- encoder quantisation alone (one tick a period is 13 mm/s) does
not move the true speed, a chair creeping back at 5 mm/s covers 5 mm in a second."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from chairpilot.runtime.artefact import load_design
from chairpilot.runtime.supervisor import supervisor_config
from chairpilot.runtime.trajectory import square_trajectory

DATA = Path(__file__).resolve().parents[1] / "data"


def _lowest_speed_at_the_end(which: str, controller: str, corner: int, **supervisor):
    from chairpilot.simulation.family import design_family
    from chairpilot.simulation.harness import sim_chair_for, simulate_run

    design = load_design(DATA / which)
    tr = square_trajectory(limits=design.limits, wheelbase=design.geometry.wheelbase)
    xs = design_family(design).corner_parameters()
    kw = {}
    if supervisor:
        kw["supervisor"] = supervisor_config(design.limits, design.geometry, design.ts,
                                             plant=design.plant, **supervisor)
    run = simulate_run(design, tr, controller=controller,
                       chair=sim_chair_for(design, family=xs[corner]), **kw)
    late = run.t >= tr.duration - 2.0
    return float(np.min(run.truth[late, 3])), run.metrics


@pytest.mark.parametrize("which,controller,corner", [
    ("sim/design_minimal.json", "pid", 1824), ("drive/trained_design.json", "nn", 3872)])
def test_corner_chairs_do_not_roll_back_at_the_end_of_the_path(which, controller, corner):
    """Measured: lowest true speed -1.2 / 0.0 mm/s (small test design PID on corner 1824,
    stored trained design NN on corner 3872; -19.3 / -21.0 mm/s when the bound applied from
    5 cm/s with a stop's slope allowance), the run complete within the goal tolerance."""
    lowest, m = _lowest_speed_at_the_end(which, controller, corner)
    assert lowest >= -0.005, lowest
    assert m["completed"], m


def test_with_the_bound_from_5_cm_s_the_corner_chair_rolls_back():
    """The check above can fail: the bound from 5 cm/s (the stop's) lets corner 1824 roll back
    at 6.1 mm/s (measured) on its plant's own transient."""
    lowest, _ = _lowest_speed_at_the_end("sim/design_minimal.json", "pid", 1824,
                                         reverse_speed_path=0.05)
    assert lowest < -0.005, lowest
