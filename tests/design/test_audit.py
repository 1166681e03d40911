"""The paper audit: verdict rules and the inconsistencies the derivation must find."""

import pytest

from chairpilot.design.derivation.audit import audit_row, format_table, is_paper_plant, printed_resolution, verdict
from chairpilot.design.derivation.export import build_design
from chairpilot.runtime.model import load_model


@pytest.fixture(scope="module")
def rows(paper_model):
    doc = build_design(paper_model, n_corners=4, n_samples=2)
    return {r["quantity"]: r for r in doc["audit"]}


def test_verdict_rules():
    assert printed_resolution("0.0893") == pytest.approx(5e-5)
    assert printed_resolution("12332") == 0.5
    assert verdict("1.89", 1.89, 1.8903)[1] == "agrees"          # 1.6e-4 relative
    assert verdict("0.0015", 0.0015, 0.0014979)[1] == "rounding"  # 1.4e-3, within 5e-5
    assert verdict("0.86", 0.86, 0.8694)[1] == "inconsistent"     # 0.0094 > 0.005


def test_audit_row_note_only_for_inconsistency():
    assert audit_row("q", "2.0", 2.0, why_inconsistent="x")["note"] == ""
    assert audit_row("q", "3.0", 2.0, why_inconsistent="x")["note"] == "x"


def _find(rows, start):
    return next(r for q, r in rows.items() if q.startswith(start))


def test_printed_12332_is_found_as_a_lost_decimal_point(rows):
    r = _find(rows, "P0_22 (4.3): gain constant")
    assert r["verdict"] == "inconsistent"
    assert r["derived"] == pytest.approx(123.32, abs=0.01)
    assert r["rel_diff"] == pytest.approx(99.0, rel=1e-3)
    assert "decimal point" in r["note"]


def test_pd22_gain_error_of_seven_is_found(rows):
    r = _find(rows, "P_D22 (4.5): gain constant")
    assert r["verdict"] == "inconsistent" and r["paper"] / r["derived"] == pytest.approx(7.0,
                                                                                        rel=1e-3)
    dc = _find(rows, "P_D22 (4.5): DC gain")
    assert dc["derived"] == pytest.approx(1.791, abs=1e-3) and dc["verdict"] == "inconsistent"


def test_discrete_w_and_jacobian_follow_the_wrong_gain(rows):
    for start in ("discrete w: b1", "discrete w: b2", "Jacobian dw/du_w"):
        r = _find(rows, start)
        assert r["verdict"] == "inconsistent" and "7x" in r["note"]
        assert r["paper"] / r["derived"] == pytest.approx(6.8, abs=0.3)
    a2 = _find(rows, "discrete w: -a2")
    assert a2["verdict"] == "inconsistent" and a2["derived"] == pytest.approx(-0.8694, abs=1e-4)
    assert _find(rows, "discrete w: -a1")["verdict"] == "rounding"


def test_consistent_quantities_agree_or_round(rows):
    for start in ("d12 (4.2)", "P0_11", "P0_21", "c (4.4): gain", "c (4.4): pole",
                  "P0_22 (4.3): remaining zero", "discrete v", "Jacobian dv/du_v"):
        matched = [r for q, r in rows.items() if q.startswith(start)]
        assert matched and all(r["verdict"] in ("agrees", "rounding") for r in matched), start


def test_table_is_aligned_and_other_models_get_no_audit(rows):
    text = format_table(list(rows.values()))
    lines = text.splitlines()
    assert len(lines) == len(rows) + 2
    col = lines[0].index("rel_diff")
    assert all(line[col - 2:col] == "  " for line in lines[2:])
    from pathlib import Path
    other = load_model(Path(__file__).resolve().parents[1] / "data" / "design" / "other.toml")
    assert not is_paper_plant(other.plant) and is_paper_plant(load_model().plant)
