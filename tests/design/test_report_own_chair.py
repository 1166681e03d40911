"""The design report for a chair that is not the paper's (chairpilot.design.report): no audit, a
simulated true geometry recovered by the fit, and the whole workflow design -> bsp -> calibrate
-> report through the command line.

A module of its own beside tests/design/test_report.py, so that under ``pytest -n 2 --dist
loadscope`` its workflow and that module's report fixture run on different workers.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from conftest import quick_report_stand_ins
from chairpilot.design.report import experiments as ex
from chairpilot.design.report import document as rp

ROOT = Path(__file__).resolve().parents[2]
OWN_CHAIR = ROOT / "tests" / "data" / "models" / "valid" / "own_chair.toml"

#: the design records this module's design stages derived, by (model file's sha256, arguments)
_DESIGN_RECORDS: dict = {}


@pytest.fixture(autouse=True)
def _one_design_stage_per_chair(monkeypatch):
    """The design stage of one chair with one set of arguments runs once in this module: the
    sections test, ``chairpilot design`` and the report's own design stage all derive the own
    chair's design (the same call on the same model file). A later call gets the same record
    (frozen: its mappings are read-only); the derivation itself is tested in
    tests/design/test_export.py and tests/test_stored_designs.py."""
    import inspect

    from chairpilot.design.derivation import export

    real = export.design_record
    signature = inspect.signature(real)

    def once(model, **kw):
        args = signature.bind(model, **kw)
        args.apply_defaults()
        key = (model.sha256, tuple((k, repr(v)) for k, v in args.arguments.items()
                                   if k not in ("model", "progress")))
        if key not in _DESIGN_RECORDS:
            _DESIGN_RECORDS[key] = real(model, **kw)
        return _DESIGN_RECORDS[key]

    monkeypatch.setattr(export, "design_record", once)


def test_sections_for_a_chair_that_is_not_the_papers(tmp_path):
    """Another chair: no audit (the page says why), a simulated true geometry that differs from
    its own nominal one, recovered by the fit and shown as a recovery check."""
    from chairpilot.runtime.model import load_model

    model = load_model(OWN_CHAIR)
    design = ex.design_stage(model, tmp_path)
    assert design.audit == () and design.ts == 0.04
    cal = ex.calibration_experiment(model, tmp_path, side=4.0, runs=2, noise=0.0, speed=0.4)
    assert cal.simulated and cal.nominal == model.geometry
    assert abs(cal.true.wheelbase - model.geometry.wheelbase) > 0.02
    job = rp.MainJob(tmp_path, 0, True, model=model, design=design, calibration=cal)
    body, audit = rp._section_audit(job)
    assert audit == {"counts": {"agrees": 0, "rounding": 0, "inconsistent": 0}, "n_rows": 0,
                     "applies": False}
    assert "applies to the paper's model only" in body and "own_chair.toml" in body
    body, summary = rp._section_calibration(job, tmp_path)
    assert "(3.6)" not in body.split("<table>")[1] and "simulated true" in body
    assert summary["recovery"]["counts"] == {"recovered": 3, "not_recovered": 0}
    for k in ("d_right", "d_left", "wheelbase"):
        assert rp.fmt(getattr(cal.calibrated, k), 6) in body
        assert summary["nominal"][k] == getattr(model.geometry, k)


def _own_chair_workflow(tmp_path, capsys) -> dict:
    """design -> bsp (a simulated chair whose true geometry differs) -> calibrate --design ->
    report --model --runs, every step through the command line."""
    from chairpilot.cli import main
    from chairpilot.runtime.artefact import load_calibration, load_design
    from chairpilot.runtime.model import load_model
    from chairpilot.simulation.bsp import simulated_true_geometry

    model = load_model(OWN_CHAIR)
    d, runs, cal = tmp_path / "design.json", tmp_path / "runs.csv", tmp_path / "cal.json"
    steps = [["design", "--model", OWN_CHAIR, "--out", d, "--quiet"],
             ["bsp", "--model", OWN_CHAIR, "--noise", "1", "--out", runs],
             ["calibrate", "--runs", runs, "--design", d, "--out", cal],
             ["report", "--model", OWN_CHAIR, "--runs", runs, "--quick", "--out",
              tmp_path / "report"]]
    for argv in steps:
        rc = main([str(a) for a in argv])
        assert rc == 0, (argv[0], capsys.readouterr().err)
    design = load_design(d)
    true = simulated_true_geometry(model.geometry)
    fitted = load_calibration(cal)
    assert design.ts == 0.04 and design.nominal_geometry == model.geometry
    assert design.geometry.wheelbase == fitted.wheelbase.value
    assert design.geometry.d_right == fitted.d_right.value
    assert abs(design.geometry.wheelbase - true.wheelbase) < 1e-3  # 24 mm from nominal
    assert abs(design.geometry.wheelbase - model.geometry.wheelbase) > 0.02
    out = tmp_path / "report"
    m = json.loads((out / "metrics.json").read_text())
    page = (out / "index.html").read_text()
    assert not m["audit"]["applies"] and "applies to the paper's model only" in page
    assert m["calibration"]["truth"] == "fitted" and "recovery" not in m["calibration"]
    for k in ("d_right", "d_left", "wheelbase"):  # the report fits the same runs the same way
        assert m["calibration"]["fitted"][k] == pytest.approx(getattr(fitted, k).value,
                                                              abs=1e-12)
    assert load_design(out / "design.json").ts == 0.04
    assert (out / "runs.csv").read_text() == runs.read_text()
    return m


def test_own_chair_from_design_to_report(tmp_path, capsys, monkeypatch):
    """The workflow for a chair that is not the paper's, with stand-in controllers and a tiny
    Monte Carlo (fast); the slow variant trains."""
    quick_report_stand_ins(monkeypatch)
    _own_chair_workflow(tmp_path, capsys)


@pytest.mark.slow
def test_own_chair_from_design_to_report_trained(tmp_path, capsys):
    m = _own_chair_workflow(tmp_path, capsys)
    assert m["door"]["pid"]["completed"]
