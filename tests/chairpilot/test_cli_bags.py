"""``calibrate --logs`` and ``identify --logs`` with ROS 2 bags (written here with rosbags): the
same artefact as from the CSV logs, and one-line refusals (exit 2) with nothing written."""

from __future__ import annotations

import json

import numpy as np
import pytest

pytest.importorskip("rosbags")
from rosbag_logs import drive_log_bag, experiment_bag  # noqa: E402  (tests/ is on sys.path)

from chairpilot.cli import main  # noqa: E402
from chairpilot.design.calibration.driving import simulate_drive_log  # noqa: E402
from chairpilot.runtime.model import Geometry, load_model  # noqa: E402

TRUE = Geometry(0.3482, 0.3491, 0.5290, 4096, 32)
TOPICS = ["--topics", "joint_states=/joint_states", "ground_truth=/mocap"]


def run_cli(argv, capsys):
    rc = main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return rc, out, err


@pytest.fixture
def model(tmp_path):
    p = tmp_path / "chair.toml"
    p.write_text("[geometry]\nd_right = 0.35\nd_left = 0.35\nwheelbase = 0.55\n"
                 '[bag]\nleft_joint = "l"\nright_joint = "r"\n')
    return p


@pytest.fixture
def drives(tmp_path):
    logs = [simulate_drive_log(TRUE, duration=40.0, seed=s, slip=1e-3, gt_position=5e-4,
                               gt_heading=2e-3) for s in range(2)]
    csvs, bags = [], []
    for i, log in enumerate(logs):
        rows = ["t,ticks_left,ticks_right,x_gt,y_gt,theta_gt"] + [
            ",".join([repr(float(t)), str(int(tl)), str(int(tr)), *map(repr, map(float, q))])
            for t, tl, tr, q in zip(log.t, log.ticks_left, log.ticks_right, log.pose_gt)]
        csvs.append(tmp_path / f"run{i}.csv")
        csvs[-1].write_text("\n".join(rows) + "\n")
        bags.append(drive_log_bag(tmp_path / f"run{i}_bag", log,
                                  storage="mcap" if i == 0 else "sqlite3"))
    return csvs, bags


def test_calibrate_from_bags_writes_the_artefact_of_the_csv_logs(drives, model, tmp_path,
                                                                  capsys):
    csvs, bags = drives
    rc, _, err = run_cli(["calibrate", "--logs", *csvs, "--model", model, "--out",
                          tmp_path / "a.json"], capsys)
    assert rc == 0, err
    rc, out, err = run_cli(["calibrate", "--logs", *bags, *TOPICS, "--model", model, "--out",
                            tmp_path / "b.json"], capsys)
    assert rc == 0, err
    a, b = (json.loads((tmp_path / n).read_text()) for n in ("a.json", "b.json"))
    for key in ("d_right", "d_left", "wheelbase"):
        va, vb = a[key]["value"], b[key]["value"]
        assert abs(vb - va) < 1e-9 and abs(vb - getattr(TRUE, key)) < 2e-3
    assert len(b["provenance"]["logs_sha256"][0]) == 64  # a bag directory is hashed too


