"""The NMPC's acceptance on the tasks: a good NMPC design is accepted, a bad one refused with one
line naming the task and the figure; the horizon and the tolerances per chair."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

pytest.importorskip("scipy")

from chairpilot.design.control.nmpc import (MAX_HORIZON, TERMINAL_FACTORS,  # noqa: E402
                                            design_horizon, nmpc_params, sampled_lag,
                                            with_nmpc)
from chairpilot.design.control.nmpc_acceptance import nmpc_checks, worst_corners  # noqa: E402
from chairpilot.design.control.task_acceptance import (DOOR_MIN_CLEARANCE_M,  # noqa: E402
                                                       task_acceptance)
from chairpilot.runtime.artefact import Acceptance, load_design  # noqa: E402

TRAINED = Path(__file__).resolve().parents[2] / "tests" / "data" / "drive" / "trained_design.json"
#: the stored trained design of the paper's chair (tests/data/designs/make.py)
STORED = Path(__file__).resolve().parents[2] / "tests" / "data" / "designs" / "trained.json"


@pytest.fixture(scope="module")
def design():
    d = load_design(TRAINED)
    return with_nmpc(d, nmpc_params(d, controller="nn"))


def test_the_horizon_spans_two_time_constants_of_the_slower_loop():
    lag = SimpleNamespace
    # the paper's chair (loops of about 5 and 6 rad/s at 20 ms): 20 intervals, 0.4 s
    assert design_horizon(0.02, [lag(wn=5.1), lag(wn=6.15)]) == 20
    # a chair whose turn loop is slow (2.6 rad/s): 0.78 s, 39 intervals
    assert design_horizon(0.02, [lag(wn=4.0), lag(wn=2.6)]) == 39
    # at 10 ms the same loops need twice the intervals; never beyond the QP's bound
    assert design_horizon(0.01, [lag(wn=4.0), lag(wn=2.6)]) == MAX_HORIZON == 50
    assert design_horizon(0.04, [lag(wn=20.0), lag(wn=30.0)]) == 20


def test_the_speed_tolerances_follow_the_tasks_speed(design):
    p = design.tracker.nmpc
    assert (p.weights.speed_mps, p.weights.turn_rate_radps,
            p.weights.progress_speed_mps) == pytest.approx((0.2, 0.3, 0.3))
    slow = replace(design, limits=replace(design.limits, task_speed_scale=0.5))
    q = nmpc_params(slow, controller="nn")
    assert (q.weights.speed_mps, q.weights.turn_rate_radps,
            q.weights.progress_speed_mps) == pytest.approx((0.1, 0.15, 0.15))
    assert q.horizon == p.horizon == 20  # the same loops: the same horizon


def test_a_horizon_shorter_than_the_designs_weighs_its_last_node_more():
    """The stored trained design's horizon is 25 (its slower loop's two time constants): at
    25 the last node weighs 5 times the others, at the solve-time targets' 20 it weighs 50
    (the tracking beyond the shorter horizon), with the tapered along-track tolerance."""
    d = load_design(STORED)
    full, short = nmpc_params(d, controller="nn"), nmpc_params(d, controller="nn", horizon=20)
    assert full.horizon == 25 and full.weights.terminal == TERMINAL_FACTORS[0] == 5.0
    assert short.horizon == 20 and short.weights.terminal == TERMINAL_FACTORS[1] == 50.0
    assert full.weights.progress_stop_m is None and short.weights.progress_stop_m == 0.01


def test_worst_corners_are_the_corners_only():
    # index 0 (the nominal chair) and the samples after the corners are never picked
    assert worst_corners([9.0, 0.01, 0.03, 0.02, 5.0], 3, True) == [2, 3]
    assert worst_corners([0.0, 0.12, 0.09, 0.10], 3, False, k=1) == [2]
    assert worst_corners([0.0, 0.1], 1, True, k=3) == [1]


@pytest.fixture(scope="module")
def door_acceptance(design):
    """The door's acceptance of the good NMPC (the nominal chair and the worst corners), run
    once for the test of its verdict and the bad NMPC's comparison with it."""
    return task_acceptance(design, tasks=("door",), controllers=("nn",), n_corners=3,
                           n_samples=0)


def test_a_good_nmpc_is_accepted_on_the_nominal_chair_and_the_worst_corners(door_acceptance):
    acc = door_acceptance
    assert set(acc["tasks"]) == {"door/nn", "door/nmpc"}
    c = acc["tasks"]["door/nmpc"]
    assert c["n_plants"] == 1 + 2 and c["completed_fraction"] == 1.0
    assert c["nominal"] >= DOOR_MIN_CLEARANCE_M and c["family_worst"] >= DOOR_MIN_CLEARANCE_M
    assert c["passed"] and acc["accepted"] and acc["reasons"] == []
    rec = Acceptance.from_dict(acc)  # the artefact's record accepts the NMPC's entries
    assert rec.tasks["door/nmpc"].controller == "nn"


