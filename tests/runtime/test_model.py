"""The model loader: the paper's model loads; every malformed file names the file and key."""

from pathlib import Path

import pytest

from chairpilot.runtime.errors import ModelError
from chairpilot.runtime.model import load_model, parse_model

CORPUS = sorted((Path(__file__).resolve().parents[1] / "data" / "models").glob("*.toml"))


def _expected(path: Path) -> str:
    first = path.read_text().splitlines()[0]
    assert first.startswith("# expected: ")
    return first[len("# expected: "):]


def test_corpus_is_not_empty():
    assert len(CORPUS) >= 20


@pytest.mark.parametrize("path", CORPUS, ids=[p.name for p in CORPUS])
def test_malformed_model_is_refused_naming_file_and_key(path):
    with pytest.raises(ModelError) as exc:
        load_model(path)
    msg = str(exc.value)
    assert str(path) in msg and _expected(path) in msg, msg
    assert "\n" not in msg


def test_paper_model_loads_with_printed_entries():
    m = load_model()
    assert m.plant.g11.dcgain() == pytest.approx(1.4)
    assert m.plant.g22.dcgain() == pytest.approx(1.8)
    assert m.ts == 0.02 and m.defaults_used == ()


def test_missing_file_and_sections_taking_defaults(tmp_path):
    with pytest.raises(ModelError, match="nope.toml: model file not found"):
        load_model(tmp_path / "nope.toml")
    f = tmp_path / "geo.toml"
    f.write_text("[geometry]\nd_right = 0.35\nd_left = 0.34\nwheelbase = 0.5\n")
    m = load_model(f, require_plant=False)
    assert m.geometry.d_left == 0.34 and "sampling" in m.defaults_used
    with pytest.raises(ModelError, match=r"geo.toml: \[plant\]: missing section"):
        load_model(f)


def test_nominal_plant_names_a_geometry_only_file():
    from chairpilot.runtime.model import nominal_plant

    paper = load_model()
    assert nominal_plant(paper) is paper.plant
    from dataclasses import replace

    geo = replace(paper, source="geo.toml", plant=None)  # a model read without defaults
    with pytest.raises(ModelError, match=r"^geo.toml: \[plant\]: missing section"):
        nominal_plant(geo)


def test_parse_model_names_given_source():
    with pytest.raises(ModelError, match="^mem.toml: invalid TOML"):
        parse_model("[plant", source="mem.toml")


# --------------------------------------------------------------------------- plausibility (D5)
import math  # noqa: E402
import warnings  # noqa: E402

from chairpilot.runtime.errors import ModelWarning  # noqa: E402
from chairpilot.runtime.model import (LIMIT_RANGES, TS_RANGE, fastest_time_constant,  # noqa: E402
                           unusual_values)

PAPER_PLANT = """g11 = { num = [1.4],   den = [0.18, 1.025, 1.0] }
g12 = { num = [0.125], den = [0.06, 0.55, 1.0] }
g21 = { num = [0.1],   den = [0.07, 0.55, 1.0] }
g22 = { num = [1.8],   den = [0.1, 0.7, 1.0] }"""  # the paper's (4.1), as in paper.toml
SLOW_PLANT = "\n".join(f"{g} = {{ num = [1.0], den = [1.0, 1.0] }}" for g in
                       ("g11", "g12", "g21", "g22"))  # every time constant 1 s


