"""One table of physical bounds for the model file and the artefact loader (SAFETY D5, S8)."""

from __future__ import annotations

import copy
import json
import subprocess
import sys
from pathlib import Path

import pytest

from chairpilot.runtime.artefact import load_design, seal, validate
from chairpilot.runtime.errors import ArtefactError, ModelError
from chairpilot.runtime.model import (GEOMETRY_ONLY_BOUNDS, PHYSICAL_BOUNDS, Geometry, Limits,
                           parse_model)
from chairpilot.runtime.schema import _fields

ROOT = Path(__file__).resolve().parents[2]
DESIGN = ROOT / "tests" / "data" / "sim" / "design_minimal.json"
PLANT = """[plant]
g11 = { num = [1.4],   den = [0.18, 1.025, 1.0] }
g12 = { num = [0.125], den = [0.06, 0.55, 1.0] }
g21 = { num = [0.1],   den = [0.07, 0.55, 1.0] }
g22 = { num = [1.8],   den = [0.1, 0.7, 1.0] }
"""


def test_the_records_declare_the_tables_bounds():
    """The artefact loader reads Geometry and Limits with exactly the model file's bounds."""
    for cls, section in ((Geometry, "geometry"), (Limits, "limits")):
        for name, spec, _tp, _d in _fields(cls):
            b = PHYSICAL_BOUNDS.get(f"{section}.{name}")
            if b is None:
                continue
            assert (spec.lo, spec.hi, spec.lo_open) == (b.lo, b.hi, b.lo_open), name
    assert PHYSICAL_BOUNDS["geometry.d_right"].text() == "[0.1, 0.8] m"
    assert PHYSICAL_BOUNDS["geometry.wheelbase"].text() == "[0.3, 1.2] m"
    assert PHYSICAL_BOUNDS["limits.v_max"].hi == 4.2 and PHYSICAL_BOUNDS["limits.a_max"].hi == 3.0


@pytest.mark.parametrize("body, expected", [
    ("[geometry]\nd_right = 0.35\nd_left = 0.35\nwheelbase = 1e-5\n",
     "[geometry] wheelbase: 1e-05 m is outside [0.3, 1.2] m"),
    ("[geometry]\nd_right = 1e-9\nd_left = 0.35\nwheelbase = 0.55\n",
     "[geometry] d_right: 1e-09 m is outside [0.1, 0.8] m"),
    ("[geometry]\nd_right = 0.9\nd_left = 0.35\nwheelbase = 0.55\n",
     "[geometry] d_right: 0.9 m is outside [0.1, 0.8] m"),
    ("[geometry]\nd_right = 0.35\nd_left = 0.35\nwheelbase = 1.3\n", "wheelbase: 1.3 m"),
    ("[limits]\na_max = 3.5\n", "[limits] a_max: 3.5 m/s^2 is outside (0, 3] m/s^2"),
])
def test_a_chair_outside_the_bounds_is_refused_with_the_range(body, expected):
    with pytest.raises(ModelError) as exc:
        parse_model(PLANT + body, source="m.toml")
    assert str(exc.value).startswith("m.toml: ") and expected in str(exc.value)


@pytest.mark.filterwarnings("ignore::chairpilot.runtime.errors.ModelWarning")
def test_the_edges_are_accepted():
    m = parse_model(PLANT + "[geometry]\nd_right = 0.1\nd_left = 0.8\nwheelbase = 1.2\n"
                    "[limits]\na_max = 3.0\n", source="m.toml")
    assert (m.geometry.d_right, m.geometry.d_left, m.geometry.wheelbase) == (0.1, 0.8, 1.2)


def test_a_geometry_only_file_may_be_a_small_robot_but_not_a_nanometre_wheel():
    robot = "[geometry]\nd_right = 0.084\nd_left = 0.084\nwheelbase = 0.2\n"
    assert parse_model(robot, source="r.toml", require_plant=False).geometry.wheelbase == 0.2
    with pytest.raises(ModelError, match="d_right: 0.084 m is outside"):
        parse_model(PLANT + robot, source="r.toml")  # a chair to design: the chair's bounds
    with pytest.raises(ModelError, match=r"d_left: 1e-09 m is outside \[0.02, 2\] m"):
        parse_model("[geometry]\nd_right = 0.084\nd_left = 1e-9\nwheelbase = 0.2\n",
                    source="r.toml", require_plant=False)
    assert GEOMETRY_ONLY_BOUNDS["geometry.wheelbase"].lo > 1e-5


def _resealed(changes: dict) -> dict:
    doc = json.loads(DESIGN.read_text())
    doc = copy.deepcopy(doc)
    for path, value in changes.items():
        section, key = path.split(".")
        doc[section][key] = value
    return seal(doc)


@pytest.mark.parametrize("changes, key", [
    ({"limits.v_max": 10.0, "limits.a_max": 50.0}, "limits.v_max"),
    ({"limits.a_max": 50.0}, "limits.a_max"),
    ({"geometry.wheelbase": 1e-5}, "geometry.wheelbase"),
    ({"geometry.d_left": 1e-9}, "geometry.d_left"),
])
def test_a_resealed_design_outside_the_bounds_is_refused_by_the_loader(changes, key):
    assert validate(json.loads(DESIGN.read_text()), source="d.json").limits.v_max == 1.2
    with pytest.raises(ArtefactError, match=rf"d.json: {key}: .* is out of bounds"):
        validate(_resealed(changes), source="d.json")


def test_check_and_simulate_refuse_a_resealed_design(tmp_path):
    bad = tmp_path / "fast.json"
    bad.write_text(json.dumps(_resealed({"limits.v_max": 10.0, "limits.a_max": 50.0})))
    with pytest.raises(ArtefactError):
        load_design(bad)
    for argv in (["check", str(bad)],
                 ["simulate", "--design", str(bad), "--path", "square", "--controller", "pid",
                  "--out", str(tmp_path / "m.json")]):
        r = subprocess.run([sys.executable, "-m", "chairpilot.cli", *argv], capture_output=True,
                           text=True, cwd=ROOT, timeout=120)
        assert r.returncode == 2 and r.stderr.count("\n") == 1, r.stderr
        assert "limits.v_max: 10.0 is out of bounds (0.0, 4.2]" in r.stderr
    assert not (tmp_path / "m.json").exists()
