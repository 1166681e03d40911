"""chairpilot.runtime.mcaplog: the run log as MCAP, written with the standard library and read back with the
``mcap`` library (CRCs checked, indexed and streamed), Foxglove's schemas on the channels."""

from __future__ import annotations

import json
import math
import subprocess
import sys

import numpy as np
import pytest

from chairpilot.runtime.log import CsvLog, LogError, read_log
from chairpilot.runtime.mcaplog import McapLog, open_log, read_mcap_log
from chairpilot.runtime.model import load_model
from chairpilot.runtime.trajectory import load_path

mcap_reader = pytest.importorskip("mcap.reader")

FIELDS = ("t", "k", "x", "y", "theta", "x_r", "y_r", "theta_r", "v", "enable", "state", "mode",
          "flags", "x_true", "y_true", "theta_true", "ticks_left")


def rows(n: int = 700):
    for k in range(n):
        t = 0.02 * k
        th = 0.3 * math.sin(t)
        yield (t, k, 0.4 * t, 0.1 * math.sin(t), th, 0.4 * t, 0.0, 0.0,
               float("nan") if k == 11 else 0.4, k % 3 == 0, "active" if k > 3 else "armed",
               "" if k < 20 else "track", 4 if k == 50 else 0, 0.4 * t + 1e-3,
               0.1 * math.sin(t) - 2e-3, th + 1e-3,
               float("nan") if k == 60 else 1000 + 7 * k)  # a non-finite counter (a fault)


@pytest.fixture(scope="module")
def door():
    m = load_model()
    return load_path("door", limits=m.limits, wheelbase=m.geometry.wheelbase)


@pytest.fixture
def written(tmp_path, door):
    path = tmp_path / "run.mcap"
    with McapLog(path, FIELDS, scene=door) as log:
        for r in rows():
            log.write(r)
    return path


def test_the_mcap_library_reads_it_with_every_crc_checked(written):
    with open(written, "rb") as f:
        reader = mcap_reader.make_reader(f, validate_crcs=True)
        summary = reader.get_summary()
        topics = {c.topic: summary.schemas[c.schema_id].name for c in summary.channels.values()}
        assert topics == {"/log": "chairpilot.LogRow", "/pose/true": "foxglove.PoseInFrame",
                          "/pose/estimated": "foxglove.PoseInFrame",
                          "/scene": "foxglove.SceneUpdate"}
        assert all(s.encoding == "jsonschema" for s in summary.schemas.values())
        assert all(c.message_encoding == "json" for c in summary.channels.values())
        stats = summary.statistics
        assert stats.message_end_time == round(0.02 * 699 * 1e9) and stats.chunk_count >= 2
        n_log = stats.channel_message_counts[next(c.id for c in summary.channels.values()
                                                  if c.topic == "/log")]
        assert n_log == 700
        logs = [json.loads(m.data) for _, _, m in reader.iter_messages(topics=["/log"])]
    assert [r["k"] for r in logs] == list(range(700))
    assert logs[11]["v"] is None and logs[12]["v"] == 0.4  # NaN is JSON null
    assert logs[0]["enable"] == 1 and logs[1]["enable"] == 0 and logs[25]["mode"] == "track"
    with open(written, "rb") as f:  # streamed, record by record (the data section's CRC)
        from mcap.stream_reader import StreamReader

        n = sum(1 for _ in StreamReader(f, skip_magic=False, validate_crcs=True).records)
    assert n > 700


