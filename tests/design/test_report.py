"""The design report (chairpilot.design.report.document, chairpilot.design.report.figures, chairpilot.commands.report).

The default tests render a quick report with stand-in controllers (no training, a tiny Monte
Carlo) and check the page: sections, images, data files, artefacts, no external resources.
The reference report's key numbers are compared with a fresh regeneration: the design and
calibration stages by default (fast, deterministic), the whole quick main job under
``-m slow``. Both comparisons skip while reports/reference/ does not exist.
"""

from __future__ import annotations

import csv
import json
import re
import shutil
import struct
import subprocess
import tempfile
from pathlib import Path

import numpy as np
import pytest

from conftest import quick_report_stand_ins, stored_paper_design_stage
from chairpilot.design.report import experiments as ex
from chairpilot.design.report import document as rp

ROOT = Path(__file__).resolve().parents[2]
REFERENCE = ROOT / "reports" / "reference"
CHROMIUM = shutil.which("chromium") or ("/usr/bin/chromium"
                                         if Path("/usr/bin/chromium").exists() else None)

# Tolerances of the reference comparison (a fresh run must reproduce the committed report)
TOL_COUPLING_REL = 1e-6  # peak coupling values (pure linear algebra)
TOL_GEOMETRY_M = 1e-7  # calibrated geometry (deterministic seeded simulation + fit)
TOL_TRACKING_M = 2e-3  # nominal tracking metrics of the quick vs the reference run
TOL_MC_FRACTION = 0.15  # completion fractions: quick (100 plants) vs full (1000 plants)
TOL_MC_MEDIAN_REL = 0.30  # medians of the Monte Carlo distributions, quick vs full


@pytest.fixture(scope="module")
def quick_report_run(tmp_path_factory):
    """The quick report of the paper's chair, built once: its index.html and the calls of the
    calibration experiment its main job made ((model, seed, keywords), the experiment)."""
    calls = []
    real = ex.calibration_experiment

    def recorded(model, out_dir, *, seed=0, **kw):
        calls.append(((model, seed, kw), real(model, out_dir, seed=seed, **kw)))
        return calls[-1][1]

    mp = pytest.MonkeyPatch()
    quick_report_stand_ins(mp)
    stored_paper_design_stage(mp)
    mp.setattr(ex, "calibration_experiment", recorded)
    out = tmp_path_factory.mktemp("report")
    try:
        index = rp.build_report(out, seed=0, quick=True, progress=False)
    finally:
        mp.undo()
    return index, calls


@pytest.fixture(scope="module")
def quick_report(quick_report_run):
    return quick_report_run[0]


def _html(index: Path) -> str:
    return index.read_text(encoding="utf-8")


def _is_png(path: Path) -> tuple[int, int]:
    data = path.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n", f"{path.name} is not a PNG"
    assert data[12:16] == b"IHDR"
    w, h = struct.unpack(">II", data[16:24])
    assert data.rstrip(b"\x00")[-8:-4] == b"IEND" or b"IEND" in data[-16:], \
        f"{path.name} is truncated"
    return w, h


def test_index_has_every_required_section(quick_report):
    html = _html(quick_report)
    assert html.startswith("<!DOCTYPE html>")
    for anchor, heading in rp.SECTIONS:
        assert f'<section id="{anchor}"><h2>{heading}</h2>' in html, heading
    assert html.count("<section") == len(rp.SECTIONS)


def test_every_image_exists_and_is_a_valid_png(quick_report):
    html = _html(quick_report)
    srcs = re.findall(r'<img src="([^"]+)"', html)
    assert len(srcs) >= 8
    for src in srcs:
        assert "://" not in src and not src.startswith("/"), src  # relative, self-contained
        w, h = _is_png(quick_report.parent / src)
        assert 300 < w < 2000 and 150 < h < 2000, (src, w, h)