def _parse(body: str, plant: str = PAPER_PLANT):
    """(model, the ModelWarning messages issued)."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        m = parse_model(f"[plant]\n{plant}\n{body}", source="m.toml")
    return m, [str(w.message) for w in caught if issubclass(w.category, ModelWarning)]


def test_a_partial_limits_section_takes_the_defaults_for_the_rest(paper_model):
    m, notes = _parse("[limits]\nv_max = 0.9\nu_max = [2.0, 2.0]\n")
    assert m.limits.v_max == 0.9 and m.limits.u_max == (2.0, 2.0)
    for k in ("w_max", "a_max", "alpha_max", "jerk_max", "angular_jerk_max", "wheel_speed_max"):
        assert getattr(m.limits, k) == getattr(paper_model.limits, k)
        assert f"limits.{k}" in m.defaults_used
    assert "limits.v_max" not in m.defaults_used and "limits.u_max" not in m.defaults_used
    assert "limits" not in m.defaults_used and notes == [] and m.warnings == ()


def test_the_fastest_time_constant_comes_from_the_poles(paper_model):
    tau, entry = fastest_time_constant(paper_model.plant)
    assert entry == "g12" and tau == pytest.approx(0.15)  # g12 = 0.125/((1 + 0.4 s)(1 + 0.15 s))
    assert fastest_time_constant(_parse("", SLOW_PLANT)[0].plant) == (pytest.approx(1.0), "g11")


def test_the_edges_of_the_sampling_period():
    assert _parse("[sampling]\nts = 0.03\n")[0].ts == 0.03  # exactly a fifth of 0.15 s
    with pytest.raises(ModelError, match=r"ts: 0.0301 s is slower .* must be in \[0.001, 0.03\]"):
        _parse("[sampling]\nts = 0.0301\n")
    m, notes = _parse("[sampling]\nts = 0.1\n", SLOW_PLANT)  # the longest period accepted
    assert m.ts == 0.1 and notes == ["m.toml: [sampling] ts = 0.1 s is unusual (usually 0.005 "
                                     "to 0.05 s)"]
    m, notes = _parse("[sampling]\nts = 0.001\n")
    assert m.ts == 0.001 and len(notes) == 1 and "ts = 0.001 s is unusual" in notes[0]
    for bad in (0.1000001, 0.0009, 0.0, -0.02, math.inf):
        with pytest.raises(ModelError, match=r"^m.toml: \[sampling\] ts: .* is outside "
                                             rf"\[{TS_RANGE[0]:g}, {TS_RANGE[1]:g}\] s"):
            _parse(f"[sampling]\nts = {bad!r}\n", SLOW_PLANT)
    other = load_model(Path(__file__).resolve().parents[1] / "data" / "design" / "other.toml")
    assert other.ts == 0.02 and other.warnings == ()  # a fifth of its 0.1 s, to rounding


@pytest.mark.parametrize("key", sorted(LIMIT_RANGES))
def test_each_limit_is_refused_beyond_its_range_and_warned_outside_the_usual(key):
    rng = LIMIT_RANGES[key]
    m, _ = _parse(f"[limits]\n{key} = {rng.hi!r}\n")  # the edge is accepted
    assert getattr(m.limits, key) == rng.hi
    for bad in (rng.hi * 1.0001, 0.0, -1.0):
        with pytest.raises(ModelError) as exc:
            _parse(f"[limits]\n{key} = {bad!r}\n")
        msg = str(exc.value)
        assert msg.startswith(f"m.toml: [limits] {key}: {bad!r} {rng.unit} is outside (0, "
                              f"{rng.hi:g}] {rng.unit}"), msg
    lo, hi = rng.usual
    _, notes = _parse(f"[limits]\n{key} = {(lo + hi) / 2!r}\n")
    assert not any(f"{key} =" in n and "unusual" in n for n in notes)
    for unusual in (lo * 0.9, min(hi * 1.1, rng.hi)):
        _, notes = _parse(f"[limits]\n{key} = {unusual!r}\n")
        assert any(n.startswith(f"m.toml: [limits] {key} = {unusual:g} {rng.unit} is unusual "
                                f"for a wheelchair (usually {lo:g} to {hi:g} {rng.unit})")
                   for n in notes), notes


def test_the_class_limit_of_the_speed():
    with pytest.raises(ModelError, match=r"v_max: 4.3 m/s is outside \(0, 4.2\] m/s \(15 km/h, "
                                         "the ISO 7176 class limit"):
        _parse("[limits]\nv_max = 4.3\n")


def test_unusual_but_possible_values_are_accepted_with_one_line_each():
    m, notes = _parse("[limits]\nv_max = 3.0\n")
    assert m.limits.v_max == 3.0
    assert notes == list(m.warnings) and len(notes) == 3
    assert all(n.startswith("m.toml: [limits] ") and "\n" not in n for n in notes)
    assert "v_max = 3 m/s is unusual" in notes[0]
    assert "never reached: wheel_speed_max = 1.6 m/s caps the speed" in notes[1]
    assert "controlled stop from v_max = 3 m/s at a_max = 0.8 m/s^2 takes 5.6 m" in notes[2]
    _, notes = _parse("[limits]\nw_max = 6.0\n")
    assert any("w_max = 6 rad/s is never reached" in n and "1.65 m/s" in n for n in notes)


def test_a_refused_model_warns_of_nothing():
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        with pytest.raises(ModelError, match="ts"):
            parse_model(f"[plant]\n{PAPER_PLANT}\n[limits]\nv_max = 3.0\n[sampling]\nts = 0.5\n",
                        source="m.toml")
    assert caught == []


def test_the_paper_and_the_defaults_are_not_unusual(paper_model):
    assert unusual_values(paper_model) == () and paper_model.warnings == ()
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # a warning would raise here
        geo = parse_model("[geometry]\nd_right = 0.35\nd_left = 0.34\nwheelbase = 0.5\n",
                          require_plant=False)
    assert geo.warnings == ()


def test_backend_sections_are_kept_as_written_for_the_hardware_layer():
    m = parse_model('[backend.whill]\nmode = "velocity"\nfront_per_u = 450.0\n'
                    '[backend.odrive]\ninterface = "virtual"\nright_node = 3\n',
                    source="chair.toml", require_plant=False)
    assert m.backends == {"whill": {"mode": "velocity", "front_per_u": 450.0},
                          "odrive": {"interface": "virtual", "right_node": 3}}
    assert "backend" not in m.defaults_used and load_model().backends == {}


@pytest.mark.parametrize("text,expect", [
    ("[backend.rnet]\nport = 1\n", r"chair.toml: \[backend.rnet\]: unknown backend"),
    ("[backend]\nwhill = 1\n", r"chair.toml: \[backend.whill\]: must be a table"),
    ("[backend.whill]\nmode = { a = 1 }\n", r"chair.toml: \[backend.whill\] mode: must be a "
     r"string, number or boolean, got \{'a': 1\}"),
    ("[backends.whill]\nmode = 1\n", r"chair.toml: \[backends\]: unknown section"),
])
def test_bad_backend_sections_name_file_section_and_key(text, expect):
    with pytest.raises(ModelError, match=expect):
        parse_model(text, source="chair.toml", require_plant=False)


# --------------------------------------------------------------------------- footprint
def test_footprint_defaults_to_the_papers_chair_and_is_read_from_the_model(tmp_path):
    from chairpilot.runtime.model import PAPER_MODEL_PATH, Footprint

    assert load_model().footprint == Footprint(0.65, 1.1, 0.35)
    f = tmp_path / "narrow.toml"
    plant = PAPER_MODEL_PATH.read_text().split("[uncertainty]")[0]
    f.write_text(plant + "\n[footprint]\nwidth = 0.58\nlength = 1.0\n")
    m = load_model(f)
    assert m.footprint == Footprint(0.58, 1.0, 0.35)  # a missing key keeps the paper's value
    assert "footprint" not in m.defaults_used
    f.write_text(plant)
    assert load_model(f).footprint == Footprint() and "footprint" in load_model(f).defaults_used