def test_poses_are_foxglove_poses_in_the_world_frame(written):
    with open(written, "rb") as f:
        reader = mcap_reader.make_reader(f)
        msgs = [(m.log_time, json.loads(m.data))
                for _, _, m in reader.iter_messages(topics=["/pose/true"])]
    r = list(rows())
    t_ns, p = msgs[100]
    assert t_ns == round(r[100][0] * 1e9)
    assert p["frame_id"] == "world" and set(p) == {"timestamp", "frame_id", "pose"}
    assert p["timestamp"] == {"sec": t_ns // 10**9, "nsec": t_ns % 10**9}
    assert p["pose"]["position"] == {"x": r[100][13], "y": r[100][14], "z": 0.0}
    q = p["pose"]["orientation"]
    assert math.isclose(2 * math.atan2(q["z"], q["w"]), r[100][15], abs_tol=1e-15)


def test_the_scene_draws_the_path_the_door_and_the_footprint(written, door):
    with open(written, "rb") as f:
        reader = mcap_reader.make_reader(f)
        scenes = [json.loads(m.data) for _, _, m in reader.iter_messages(topics=["/scene"])]
    first = {e["id"]: e for e in scenes[0]["entities"]}
    assert set(first) == {"path", "door_0", "door_1"}
    pts = first["path"]["lines"][0]["points"]
    assert len(pts) == len(door.path_xy) and pts[-1]["x"] == float(door.path_xy[-1, 0])
    feet = [e for s in scenes[1:] for e in s["entities"]]
    assert len(feet) == 700 // 5 and {e["id"] for e in feet} == {"footprint"}
    line = feet[3]["lines"][0]
    assert line["type"] == 1 and len(line["points"]) == 4  # a closed loop: the rectangle
    assert line["pose"]["position"]["x"] == list(rows())[15][13]  # at the true pose
    q = line["pose"]["orientation"]
    assert math.isclose(2 * math.atan2(q["z"], q["w"]), list(rows())[15][15], abs_tol=1e-15)
    for e in feet[:3]:  # every key Foxglove's SceneEntity requires
        assert {"timestamp", "frame_id", "id", "lifetime", "frame_locked", "metadata",
                "arrows", "cubes", "spheres", "cylinders", "lines", "triangles", "texts",
                "models"} <= set(e)


def test_read_back_it_gives_the_columns_of_the_csv_log(written, tmp_path):
    with CsvLog(tmp_path / "run.csv", FIELDS) as log:
        for r in rows():
            log.write(r)
    a, b = read_log(tmp_path / "run.csv"), read_mcap_log(written)
    assert list(b) == list(FIELDS)
    for name in FIELDS:
        if a[name].dtype.kind == "f":
            np.testing.assert_array_equal(b[name], a[name])  # NaN where NaN
        else:
            assert list(b[name]) == list(a[name]), name


def test_open_log_picks_the_writer_by_the_suffix(tmp_path):
    assert isinstance(open_log(tmp_path / "a.MCAP", FIELDS, process=False), McapLog)
    assert isinstance(open_log(tmp_path / "a.csv", FIELDS), CsvLog)


def test_finish_keeps_a_whole_file_and_abort_leaves_nothing(tmp_path):
    path = tmp_path / "cut.mcap"
    log = McapLog(path, FIELDS)
    for r in list(rows())[:30]:
        log.write(r)
    assert not path.exists()  # nothing in place before the end
    assert log.finish() and path.exists()
    assert list(read_mcap_log(path)["k"]) == list(range(30))
    with open(path, "rb") as f:
        assert len(list(mcap_reader.make_reader(f, validate_crcs=True).iter_messages())) > 30
    empty = McapLog(tmp_path / "none.mcap", FIELDS)
    assert not empty.finish() and not (tmp_path / "none.mcap").exists()
    dropped = McapLog(tmp_path / "dropped.mcap", FIELDS)
    dropped.write(next(rows()))
    dropped.abort()
    assert list(tmp_path.iterdir()) == [path]  # no temporary file left


def test_a_truncated_or_foreign_file_is_one_line(written, tmp_path):
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(written.read_bytes()[:5000])
    with pytest.raises(LogError, match="truncated record"):
        read_mcap_log(cut)
    other = tmp_path / "other.mcap"
    other.write_bytes(b"t,x\n0,1\n")
    with pytest.raises(LogError, match="MCAP magic"):
        read_mcap_log(other)


def test_the_runtime_still_imports_no_heavy_library():
    code = ("import sys, chairpilot.runtime.mcaplog, chairpilot.runtime.loop; bad = [m for m in ('mcap', 'rosbags', "
            "'casadi', 'scipy', 'matplotlib') if m in sys.modules]; print(bad)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True).stdout.strip()
    assert out == "[]"


def test_non_finite_values_in_any_column_are_null(tmp_path):
    path = tmp_path / "inf.mcap"
    with McapLog(path, ("t", "k", "v", "enable")) as log:
        log.write((0.0, 1, 0.5, True))
        log.write((0.02, float("inf"), float("-inf"), False))  # an int column gets inf
        log.write((0.04, 3, np.float64(0.25), True))  # a numpy scalar is a number too
    with open(path, "rb") as f:
        msgs = [json.loads(m.data) for _, _, m in
                mcap_reader.make_reader(f, validate_crcs=True).iter_messages(topics=["/log"])]
    assert msgs == [{"t": 0.0, "k": 1, "v": 0.5, "enable": 1},
                    {"t": 0.02, "k": None, "v": None, "enable": 0},
                    {"t": 0.04, "k": 3, "v": 0.25, "enable": 1}]


# --------------------------------------------------------------------------- in the loop (S11)

def _design_and_line():
    from pathlib import Path

    from chairpilot.runtime.artefact import load_design
    from chairpilot.runtime.trajectory import waypoint_trajectory

    design = load_design(Path(__file__).resolve().parents[1] / "data" / "sim"
                         / "design_minimal.json")
    line = waypoint_trajectory([(0.0, 0.0), (6.0, 0.0)], limits=design.limits,
                               wheelbase=design.geometry.wheelbase, name="line")
    return design, line


def test_an_exception_in_the_loop_keeps_a_whole_mcap_log(tmp_path):
    from chairpilot.runtime.clock import SimClock
    from chairpilot.runtime.loop import StepRecord, make_loop_config, run_loop
    from chairpilot.simulation.sim_chair import SimChair

    design, line = _design_and_line()
    chair = SimChair(plant=design.plant, geometry=design.geometry, ts=design.ts,
                     limits=design.limits)

    def boom(rec):
        if rec.t >= 3.0:
            raise RuntimeError("controller crashed")
    cfg = make_loop_config(design, line, controller="pid")
    log = tmp_path / "run.mcap"
    with pytest.raises(RuntimeError):
        run_loop(chair, cfg, clock=SimClock(design.ts), on_record=boom, log=str(log))
    cols = read_mcap_log(log)
    assert list(cols) == list(StepRecord._fields)
    assert cols["t"][-1] == pytest.approx(3.0) and cols["state"][-1] == "active"
    np.testing.assert_array_equal(cols["k"], np.arange(len(cols["k"])))
    with open(log, "rb") as f:
        summary = mcap_reader.make_reader(f, validate_crcs=True).get_summary()
    assert {c.topic for c in summary.channels.values()} == {"/log", "/pose/estimated",
                                                            "/scene"}
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run.mcap"]


def test_a_simulated_run_that_crashes_keeps_its_mcap_log_with_the_truth(tmp_path):
    from chairpilot.simulation.harness import SIMULATED_LOG_FIELDS, simulate_run
    from chairpilot.simulation.sim_chair import SimChair

    design, line = _design_and_line()
    chair = SimChair(plant=design.plant, geometry=design.geometry, ts=design.ts,
                     limits=design.limits)
    read = chair.read

    def failing_read(t, dt):
        if t >= 2.0:
            raise RuntimeError("simulated crash")
        return read(t, dt)
    chair.read = failing_read
    log = tmp_path / "log.mcap"
    with pytest.raises(RuntimeError, match="simulated crash"):
        simulate_run(design, line, controller="pid", chair=chair, log=str(log))
    cols = read_mcap_log(log)
    assert list(cols) == list(SIMULATED_LOG_FIELDS)
    assert cols["t"][-1] == pytest.approx(2.0 - design.ts)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["log.mcap"]
