"""The model file's physical sections ([body], [wheels], [casters], [motors]): defaults,
validation in one line naming the key, and the paper's model file loading unchanged."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import pytest

from chairpilot.runtime.errors import ModelError
from chairpilot.runtime.model import PAPER_MODEL_PATH, load_model, parse_model

PAPER = load_model()
PAPER_TEXT = Path(PAPER_MODEL_PATH).read_text()


def test_the_papers_file_loads_unchanged_with_documented_defaults():
    p = PAPER.physical
    assert PAPER.defaults_used == () and p.given == ()
    assert p.wheels.radius_right == PAPER.geometry.d_right / 2
    assert p.wheels.track == PAPER.geometry.wheelbase
    assert p.body.yaw_inertia == pytest.approx(60.0 * ((1.1 ** 2 + 0.65 ** 2) / 12 + 0.2 ** 2))
    assert p.motors.drive == "velocity" and p.casters.count == len(p.casters.positions)


def test_the_physics_sections_are_validated():
    for text, where in (("[body]\nmass = -3\n", r"\[body\] mass"),
                        ("[motors]\ndrive = \"torque\"\n", r"\[motors\] drive"),
                        ("[casters]\ncount = 3\n", r"\[casters\] positions"),
                        ("[wheels]\ntrack = 0.55\nspokes = 36\n", r"\[wheels\] spokes")):
        with pytest.raises(ModelError, match=where):
            parse_model(PAPER_TEXT + text, source="bad.toml")
    m = parse_model(PAPER_TEXT + "[body]\npassenger_mass = 0\n[motors]\ndrive = \"voltage\"\n",
                    source="ok.toml")
    assert m.physical.body.passenger_mass == 0.0 and m.physical.motors.drive == "voltage"
    assert m.physical.given == ("body", "motors") and m.defaults_used == ()
    assert PAPER.physical.wheels.radius_right == PAPER.geometry.d_right / 2
    assert replace(PAPER, physical=None).plant == PAPER.plant




def test_small_wheels_without_physical_sections_still_load():
    """Defaults derived from the geometry are never refused: the default caster wheel scales
    with small drive wheels (10 cm ones here); an explicit caster too large is refused."""
    m = parse_model(PAPER_TEXT.replace("d_right = 0.35", "d_right = 0.1")
                    .replace("d_left = 0.35", "d_left = 0.1"), source="small.toml")
    assert m.physical.wheels.radius_right == 0.05
    assert m.physical.casters.wheel_radius == pytest.approx(0.57 * 0.05)
    with pytest.raises(ModelError, match=r"\[casters\] wheel_radius"):
        parse_model(PAPER_TEXT + "[casters]\nwheel_radius = 0.25\n", source="big.toml")
