"""chairpilot.design.bags: ROS 2 bags (sqlite3 and MCAP storage, written here with rosbags) as the logs of
calibrate --logs and identify --logs; the same data give the same fit as the CSV path."""

from __future__ import annotations

import math
import shutil
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("rosbags")

from rosbag_logs import (BagWriter, drive_log_bag, experiment_bag,  # noqa: E402
                         seconds_to_ns)  # tests/ is on sys.path (its conftest)

from chairpilot.design.bags import (BagError, is_bag, parse_topics, read_drive_bag,  # noqa: E402
                         read_drive_logs, read_experiment_bag)
from chairpilot.design.calibration.driving import DriveCalibration, DriveLog, simulate_drive_log  # noqa: E402
from chairpilot.runtime.model import BagJoints, Geometry, load_model  # noqa: E402

TRUE = Geometry(0.3497, 0.3503, 0.53)
NOMINAL = Geometry(0.35, 0.35, 0.55)
JOINTS = BagJoints("l", "r", "rad")
CAL_TOPICS = {"joint_states": "/joint_states", "ground_truth": "/mocap"}


def csv_text(log: DriveLog) -> str:
    rows = ["t,ticks_left,ticks_right,x_gt,y_gt,theta_gt"]
    for i in range(log.t.size):
        gt = log.pose_gt[i]
        cells = [repr(float(x)) for x in gt] if np.isfinite(gt).all() else ["", "", ""]
        rows.append(",".join([repr(float(log.t[i])), str(int(log.ticks_left[i])),
                              str(int(log.ticks_right[i])), *cells]))
    return "\n".join(rows) + "\n"


def gappy_log(seed: int = 3) -> DriveLog:
    """A noisy simulated drive (wrapping 16-bit counters) whose ground truth has gaps."""
    log = simulate_drive_log(Geometry(0.3497, 0.3503, 0.53, 4096, 16), duration=60.0,
                             ts=0.05, seed=seed, slip=2e-4, gt_position=1e-3,
                             gt_heading=2e-3)
    pose = log.pose_gt.copy()
    pose[100:140] = np.nan  # 2 s without ground truth
    pose[500:503] = np.nan
    pose[:, 2] = np.angle(np.exp(1j * pose[:, 2]))  # wrapped to (-pi, pi], as mocap gives it
    return DriveLog(log.source, log.t, log.ticks_left, log.ticks_right, pose)


def fit(logs) -> np.ndarray:
    nominal = Geometry(0.35, 0.35, 0.55, 4096, 16)
    g = DriveCalibration(nominal=nominal).fit(logs).geometry_
    return np.array([g.d_right, g.d_left, g.wheelbase])


@pytest.mark.parametrize("storage,units,gt", [("mcap", "rad", "pose"),
                                              ("sqlite3", "ticks", "odometry"),
                                              ("sqlite3", "rad", "pose")])
