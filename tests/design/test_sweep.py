"""chairpilot.design.control.sweep: parameters, grid and seeded samples, the Pareto front, the table (no
simulation here; the whole sweep is tested through ``chairpilot sweep``)."""

from __future__ import annotations

import csv
import io

import pytest

from chairpilot.design.control.sweep import (PARAMETERS, SweepError, grid_points, pareto_mask, parse_parameter,
                          sample_points, table_csv)


def test_values_and_ranges_parse_with_their_bounds():
    assert parse_parameter("ms=1.6, 1.8,2") == ("ms", (1.6, 1.8, 2.0))
    assert parse_parameter("kx=0.5:2") == ("kx", ("range", 0.5, 2.0))
    assert parse_parameter("seed=0,7") == ("seed", (0, 7))
    assert isinstance(parse_parameter("seed=3")[1][0], int)
    assert set(PARAMETERS) == {"ms", "kx", "ky", "ktheta", "overshoot", "seed"}


@pytest.mark.parametrize("text, needle", [
    ("ms", "NAME=V1"), ("gain=1", "NAME=V1"), ("ms=", "list of values"),
    ("ms=1,,2", "list of values"), ("ms=abc", "not a number"), ("ms=0.5", "[1.05, 5]"),
    ("kx=nan", "must be"), ("kx=-1", "must be"), ("seed=2.5", "whole number"),
    ("ktheta=3:1", "LO > HI"), ("overshoot=0:10", "must be")])
def test_bad_parameters_are_refused_naming_them(text, needle):
    with pytest.raises(SweepError) as e:
        parse_parameter(text)
    assert needle in str(e.value)
    assert "\n" not in str(e.value)


def test_the_grid_is_every_combination_first_parameter_slowest():
    pts = grid_points({"ms": (1.6, 2.0), "kx": (0.5, 1.0, 1.5)})
    assert len(pts) == 6
    assert pts[0] == {"ms": 1.6, "kx": 0.5} and pts[3] == {"ms": 2.0, "kx": 0.5}
    with pytest.raises(SweepError, match="--samples"):
        grid_points({"kx": ("range", 0.5, 1.0)})


def test_samples_are_seeded_per_point_and_stay_in_their_ranges():
    params = {"kx": ("range", 0.5, 2.0), "seed": ("range", 0, 3), "ms": (1.6, 2.0)}
    a = sample_points(params, 40, seed=1)
    assert a == sample_points(params, 40, seed=1)
    assert a[:10] == sample_points(params, 10, seed=1)  # point j does not depend on n
    assert a != sample_points(params, 40, seed=2)
    assert all(0.5 <= p["kx"] <= 2.0 and p["seed"] in (0, 1, 2, 3) and p["ms"] in (1.6, 2.0)
               for p in a)
    assert len({p["seed"] for p in a}) == 4 and len({p["ms"] for p in a}) == 2


def _row(t, r, c, status="ok"):
    return {"status": status, "tracking_m": t, "robustness_ms": r, "comfort_overshoot_pct": c}


def test_the_pareto_front_holds_exactly_the_non_dominated_evaluated_points():
    rows = [_row(0.03, 1.6, 9.0), _row(0.02, 2.0, 9.5), _row(0.03, 2.0, 9.5),  # 2 dominated
            _row(0.02, 2.0, 9.5),  # equal to 1: neither dominates
            _row(0.01, 1.0, 1.0, status="refused"), _row(None, 1.0, 1.0),
            _row(0.04, 1.6, 8.0)]
    assert pareto_mask(rows) == [True, True, False, True, False, False, True]


def test_the_table_has_the_point_columns_first_and_empty_cells_for_missing_values():
    rows = [{"point": 0, "status": "ok", "ms": 1.6, "tracking_m": 0.02, "extra": True},
            {"point": 1, "status": "refused", "ms": 5.0, "reason": "no PID meets it"}]
    text = table_csv(rows)
    got = list(csv.DictReader(io.StringIO(text)))
    assert text.splitlines()[0].startswith("point,status,ms,tracking_m")
    assert got[0]["extra"] == "true" and got[1]["tracking_m"] == ""
    assert got[1]["reason"] == "no PID meets it"