def _slower(lag, factor, ts):
    a, b = sampled_lag(lag.wn * factor, lag.zeta, ts)
    return replace(lag, a=a, b=b, wn=lag.wn * factor)


def test_a_bad_nmpc_is_refused_with_one_line_naming_the_task_and_figure(design,
                                                                       door_acceptance):
    """An NMPC whose lag is not the chair's (its model of the drive loops 2.5 x slower than the
    loops the chair has: a design carried over from a slower chair) overdrives the turns,
    passes the door frame 1.4 cm off and does not complete (measured: the supervisor's tracking
    bound latches a fault): refused, the lines name the task, the chair and the figure."""
    p = design.tracker.nmpc
    bad = with_nmpc(design, replace(p, lag_v=_slower(p.lag_v, 0.4, p.ts),
                                    lag_w=_slower(p.lag_w, 0.4, p.ts)))
    checks, reasons = nmpc_checks(bad, [bad.plant], {"door": []})
    c = checks["door/nmpc"]
    assert c["passed"] is False and c["nominal"] < 0.5 * DOOR_MIN_CLEARANCE_M
    assert reasons and all(r.startswith("door with the NMPC: ") for r in reasons)
    assert any(r.startswith("door with the NMPC: door clearance ") and
               "on the nominal chair, needed >= 8 cm" in r for r in reasons)
    # the design's own lag: the same check passes (the acceptance's, on the same nominal chair)
    good = door_acceptance["tasks"]["door/nmpc"]
    assert not [r for r in door_acceptance["reasons"] if r.startswith("door with the NMPC")]
    assert good["passed"] and good["nominal"] >= DOOR_MIN_CLEARANCE_M


def test_the_lag_predicts_the_chairs_closed_loop_along_the_door(design):
    """The fitted lags, run open loop on the commands the drive level received along the door
    (Kanayama's law, the runtime loop on the simulated nominal chair), follow the chair's
    true speeds within 4 % of their peaks in RMS (measured: 1.6 % and 2.4 %)."""
    from chairpilot.simulation.harness import simulate_run

    run = simulate_run(design, "door", controller="nn")
    rec = run.result.records
    p = design.tracker.nmpc
    for ch, lag, name in ((0, p.lag_v, "v_c"), (1, p.lag_w, "w_c")):
        u = np.array([getattr(r, name) for r in rec])
        x, y = np.zeros(2), np.empty(len(u))
        for k in range(len(u)):
            y[k] = x[0]
            x = lag.a @ x + lag.b * u[k]
        true = run.truth[:, 3 + ch]
        assert np.sqrt(np.mean((y - true) ** 2)) < 0.04 * np.max(np.abs(true)), name


@pytest.mark.slow
@pytest.mark.parametrize("horizon", [None, 20])
def test_the_paper_chairs_nmpc_jerks_no_more_than_kanayama_on_the_door(horizon):
    """The stored trained design follows the door at a fraction of Kanayama's cross-track with
    the true speed's and turn rate's jerk no larger, at the design's horizon (25, damped
    loops: the 1 cm along-track tolerance) and at the solve-time targets' N = 20 (the
    tapered tolerance, the last node weighing 50) (measured: 0.41 and 0.45 against 0.51
    m/s^3, 0.57 and 0.47 against 0.60 rad/s^3; at N = 20 with the last node weighing 5 the
    speed's jerk was 0.98 m/s^3, its end-of-path braking)."""
    from chairpilot.runtime.nmpc import NmpcTracker
    from chairpilot.simulation.harness import simulate_run

    d = load_design(STORED)
    p = nmpc_params(d, controller="nn", horizon=horizon)
    assert (p.weights.progress_stop_m is None) == (horizon is None)
    kan = simulate_run(d, "door", controller="nn")
    run = simulate_run(d, "door", controller="nn",
                       tracker_strategy=NmpcTracker(p, enforce_budget=False))
    assert run.metrics["completed"] and run.metrics["tracker_fallbacks"] == 0
    assert run.metrics["max_cross_track_m"] <= 0.6 * kan.metrics["max_cross_track_m"]
    (jv, jw), (kv, kw) = run.path_jerk(), kan.path_jerk()
    assert jv <= kv and jw <= kw