def test_a_calibration_bag_gives_the_fit_of_its_csv_log(storage, units, gt, tmp_path):
    log = gappy_log()
    (tmp_path / "log.csv").write_text(csv_text(log))
    bag = drive_log_bag(tmp_path / "bag", log, storage=storage, units=units, gt=gt)
    geo = Geometry(0.35, 0.35, 0.55, 4096, 16)
    from_csv = read_drive_logs([tmp_path / "log.csv"], topics=None, model=None, geometry=geo)
    from_bag = read_drive_bag(bag, CAL_TOPICS, joints=BagJoints("l", "r", units), geometry=geo)
    assert from_bag.t.size == log.t.size
    np.testing.assert_allclose(from_bag.t, log.t, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(from_bag.has_gt, log.has_gt)  # the gaps stay gaps
    a, b = fit(from_csv), fit([from_bag])
    np.testing.assert_allclose(b, a, rtol=0, atol=1e-9)
    assert np.max(np.abs(a - np.array([0.3497, 0.3503, 0.53]))) < 2e-3  # a real fit


def test_the_model_files_bag_section_names_the_joints(tmp_path):
    log = simulate_drive_log(TRUE, duration=30.0, ts=0.05)
    bag = drive_log_bag(tmp_path / "bag", log, names=("wl", "wr"))
    model = tmp_path / "m.toml"
    model.write_text('[geometry]\nd_right = 0.35\nd_left = 0.35\nwheelbase = 0.55\n'
                     '[bag]\nleft_joint = "wl"\nright_joint = "wr"\n')
    (got,) = read_drive_logs([bag], topics=["joint_states=/joint_states",
                                            "ground_truth=/mocap"], model=model,
                             geometry=NOMINAL)
    ref = DriveCalibration(nominal=NOMINAL).fit([log]).geometry_
    g = DriveCalibration(nominal=NOMINAL).fit([got]).geometry_
    assert abs(g.wheelbase - ref.wheelbase) < 1e-9 and abs(g.wheelbase - 0.53) < 1e-4
    swapped = tmp_path / "swapped.toml"
    swapped.write_text(model.read_text().replace('"wl"', '"x"').replace('"wr"', '"wl"')
                       .replace('"x"', '"wr"'))
    (bad,) = read_drive_logs([bag], topics=["joint_states=/joint_states",
                                            "ground_truth=/mocap"], model=swapped,
                             geometry=NOMINAL)
    assert not np.array_equal(bad.ticks_left, got.ticks_left)


def test_ground_truth_between_stamps_is_interpolated_but_not_across_a_gap(tmp_path):
    ns0 = seconds_to_ns(np.array([0.0]))[0]
    with BagWriter(tmp_path / "b.mcap", storage="mcap") as w:
        for k in range(11):  # joint states at 10 Hz
            w.joint_state("/js", ns0 + k * 100_000_000, ("l", "r"), (0.0, 0.0))
        for k in list(range(0, 9)) + [14, 15, 16]:  # mocap at 25 Hz, a gap at 0.36 .. 0.56 s
            th = 3.0 + 0.1 * k  # crosses pi: unwrapped before interpolating
            w.pose_stamped("/gt", ns0 + k * 40_000_000, 0.1 * k, 0.0,
                           math.remainder(th, 2 * math.pi))
    log = read_drive_bag(tmp_path / "b.mcap", {"joint_states": "/js", "ground_truth": "/gt"},
                         joints=JOINTS, geometry=NOMINAL)
    # t = 0.1 s is between mocap 2 (0.08 s) and 3 (0.12 s): halfway
    np.testing.assert_allclose(log.pose_gt[1, 0], 0.25, atol=1e-12)
    assert abs(math.remainder(log.pose_gt[1, 2] - (3.0 + 0.25), 2 * math.pi)) < 1e-12
    np.testing.assert_allclose(log.pose_gt[2, 0], 0.5, atol=1e-12)  # t = 0.2: sample 5
    assert np.isnan(log.pose_gt[4:6]).all()  # 0.4, 0.5 s fall in the gap
    np.testing.assert_allclose(log.pose_gt[6, 0], 1.5, atol=1e-12)  # 0.6 s: sample 15
    assert np.isnan(log.pose_gt[7:]).all()  # after the last pose


def test_an_identification_bag_gives_the_fit_of_its_csv_log(tmp_path):
    from chairpilot.design.identification.identifier import ChairIdentifier, parse_experiment

    base = load_model()
    rng = np.random.default_rng(1)
    sim = parse_experiment(_excite_csv(base, rng, seconds=8.0))
    bag, exp_csv = experiment_bag(tmp_path / "e_bag", sim, base.geometry, storage="sqlite3")
    exp = parse_experiment(exp_csv, source="e.csv")
    got = read_experiment_bag(bag, {"joint_states": "/joint_states", "cmd": "/cmd_vel"},
                              joints=base.bag, geometry=base.geometry)
    assert got.n == exp.n and got.ts == pytest.approx(exp.ts, abs=1e-15)
    np.testing.assert_array_equal(got.u, exp.u)
    np.testing.assert_allclose(got.y, exp.y, rtol=0, atol=1e-12)
    np.testing.assert_allclose(got.y, sim.y, rtol=0, atol=1e-12)
    a = ChairIdentifier(base=base).fit([exp])
    b = ChairIdentifier(base=base).fit([got])
    for name in ("g11", "g12", "g21", "g22"):
        ea, eb = a.entries_[name], b.entries_[name]
        np.testing.assert_allclose(eb.gain, ea.gain, rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(eb.taus, ea.taus, rtol=1e-9)
    g11 = base.plant.g11.dcgain()
    assert abs(a.entries_["g11"].gain - g11) < 0.05 * abs(g11)  # a real fit


def _excite_csv(base, rng, *, seconds: float) -> str:
    """A log of the paper's chair under random steps (exact period-mean outputs)."""
    from chairpilot.design.identification.identifier import simulate

    ts = base.ts
    n = int(round(seconds / ts))
    hold = rng.integers(5, 25, size=n)
    u = np.zeros((n, 2))
    k = 0
    while k < n:
        m = int(hold[k])
        u[k:k + m] = rng.uniform(-1.0, 1.0, size=2)
        k += m
    y = simulate(base.plant, u, ts)
    y = y + 1e-3 * rng.standard_normal(y.shape)
    lines = ["t,u1,u2,v,w"] + [",".join(repr(float(x)) for x in (k * ts, *u[k], *y[k]))
                               for k in range(n)]
    return "\n".join(lines) + "\n"


# --------------------------------------------------------------------------- bad input

@pytest.fixture
def good_bag(tmp_path) -> Path:
    return drive_log_bag(tmp_path / "bag", simulate_drive_log(TRUE, duration=20.0, ts=0.05))


def _read(bag, topics=CAL_TOPICS, joints=JOINTS):
    return read_drive_bag(bag, topics, joints=joints, geometry=NOMINAL)


def _one_line(exc) -> str:
    text = str(exc.value)
    assert "\n" not in text and "Traceback" not in text
    return text


def test_a_missing_topic_names_the_bags_topics(good_bag):
    with pytest.raises(BagError) as e:
        _read(good_bag, {"joint_states": "/joint_states", "ground_truth": "/vicon"})
    assert str(good_bag) in _one_line(e) and "no topic /vicon" in str(e.value)
    assert "/mocap" in str(e.value)


def test_a_joint_that_is_not_there_is_named(good_bag):
    with pytest.raises(BagError) as e:
        _read(good_bag, joints=BagJoints("left_wheel_joint", "r"))
    text = _one_line(e)
    assert "'left_wheel_joint' is not there" in text and "'caster'" in text
    assert "[bag] left_joint" in text


def test_a_topic_of_another_message_type_is_refused(tmp_path):
    with BagWriter(tmp_path / "b.mcap") as w:
        for k in range(5):
            w.joint_state("/js", seconds_to_ns(np.array([0.1 * k]))[0], ("l", "r"), (0, 0))
            w.point("/gt", seconds_to_ns(np.array([0.1 * k]))[0])
    with pytest.raises(BagError) as e:
        _read(tmp_path / "b.mcap", {"joint_states": "/js", "ground_truth": "/gt"})
    assert "geometry_msgs/msg/PointStamped" in _one_line(e)
    assert "PoseStamped or nav_msgs/msg/Odometry" in str(e.value)


@pytest.mark.parametrize("storage", ["mcap", "sqlite3"])
def test_a_truncated_bag_is_one_line(storage, tmp_path):
    log = simulate_drive_log(TRUE, duration=20.0, ts=0.05)
    bag = drive_log_bag(tmp_path / "bag", log, storage=storage)
    (f,) = [p for p in bag.iterdir() if p.suffix in (".mcap", ".db3")]
    data = f.read_bytes()
    f.write_bytes(data[:len(data) // 2])
    with pytest.raises(BagError) as e:
        _read(bag)
    assert str(bag) in _one_line(e) and "cannot read the bag" in str(e.value)
    alone = tmp_path / f"alone{f.suffix}"  # the storage file on its own
    shutil.copy(f, alone)
    with pytest.raises(BagError) as e:
        _read(alone)
    assert str(alone) in _one_line(e)


def test_ticks_that_are_not_integers_are_refused(good_bag):
    with pytest.raises(BagError) as e:
        _read(good_bag, joints=BagJoints("l", "r", "ticks"))
    assert "not an integer counter value" in _one_line(e)


def test_time_that_goes_back_is_refused(tmp_path):
    ns = seconds_to_ns(np.array([0.0, 0.1, 0.05, 0.2]))
    with BagWriter(tmp_path / "b.mcap") as w:
        for k, t in enumerate(ns):  # received in order, the stamp of message 2 goes back
            w.joint_state("/js", t, ("l", "r"), (0.0, 0.0), recv_ns=ns[0] + k * 10**8)
            w.pose_stamped("/gt", t, 0.0, 0.0, 0.0)
    with pytest.raises(BagError) as e:
        _read(tmp_path / "b.mcap", {"joint_states": "/js", "ground_truth": "/gt"})
    assert "/js message 2" in _one_line(e) and "time must increase" in str(e.value)


def test_not_a_bag_and_bad_topics_options(tmp_path):
    assert not is_bag(tmp_path) and is_bag(tmp_path / "x.mcap")
    with pytest.raises(BagError, match="not a ROS 2 bag"):
        _read(tmp_path)
    with pytest.raises(BagError, match="bag not found"):
        _read(tmp_path / "missing.db3")
    for items, fragment in ((["joint_states"], "ROLE=/topic"), (["odom=/x"], "unknown role"),
                            (["cmd=/a", "cmd=/b"], "given twice")):
        with pytest.raises(BagError, match=fragment):
            parse_topics(items)
    with pytest.raises(BagError, match="ground_truth=/topic is needed"):
        parse_topics(["joint_states=/js"], needed=("joint_states", "ground_truth"))
    csv = tmp_path / "log.csv"
    csv.write_text(csv_text(simulate_drive_log(TRUE, duration=5.0, ts=0.05)))
    with pytest.raises(BagError, match="none of the logs"):
        read_drive_logs([csv], topics=["joint_states=/js", "ground_truth=/gt"], model=None,
                        geometry=NOMINAL)


@pytest.mark.parametrize("storage", ["mcap", "sqlite3"])
def test_a_storage_file_alone_reads_as_its_bag(storage, tmp_path):
    log = simulate_drive_log(TRUE, duration=10.0, ts=0.05)
    bag = drive_log_bag(tmp_path / "bag", log, storage=storage)
    (f,) = [p for p in bag.iterdir() if p.suffix in (".mcap", ".db3")]
    alone = tmp_path / f"alone{f.suffix}"
    shutil.copy(f, alone)
    a, b = _read(bag), _read(alone)
    np.testing.assert_array_equal(a.t, b.t)
    np.testing.assert_array_equal(a.ticks_left, b.ticks_left)
    np.testing.assert_array_equal(a.pose_gt, b.pose_gt)
    assert a.t.size == log.t.size


REAL = Path(__file__).resolve().parents[1] / "data" / "optiodom-logs" / "circular" / "231220200121"


@pytest.mark.skipif(not REAL.is_dir(), reason="the optiodom recordings are not in tests/data")
def test_a_real_recording_as_a_bag_calibrates_as_its_csv_logs(tmp_path):
    """A motion-capture session (ticks_per_rev 2796.8: wheel angles become fractional counts)
    as MCAP bags of joint states in radians and PoseStamped ground truth."""
    from chairpilot.design.calibration.driving import load_log_model, read_drive_log

    model = REAL / f"{REAL.name}.toml"
    geo = load_log_model(model)
    csvs = sorted(REAL.glob("*_run-*.csv"))[:4]
    logs = [read_drive_log(p) for p in csvs]
    bags = [drive_log_bag(tmp_path / p.stem, log, ticks_per_rev=geo.ticks_per_rev,
                          names=("left_wheel_joint", "right_wheel_joint"))
            for p, log in zip(csvs, logs)]
    from_bags = read_drive_logs(bags, topics=["joint_states=/joint_states",
                                              "ground_truth=/mocap"], model=model, geometry=geo)
    a = DriveCalibration(nominal=geo).fit(logs)
    b = DriveCalibration(nominal=geo).fit(from_bags)
    for key in ("d_right", "d_left", "wheelbase"):
        va, vb = getattr(a.geometry_, key), getattr(b.geometry_, key)
        assert abs(vb - va) < 1e-9, key
        assert va != getattr(geo, key)  # a real fit moved it
