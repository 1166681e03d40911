"""The run on a device backend (chairpilot.hw_io.device_run), on an in-process chair.

The simulated chair stands in for the device behind the reporting view a device run reads
(stats, disconnects, trips); on the simulated clock the run is deterministic, and its odometry
is the simulated run's. The serial, WHILL and ODrive runs through their emulators are in
tests/test_end_to_end_serial.py, tests/test_end_to_end_whill.py and the fault matrices.
"""

from __future__ import annotations

from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from chairpilot.hw_io.backend_sections import _DeviceView
from chairpilot.hw_io.device_run import DEVICE_POST_FAULT_S, RUN_LOG_FIELDS, device_run
from chairpilot.runtime.artefact import load_design
from chairpilot.runtime.clock import SimClock
from chairpilot.runtime.errors import SafetyError
from chairpilot.runtime.trajectory import waypoint_trajectory

ROOT = Path(__file__).resolve().parents[2]
DESIGN = ROOT / "tests" / "data" / "sim" / "design_minimal.json"


@pytest.fixture(scope="module")
def design():
    return load_design(DESIGN)


def _path(design):
    return waypoint_trajectory(np.array([[0.0, 0.0], [2.0, 0.0], [2.0, 1.5]]),
                               limits=design.limits, wheelbase=design.geometry.wheelbase,
                               name="L")


def _chair(design, traj):
    from chairpilot.simulation.harness import sim_chair_for

    return sim_chair_for(design, pose=traj.start_pose)


def test_a_device_run_reports_odometry_and_matches_the_simulated_run(design, tmp_path):
    from chairpilot.simulation.harness import simulate_run

    traj = _path(design)
    log = tmp_path / "run.csv"
    run = device_run(design, traj, port="in-process", backend=_DeviceView(_chair(design, traj)),
                     controller="pid", clock=SimClock(design.ts), log=str(log))
    m = run.metrics
    assert m["ground_truth"] is False and m["metrics_source"] == "odometry"
    assert m["completed"] and m["stopped_by"] == "runtime" and m["port"] == "in-process"
    assert not m["disconnected"] and m["device_trips"] == 0
    assert "max_cross_track_m" not in m  # no ground truth on a chair: odometry_* only
    assert tuple(log.read_text().splitlines()[0].split(",")) == RUN_LOG_FIELDS

    sim = simulate_run(design, traj, controller="pid", chair=_chair(design, traj),
                       post_fault_s=DEVICE_POST_FAULT_S).metrics
    for key in ("odometry_max_cross_track_m", "odometry_rms_cross_track_m"):
        assert m[key] == pytest.approx(sim[key], rel=1e-9), key
    assert m["steps"] == sim["steps"]


def test_a_design_not_accepted_is_refused_before_the_device_is_touched(design):
    import dataclasses

    failed = SimpleNamespace(accepted=False, reasons=("door/nn: clearance 5.0 cm < 8 cm",))
    bad = dataclasses.replace(design, sha256=None)
    object.__setattr__(bad, "acceptance", failed)
    touched = []

    class Device:
        def __getattr__(self, name):
            touched.append(name)
            raise AssertionError(f"the device was touched: {name}")

    with pytest.raises(SafetyError, match=r"not accepted on the tasks: door/nn: clearance "
                       r"5.0 cm < 8 cm; it is refused on a real chair \(SAFETY S16\)"):
        device_run(bad, _path(design), port="x", backend=Device(), controller="pid",
                   clock=SimClock(design.ts))
    assert touched == []
