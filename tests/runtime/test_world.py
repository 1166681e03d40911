"""The world file: one validating loader, one line per bad entry naming the file, entry and key."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from chairpilot.runtime.errors import ModelError
from chairpilot.runtime.world import load_world, parse_world, point_in_polygon

COURSE = Path(__file__).resolve().parents[1] / "data" / "worlds" / "ramp_course.toml"


def test_the_course_loads_with_every_kind_of_entry():
    w = load_world(COURSE)
    assert w.floor.friction == 0.8
    (ramp,) = w.ramps
    assert ramp.length == pytest.approx(2.0)
    assert ramp.rise == pytest.approx(2.0 * np.tan(np.radians(6.0)))
    assert w.thresholds[0].height == 0.015
    assert w.segments().shape == (4, 2, 2)
    assert w.friction_at(7.5, 0.0) == 0.3
    assert w.friction_at(0.0, 0.0) == 0.8


def test_an_empty_file_is_a_flat_floor():
    w = parse_world("")
    assert w.obstacles == () and w.segments().shape == (0, 2, 2)


@pytest.mark.parametrize("text, words", [
    ("[[ramp]]\nx0=0\ny0=0\nx1=2\ny1=0\nwidth=1\nslope_deg=12", "ramp[1].slope_deg = 12"),
    ("[[threshold]]\nx0=0\ny0=0\nx1=0\ny1=1\nheight=0.05", "threshold[1].height = 0.05"),
    ("[[obstacle]]\npolygon=[[0,0],[1,0]]", "obstacle[1].polygon must be a list of at least"),
    ("[[obstacle]]\npolygon=[[0,0],[1,1],[2,2]]", "encloses no area"),
    ("[[obstacle]]\npolygon=[[0,0],[1,0],[1,1]]\ncolour='red'", "obstacle[1].colour is not a known"),
    ("[floor]\nfriction=-1", "floor.friction = -1"),
    ("[walls]\n", "[walls] is not a known section"),
    ("obstacle = 3", "must be an array of tables"),
    ("[[ramp]]\nx0=0\ny0=0\nx1=0\ny1=0\nwidth=1\nslope_deg=3", "at least 1 mm"),
    ("[[friction]]\npolygon=[[0,0],[1,0],[1,1]]", "friction[1].friction is missing"),
    ("x = 1" + "0" * 5000, "not a readable TOML file"),
    ("[floor", "not valid TOML"),
])
def test_bad_entries_are_one_line_naming_the_key(text, words):
    with pytest.raises(ModelError) as e:
        parse_world(text, source="w.toml")
    msg = str(e.value)
    assert "\n" not in msg and msg.startswith("w.toml: ") and words in msg


def test_a_missing_or_non_regular_file_is_refused(tmp_path):
    with pytest.raises(ModelError, match="no such world file"):
        load_world(tmp_path / "none.toml")
    with pytest.raises(ModelError, match="not a regular file"):
        load_world(tmp_path)


def test_point_in_polygon_handles_concave_shapes_and_edges():
    u = ((0, 0), (3, 0), (3, 3), (2, 3), (2, 1), (1, 1), (1, 3), (0, 3))
    assert point_in_polygon(0.5, 2.0, u) and point_in_polygon(2.5, 2.0, u)
    assert not point_in_polygon(1.5, 2.0, u)
    assert point_in_polygon(3.0, 1.5, u)  # on an edge