def test_every_figure_has_its_data_beside_it(quick_report):
    html = _html(quick_report)
    links = re.findall(r'<a href="(fig_[^"]+)">data</a>', html)
    assert len(links) == len(re.findall(r"<img ", html))
    for name in links:
        p = quick_report.parent / name
        if p.suffix == ".csv":
            rows = list(csv.reader(p.open()))
            assert len(rows) > 2 and all(len(r) == len(rows[0]) for r in rows)
            float(rows[1][0])
        else:
            assert json.loads(p.read_text())


def test_page_is_self_contained(quick_report):
    html = _html(quick_report)
    assert "<script" not in html
    assert not re.search(r'(src|href)="(https?:)?//', html)
    assert "<style>" in html


def test_artefacts_of_the_run_are_written_and_valid(quick_report):
    from chairpilot.design.calibration.square import read_runs
    from chairpilot.runtime.artefact import load_calibration, load_design

    out = quick_report.parent
    d = load_design(out / "design.json")
    assert d.nn is not None and d.pid is not None
    cal = load_calibration(out / "calibration.json")
    assert cal.wheelbase.value == pytest.approx(0.528661, abs=2e-3)
    runs = read_runs(out / "runs.csv")
    assert sorted(r.direction for r in runs) == ["ccw"] * 5 + ["cw"] * 5
    m = json.loads((out / "metrics.json").read_text())
    assert m["design_sha256"] == d.sha256
    for key in ("design", "audit", "calibration", "drive", "square", "door", "montecarlo",
                "timing_s"):
        assert key in m, key
    assert m["montecarlo"]["n_plants"] == 4
    # on the chair with the true geometry (3.7), calibrated odometry ends closer to the goal
    # (for the PID: the stand-in "NN" of this quick fixture is small random weights, not a
    # controller; the trained pair is compared in the slow reference test)
    tasks = m["calibration"]["tasks"]
    for task in ("square", "door"):
        for ctrl in ("pid",):
            assert tasks["after"][task][ctrl]["final_position_error_m"] < \
                tasks["before"][task][ctrl]["final_position_error_m"], (task, ctrl)
    assert not list(out.glob(".*.tmp")) and not list(out.glob(".*.tmp.png"))


def test_numbers_on_the_page_are_the_computed_ones(quick_report):
    out = quick_report.parent
    m = json.loads((out / "metrics.json").read_text())
    html = _html(quick_report)
    for ctrl in ("nn", "pid"):
        v = m["square"][ctrl]["max_cross_track_m"]
        assert f"{100 * v:.1f} cm" in html
        c = m["door"][ctrl]["min_door_clearance_m"]
        assert f"{100 * c:.1f} cm" in html
    counts = m["audit"]["counts"]
    assert f"{counts['agrees']} agree, {counts['rounding']} rounding, " \
           f"{counts['inconsistent']} inconsistent" in html
    assert m["design"]["peak_coupling"]["G0"] > 10 * m["design"]["peak_coupling"]["P_D"]