def test_identify_from_a_bag(tmp_path, capsys):
    from chairpilot.design.identification.identifier import parse_experiment, simulate

    base = load_model()
    rng = np.random.default_rng(4)
    n = 400
    u = np.repeat(rng.uniform(-1, 1, size=(n // 10, 2)), 10, axis=0)
    y = simulate(base.plant, u, base.ts) + 1e-3 * rng.standard_normal((n, 2))
    text = "t,u1,u2,v,w\n" + "\n".join(",".join(repr(float(x)) for x in (k * base.ts, *u[k],
                                                                         *y[k]))
                                       for k in range(n))
    bag, csv_text = experiment_bag(tmp_path / "e_bag", parse_experiment(text),
                                   base.geometry, storage="mcap")
    (tmp_path / "e.csv").write_text(csv_text)
    rc, out, err = run_cli(["identify", "--logs", tmp_path / "e.csv", "--out",
                            tmp_path / "a.toml"], capsys)
    assert rc == 0, err
    rc, out, err = run_cli(["identify", "--logs", bag, "--topics", "joint_states=/joint_states",
                            "cmd=/cmd_vel", "--out", tmp_path / "b.toml"], capsys)
    assert rc == 0, err
    a = load_model(tmp_path / "a.toml").plant
    b = load_model(tmp_path / "b.toml").plant
    for name in ("g11", "g12", "g21", "g22"):
        ga, gb = getattr(a, name), getattr(b, name)
        np.testing.assert_allclose(gb.num, ga.num, rtol=1e-6, atol=1e-9)  # as written (%.7g)
        np.testing.assert_allclose(gb.den, ga.den, rtol=1e-6)


@pytest.mark.parametrize("extra,fragment", [
    ([], "joint_states=/topic is needed"),
    (["--topics", "joint_states=/joint_states", "ground_truth=/nope"], "no topic /nope"),
    (["--topics", "joint_states=/joint_states", "ground_truth=/mocap", "cmd=/c"],
     "unknown role 'cmd'"),
])
def test_bad_bag_input_is_one_line_and_writes_nothing(extra, fragment, drives, model,
                                                      tmp_path, capsys):
    _, bags = drives
    out = tmp_path / "cal.json"
    rc, _, err = run_cli(["calibrate", "--logs", bags[0], *extra, "--model", model, "--out",
                          out], capsys)
    assert rc == 2 and fragment in err, err
    assert len(err.strip().splitlines()) == 1 and not out.exists()


def test_a_joint_missing_from_the_bag_names_the_model_section(drives, tmp_path, capsys):
    _, bags = drives
    m = tmp_path / "m.toml"
    m.write_text('[bag]\nleft_joint = "wheel_l"\nright_joint = "r"\n')
    rc, _, err = run_cli(["calibrate", "--logs", bags[1], *TOPICS, "--model", m, "--out",
                          tmp_path / "c.json"], capsys)
    assert rc == 2 and "'wheel_l' is not there" in err and "[bag] left_joint" in err
    assert len(err.strip().splitlines()) == 1 and not (tmp_path / "c.json").exists()


def test_without_the_ros_extra_a_bag_is_one_line_naming_it(tmp_path):
    import subprocess
    import sys
    import textwrap

    bag = tmp_path / "drive"
    bag.mkdir()
    (bag / "metadata.yaml").write_text("rosbag2_bagfile_information: {}\n")
    out = tmp_path / "cal.json"
    code = textwrap.dedent(f"""
        import importlib.abc, sys

        class Block(importlib.abc.MetaPathFinder):
            def find_spec(self, name, path=None, target=None):
                if name.split(".")[0] == "rosbags":
                    raise ModuleNotFoundError(f"No module named {{name!r}}", name=name)

        sys.meta_path.insert(0, Block())
        from chairpilot.cli import main
        sys.exit(main(["calibrate", "--logs", {str(bag)!r}, "--topics",
                       "joint_states=/js", "ground_truth=/gt", "--out", {str(out)!r}]))
    """)
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                       timeout=120)
    assert p.returncode == 2 and len(p.stderr.strip().splitlines()) == 1, p.stderr
    assert "pip install 'chairpilot[ros]'" in p.stderr and not out.exists()


def test_a_truncated_bag_or_a_topic_of_another_type_is_one_line(drives, model, tmp_path,
                                                                capsys):
    _, bags = drives
    (f,) = [p for p in bags[0].iterdir() if p.suffix == ".mcap"]
    f.write_bytes(f.read_bytes()[:20000])
    out = tmp_path / "cal.json"
    rc, _, err = run_cli(["calibrate", "--logs", bags[0], *TOPICS, "--model", model, "--out",
                          out], capsys)
    assert rc == 2 and "cannot read the bag" in err and str(bags[0]) in err, err
    assert len(err.strip().splitlines()) == 1 and not out.exists()
    toml = tmp_path / "id.toml"
    rc, _, err = run_cli(["identify", "--logs", bags[1], "--topics",
                          "joint_states=/joint_states", "cmd=/mocap", "--out", toml], capsys)
    assert rc == 2 and "topic /mocap is geometry_msgs/msg/PoseStamped" in err, err
    assert "needs geometry_msgs/msg/Twist" in err
    assert len(err.strip().splitlines()) == 1 and not toml.exists()
