"""Acceptance on the tasks: the figures, the reasons, the record, and S16 at run time."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from chairpilot.design.control.task_acceptance import DOOR_MIN_CLEARANCE_M, task_acceptance
from chairpilot.runtime.artefact import Acceptance, dump_artefact, load_design
from chairpilot.runtime.model import Footprint

REFERENCE = Path(__file__).resolve().parents[2] / "reports" / "reference" / "design.json"
WEAVING = Path(__file__).resolve().parents[1] / "data" / "acceptance" / "weaving_fast_10ms.json"
FEW = dict(n_corners=2, n_samples=2)


@pytest.fixture(scope="module")
def design():
    return load_design(REFERENCE)


def test_the_record_has_every_task_and_controller_on_nominal_and_family(design):
    acc = task_acceptance(design, tasks=("door",), **FEW)
    assert set(acc["tasks"]) == {"door/nn", "door/pid"}
    c = acc["tasks"]["door/nn"]
    assert c["n_plants"] == 1 + 2 + 2 and c["completed_fraction"] == 1.0
    assert 0.10 < c["nominal"] < 0.125 and c["family_worst"] <= c["nominal"] + 1e-9
    assert c["passed"] and acc["accepted"] and acc["reasons"] == []
    rec = Acceptance.from_dict(acc)  # the artefact's record accepts the document
    assert rec.tasks["door/pid"].bound == DOOR_MIN_CLEARANCE_M


def test_a_network_that_weaves_through_the_runtime_loop_is_refused_on_it():
    """A design the batch engine rates well (the square's max cross-track 0.44 cm on the
    nominal chair) whose network weaves through the runtime loop on the simulated chair (its
    encoder's counts, odometry, supervisor: 4.3 cm, and a fallback to the PID on the door):
    refused, each line naming the task, the controller and the runtime loop."""
    weaving = load_design(WEAVING)
    acc = task_acceptance(weaving, **FEW)
    assert acc["accepted"] is False
    assert acc["tasks"]["square/nn"]["nominal"] < 0.01  # the batch saw nothing wrong
    assert acc["tasks"]["square/nn"]["passed"] is False
    assert acc["runtime_loop"]["square/nn"]["figure"] > 0.03
    assert acc["tasks"]["square/pid"]["passed"] and acc["tasks"]["door/pid"]["passed"]
    assert any(r.startswith("square with nn in the runtime loop: max cross-track ")
               and "needed <= 3 cm (the batch engine's nominal 0.4 cm)" in r
               for r in acc["reasons"])
    assert all(" in the runtime loop: " in r for r in acc["reasons"])
    Acceptance.from_dict(acc)  # the artefact's record takes the document


def test_a_wider_chair_fails_the_door_with_one_reason_naming_it(design):
    wide = replace(design, footprint=Footprint(width=0.78, length=1.1, axle_from_rear=0.35))
    acc = task_acceptance(wide, tasks=("door",), controllers=("pid",), **FEW)
    assert acc["accepted"] is False
    (why,) = acc["reasons"]
    assert why.startswith("door with pid: door clearance ") and "needed >= 8 cm" in why
    # the real cause: the footprint itself, not the speed or the gains
    assert why.endswith("; the footprint (0.78 m wide) clears the 0.9 m door by only 6.0 cm "
                        "on the reference itself: no speed or gains take that back)")


def test_a_task_missed_at_the_speed_floor_names_the_lagging_loops(design):
    from chairpilot.design.control.task_acceptance import _causes
    from chairpilot.runtime.schema import freeze_json
    from chairpilot.runtime.trajectory import load_path

    from chairpilot.design.control.tracker import MIN_SPEED_SCALE as LO

    traj = load_path("square", limits=design.limits)
    floor = {"speed_scale": LO, "speed_search": [{"scale": 1.0, "miss": 3.1},
                                                 {"scale": LO, "miss": 1.3}]}
    why = _causes(replace(design, tracker_design=freeze_json(floor)), "square", traj)
    assert why == (f"; the tasks' speed is at the tracker design's floor ({LO:g} x the usual "
                   "share of v_max) and still missed there: the chair's drive loops lag too much")
    # the PID holds the tasks at the floor and the network does not: its training
    per = {"pid": {"miss": 0.8, "square_worst_m": 0.016, "door_worst_clearance_m": 0.11},
           "nn": {"miss": 5.0, "square_worst_m": 0.1, "door_worst_clearance_m": 0.1}}
    nn = {"speed_scale": LO, "speed_search": [{"scale": 1.0, "miss": 6.0},
                                              {"scale": LO, "miss": 5.0, "by_controller": per}]}
    why = _causes(replace(design, tracker_design=freeze_json(nn)), "square", traj)
    assert why.endswith("where the PID holds the tasks (square 1.6 cm, door 11.0 cm on the "
                        "tracker design's plants) and the network does not (square 10.0 cm, "
                        "door 10.0 cm): the network's training, not the speed")
    held = {"speed_scale": LO, "speed_search": [{"scale": LO, "miss": 0.9}]}
    assert _causes(replace(design, tracker_design=freeze_json(held)), "square", traj) == ""
    assert _causes(design, "door", load_path("door", limits=design.limits,
                                             footprint=design.footprint)) == ""


def _unaccepted(design, tmp_path):
    doc = task_acceptance(replace(design, footprint=Footprint(0.78, 1.1, 0.35)),
                          tasks=("door",), controllers=("pid",), **FEW)
    bad = replace(design, sha256=None, acceptance=Acceptance.from_dict(doc))
    path = tmp_path / "unaccepted.json"
    dump_artefact(path, bad)
    return path


def test_run_on_a_real_backend_refuses_an_unaccepted_design(design, tmp_path, capsys):
    from chairpilot.cli import main

    path = _unaccepted(design, tmp_path)
    assert load_design(path).acceptance_failure().startswith(f"{path}: the design is not "
                                                             "accepted on the tasks: door")
    rc = main(["run", "--design", str(path), "--backend", "serial", "--port",
               str(tmp_path / "no-such-port"), "--path", "door", "--out",
               str(tmp_path / "m.json")])
    err = capsys.readouterr().err
    assert rc == 2 and len(err.strip().splitlines()) == 1, err
    assert "door with pid: door clearance" in err and "S16" in err
    assert not (tmp_path / "m.json").exists()


def test_simulate_runs_an_unaccepted_design_with_a_warning(design, tmp_path, capsys):
    from chairpilot.cli import main

    path = _unaccepted(design, tmp_path)
    csv = tmp_path / "line.csv"
    csv.write_text("x,y\n0,0\n1.5,0\n")
    rc = main(["simulate", "--design", str(path), "--path", str(csv), "--controller", "pid",
               "--out", str(tmp_path / "m.json")])
    err = capsys.readouterr().err
    assert rc == 0 and (tmp_path / "m.json").exists()
    warn = [ln for ln in err.splitlines() if "warning:" in ln]
    assert len(warn) == 1 and "not accepted on the tasks" in warn[0]


def test_the_report_shows_the_acceptance_and_the_comfort_sweep():
    from chairpilot.design.report.document import _acceptance_html, _comfort_sweep_html

    d = load_design(Path(__file__).resolve().parents[1] / "data" / "designs"
                    / "trained.json")
    html = _acceptance_html(d.acceptance)
    assert "Acceptance on the tasks: accepted" in html and "square/nn" in html
    sweep = _comfort_sweep_html(d.evaluation.to_dict()["comfort"])
    assert sweep.count("<tr") >= 1 + 3 * 2 * 4  # three controllers, two loops, four sizes
    assert "2 %" in sweep and "100 %" in sweep


def test_a_failed_task_names_the_networks_fallback_on_the_family_as_its_cause():
    from chairpilot.design.control.task_acceptance import _check

    m = {"max_cross_track_m": np.array([0.004, 0.01, 0.176, 0.02]),
         "completed": np.ones(4, bool), "fallback": np.array([False, False, True, True])}
    doc, (why,) = _check("square", "nn", m)
    assert not doc["passed"] and why.startswith("square with nn: max cross-track 17.6 cm on "
                                                "family plant 2 of 3, needed <= 3 cm")
    assert "fell back to the PID on 2 of 3 family plants, that one among them" in why
    m["fallback"] = np.zeros(4, bool)
    _, (why,) = _check("square", "nn", m)
    assert "fell back" not in why
