"""Comfort at every amplitude: one definition of overshoot, the sweep, the bound it feeds."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from chairpilot.design.control.comfort import COMFORT_AMPLITUDES, overshoot_pct
from chairpilot.design.control.evaluation import comfort_figures, loop_comfort
from chairpilot.runtime.artefact import load_design
from chairpilot.runtime.drive import drive_coeffs

# a design whose PID v loop passes the comfort bound at half range and overshoots small steps
# (the reference report's design of an earlier tree, kept for this property)
REFERENCE = (Path(__file__).resolve().parents[1] / "data" / "design"
             / "pid_overshoots_small_steps.json")


def test_overshoot_is_the_peak_past_the_final_target_in_percent():
    assert float(overshoot_pct(np.array([0.0, 0.5, 1.2, 1.0]), 1.0)) == pytest.approx(20.0)
    assert float(overshoot_pct(np.array([0.0, 0.5, 0.9]), 1.0)) == 0.0  # never below zero
    assert float(overshoot_pct(np.array([0.0, -0.33, -0.3]), -0.3)) == pytest.approx(10.0)
    y = np.array([[0.0, 0.0], [1.1, 2.5], [1.0, 2.0]])  # time along axis 0, two runs
    assert overshoot_pct(y, np.array([1.0, 2.0])) == pytest.approx([10.0, 25.0])
    assert overshoot_pct(y.T, np.array([1.0, 2.0]), axis=-1) == pytest.approx([10.0, 25.0])


def test_the_sweep_covers_small_and_full_steps():
    assert min(COMFORT_AMPLITUDES) <= 0.02 and max(COMFORT_AMPLITUDES) == 1.0


def test_a_loop_that_passes_at_half_range_but_overshoots_small_steps_fails():
    """The reference design's PID v loop: 8 % at 0.5 v_max (its inputs saturate), 13.5 % on
    small steps; checked at one amplitude it passed, over the sweep it does not."""
    d = load_design(REFERENCE)
    co = drive_coeffs(d, "pid", adapt=False)
    half = comfort_figures(d, co, [d.plant], 0, amplitudes=(0.5,))
    assert half["overshoot_raw_pct"][0] < 10.0 and half["overshoot_commanded_pct"][0] < 10.0
    rec = loop_comfort(d, co, [d.plant], 0)
    assert rec["passed"] is False
    assert rec["amplitudes"] == list(COMFORT_AMPLITUDES)
    small = rec["by_amplitude"]["0.02"]
    assert small["overshoot_raw_pct_nominal"] == pytest.approx(13.5, abs=0.5)
    assert rec["overshoot_raw_pct_nominal"] == max(
        r["overshoot_raw_pct_nominal"] for r in rec["by_amplitude"].values())


def test_the_sweep_is_the_definition_an_independent_simulation_gives():
    """The figures of the sweep are those of the runtime's drive loop on a plain step."""
    from chairpilot.simulation.drive_loop import DriveLoop, simulate_drive
    from chairpilot.simulation.plant import SampledPlant

    d = load_design(REFERENCE)
    co = drive_coeffs(d, "nn", adapt=False)
    rec = loop_comfort(d, co, [d.plant], 0)
    n = int(5.0 / d.ts)
    tg = np.zeros((n, 2))
    tg[5:, 0] = 0.1 * d.limits.v_max
    y = simulate_drive(DriveLoop(co, SampledPlant.stack([d.plant], d.ts, u_max=d.limits.u_max)),
                       tg, learn=False).measured[:, 0, 0]
    own = 100.0 * max(y.max() - tg[-1, 0], 0.0) / tg[-1, 0]
    assert rec["by_amplitude"]["0.1"]["overshoot_raw_pct_nominal"] == pytest.approx(own, rel=1e-9)


def test_the_pid_search_keeps_a_grid_candidate_with_its_figures(monkeypatch):
    """When the convex refinement misses the bounds, the grid candidate is kept with its own
    comfort figures (the sweep's per-amplitude records are not candidate arrays)."""
    import chairpilot.design.control.pid as pid

    d = load_design(REFERENCE)
    real = pid.robust_pid

    def worse(*a, **k):  # a convex solution that always misses comfort: the grid one is kept
        g = real(*a, **k)
        from dataclasses import replace
        return replace(g, kp=g.kp * 4.0, ki=g.ki * 4.0)
    monkeypatch.setattr(pid, "robust_pid", worse)
    out = pid.design_pids(d, n_corners=2, n_samples=2)
    v = out["designs"]["robust_cvxpy"]["v"]
    assert v["comfort_source"] == "grid candidate"
    assert set(v["comfort"]) == set(pid.COMFORT_KEYS) and v["comfort"]["overshoot_raw_pct"] <= 10