def test_cli_report_refuses_a_file_as_out_dir(tmp_path, capsys):
    from chairpilot.cli import main

    f = tmp_path / "not_a_dir"
    f.write_text("x")
    assert main(["report", "--out", str(f)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "not a directory" in err[0]


@pytest.mark.skipif(CHROMIUM is None, reason="chromium is not installed")
def test_headless_browser_renders_the_page(quick_report, tmp_path):
    shot = tmp_path / "page.png"
    subprocess.run([CHROMIUM, "--headless", "--no-sandbox", "--disable-gpu",
                    "--disable-background-networking", "--disable-component-update",
                    "--disable-sync", "--no-first-run",
                    f"--user-data-dir={tempfile.mkdtemp()}", "--window-size=1200,3000",
                    f"--screenshot={shot}", quick_report.as_uri()],
                   check=True, timeout=120, capture_output=True)
    w, h = _is_png(shot)
    assert (w, h) == (1200, 3000)
    assert shot.stat().st_size > 50_000  # not a blank page


# --------------------------------------------------------------------------- reference

def _reference() -> dict:
    p = REFERENCE / "metrics.json"
    if not p.is_file():
        pytest.skip("reports/reference/ does not exist yet")
    return json.loads(p.read_text())


def _assert_audit_matches(ref: dict, counts: dict, recovery: dict) -> None:
    """The audit counts (and the calibration's recovery check) of a fresh run equal the
    reference's. A reference written before the recovery check was taken out of the audit
    counted the recovered (3.7) rows as "agrees" and the others as "rounding"."""
    if "recovery" in ref["calibration"]:
        assert counts == ref["audit"]["counts"]
        assert recovery == ref["calibration"]["recovery"]["counts"]
    else:
        merged = dict(counts)
        merged["agrees"] += recovery["recovered"]
        merged["rounding"] += recovery["not_recovered"]
        assert merged == ref["audit"]["counts"]


def test_reference_design_and_calibration_numbers_are_reproduced(tmp_path, quick_report_run):
    """Short variant: the deterministic design and calibration stages of a fresh run (the
    calibration stage the quick report ran, when it ran the reference's: the paper's chair,
    the same seed, the experiment's defaults; the stage does not depend on ``quick``)."""
    from chairpilot.runtime.model import load_model

    ref = _reference()
    model = load_model()
    design = ex.design_stage(model, tmp_path)
    a = ex.decoupling_analysis(design)
    for k, v in ref["design"]["peak_coupling"].items():
        assert a.peak_coupling[k] == pytest.approx(v, rel=TOL_COUPLING_REL, abs=1e-15), k
    ran = [c for (m, seed, kw), c in quick_report_run[1]
           if m == model and seed == ref["seed"] and set(kw) <= {"quick"}]
    cal = ran[0] if ran else ex.calibration_experiment(model, tmp_path, seed=ref["seed"])
    for k, v in ref["calibration"]["fitted"].items():
        assert getattr(cal.calibrated, k) == pytest.approx(v, abs=TOL_GEOMETRY_M), k
    job = rp.MainJob(tmp_path, ref["seed"], True, model=model, design=design, calibration=cal)
    _, audit = rp._section_audit(job)
    rec = rp.recovery_rows(cal)
    assert len(rec) == 3 and audit["applies"]
    _assert_audit_matches(ref, audit["counts"], {
        "recovered": sum(r["verdict"] == "recovered" for r in rec),
        "not_recovered": sum(r["verdict"] != "recovered" for r in rec)})


@pytest.mark.slow
def test_reference_key_numbers_match_a_fresh_quick_regeneration(tmp_path):
    ref = _reference()
    rp.build_report(tmp_path, seed=ref["seed"], quick=True, progress=False)
    new = json.loads((tmp_path / "metrics.json").read_text())
    _assert_audit_matches(ref, new["audit"]["counts"], new["calibration"]["recovery"]["counts"])
    for k, v in ref["calibration"]["fitted"].items():
        assert new["calibration"]["fitted"][k] == pytest.approx(v, abs=TOL_GEOMETRY_M)
    for task in ("square", "door"):
        for ctrl in ("nn", "pid"):
            for k in ("rms_cross_track_m", "max_cross_track_m", "final_position_error_m",
                      "min_door_clearance_m"):
                if k in ref[task][ctrl]:
                    assert new[task][ctrl][k] == pytest.approx(ref[task][ctrl][k],
                                                               abs=TOL_TRACKING_M), (task, k)
            assert new[task][ctrl]["completed"] == ref[task][ctrl]["completed"]
    for key in ("square_nn", "square_pid", "door_nn", "door_pid"):
        r, n = ref["montecarlo"][key], new["montecarlo"][key]
        assert abs(n["completed_fraction"] - r["completed_fraction"]) <= TOL_MC_FRACTION, key
        assert n["max_cross_track_m"]["median"] == pytest.approx(
            r["max_cross_track_m"]["median"], rel=TOL_MC_MEDIAN_REL), key


# --------------------------------------------------------------------------- figure helpers

def test_write_data_chooses_csv_for_columns_and_json_otherwise(tmp_path):
    from chairpilot.design.report.figures import write_data

    assert write_data(tmp_path, "a", {"t": np.arange(3.0), "y": [1.0, 2.0, 3.0]}) == "a.csv"
    rows = list(csv.reader((tmp_path / "a.csv").open()))
    assert rows[0] == ["t", "y"] and rows[2] == ["1", "2"]
    assert write_data(tmp_path, "b", {"t": np.arange(3.0), "y": np.arange(2.0)}) == "b.json"
    assert json.loads((tmp_path / "b.json").read_text()) == {"t": [0, 1, 2], "y": [0, 1]}
    assert write_data(tmp_path, "c", {"x": [float("nan")], "s": "text"}) == "c.json"
    assert json.loads((tmp_path / "c.json").read_text()) == {"x": [None], "s": "text"}


def _seeded_figure(seed: int, layout: str):
    """A figure like the report's: log-log panels, legends, an equal-aspect panel, laid out by
    ``tight_layout()`` (``layout="tight"``) or by the constrained layout."""
    from chairpilot.design.report.figures import report_pyplot

    plt = report_pyplot()
    rng = np.random.default_rng(seed)
    fig, axes = plt.subplots(1, 3, figsize=(9.0, 3.0),
                             layout="constrained" if layout == "constrained" else None)
    w = np.geomspace(1e-2, 1e2, 200)
    for k in range(2):
        axes[k].loglog(w, np.exp(rng.normal(size=200)) * 10.0 ** (-3 * k), label=f"c{k}")
        axes[k].set_xlabel("frequency [rad/s]")
    axes[0].legend()
    axes[2].plot(*rng.normal(size=(2, 50)), label="path")
    axes[2].set_aspect("equal")
    axes[2].legend(loc="best")
    if layout == "tight":
        fig.tight_layout()
    return fig


@pytest.mark.parametrize("layout", ["tight", "constrained"])
def test_save_figure_writes_the_image_of_a_tight_savefig(tmp_path, layout):
    """save_figure crops to the box tight_bbox finds without savefig's first draw (no box for
    a layout engine that acts when drawn): the same bytes as savefig(bbox_inches="tight")."""
    import io

    import matplotlib.pyplot as plt

    from chairpilot.design.report.figures import DPI, save_figure, tight_bbox

    for seed in (0, 1):
        ref, other = _seeded_figure(seed, layout), _seeded_figure(seed, layout)
        buf = io.BytesIO()
        ref.savefig(buf, dpi=DPI, bbox_inches="tight", format="png")
        assert (tight_bbox(other, DPI) is None) == (layout == "constrained")
        plt.close(ref)
        plt.close(other)
        f = save_figure(_seeded_figure(seed, layout), tmp_path, f"fig_{seed}", data={"x": [1.0]},
                        caption="")
        assert (tmp_path / f.png).read_bytes() == buf.getvalue(), (layout, seed)


def test_training_figure_writes_png_and_history(tmp_path):
    from chairpilot.design.report.figures import training_figure

    hist = [{"epoch": k, "iae_v": 10.0 / k, "iae_w": 8.0 / k, "weight_change": 0.5 ** k}
            for k in range(1, 8)]
    f = training_figure(hist, tmp_path, tol=0.02)
    _is_png(tmp_path / f.png)
    rows = list(csv.reader((tmp_path / f.data).open()))
    assert rows[0] == ["epoch", "iae_v", "iae_w", "weight_change"] and len(rows) == 8
    assert not list(tmp_path.glob(".*"))
    traces = [{"loop": "v", "objective_trace": [3.0, 2.0, 1.5]},
              {"loop": "w", "objective_trace": [4.0, 1.0]}]
    g = training_figure(traces, tmp_path, name="fig_t2")
    _is_png(tmp_path / g.png)
    assert training_figure([{"unrelated": 1}], tmp_path, name="fig_t3") is None


def test_page_speaks_of_the_project_and_leaves_no_temporary_file(quick_report):
    html = _html(quick_report)
    for word in ("engineer", "issue ", "SPEC section"):
        assert word not in html, word
    assert not [p.name for p in quick_report.parent.iterdir() if p.name.endswith(".tmp")]


def test_sections_read_the_typed_design():
    """The model, audit, drive and evaluation sections from a trained design's records."""
    from chairpilot.runtime.artefact import load_design

    d = load_design(ROOT / "tests" / "data" / "drive" / "trained_design.json")
    assert rp.tf_html(d.p22) == rp.tf_html(d.decoupled.p22.to_dict())
    ev = rp._evaluation_html(d.evaluation.to_dict())
    assert f"Evaluation over {d.evaluation.n_plants} plants" in ev and "engineer" not in ev
    for row in d.evaluation.table:
        assert f">{row.controller}<" in ev
    job = rp.MainJob(ROOT, 0, True, design=d)
    body, counts = rp._section_audit(job)
    verdicts = [r.verdict for r in d.audit]
    assert counts["counts"] == {v: verdicts.count(v) for v in ("agrees", "rounding",
                                                               "inconsistent")}
    assert d.audit[0].quantity.split(" ")[0] in body
    assert f"gains v {rp.fmt(d.feedforward.v)}" in rp._feedforward_html(job)


# --------------------------------------------------------------------------- calibration and audit

def _table_after(html: str, first_header: str) -> tuple[list[str], list[list[str]]]:
    """The header cells and the rows of the table whose first header is ``first_header``."""
    start = html.index(f'<th class="l">{first_header}</th>')
    start = html.rindex("<table>", 0, start)
    tab = html[start:html.index("</table>", start)]
    heads = re.findall(r"<th[^>]*>(.*?)</th>", tab)
    rows = [re.findall(r"<td[^>]*>(.*?)</td>", r)
            for r in re.findall(r"<tr[^>]*>(.*?)</tr>", tab)]
    return heads, [r for r in rows if r]


def test_calibration_table_shows_the_fitted_geometry(quick_report):
    m = json.loads((quick_report.parent / "metrics.json").read_text())
    heads, rows = _table_after(_html(quick_report), "parameter [m]")
    assert heads[:4] == ["parameter [m]", "nominal (3.6)", "true (3.7)", "fitted"]
    assert [r[0] for r in rows] == ["D<sub>r</sub>", "D<sub>l</sub>", "b"]
    col = heads.index("fitted")
    for row, key in zip(rows, ("d_right", "d_left", "wheelbase")):
        assert row[col] == rp.fmt(m["calibration"]["fitted"][key], 6), key
        assert row[heads.index("true (3.7)")] == rp.fmt(m["calibration"]["true"][key], 6)


def test_audit_does_not_count_the_simulated_truth(quick_report):
    from chairpilot.runtime.artefact import load_design

    out = quick_report.parent
    m = json.loads((out / "metrics.json").read_text())
    d = load_design(out / "design.json")
    audit = m["audit"]
    assert audit["applies"] and audit["n_rows"] == len(d.audit) == sum(audit["counts"].values())
    verdicts = [e.verdict for e in d.audit]
    assert audit["counts"] == {v: verdicts.count(v) for v in ("agrees", "rounding",
                                                               "inconsistent")}
    _, rows = _table_after(_html(quick_report), "quantity")
    assert len(rows) == len(d.audit) and not any("calibrated" in r[0] for r in rows)
    rec = m["calibration"]["recovery"]
    assert sum(rec["counts"].values()) == 3 and len(rec["rows"]) == 3
    assert "Recovery check of the simulation (not an audit of the paper)" in _html(quick_report)


def test_cli_report_checks_its_inputs_first(tmp_path, capsys):
    from chairpilot.cli import main

    bad = tmp_path / "runs.csv"
    bad.write_text("direction,x\n")
    out = tmp_path / "rep"
    assert main(["report", "--runs", str(bad), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "runs.csv" in err[0] and "missing column 'y'" in err[0]
    assert main(["report", "--side", "4", "--out", str(out)]) == 2
    assert "--side" in capsys.readouterr().err
    assert main(["report", "--model", str(tmp_path / "none.toml"), "--out", str(out)]) == 2
    assert "none.toml" in capsys.readouterr().err
    assert not out.exists()


# --------------------------------------------------------------------------- identification

def _section_html(html: str, anchor: str) -> str:
    start = html.index(f'<section id="{anchor}">')
    return html[start:html.index("</section>", start)]


def test_identification_section_shows_outputs_bode_and_fit_table(quick_report):
    """The report's own excite + identify on a simulated chair (the paper's, load varying
    between experiments): measured vs simulated outputs on the validation log, Bode plots of
    the identified entries with the family band, the fit table; the model file it wrote is one
    ``design`` accepts."""
    from chairpilot.design.report.identification import STUDY_QUICK
    from chairpilot.runtime.model import ENTRY_NAMES, load_model

    out = quick_report.parent
    sec = _section_html(_html(quick_report), "identification")
    for fig in ("fig_identify_outputs", "fig_identify_bode_magnitude",
                "fig_identify_bode_phase"):
        assert f'<img src="{fig}.png"' in sec, fig
        _is_png(out / f"{fig}.png")
        assert json.loads((out / f"{fig}.json").read_text())
    heads, rows = _table_after(sec, "entry")
    assert heads[:2] == ["entry", "K"] and [r[0] for r in rows] == list(ENTRY_NAMES)
    m = json.loads((out / "metrics.json").read_text())["identification"]
    assert m["n_estimation"] == STUDY_QUICK[0] and m["n_validation"] == 1
    fit = m["validation_fit_percent"]
    assert fit["v"] > 85 and fit["w"] > 85, fit
    val_heads, val_rows = _table_after(sec, "validation log")
    assert val_rows[0][1] == rp.fmt(fit["v"], 4) and val_rows[0][2] == rp.fmt(fit["w"], 4)
    assert m["family"] is not None and all(m["family_covers"])
    assert m["response_error"]["g11"] < 0.1 and m["response_error"]["g22"] < 0.1
    model = load_model(out / "identify" / "identified.toml")
    assert model.uncertainty is not None and model.ts == 0.02
    assert sorted(p.name for p in (out / "identify").glob("excite_*.csv")) == [
        f"excite_{r + 1:02d}.csv" for r in range(STUDY_QUICK[0] + 1)]


# --------------------------------------------------------------------------- calibration from driving

def test_driving_section_on_the_real_recordings(quick_report):
    """With the recordings on this machine: held-out residuals per segment before/after, the
    parameter table against the published UMBmark / Jung & Chung / OptiOdom values."""
    from chairpilot.design.report import calibration_study as dcs

    if not dcs.recordings_present():
        pytest.skip("the optiodom-logs recordings are not on this machine")
    out = quick_report.parent
    sec = _section_html(_html(quick_report), "driving")
    assert "the real recordings <code>optiodom-logs</code>" in sec
    assert '<img src="fig_driving_residuals.png"' in sec
    _is_png(out / "fig_driving_residuals.png")
    heads, rows = _table_after(sec, "held out")
    assert heads == ["held out", "segments", "nominal", "UMBmark", "Jung &amp; Chung",
                     "OptiOdom", "chairpilot", "chairpilot / nominal"]
    m = json.loads((out / "metrics.json").read_text())["driving"]
    assert m["data"] == "recordings" and "recovery" not in m
    assert m["rms_mm"]["calibrated"] < 0.7 * m["rms_mm"]["nominal"]
    assert m["rms_mm"]["calibrated"] < m["rms_mm"]["optiodom"]
    assert rows[0][heads.index("chairpilot")] == f"{m['rms_mm']['calibrated']:.2f}"
    p_heads, p_rows = _table_after(sec, "dataset")
    assert p_heads == ["dataset", "geometry", "D<sub>r</sub>", "D<sub>l</sub>", "b",
                       "segments", "RMS [mm]"]
    assert len(p_rows) == 5 * len(m["held_out"])  # nominal, 3 published, chairpilot
    assert {r[1] for r in p_rows} == {"nominal", "UMBmark", "Jung &amp; Chung", "OptiOdom",
                                      "chairpilot"}


def test_driving_section_on_a_simulated_chair_without_the_recordings(tmp_path, monkeypatch):
    """Without the recordings: the simulated chair's logs (``simulate --log``), the page says
    so, the fit on every log recovers the chair's true geometry."""
    from chairpilot.design.report import calibration_study as dcs
    from chairpilot.runtime.artefact import load_design

    monkeypatch.setattr(dcs, "RECORDINGS", tmp_path / "absent" / "optiodom-logs")
    assert not dcs.recordings_present()
    design = load_design(ROOT / "tests" / "data" / "drive" / "trained_design.json")
    study = dcs.driving_study(design, tmp_path, seed=0, quick=True)
    assert study.source == "simulated"
    logs = sorted(p.name for p in (tmp_path / "drive_logs").glob("*.csv"))
    assert logs == ["door_02.csv", "square_01.csv"]
    job = rp.MainJob(tmp_path, 0, True, design=design, driving=study)
    body, summary = rp._section_driving(job, tmp_path)
    assert "logs of the simulated chair" in body and "are not on this machine" in body
    assert "simulated true" in body and summary["data"] == "simulated"
    assert all(r["recovered"] for r in summary["recovery"].values()), summary["recovery"]
    assert summary["rms_mm"]["calibrated"] < 0.2 * summary["rms_mm"]["nominal"]
    assert summary["rms_mm"]["true"] <= summary["rms_mm"]["calibrated"] * 1.5
    _is_png(tmp_path / "fig_driving_residuals.png")


def test_a_section_that_cannot_run_says_why_and_the_report_goes_on(capsys):
    """A refusal inside the identification or the driving study (a ChairpilotError, e.g. an
    excitation the chair's limits do not allow) is one warning line, and its section says
    why; an internal error is not swallowed."""
    from chairpilot.runtime.excitation import ExcitationError

    def refuse(*a, **k):
        raise ExcitationError("--amplitude 0.9: the nominal chair would exceed v_max")

    reason = rp._optional("identification", refuse)
    assert "the nominal chair would exceed v_max" in reason
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [f"chairpilot report: warning: identification not shown: {reason}"]
    job = rp.MainJob(ROOT, 0, True, identification=reason, driving=reason)
    for section in (rp._section_identification, rp._section_driving):
        body, summary = section(job, ROOT)
        assert "could not be run for this chair" in body and "exceed v_max" in body
        assert summary == {"error": reason}
    with pytest.raises(ZeroDivisionError):
        rp._optional("identification", lambda: 1 / 0)


def test_the_physics_check_section_sets_linear_against_physics():
    """The section from a physics check's result (no MuJoCo needed), and the reason when the
    check could not run."""
    from pathlib import Path

    import chairpilot.design.report.document as rp

    lin = {"completed": True, "max_cross_track_m": 0.01, "final_position_error_m": 0.002,
           "min_door_clearance_m": None, "min_speed_mps": -0.01}
    phy = dict(lin, max_cross_track_m=0.03, max_slip_mps=0.004, max_pitch_deg=6.1,
               min_wheel_load_n=380.0, held_mm=0.2, device_fault=None, reasons=[])
    job = rp.MainJob(Path("."), 0, True)
    ident = {"duration_s": 60.0, "fit_v_percent": 70.3, "fit_w_percent": 80.8,
             "dc_gain_identified": [[1.27, 0.11], [0.09, 1.59]],
             "dc_gain_model": [[1.4, 0.125], [0.1, 1.8]], "logs": []}
    job.physics = {"tasks": {"ramp": {"pid": {"linear": lin, "physics": phy}}},
                   "identification": ident}
    body, summary = rp._section_physics(job)
    assert "1.0 cm / 3.0 cm" in body and "6.1&deg;" in body
    assert summary["ramp"]["pid"]["physics"]["held_mm"] == 0.2
    assert "v 70.3 %" in body and "g22 1.59 (model 1.8)" in body
    assert summary["identification"]["fit_w_percent"] == 80.8
    job.physics = "the physics backend needs the mujoco package"
    body, summary = rp._section_physics(job)
    assert "needs the mujoco package" in body and summary["error"]


def test_the_tracker_section_compares_kanayama_and_the_nmpc_on_the_door(quick_report):
    """The quick report drives the door with both trackers on the PID loops; the page shows
    what metrics.json holds, both complete, the NMPC's solve times are measured (CPU and wall)
    and it does not fall back."""
    m = json.loads((quick_report.parent / "metrics.json").read_text())["tracker"]
    html = _html(quick_report)
    section = html.split('<section id="tracker">')[1].split("</section>")[0]
    assert m["horizon"] >= 20 and list(m["tasks"]) == ["door"]
    door = m["tasks"]["door"]["pid"]
    for tracker, label in (("kanayama", "Kanayama"), ("nmpc", "NMPC")):
        r = door[tracker]
        assert r["completed"] and r["tracker_fallbacks"] == 0
        assert f'<td class="l">{label}</td>' in section
        assert f"{100 * r['max_cross_track_m']:.1f} cm" in section
        assert f"{100 * r['min_door_clearance_m']:.1f} cm" in section
        assert r["jerk_w_radps3"] > 0.0
    n = door["nmpc"]
    assert 0.0 < n["solve_cpu_ms_median"] <= n["solve_cpu_ms_max"]
    assert f"{n['solve_cpu_ms_median']:.2f} / {n['solve_cpu_ms_max']:.2f}" in section
    assert door["kanayama"]["solve_cpu_ms_median"] is None and "&ndash;" in section


def test_the_quick_reports_physics_check_ran(quick_report):
    """The physics section of the quick report holds a physics check's result (its stand-ins
    drive the PID pair only) and the identification on physics, not a reason it could not run."""
    pytest.importorskip("mujoco")
    m = json.loads((quick_report.parent / "metrics.json").read_text())["physics"]
    assert "error" not in m, m.get("error")
    assert {"square", "door", "ramp", "threshold", "identification"} <= set(m), sorted(m)
    assert all(set(m[task]) == {"pid"} for task in ("square", "door", "ramp", "threshold"))
    assert m["identification"]["fit_v_percent"] > 0


def test_a_tracker_comparison_that_could_not_run_says_why():
    from pathlib import Path

    import chairpilot.design.report.document as rp

    job = rp.MainJob(Path("."), 0, True)
    job.tracker = "tracker.nmpc: the lag fit failed"
    body, summary = rp._section_tracker(job)
    assert "could not be run" in body and "lag fit failed" in body and summary["error"]


def test_the_page_prints_no_escaped_entity_and_no_negative_zero(quick_report):
    """The labels are escaped once (a literal "&omega;" never shows), and no number on the page
    reads "-0.00"; the report's files are named relative to it (it is built in a staging
    directory and then moved)."""
    html = _html(quick_report)
    assert not re.search(r"&amp;[a-zA-Z]+;", html), re.search(r".{40}&amp;[a-zA-Z]+;", html)
    assert not re.search(r"(?<![\w.])-0\.0+(?![\d.e])", html)
    assert ".partial" not in html and ".partial" not in (
        quick_report.parent / "identify" / "identified.toml").read_text()
