"""``chairpilot calibrate`` and ``chairpilot bsp``: outputs, design update, malformed inputs (D1)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from chairpilot.cli import main
from chairpilot.runtime.artefact import dump_artefact, load_calibration, load_design
from chairpilot.runtime.model import load_model

DATA = Path(__file__).resolve().parents[1] / "data" / "runs"

# file -> a fragment the one-line error must contain (besides the file name)
MALFORMED = {
    "empty.csv": "empty file",
    "header_only.csv": "no runs",
    "missing_column.csv": "line 1: missing column 'y'",
    "unknown_column.csv": "unknown column 'z'",
    "duplicate_column.csv": "duplicate column",
    "odo_half.csv": "missing column 'y_odo'",
    "bad_direction.csv": "line 3: column 'direction'",
    "not_a_number.csv": "line 2: column 'y'",
    "nan.csv": "line 3: column 'x'",
    "inf.csv": "line 2: column 'x'",
    "implausible.csv": "line 3: column 'x'",
    "short_row.csv": "line 3: 2 fields",
    "only_cw.csv": "no ccw run",
    "binary.csv": "cannot read",
    "inconsistent.csv": "inconsistent data",
    "side_mismatch.csv": "column 'side': the runs were driven on a 8 m square, not --side 0.75",
    "side_varies.csv": "line 3: column 'side'",
    "side_not_a_length.csv": "line 2: column 'side'",
    "nominal_partial.csv": "missing column 'wheelbase_nominal'",
    "nominal_mismatch.csv": "columns d_right_nominal, d_left_nominal, wheelbase_nominal",
}

GEOMETRY_ONLY = "[geometry]\nd_right = 0.084\nd_left = 0.084\nwheelbase = 0.2\n"


@pytest.fixture
def small_model(tmp_path):
    p = tmp_path / "robot.toml"
    p.write_text(GEOMETRY_ONLY)
    return p


def run_cli(argv, capsys):
    rc = main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return rc, out, err


def test_corpus_is_complete():
    files = {p.name for p in DATA.glob("*.csv")}
    assert set(MALFORMED) | {"good.csv", "good_odo.csv", "good_meta.csv"} == files


@pytest.mark.parametrize("name", sorted(MALFORMED))
def test_malformed_runs_are_refused_in_one_line(name, tmp_path, small_model, capsys):
    out = tmp_path / "cal.json"
    rc, _, err = run_cli(["calibrate", "--runs", DATA / name, "--model", small_model,
                          "--side", "0.75", "--out", out], capsys)
    assert rc == 2
    assert err.count("\n") == 1 and "Traceback" not in err
    assert name in err and MALFORMED[name] in err
    assert list(tmp_path.iterdir()) == [small_model]  # nothing written, no temporary left


@pytest.mark.parametrize("name", ["good.csv", "good_odo.csv", "good_meta.csv"])
def test_calibrate_writes_a_valid_artefact(name, tmp_path, small_model, capsys):
    out = tmp_path / "cal.json"
    rc, stdout, err = run_cli(["calibrate", "--runs", DATA / name, "--model", small_model,
                               "--side", "0.75", "--out", out], capsys)
    assert rc == 0, err
    cal = load_calibration(out)
    raw = cal.to_dict()
    assert raw == json.loads(out.read_text())  # the record gives back the document it read
    assert raw["kind"] == "chairpilot.calibration" and raw["side"] == 0.75
    assert raw["nominal"]["wheelbase"] == 0.2
    assert set(raw["closed_form"]) >= {"d_right", "d_left", "wheelbase", "alpha", "beta"}
    assert raw["residual"]["rms_m"] == cal.residual_rms_m and len(raw["residual"]["per_run"]) \
        == raw["n_runs"]
    assert raw["provenance"]["runs_file"] == str(DATA / name)
    assert 0.19 < cal.wheelbase.value < 0.21 and cal.wheelbase.std > 0
    assert "least squares" in stdout and "closed form" in stdout


def test_straight_option_fits_the_mean_diameter(tmp_path, small_model, capsys):
    out = tmp_path / "cal.json"
    rc, _, err = run_cli(["calibrate", "--runs", DATA / "good.csv", "--model", small_model,
                          "--side", "0.75", "--straight", "0.7485", "--out", out], capsys)
    assert rc == 0, err
    cal = load_calibration(out)
    assert cal.extras["mean_diameter"] == "fitted"
    assert (cal.d_right.value + cal.d_left.value) / 2 == pytest.approx(0.084 * 0.7485 / 0.75,
                                                                        rel=1e-4)


@pytest.mark.parametrize("args, fragment", [
    (["--side", "nan"], "--side"), (["--side", "-1"], "--side"), (["--straight", "0"],
                                                                  "--straight"),
    (["--runs", "missing.csv"], "not found"),
])
def test_bad_options_are_refused(args, fragment, tmp_path, small_model, capsys):
    base = {"--runs": str(DATA / "good.csv"), "--side": "0.75"}
    for k, v in zip(args[::2], args[1::2]):
        base[k] = v
    argv = ["calibrate", "--model", small_model, "--out", tmp_path / "cal.json"]
    for k, v in base.items():
        argv += [k, v]
    rc, _, err = run_cli(argv, capsys)
    assert rc == 2 and fragment in err and err.count("\n") == 1
    assert not (tmp_path / "cal.json").exists()


def test_bad_model_file_is_refused(tmp_path, capsys):
    bad = tmp_path / "bad.toml"
    bad.write_text("[geometry]\nd_right = -1\nd_left = 0.084\nwheelbase = 0.2\n")
    rc, _, err = run_cli(["calibrate", "--runs", DATA / "good.csv", "--model", bad,
                          "--out", tmp_path / "cal.json"], capsys)
    assert rc == 2 and "d_right" in err and "bad.toml" in err


def minimal_design(path: Path, geometry=None):
    """A small but valid design artefact (so this test does not depend on `design`)."""
    m = load_model()
    geometry = geometry or m.geometry
    tf = {"num": [1.0], "den": [1.0, 1.0]}
    doc = {
        "schema_version": 1, "kind": "chairpilot.design",
        "provenance": {"toolbox_version": "test", "model_source": "paper.toml"},
        "ts": m.ts, "plant": m.plant.to_dict(), "uncertainty": m.uncertainty.to_dict(),
        "decoupler": {"d12": tf}, "precompensator": {"c": tf},
        "decoupled": {"p11": tf, "p22": tf},
        "discrete": {"v": {"b": [0.0, 0.0015, 0.0014], "a": [1.0, -1.8, 0.81]},
                     "w": {"b": [0.0, 0.023, 0.022], "a": [1.0, -1.8, 0.81]}},
        "jacobian": {"v": 0.0015, "w": 0.023},
        "compensator": {"method": "zoh", "A": [[0.5]], "B": [[0.0, 0.0]],
                        "C": [[0.0], [0.0]], "D": [[1.0, 0.0], [0.0, 1.0]]},
        "geometry": geometry.to_dict(), "tracker": m.tracker.to_dict(),
        "limits": m.limits.to_dict(), "audit": [], "verification": {"passed": True},
    }
    return dump_artefact(path, doc)


def test_design_is_updated_with_the_calibrated_geometry(tmp_path, capsys):
    design_path = tmp_path / "design.json"
    before = minimal_design(design_path)
    runs, out = tmp_path / "runs.csv", tmp_path / "cal.json"
    rc, _, err = run_cli(["bsp", "--side", "4", "--runs", "1", "--out", runs], capsys)
    assert rc == 0, err
    rc, stdout, err = run_cli(["calibrate", "--runs", runs, "--side", "4", "--design",
                               design_path, "--out", out], capsys)
    assert rc == 0, err
    cal = load_calibration(out)
    after = load_design(design_path)
    assert after.sha256 != before.sha256
    assert after.geometry.wheelbase == cal.wheelbase.value
    assert after.geometry.d_right == cal.d_right.value
    assert abs(after.geometry.wheelbase - 0.528661) < 0.2e-3  # bsp's default simulated truth
    link = after.provenance.calibration
    assert link.sha256 == cal.sha256 and link.file == str(out) and link.time
    assert after.provenance.toolbox_version == "test"  # the rest is kept
    assert after.provenance.model_source == before.provenance.model_source
    assert after.plant == before.plant and after.jacobian_v == before.jacobian_v
    assert sorted(p.name for p in tmp_path.iterdir()) == ["cal.json", "design.json", "runs.csv"]


def test_a_bad_design_file_stops_before_anything_is_written(tmp_path, capsys):
    bad = tmp_path / "design.json"
    bad.write_text(json.dumps({"schema_version": 1, "kind": "chairpilot.design"}))
    rc, _, err = run_cli(["calibrate", "--runs", DATA / "good.csv", "--side", "0.75",
                          "--design", bad, "--out", tmp_path / "cal.json"], capsys)
    assert rc == 2 and "design.json" in err
    assert not (tmp_path / "cal.json").exists()


def test_bsp_writes_runs_that_calibrate(tmp_path, capsys):
    true = tmp_path / "true.toml"
    true.write_text("[geometry]\nd_right = 0.3003\nd_left = 0.2997\nwheelbase = 0.61\n")
    nominal = tmp_path / "nominal.toml"
    nominal.write_text("[geometry]\nd_right = 0.3\nd_left = 0.3\nwheelbase = 0.6\n")
    runs = tmp_path / "runs.csv"
    rc, stdout, err = run_cli(["bsp", "--plant", true, "--model", nominal, "--side", "3",
                               "--runs", "2", "--seed", "5", "--out", runs], capsys)
    assert rc == 0, err
    lines = runs.read_text().splitlines()
    assert lines[0] == ("direction,x,y,x_odo,y_odo,side,d_right_nominal,d_left_nominal,"
                        "wheelbase_nominal") and len(lines) == 5
    assert all(line.split(",")[5:] == ["3.0", "0.3", "0.3", "0.6"] for line in lines[1:])
    rc, stdout, err = run_cli(["calibrate", "--runs", runs, "--model", nominal, "--side", "3",
                               "--out", tmp_path / "cal.json"], capsys)
    assert rc == 0, err
    cal = load_calibration(tmp_path / "cal.json")
    assert abs(cal.wheelbase.value - 0.61) < 0.1e-3
    assert abs(cal.d_right.value - 0.3003) < 0.01e-3


@pytest.mark.parametrize("args", [["--runs", "0"], ["--side", "-2"], ["--speed", "inf"],
                                  ["--noise", "-1"]])
def test_bsp_bad_options(args, tmp_path, capsys):
    rc, _, err = run_cli(["bsp", *args, "--out", tmp_path / "runs.csv"], capsys)
    assert rc == 2 and err.count("\n") == 1
    assert not (tmp_path / "runs.csv").exists()


# --------------------------------------------------------------------------- the runs know their square

ROBOT = "[geometry]\nd_right = 0.084\nd_left = 0.084\nwheelbase = 0.2\n"


def test_the_side_comes_from_the_runs_file(tmp_path, small_model, capsys):
    out = tmp_path / "cal.json"
    rc, stdout, err = run_cli(["calibrate", "--runs", DATA / "good_meta.csv", "--model",
                               small_model, "--out", out], capsys)
    assert rc == 0, err
    assert load_calibration(out).to_dict()["side"] == 0.75 and "L = 0.75 m" in stdout


def test_a_wrong_side_is_refused_for_runs_that_record_theirs(tmp_path, small_model, capsys):
    """Runs of a 0.75 m square: the default side (8 m) is not applied to them, and a wrong
    --side is refused in one line (the fit alone would accept it)."""
    runs, out = tmp_path / "runs.csv", tmp_path / "cal.json"
    rc, _, err = run_cli(["bsp", "--model", small_model, "--side", "0.75", "--noise", "1",
                          "--runs", "3", "--out", runs], capsys)
    assert rc == 0, err
    rc, _, err = run_cli(["calibrate", "--runs", runs, "--model", small_model, "--side", "8",
                          "--out", out], capsys)
    assert rc == 2 and err.count("\n") == 1 and "--side 8" in err and "0.75 m square" in err
    assert not out.exists()
    rc, _, err = run_cli(["calibrate", "--runs", runs, "--model", small_model, "--out", out],
                         capsys)
    assert rc == 0, err
    assert load_calibration(out).to_dict()["side"] == 0.75


def test_a_residual_far_beyond_the_scatter_is_refused(tmp_path, capsys):
    """Runs of an 8 m square (a file without the side column) calibrated as a 16 m square: the
    consistency test passes (z < 8), the residual test refuses, naming residual and scatter."""
    runs = tmp_path / "runs.csv"
    rc, _, err = run_cli(["bsp", "--noise", "1", "--out", runs], capsys)
    assert rc == 0, err
    old_format = [",".join(line.split(",")[:5]) for line in runs.read_text().splitlines()]
    runs.write_text("\n".join(old_format) + "\n")
    rc, _, err = run_cli(["calibrate", "--runs", runs, "--out", tmp_path / "ok.json"], capsys)
    assert rc == 0, err
    rc, _, err = run_cli(["calibrate", "--runs", runs, "--side", "16", "--out",
                          tmp_path / "cal.json"], capsys)
    assert rc == 2 and err.count("\n") == 1
    assert "residual rms" in err and "run-to-run scatter" in err and "chi-square" in err
    assert not (tmp_path / "cal.json").exists()


def test_runs_of_another_nominal_geometry_are_refused(tmp_path, small_model, capsys):
    runs = tmp_path / "runs.csv"
    rc, _, err = run_cli(["bsp", "--model", small_model, "--side", "1", "--runs", "1",
                          "--out", runs], capsys)
    assert rc == 0, err
    rc, _, err = run_cli(["calibrate", "--runs", runs, "--out", tmp_path / "cal.json"], capsys)
    assert rc == 2 and err.count("\n") == 1
    assert "wheelbase 0.2 m" in err and "wheelbase 0.55 m of paper.toml" in err


# --------------------------------------------------------------------------- a design of one's own chair

OWN = "[geometry]\nd_right = 0.32\nd_left = 0.32\nwheelbase = 0.6\n"


def test_calibrate_design_uses_and_keeps_the_designs_nominal_geometry(tmp_path, capsys):
    from chairpilot.runtime.model import Geometry
    from chairpilot.simulation.bsp import simulated_true_geometry

    own = tmp_path / "own.toml"
    own.write_text(OWN)
    nominal = load_model(own, require_plant=False).geometry
    design_path = tmp_path / "design.json"
    minimal_design(design_path, nominal)
    runs, out = tmp_path / "runs.csv", tmp_path / "cal.json"
    rc, _, err = run_cli(["bsp", "--model", own, "--side", "4", "--runs", "1", "--out", runs],
                         capsys)
    assert rc == 0, err
    true = simulated_true_geometry(nominal)
    assert abs(true.wheelbase - nominal.wheelbase) > 0.02  # the simulated chair differs
    rc, stdout, err = run_cli(["calibrate", "--runs", runs, "--design", design_path, "--out",
                               out], capsys)
    assert rc == 0, err
    first = load_design(design_path)
    assert first.nominal_geometry == nominal
    assert abs(first.geometry.wheelbase - true.wheelbase) < 0.3e-3
    assert abs(first.geometry.d_right - true.d_right) < 0.02e-3
    assert load_calibration(out).to_dict()["nominal"]["wheelbase"] == 0.6
    # calibrated again: still from the nominal geometry, which stays remembered
    rc, _, err = run_cli(["calibrate", "--runs", runs, "--design", design_path, "--out",
                          out], capsys)
    assert rc == 0, err
    second = load_design(design_path)
    assert second.nominal_geometry == nominal
    assert second.geometry == first.geometry and isinstance(second.geometry, Geometry)


def test_a_model_that_disagrees_with_the_design_is_refused(tmp_path, small_model, capsys):
    own = tmp_path / "own.toml"
    own.write_text(OWN)
    design_path = tmp_path / "design.json"
    before = minimal_design(design_path, load_model(own, require_plant=False).geometry)
    out = tmp_path / "cal.json"
    rc, _, err = run_cli(["calibrate", "--runs", DATA / "good.csv", "--side", "0.75",
                          "--model", small_model, "--design", design_path, "--out", out],
                         capsys)
    assert rc == 2 and err.count("\n") == 1
    assert "robot.toml" in err and "design.json" in err and "wheelbase 0.6 m" in err
    assert not out.exists() and load_design(design_path).sha256 == before.sha256
    # the model the design was made from: accepted
    runs = tmp_path / "runs.csv"
    assert run_cli(["bsp", "--model", own, "--side", "4", "--runs", "1", "--out", runs],
                   capsys)[0] == 0
    rc, _, err = run_cli(["calibrate", "--runs", runs, "--model", own, "--design",
                          design_path, "--out", out], capsys)
    assert rc == 0, err


# --------------------------------------------------------------------------- bsp plausibility

@pytest.mark.parametrize("args, fragment", [
    (["--speed", "30"], "speed 30.0 m/s is not in (0, 1.2] m/s"),
    (["--side", "0.5"], "side 0.5 m is not in [1.1, 100] m"),
    (["--side", "100", "--runs", "1000"], "the bound is 5e+06"),
])
def test_bsp_implausible_inputs_name_the_range(args, fragment, tmp_path, capsys):
    rc, _, err = run_cli(["bsp", *args, "--out", tmp_path / "runs.csv"], capsys)
    assert rc == 2 and err.count("\n") == 1 and fragment in err, err
    assert not (tmp_path / "runs.csv").exists()


def test_bsp_progress_only_on_a_terminal(tmp_path, capsys, monkeypatch):
    import io
    import sys

    rc, _, err = run_cli(["bsp", "--side", "2", "--runs", "1", "--out", tmp_path / "a.csv"],
                         capsys)
    assert rc == 0 and "chairpilot bsp" not in err.replace("chairpilot bsp: warning", "")

    class Terminal(io.StringIO):
        def isatty(self):
            return True

    term = Terminal()
    monkeypatch.setattr(sys, "stderr", term)
    assert main(["bsp", "--side", "2", "--runs", "1", "--out", str(tmp_path / "b.csv")]) == 0
    assert "chairpilot bsp" in term.getvalue() and "100.0%" in term.getvalue()
    assert (tmp_path / "a.csv").read_text() == (tmp_path / "b.csv").read_text()


def test_calibrate_without_runs_is_one_line(tmp_path, capsys):
    rc, _, err = run_cli(["calibrate", "--out", tmp_path / "cal.json"], capsys)
    assert rc == 2 and err.count("\n") == 1 and "--runs" in err
    assert not (tmp_path / "cal.json").exists()
