"""The design report: the main job (design -> calibration -> training -> experiments) and its
self-contained HTML page.

:func:`build_report` runs everything from a chair's model (the paper's by default) and
writes, under ``out_dir``:

* ``index.html`` -- one page, inline CSS, figures as PNG files beside it (relative links);
* the data behind each figure (CSV / JSON beside its PNG);
* the artefacts of the run: ``design.json`` (trained, verified), ``runs.csv`` (the simulated
  bidirectional-square runs, or the chair's measured runs when given), ``calibration.json``,
  and ``metrics.json`` (the summary of every number the page shows);
* the identification experiments (``identify/excite_NN.csv``) and the model file identified
  from them (``identify/identified.toml``: :mod:`chairpilot.design.report.identification`), and, when the real
  driving recordings are not on this machine, the simulated chair's driving logs
  (``drive_logs/*.csv``: :mod:`chairpilot.design.report.calibration_study`).

Every number on the page is computed by this run; the paper's printed values appear only in the
audit table (as the values the derivation is checked against), which exists for the paper's
model only. The calibration is checked against the simulated chair's true geometry as a
recovery check of the simulation, never as agreement with the paper. matplotlib runs with the
Agg backend only.

Example
-------
>>> index = build_report("reports/latest", seed=0, quick=True)      # doctest: +SKIP
>>> index.name                                                      # doctest: +SKIP
'index.html'
"""

from __future__ import annotations

import math
import platform
import re
import sys
import tempfile
import time
from collections.abc import Mapping
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path
from typing import TYPE_CHECKING, Any, TypeVar

import numpy as np

from chairpilot.design.report.html import (ReportPage, Section, esc, figure_html, fmt,
                                           render_html, table)
from chairpilot.runtime.atomicfile import AtomicDir, write_json_atomic, write_text_atomic

if TYPE_CHECKING:
    from chairpilot.design.report.calibration_study import DrivingStudy
    from chairpilot.design.report.experiments import (CalibrationExperiment,
                                                      DecouplingAnalysis, DriveExperiment)
    from chairpilot.design.report.identification import IdentificationStudy
    from chairpilot.runtime.artefact import DriveDesign
    from chairpilot.runtime.model import ChairModel

_T = TypeVar("_T")

__all__ = ["SECTIONS", "build_report", "run_main_job", "assemble", "render_html", "ReportPage",
           "Section", "MainJob"]

#: (anchor, heading) of every section the page contains, in order
SECTIONS = (
    ("summary", "Summary"),
    ("model", "Model and decoupling"),
    ("identification", "Model identification"),
    ("audit", "Paper audit"),
    ("calibration", "Odometry calibration"),
    ("driving", "Calibration from driving"),
    ("drive", "Drive controllers"),
    ("square", "Square tracking"),
    ("door", "Door passing"),
    ("metrics", "Metrics"),
    ("tracker", "Optimal tracker (NMPC)"),
    ("physics", "Physics check"),
    ("montecarlo", "Monte Carlo over the plant family"),
    ("provenance", "Provenance"),
)

# --------------------------------------------------------------------------- stages

class _Stages:
    """Progress of the main job: a bar (chairpilot.design.progress) plus one line per finished stage."""

    def __init__(self, names: list[str], enabled: bool):
        self.names = names
        self.enabled = enabled
        self.k = 0
        self.t0 = time.monotonic()
        self.timing: dict[str, float] = {}
        self._t = self.t0
        self._bar = None
        if enabled:
            from chairpilot.design.progress import Progress

            self._bar = Progress(len(names), "chairpilot report")
            self._bar.__enter__()
            self._bar.update(0, note=names[0])

    def done(self, name: str) -> None:
        now = time.monotonic()
        self.timing[name] = round(now - self._t, 3)
        self._t = now
        self.k += 1
        if self._bar is not None:
            nxt = self.names[self.k] if self.k < len(self.names) else "done"
            self._bar.update(1, note=nxt)
            if not self._bar.enabled:
                print(f"  [{self.k}/{len(self.names)}] {name}: {self.timing[name]:.1f} s",
                      file=sys.stderr, flush=True)

    def close(self) -> None:
        self.timing["total"] = round(time.monotonic() - self.t0, 3)
        if self._bar is not None:
            self._bar.__exit__(None, None, None)


@dataclass
class MainJob:
    """Everything the main job computed (inputs of the page and of metrics.json)."""

    out_dir: Path
    seed: int
    quick: bool
    model: ChairModel | None = None
    design: DriveDesign | None = None  # the trained design
    design_path: Path | None = None
    calibration: CalibrationExperiment | None = None
    decoupling: DecouplingAnalysis | None = None
    drive: DriveExperiment | None = None
    tracking: dict = field(default_factory=dict)
    montecarlo: dict = field(default_factory=dict)
    identification: IdentificationStudy | str | None = None  # a study, or why it was not run
    driving: DrivingStudy | str | None = None  # a study, or why it was not run
    physics: dict | str | None = None  # _physics_check's result, or why it was not run
    tracker: dict | str | None = None  # the tracker comparison, or why it was not run
    timing: dict = field(default_factory=dict)
    runs_source: str | None = None  # the measured runs file, when given

    @property
    def paper_audit(self) -> bool:
        """The paper audit applies (the design stage audits the paper's model only)."""
        return bool(self.design is not None and self.design.audit)

    @property
    def model_name(self) -> str:
        """The model file the report was made for."""
        src = getattr(self.model, "source", None)
        return str(src) if src else "the paper's model"


def _required(value: _T | None, stage: str) -> _T:
    """``value``, the result of the main job's ``stage``, once it is known to have run."""
    if value is None:
        raise ValueError(f"the report's {stage} stage has not run")
    return value


def run_main_job(out_dir: str | Path, *, seed: int = 0, quick: bool = False,
                 progress: bool = True, model: str | Path | None = None,
                 runs: str | Path | None = None, side: float | None = None) -> MainJob:
    """Design from the chair's model, calibrate, train, and run every experiment.

    ``model`` is the model file (default: the paper's chair); ``runs`` a runs CSV measured on
    that chair (default: a simulated bidirectional square on a simulated chair whose true
    geometry differs from the nominal one) with its square side ``side`` [m] (default: the
    file's, else 8). Writes ``design.json``, ``runs.csv`` and ``calibration.json`` under
    ``out_dir``, and the identification's and the driving study's files
    (:func:`chairpilot.design.report.identification.identification_study`,
    :func:`chairpilot.design.report.calibration_study.driving_study`).
    """
    from chairpilot.runtime.model import load_model

    from chairpilot.design.report import experiments as ex
    from chairpilot.design.report.calibration_study import driving_study
    from chairpilot.design.report.identification import identification_study

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    job = MainJob(out, int(seed), bool(quick), runs_source=None if runs is None else str(runs))
    st = _Stages(["design", "identification", "calibration", "training",
                  "calibration from driving", "decoupling analysis", "drive level", "tracking",
                  "NMPC tracker", "physics check", "Monte Carlo"], progress)
    try:
        job.model = chair = load_model(model)
        untrained = ex.design_stage(chair, out)
        st.done("design")
        job.identification = _optional("identification", identification_study, chair,
                                       out, seed=seed, quick=quick)
        st.done("identification")
        if runs is None:
            cal = ex.calibration_experiment(chair, out, seed=seed, quick=quick)
        else:
            cal = ex.calibration_from_runs(chair, out, runs, side=side, seed=seed)
        job.calibration = cal
        st.done("calibration")
        design, job.design_path = ex.training_stage(untrained, out, seed=seed, calibration=cal)
        job.design = design
        st.done("training")
        job.driving = _optional("calibration from driving", driving_study, design, out,
                                seed=seed, quick=quick)
        st.done("calibration from driving")
        job.decoupling = ex.decoupling_analysis(design)
        st.done("decoupling analysis")
        job.drive = ex.drive_experiment(design, chair, seed=seed, quick=quick)
        st.done("drive level")
        job.tracking = ex.tracking_experiments(design, chair, seed=seed, calibration=cal)
        st.done("tracking")
        job.tracker = _optional("NMPC tracker", ex.tracker_comparison, design, quick=quick)
        st.done("NMPC tracker")
        job.physics = _optional("physics check", _physics_check, design, chair, out,
                                quick=quick)
        st.done("physics check")
        job.montecarlo = ex.montecarlo_experiment(design, chair, seed=seed, quick=quick)
        st.done("Monte Carlo")
    finally:
        st.close()
    job.timing = st.timing
    return job


def _optional(stage: str, fn, *args, **kwargs):
    """Run a stage that demonstrates a method on simulated (or recorded) data: a refusal of it
    (a :class:`chairpilot.runtime.errors.ChairpilotError`, e.g. an excitation the chair's limits do not
    allow) is one warning line and the page's section says why, instead of ending the report.
    Returns the stage's result or the reason (a str)."""
    from chairpilot.runtime.errors import ChairpilotError

    try:
        return fn(*args, **kwargs)
    except ChairpilotError as exc:
        print(f"chairpilot report: warning: {stage} not shown: {exc}", file=sys.stderr)
        return str(exc)


def _not_run(what: str, reason: str) -> tuple[str, dict]:
    return (f"<p>{esc(what)} could not be run for this chair: {esc(reason)}</p>",
            {"error": reason})


def build_report(out_dir: str | Path, *, seed: int = 0, quick: bool = False,
                 progress: bool = True, model: str | Path | None = None,
                 runs: str | Path | None = None, side: float | None = None) -> Path:
    """Run the main job and write the report under ``out_dir``; returns the path of index.html.

    Parameters
    ----------
    out_dir : path
        Output directory: new, empty, or a previous report's. The report is built in a hidden
        directory beside it (``.NAME.XXXX.partial``) and replaces it whole once complete; an
        interrupted report leaves the previous one as it was.
    seed : int
        Seed of every random choice (training, noise, Monte Carlo samples).
    quick : bool
        Fewer Monte Carlo plants and family evaluations (the nominal experiments are the same).
    progress : bool
        Show progress on stderr.
    model : path, optional
        The chair's model file (default: the paper's chair).
    runs : path, optional
        Bidirectional-square runs measured on that chair (default: simulated).
    side : float, optional
        The square side of ``runs`` [m] (default: the file's side column, else 8).
    """
    t0 = time.monotonic()
    final = check_report_dir(out_dir)
    with AtomicDir(final) as staged:  # a report appears whole, or the old one stays
        job = run_main_job(staged.staging, seed=seed, quick=quick, progress=progress,
                           model=model, runs=runs, side=side)
        page, summary = assemble(job)
        summary["timing_s"] = dict(job.timing, report_total=round(time.monotonic() - t0, 3))
        write_json_atomic(job.out_dir / "metrics.json", summary)
        write_text_atomic(job.out_dir / "index.html", render_html(page))
        final = staged.commit()
    return final / "index.html"


def check_report_dir(out_dir: str | Path) -> Path:
    """``out_dir`` as a Path, once it is known to be a new or empty directory or a previous
    report (it holds ``index.html``): the report replaces it whole.

    Raises
    ------
    chairpilot.runtime.atomicfile.OutputError
        a path that is not a directory, or a directory of other files (never replaced).
    """
    from chairpilot.runtime.atomicfile import OutputError, check_output_dir

    p = check_output_dir(out_dir, option="--out")
    if p.is_dir():
        entries = sorted(e.name for e in p.iterdir())
        if entries and "index.html" not in entries:
            raise OutputError(p, f"holds files that are not a chairpilot report ({entries[0]}"
                              + (f" and {len(entries) - 1} more" if len(entries) > 1 else "")
                              + "); a report replaces its directory whole: give a new or empty "
                              "one, or a previous report's", option="--out")
    return p


def provenance_rows(job: MainJob) -> list[tuple[str, str]]:
    """Toolbox, Python and library versions, hashes, seed and time."""
    import importlib.metadata as md

    def ver(pkg: str) -> str:
        try:
            return md.version(pkg)
        except md.PackageNotFoundError:
            return "not installed"

    from chairpilot.design import __version__

    rows = [("chairpilot", __version__), ("Python", platform.python_version()),
            ("platform", platform.platform())]
    rows += [(p, ver(p)) for p in ("numpy", "scipy", "casadi", "control", "cvxpy",
                                   "matplotlib")]
    d, chair = _required(job.design, "training"), _required(job.model, "design")
    rows += [("design artefact sha256", str(d.sha256)),
             ("model", d.provenance.model_source or chair.source),
             ("model sha256", chair.sha256),
             ("calibration runs", job.runs_source or "simulated (runs.csv)"),
             ("seed", str(job.seed)),
             ("quick", "yes" if job.quick else "no"),
             ("generated (UTC)", datetime.now(timezone.utc).strftime("%Y-%m-%d %H:%M:%S"))]
    return rows


def to_jsonable(x):
    """Recursively convert numpy values for JSON (NaN/Inf -> None)."""
    if isinstance(x, dict):
        return {str(k): to_jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [to_jsonable(v) for v in x]
    if isinstance(x, np.ndarray):
        return to_jsonable(x.tolist())
    if isinstance(x, (bool, np.bool_)):
        return bool(x)
    if isinstance(x, (int, np.integer)):
        return int(x)
    if isinstance(x, (float, np.floating)):
        return float(x) if math.isfinite(x) else None
    return x



# --------------------------------------------------------------------------- sections

def tf_html(g, var: str = "s") -> str:
    """A transfer function (or ``{num, den}``) as a readable ratio of polynomials in ``var``
    (4 significant digits)."""
    def poly(c):
        c = [float(x) for x in c]
        n = len(c) - 1
        terms = []
        for i, a in enumerate(c):
            p = n - i
            if a == 0.0:
                continue
            mag = f"{abs(a):.4g}"
            if p > 0 and mag == "1":
                mag = ""
            pw = "" if p == 0 else (var if p == 1 else f"{var}<sup>{p}</sup>")
            terms.append(("&minus; " if a < 0 else "+ ") + mag + pw)
        if not terms:
            return "0"
        out = " ".join(terms)
        return out[2:] if out.startswith("+ ") else out
    num, den = (g["num"], g["den"]) if isinstance(g, Mapping) else (g.num, g.den)
    return f"({poly(num)}) / ({poly(den)})"


def _kpi(label: str, value: str) -> str:
    return f'<span class="kpi">{esc(label)}: <b>{value}</b></span>'


def _cm(x) -> str:
    return "&ndash;" if x is None or not np.isfinite(x) else f"{100 * float(x):.1f} cm"


def _section_identification(job: MainJob, out: Path) -> tuple[str, dict]:
    """Where a model file comes from: excite + identify on a simulated chair
    (:func:`chairpilot.design.report.identification.study_section`)."""
    from chairpilot.design.report.identification import study_section

    if isinstance(job.identification, str):
        return _not_run("The identification", job.identification)
    return study_section(_required(job.identification, "identification"), out)


def _mm(x) -> str:
    return "&ndash;" if x is None or not np.isfinite(x) else f"{1e3 * float(x):.2f}"


def _driving_rms_rows(study) -> list[tuple]:
    """RMS held-out end-position error [mm] per group and overall, per method."""
    rows = []
    groups = study.groups()
    items = list(groups.items()) + ([("overall", None)] if len(groups) > 1 else [])
    for label, names in items:
        n = len(study.errors("nominal", names))
        nom, ours = study.rms_m("nominal", names), study.rms_m("calibrated", names)
        rows.append((esc(label), str(n), *(_mm(study.rms_m(k, names)) for k, _ in study.methods),
                     fmt(ours / nom if nom > 0 else None, 3)))
    return rows


def _driving_parameter_rows(study) -> list[tuple]:
    """Per held-out dataset (or log) and method: the geometry [m] and its held-out RMS [mm]."""
    rows = []
    for h in study.held_out:
        for key, label in study.methods:
            g = h.geometries.get(key)
            if g is None:
                continue
            e = h.errors[key]
            rms = math.sqrt(float(np.mean(np.square(e)))) if len(e) else math.nan
            rows.append((esc(h.name), esc(label), fmt(g.d_right, 6), fmt(g.d_left, 6),
                         fmt(g.wheelbase, 6), str(len(e)), _mm(rms)))
    return rows


def _driving_fit_html(study) -> tuple[str, dict]:
    """Simulated logs: the fit on every log against the chair's true geometry."""
    cal, true = study.fit, study.true
    if cal is None or true is None:
        return "", {}
    rows, rec = [], {}
    for name, label in _GEOMETRY:
        v, sd, t = getattr(cal.geometry_, name), cal.std_[name], getattr(true, name)
        ok = abs(v - t) <= 3 * sd + 5e-7
        rec[name] = {"true": t, "fitted": v, "std": sd, "recovered": ok}
        rows.append((label, fmt(getattr(cal.nominal, name), 6), fmt(t, 6), fmt(v, 6),
                     fmt(sd, 3), fmt(v - t, 3), "recovered" if ok else "not recovered"))
    n_ok = sum(r["recovered"] for r in rec.values())
    html_ = (f"<p>The fit on every simulated log (<code>calibrate --logs</code>), a recovery "
             f"check of the simulation: {n_ok} of 3 parameters within 3 standard deviations of "
             "the true geometry (the mean diameter is fitted: the ground truth fixes the "
             "scale).</p>"
             + table(["parameter [m]", "nominal", "simulated true", "fitted", "std",
                      "fitted &minus; true", "check"], rows, text_cols=(6,)))
    return html_, rec


def _section_driving(job: MainJob, out: Path) -> tuple[str, dict]:
    """Calibration from driving: held-out residuals per segment before/after and the
    parameter table (:mod:`chairpilot.design.report.calibration_study`)."""
    from chairpilot.design.report import figures as rf

    if isinstance(job.driving, str):
        return _not_run("The calibration from driving", job.driving)
    study = _required(job.driving, "calibration from driving")
    real = study.source == "recordings"
    what = "datasets" if real else "logs"
    errors = {"nominal": study.errors("nominal"), "chairpilot": study.errors("calibrated")}
    rms = {label: {h.name: study.rms_m(key, [h.name]) for h in study.held_out}
           for key, label in study.methods}
    fig = rf.driving_residuals_figure(errors, [(h.name, h.n_segments) for h in study.held_out],
                                      rms, out, what=what)
    heads = [esc(lab) for _, lab in study.methods]
    if real:
        how = ("Each dataset is held out in turn: chairpilot's geometry is fitted "
               "(<code>calibrate --logs</code>) on the other datasets of its group (same day "
               "and path type: the geometry drifts between sessions), and the held-out "
               "dataset's segments are predicted with it. The published UMBmark, Jung &amp; "
               "Chung (squares only) and OptiOdom parameters are those the recordings' "
               "workbooks give for that very dataset, i.e. fitted on the runs they are tested "
               "on here.")
    else:
        how = ("Each log is held out in turn: chairpilot's geometry is fitted "
               "(<code>calibrate --logs</code>) on the other logs and the held-out log's "
               "segments are predicted with it; the simulated true geometry is the floor "
               "(what remains is wheel slip).")
    fit_html, rec = _driving_fit_html(study)
    body = (f"<p>Data: {study.where}. {how} Segments of {study.segment_s:g} s, each "
            "re-anchored at the ground-truth pose at its start; the residual is the distance "
            "between the odometry's predicted end and the ground truth at its end.</p>"
            + figure_html(fig)
            + "<p>RMS held-out end-position error [mm]:</p>"
            + table(["held out", "segments", *heads, "chairpilot / nominal"],
                    _driving_rms_rows(study))
            + fit_html
            + f"<p>The geometries compared, per held-out {what[:-1]} [m], and the RMS of its "
              "segments' end-position errors [mm]:</p>"
            + table([what[:-1], "geometry", "D<sub>r</sub>", "D<sub>l</sub>", "b", "segments",
                     "RMS [mm]"], _driving_parameter_rows(study), left=2))
    summary = {"data": "recordings" if real else "simulated", "segment_s": study.segment_s,
               "rms_mm": {k: 1e3 * study.rms_m(k) for k, _ in study.methods},
               "groups": {g: {k: 1e3 * study.rms_m(k, names) for k, _ in study.methods}
                          for g, names in study.groups().items()},
               "held_out": [{"name": h.name, "group": h.group, "n_segments": h.n_segments,
                             "geometry": {k: {n: getattr(g, n) for n, _ in _GEOMETRY}
                                          for k, g in h.geometries.items()}}
                            for h in study.held_out],
               "time_s": study.time_s}
    if rec:
        summary["recovery"] = rec
    return body, summary


def _section_model(job: MainJob, out: Path) -> tuple[str, dict]:
    from chairpilot.design.report import figures as rf

    d, a = _required(job.design, "training"), _required(job.decoupling, "decoupling analysis")
    figs = [rf.coupling_figure(a.freq, a.coupling, out),
            rf.step_figure(a.t, a.steps, out)]
    eq = " (4.1)" if job.paper_audit else ""  # the paper's equation, for the paper's chair
    g0 = "G0 (nominal chair, 4.1)" if job.paper_audit else "G0 (nominal chair)"
    rows = [(g0, fmt(a.peak_coupling["G0"]),
             fmt(a.step_interaction["G0"])),
            ("P0 = G0 D (triangular)", fmt(a.peak_coupling["P0"]), "&ndash;"),
            ("P_D = G0 D V (continuous, exported d12 and c)", fmt(a.peak_coupling["P_D"]),
             "&ndash;"),
            ("G0 behind the discrete K = D V", "&ndash;", fmt(a.step_interaction["G0 K"]))]
    tfs = [("d12 (decoupler)", tf_html(d.d12)),
           ("c (precompensator)", tf_html(d.c)),
           ("P_D11 = g11", tf_html(d.p11)),
           ("P_D22 (reduced)", tf_html(d.p22))]
    if d.decoupled.p22_exact is not None:
        tfs.append(("P_D22 (exact, det G0 / g11)", tf_html(d.decoupled.p22_exact)))
    disc = [(f"discrete {k}", ", ".join(f"{x:.6g}" for x in f.b),
             ", ".join(f"{x:.6g}" for x in f.a), fmt(j, 5))
            for k, f, j in (("v", d.discrete_v, d.jacobian_v), ("w", d.discrete_w, d.jacobian_w))]
    red = d.decoupled.reduction
    red_txt = ""
    if red is not None:
        errs = ", ".join(f"{esc(k.replace('_', ' '))} {fmt(v, 2)}"
                         for k, v in red.error.to_dict().items())
        red_txt = (f"<p>Reduction of P_D22: {esc(red.method)}, order {red.exact_order} &rarr; "
                   f"{red.reduced_order}; error introduced (relative): {errs}.</p>")
    body = (
        f"<p>The nominal model{eq} is triangularised by D(s) and diagonalised by V(s) "
        "(Hung &amp; Anderson); the compensator K = D V is exported in discrete time "
        f"(method <code>{esc(d.compensator.method)}</code>, {d.compensator.A.shape[0]} states)."
        "</p>" + table(["transfer function", "derived (coefficients in s)"], tfs, left=2) + red_txt
        + table(["decoupled loop", "b (u(k), u(k&minus;1), ...)", "a", "Jacobian b1"], disc)
        + figure_html(figs[0]) + figure_html(figs[1])
        + table(["system", "peak relative coupling over frequency",
                 "step interaction (max off-diag / max diag)"], rows))
    summary = {"peak_coupling": a.peak_coupling, "step_interaction": a.step_interaction,
               "compensator_method": d.compensator.method}
    return body, summary


def _section_audit(job: MainJob) -> tuple[str, dict]:
    """The paper audit: the paper's printed numbers against the derivation (paper's model
    only). The calibrated geometry is not part of it (see :func:`recovery_rows`)."""
    counts = {"agrees": 0, "rounding": 0, "inconsistent": 0}
    if not job.paper_audit:
        body = ("<p>The paper audit applies to the paper's model only: the numbers the paper "
                f"prints belong to its chair, and this report's model ({esc(job.model_name)}) "
                "is another chair, so nothing is audited. Every section below is derived from "
                "this model.</p>")
        return body, {"counts": counts, "n_rows": 0, "applies": False}
    rows, classes = [], []
    for e in _required(job.design, "training").audit:
        counts[e.verdict] = counts.get(e.verdict, 0) + 1
        rows.append((esc(e.quantity), esc(e.printed if e.printed is not None else fmt(e.paper)),
                     fmt(e.derived, 6), fmt(e.rel_diff, 2), esc(e.verdict), esc(e.note or "")))
        classes.append(e.verdict)
    cal = job.calibration
    circular = ""
    if cal and cal.simulated:
        circular = ("<p>The calibrated geometry (3.7) is not audited here: the simulated chair "
                    "was given (3.7) as its true geometry, so finding it again is a recovery "
                    "check of the simulation and the fit (<a href=\"#calibration\">Odometry "
                    "calibration</a>), not agreement with the paper.</p>")
    body = ("<p>Each number the paper prints next to the value this toolbox derives from the "
            "nominal model (4.1); verdicts: <span class=\"ok\">agrees</span> "
            "(within the printed digits), rounding (within a few units of the last printed "
            "digit), <span class=\"bad\">inconsistent</span> (not explained by rounding; see the "
            f"note).</p><p>{counts['agrees']} agree, {counts['rounding']} rounding, "
            f"{counts['inconsistent']} inconsistent.</p>"
            + table(["quantity", "paper", "derived", "rel. diff", "verdict", "note"], rows,
                    row_classes=classes, value_cols=(4,), text_cols=(4, 5)) + circular)
    return body, {"counts": counts, "n_rows": len(rows), "applies": True}


#: the geometry parameters of the calibration tables: (key, label)
_GEOMETRY = (("d_right", "D<sub>r</sub>"), ("d_left", "D<sub>l</sub>"), ("wheelbase", "b"))


def recovery_rows(cal) -> list[dict]:
    """The recovery check of the simulation: each fitted parameter against the simulated
    chair's true geometry (the truth the runs were simulated with), verdict ``recovered``
    within 3 standard deviations (+ 0.5 um of rounding), else ``not recovered``. Empty when the
    truth is not known (measured runs)."""
    if not cal or not cal.simulated:
        return []
    rows = []
    for name, _ in _GEOMETRY:
        true, fitted = getattr(cal.true, name), getattr(cal.calibrated, name)
        std = getattr(cal.artefact, name).std
        ok = abs(fitted - true) <= 3 * std + 5e-7
        rows.append({"parameter": name, "true": true, "fitted": fitted, "std": std,
                     "error": fitted - true, "verdict": "recovered" if ok else "not recovered"})
    return rows


def _section_calibration(job: MainJob, out: Path) -> tuple[str, dict]:
    from chairpilot.design.report import figures as rf

    cal = _required(job.calibration, "calibration")
    paths = {}
    for phase in ("before", "after"):
        for d in ("cw", "ccw"):
            paths[f"{phase}_{d}"] = [r.trajectory[:, :2] for r in getattr(cal, phase).runs
                                     if r.trajectory is not None]
    fig = _calibration_plot(cal, out) or rf.calibration_figure(paths, out, side=cal.side)
    paper = job.paper_audit
    fit = cal.fit
    nom_label = "nominal (3.6)" if paper else "nominal"
    true_label = "true (3.7)" if paper and cal.simulated else "simulated true"
    param_rows = []
    for name, label in _GEOMETRY:
        row = [label, fmt(getattr(cal.nominal, name), 6)]
        if cal.simulated:
            row.append(fmt(getattr(cal.true, name), 6))
        row += [fmt(getattr(cal.calibrated, name), 6), fmt(getattr(cal.artefact, name).std, 3),
                fmt(fit.closed_form_.get(name), 6)]
        if cal.simulated:
            row.append(fmt(getattr(cal.calibrated, name) - getattr(cal.true, name), 3))
        param_rows.append(row)
    param_head = (["parameter [m]", nom_label] + ([true_label] if cal.simulated else [])
                  + ["fitted", "std", "Borenstein"]
                  + (["fitted &minus; true"] if cal.simulated else []))
    recovery = recovery_rows(cal)
    rec_counts = {"recovered": sum(r["verdict"] == "recovered" for r in recovery),
                  "not_recovered": sum(r["verdict"] != "recovered" for r in recovery)}
    rec_html = ""
    if recovery:
        rec_html = ("<p>Recovery check of the simulation (not an audit of the paper): the "
                    "fit finds the true geometry the simulated chair was given "
                    f"({rec_counts['recovered']} of {len(recovery)} parameters within 3 "
                    "standard deviations).</p>" + table(
                        ["parameter", true_label, "fitted", "std", "fitted &minus; true",
                         "check"],
                        [(esc(r["parameter"]), fmt(r["true"], 6), fmt(r["fitted"], 6),
                          fmt(r["std"], 3), fmt(r["error"], 3), esc(r["verdict"]))
                         for r in recovery], text_cols=(5,)))
    eb, ea = cal.return_error_stats("before"), cal.return_error_stats("after")
    if cal.simulated:
        err_rows = [(d.upper(), _cm(eb[d]["mean_m"]), _cm(eb[d]["max_m"]), _cm(ea[d]["mean_m"]),
                     _cm(ea[d]["max_m"])) for d in ("cw", "ccw")]
        err_head = ["direction", "before: mean", "before: max", "after: mean", "after: max"]
    else:
        em = cal.return_error_stats("measured")
        err_rows = [(d.upper(), _cm(em[d]["mean_m"]), _cm(em[d]["max_m"]), _cm(eb[d]["mean_m"]),
                     _cm(ea[d]["mean_m"])) for d in ("cw", "ccw")]
        err_head = ["direction", "measured: mean", "measured: max",
                    "simulated with the fitted geometry, nominal odometry: mean",
                    "calibrated odometry: mean"]
    sq = _calibration_tasks_html(job, nom_label)
    n_cw = sum(r.direction == "cw" for r in (cal.measured or cal.before.runs))
    n_ccw = sum(r.direction == "ccw" for r in (cal.measured or cal.before.runs))
    if cal.simulated:
        where = (f"{n_cw} CW + {n_ccw} CCW runs on the simulated chair (non-systematic error "
                 f"level {cal.noise:g}, seeded). The simulated chair's TRUE geometry is "
                 + ("the paper's result (3.7); its odometry uses the nominal geometry (3.6). "
                    if paper else "the model's nominal geometry with the paper's deviations "
                    "of (3.7) from (3.6) (right wheel &minus;0.076 %, left +0.076 %, "
                    "wheelbase &minus;3.9 %); its odometry uses the nominal geometry. "))
    else:
        where = (f"{n_cw} CW + {n_ccw} CCW runs measured on the chair "
                 f"(<code>{esc(job.runs_source)}</code>, copied to runs.csv), driven by its "
                 "odometry with the nominal geometry. Its true geometry is unknown: the "
                 "figure's squares are simulated on a chair with the fitted geometry, a "
                 "prediction. ")
    body = (
        f"<p>Bidirectional square (UMBmark): {cal.side:g} m side at {cal.speed:g} m/s, "
        + where + "The fit is the least squares over the exact model of the procedure "
        f"(residual RMS {_cm(cal.artefact.residual_rms_m)}); Borenstein's closed form is the "
        "cross-check and initial guess. The mean diameter is not observable from closed "
        "squares and stays nominal.</p>" + figure_html(fig)
        + table(param_head, param_rows) + rec_html
        + "<p>Return errors (distance of the true return position from where the odometry "
          "believed it ended):</p>"
        + table(err_head, err_rows) + sq)
    keys = [k for k, _ in _GEOMETRY]
    summary = {"fitted": {k: getattr(cal.calibrated, k) for k in keys},
               "std": {k: getattr(cal.artefact, k).std for k in keys},
               "nominal": {k: getattr(cal.nominal, k) for k in keys},
               "truth": cal.truth,
               "residual_rms_m": cal.artefact.residual_rms_m,
               "return_error_before": eb, "return_error_after": ea}
    if cal.simulated:
        summary["true"] = {k: getattr(cal.true, k) for k in keys}
        summary["recovery"] = {"counts": rec_counts, "rows": recovery}
    else:
        summary["runs_file"] = job.runs_source
        summary["return_error_measured"] = cal.return_error_stats("measured")
    cr = job.tracking.get("calibration")
    if cr:
        summary["tasks"] = {phase: {task: {c: _core_metrics(r.metrics) for c, r in runs.items()}
                                    for task, runs in by_task.items()}
                            for phase, by_task in cr.items()}
    return body, summary


def _true_chair(job: MainJob) -> str:
    """Words for the chair of the before/after tasks."""
    cal = _required(job.calibration, "calibration")
    if not cal.simulated:
        return "the chair with the fitted geometry"
    return "the (3.7) chair" if job.paper_audit else "the simulated true chair"


def _calibration_tasks_html(job: MainJob, nom_label: str) -> str:
    """Both tasks on the chair with the true geometry, nominal vs calibrated odometry."""
    cr = job.tracking.get("calibration")
    if not cr:
        return ""
    task_rows = []
    for task in ("square", "door"):
        for ctrl in ("nn", "pid"):
            for phase, lab in (("before", nom_label), ("after", "calibrated")):
                m = cr[phase][task][ctrl].metrics
                task_rows.append((task, ctrl.upper(), lab, fmt(m.get("completed")),
                                  _cm(m["final_position_error_m"]), _cm(m["max_cross_track_m"]),
                                  _cm(m["rms_cross_track_m"]),
                                  _cm(m.get("min_door_clearance_m"))))
    return (f"<p>Both tasks on the same chair ({_true_chair(job)}), with nominal and with "
            "calibrated odometry; errors on the true pose:</p>" + table(
                ["task", "controller", "odometry", "completed", "final position error",
                 "max cross-track", "RMS cross-track", "min door clearance"], task_rows,
                left=3))


def _calibration_plot(cal, out: Path):
    """Paper Fig. 3 drawn by :func:`chairpilot.design.calibration.plots.square_trajectories_figure`, saved
    with its data; None if that function is unavailable."""
    try:
        from chairpilot.design.calibration.plots import square_trajectories_figure
    except ImportError:
        return None
    from chairpilot.design.report import figures as rf

    fig = square_trajectories_figure(cal.before.runs, cal.after.runs, side=cal.side)
    data = {}
    for phase in ("before", "after"):
        for i, r in enumerate(getattr(cal, phase).runs):
            if r.trajectory is not None:
                data[f"{phase}_{r.direction}_{i}_xy"] = r.trajectory[::10, :2]
    chair = ("the simulated chair with the true geometry" if cal.simulated else
             "a simulated chair with the fitted geometry (a prediction: the measured runs have "
             "no trajectories)")
    return rf.save_figure(fig, out, "fig_calibration", data=data, caption=(
        f"Paper Fig. 3: bidirectional square ({cal.side:g} m) on {chair}, driven by odometry "
        "with the nominal geometry (before) and with the calibrated geometry (after); true "
        "trajectories."))


def _section_drive(job: MainJob, out: Path) -> tuple[str, dict]:
    from chairpilot.design.report import figures as rf

    de, design = _required(job.drive, "drive level"), _required(job.design, "training")
    figs = [rf.drive_response_figure(de.t, de.target, de.nominal, out),
            rf.envelope_figure(de.t, de.target, de.envelope, out, n_plants=de.n_plants)]
    pid = _required(design.pid, "PID design")
    rows = []
    for ctrl in ("nn", "pid"):
        s = de.scores[ctrl]
        for which, lab in (("nominal", "nominal"), ("family_median", "family median"),
                           ("family_worst", "family worst")):
            v = s[which]
            rows.append((ctrl.upper(), lab, fmt(v["iae_v"]), fmt(v["iae_w"]),
                         f"{100 * v['overshoot_v']:.1f} %", f"{100 * v['overshoot_w']:.1f} %"))
    nn = design.nn
    training = design.provenance.training
    prov = training if isinstance(training, Mapping) else {}
    hist = [dict(h) for h in (prov.get("history") or []) if isinstance(h, Mapping)]
    if hist:
        tol = None
        m = re.search(r"< ([0-9.eE+-]+)", str(prov.get("criterion", "")))
        if m:
            tol = float(m.group(1))
        tf = rf.training_figure(hist, out, tol=tol)
        if tf is not None:
            figs.insert(0, tf)
    def show(v):
        return esc(v) if isinstance(v, str) else fmt(v)
    labels = {"converged": "converged", "epochs": "epochs", "epoch_s": "epoch length [s]",
              "seed": "seed", "time_s": "time [s]", "final_weight_change":
              "final relative weight change", "criterion": "criterion"}
    train_txt = ", ".join(f"{lab} {show(prov[k])}" for k, lab in labels.items() if k in prov)
    gains = table(["loop", "kp", "ki [1/s]", "kd [s]"],
                  [(n, fmt(g.kp), fmt(g.ki), fmt(g.kd)) for n, g in (("v", pid.v), ("w", pid.w))])
    extra = ((_evaluation_html(de.evaluation) if de.evaluation else "")
             + _acceptance_html(design.acceptance))
    body = (
        f"<p>Neural controllers NNC_v {{3, 4, 1}} and NNC_&omega; {{3, 5, 1}} (learning rate "
        f"{fmt(nn.learning_rate if nn else None)}, weight bound "
        f"{fmt(nn.weight_bound if nn else None)}; training: "
        f"{train_txt or 'see design.json'}) against the PID "
        f"pair (method <code>{esc(pid.method)}</code>):</p>" + gains + _feedforward_html(job)
        + "".join(figure_html(f) for f in figs)
        + table(["controller", "plant", "IAE v [m]", "IAE &omega; [rad]", "overshoot v",
                 "overshoot &omega;"], rows, left=2) + extra)
    return body, {"scores": de.scores, "n_plants": de.n_plants}


def _feedforward_html(job: MainJob) -> str:
    """A sentence on the design's static reference feed-forward (chairpilot's extension)."""
    ff = _required(job.design, "training").feedforward
    if ff is None:
        return "<p>No reference feed-forward (the paper's structure of Fig. 1).</p>"
    return (f"<p>Beyond the paper's Fig. 1, the design adds a static reference feed-forward "
            f"u<sub>ff</sub> = target / p<sub>ii</sub>(0) to each loop output before the "
            f"compensator (gains v {fmt(ff.v)}, &omega; {fmt(ff.w)}); it acts outside the "
            f"feedback loops (stability and margins unchanged) and removes the integrators' lag "
            f"on ramps of the target. The feedback controllers are designed and trained without "
            f"it; <code>chairpilot simulate --no-feedforward</code> runs the paper's structure. "
            f"The response tables below include it.</p>")


def _evaluation_html(ev: dict) -> str:
    """The acceptance evaluation (:func:`chairpilot.design.control.evaluation.evaluate`): test table, stability."""
    cols = [("controller", "controller"), ("test", "test"), ("iae_nominal", "IAE nominal"),
            ("iae_family_max", "IAE family max"), ("overshoot_pct_nominal", "overshoot % nom."),
            ("overshoot_pct_family_max", "overshoot % max"),
            ("settling_s_nominal", "settling [s] nom."),
            ("settling_s_family_max", "settling [s] max"),
            ("coupling_family_max", "coupling max"), ("fallbacks", "NN fallbacks")]
    rows = [[esc(r.get(k)) if isinstance(r.get(k), str) else fmt(r.get(k)) for k, _ in cols]
            for r in ev.get("table", [])]
    stab = ev.get("stability", {})
    srows = [(esc(name), fmt(v.get("stable_all")), fmt(v.get("max_radius"), 5),
              fmt(v.get("min_gm_db"), 3), fmt(v.get("min_pm_deg"), 3),
              ", ".join(fmt(x, 3) for x in v.get("max_ms", [])))
             for name, v in stab.items()]
    ratios = ev.get("nn_vs_best_pid", {})
    rtxt = ""
    if ratios:
        rtxt = ("<p>NN IAE / best PID IAE: " + ", ".join(
            f"{esc(t)} {fmt(v['nominal'], 3)} (family max {fmt(v['family_max'], 3)})"
            for t, v in ratios.items()) + ".</p>")
    return (f"<h3>Evaluation over {ev.get('n_plants', '?')} plants "
            "(<code>chairpilot.design.control.evaluation</code>)</h3>"
            "<p>Velocity steps and ramps per loop on the full 2&times;2 chair with the "
            "compensator (nominal = first plant), NN with frozen weights vs both PID designs:</p>"
            + table([h for _, h in cols], rows, left=2)
            + "<p>Closed-loop stability over the family (NN through its linearisation at zero "
              "error):</p>"
            + table(["controller", "stable on all", "max spectral radius", "min GM [dB]",
                     "min PM [deg]", "max Ms (v, &omega;)"], srows) + rtxt
            + _comfort_sweep_html(ev.get("comfort") or {}))


def _comfort_sweep_html(comfort: dict) -> str:
    """Comfort at every amplitude (:mod:`chairpilot.design.control.comfort`): the overshoot of each controller's
    speed steps (raw / through the motion limiter, nominal chair; the family's largest) and
    the realised jerk, per step size; the same figures as ``chairpilot train`` prints."""
    rows = []
    for name, c in comfort.items():
        for test, r in (c.get("tests") or {}).items():
            for a, f in (r.get("by_amplitude") or {}).items():
                rows.append((esc(name), esc(test), f"{100 * float(a):g} %",
                             fmt(f["overshoot_raw_pct_nominal"], 3),
                             fmt(f["overshoot_commanded_pct_nominal"], 3),
                             fmt(f["overshoot_pct_family_max"], 3), fmt(f["jerk_nominal"], 3)))
    if not rows:
        return ""
    return ("<p>Comfort at every amplitude: overshoot [%] of speed steps of each size (of v_max "
            "or &omega;_max), raw and through the motion limiter, nominal chair, and the "
            "family's largest; realised jerk on the limited step (one definition of overshoot "
            "throughout: <code>chairpilot.design.control.comfort</code>):</p>"
            + table(["controller", "test", "step", "overshoot raw", "overshoot limited",
                     "family max", "jerk"], rows, left=3))


def _acceptance_html(acc) -> str:
    """The acceptance on the tasks (:mod:`chairpilot.design.control.task_acceptance`), when the design has one."""
    if acc is None:
        return ""
    rows = [(esc(name), esc(c.metric), fmt(c.nominal, 4), fmt(c.family_worst, 4),
             ("&le; " if c.metric.startswith("max") else "&ge; ") + fmt(c.bound),
             f"{100 * c.completed_fraction:.1f} %", fmt(c.fallback_nominal), fmt(c.passed))
            for name, c in acc.tasks.items()]
    verdict = ("accepted" if acc.accepted else
               "NOT accepted: " + esc("; ".join(acc.reasons)))
    return (f"<h3>Acceptance on the tasks: {verdict}</h3><p>The reference tasks with each "
            f"controller on the nominal chair, {acc.plants.corners} corners and "
            f"{acc.plants.samples} Monte Carlo plants of the family (seed {acc.plants.seed}); "
            "only an accepted design drives a real chair (S16). Figures in metres:</p>"
            + table(["task/controller", "figure", "nominal", "family worst", "bound",
                     "completed", "NN fallback (nominal)", "passed"], rows, left=2))


_CORE = ("completed", "rms_cross_track_m", "max_cross_track_m", "max_cross_track_moving_m",
         "end_overshoot_m", "final_position_error_m", "rms_heading_error_rad",
         "max_heading_error_rad", "min_door_clearance_m", "duration_s")


def _core_metrics(m: dict) -> dict:
    return {k: m[k] for k in _CORE if k in m}


def _metrics_rows(runs: dict) -> list:
    rows = []
    for ctrl, r in runs.items():
        m = r.metrics
        rows.append((ctrl.upper(), fmt(m.get("completed")), _cm(m["rms_cross_track_m"]),
                     _cm(m["max_cross_track_m"]), _cm(m.get("max_cross_track_moving_m")),
                     _cm(m.get("end_overshoot_m")), _cm(m["final_position_error_m"]),
                     fmt(np.degrees(m["max_heading_error_rad"]), 3) + "&deg;",
                     _cm(m.get("min_door_clearance_m")), fmt(m.get("duration_s"), 4)))
    return rows


_METRIC_HEAD = ["controller", "completed", "RMS cross-track", "max cross-track",
                "max cross-track while the reference moves", "overshoot past the end point",
                "final position error", "max heading error", "min door clearance",
                "duration [s]"]


def _section_square(job: MainJob, out: Path) -> tuple[str, dict]:
    from chairpilot.design.report import figures as rf

    tr = job.tracking
    traj = tr["trajectories"]["square"]
    runs = tr["square"]
    fig = rf.square_figure(np.column_stack([traj.x, traj.y]),
                           {k: {"t": r.t, "xy": r.pose[:, :2], "cross_track": r.cross_track}
                            for k, r in runs.items()}, out)
    body = (f"<p>{traj.params.get('side', 10):g} m square, counter-clockwise, corners rounded "
            f"(radius {traj.params.get('corner_radius', 1):g} m), "
            f"{traj.params.get('speed', 0.5):g} m/s, through the runtime loop over the simulated "
            "nominal chair (the code of <code>chairpilot simulate</code>); errors on the true "
            "pose.</p>" + figure_html(fig) + table(_METRIC_HEAD, _metrics_rows(runs)))
    return body, {k: _core_metrics(r.metrics) for k, r in runs.items()}


def _section_door(job: MainJob, out: Path) -> tuple[str, dict]:
    from chairpilot.design.report import figures as rf

    tr = job.tracking
    traj = tr["trajectories"]["door"]
    runs = tr["door"]
    fig = rf.door_figure(np.column_stack([traj.x, traj.y]),
                         {k: {"t": r.t, "pose": r.pose, "clearance": r.clearance}
                          for k, r in runs.items()}, out, door=traj.door,
                         footprint=traj.footprint)
    door, fp = traj.door, traj.footprint
    body = (f"<p>A wall on x = {door.wall_x:g} m with a {door.width:g} m opening centred at "
            f"y = {door.center_y:g} m; the chair ({fp.width:g} &times; {fp.length:g} m, axle "
            f"{fp.axle_from_rear:g} m from the rear) changes lane between x = "
            f"{traj.params.get('lane_start', 1.5):g} and {traj.params.get('lane_end', 4.5):g} m "
            f"and stops at x = {traj.params.get('stop_x', 8):g} m at "
            f"{traj.params.get('speed', 0.4):g} m/s. Perfectly centred, the clearance is "
            f"{100 * (door.width - fp.width) / 2:.1f} cm per side.</p>" + figure_html(fig)
            + table(_METRIC_HEAD, _metrics_rows(runs)))
    return body, {k: _core_metrics(r.metrics) for k, r in runs.items()}


def _section_metrics(job: MainJob) -> tuple[str, dict]:
    rows = []
    for task in ("square", "door"):
        for ctrl, r in job.tracking[task].items():
            rows.append((task, *_metrics_rows({ctrl: r})[0]))
    cr = job.tracking.get("calibration") or {}
    for phase, lab in (("before", "nominal odometry"), ("after", "calibrated odometry")):
        for task in ("square", "door"):
            for ctrl, r in cr.get(phase, {}).get(task, {}).items():
                rows.append((f"{task}, {_true_chair(job).removeprefix('the ')}, {lab}",
                             *_metrics_rows({ctrl: r})[0]))
    loop_rows = []
    for task in ("square", "door"):
        for ctrl, r in job.tracking[task].items():
            ls = r.loop_stats or {}
            loop_rows.append((task, ctrl.upper(), *(fmt(ls.get(k)) for k in
                              ("steps", "overruns", "fallback", "step_us_median",
                               "step_us_p99"))))
    body = ("<p>Every path-following run of this report, measured on the simulated chair's "
            "true pose (never on odometry). The same numbers are in <a href=\"metrics.json\">"
            "metrics.json</a>.</p>" + table(["task"] + _METRIC_HEAD, rows, left=2)
            + "<p>Runtime loop statistics of the nominal runs:</p>"
            + table(["task", "controller", "periods", "overruns", "NN fallback",
                     "step time median [&micro;s]", "step time p99 [&micro;s]"], loop_rows,
                    left=2))
    return body, {}


_TRACKER_HEAD = ["task", "drive", "tracker", "completed", "max cross-track", "ratio",
                 "door clearance", "final error", "max |jerk| v [m/s&sup3;]",
                 "max |jerk| &omega; [rad/s&sup3;]", "solve CPU median / max [ms]",
                 "solve wall median / max [ms]", "fallbacks"]


def _section_tracker(job: MainJob) -> tuple[str, dict]:
    """Kanayama's law against the NMPC tracker on the reference tasks."""
    res = job.tracker
    if res is None or isinstance(res, str):
        return _not_run("The tracker comparison", res or "it was not run")
    rows = []

    def pair(a, b):
        return "&ndash;" if a is None else f"{a:.2f} / {b:.2f}"
    for task, by_ctrl in res["tasks"].items():
        for ctrl, by in by_ctrl.items():
            kan = by["kanayama"]["max_cross_track_m"]
            for tracker, m in by.items():
                rows.append((task, ctrl.upper(), "NMPC" if tracker == "nmpc" else "Kanayama",
                             fmt(m["completed"]), _cm(m["max_cross_track_m"]),
                             fmt(m["max_cross_track_m"] / kan, 3),
                             _cm(m["min_door_clearance_m"]), _cm(m["final_position_error_m"]),
                             fmt(m["jerk_v_mps3"], 3), fmt(m["jerk_w_radps3"], 3),
                             pair(m["solve_cpu_ms_median"], m["solve_cpu_ms_max"]),
                             pair(m["tracker_solve_ms_median"], m["tracker_solve_ms_max"]),
                             fmt(m["tracker_fallbacks"])))
    body = ("<p>The design's tracker (Kanayama's law with the design's gains) and the NMPC "
            f"tracker (<code>--tracker nmpc</code>: horizon {res['horizon']} periods, "
            f"{res['qp_iterations']} interior-point iterations per period, budget "
            f"{res['budget_ms']:g} ms; its drive-level lag fitted to the drive controllers it "
            "runs on) on the reference tasks, through the runtime loop on the nominal "
            "simulated chair in lock-step. The ratio is the max cross-track error over "
            "Kanayama's with the same drive controllers. Comfort is the largest jerk of the "
            "true speeds while the path is followed. The solve's CPU time is the solving "
            "thread's; its wall time is what this machine gave it (the lock-step run does not "
            "enforce the budget, so a slow period does not change the run).</p>"
            + table(_TRACKER_HEAD, rows, left=3))
    return body, res


#: the physics check's identification: (experiments, seconds each) of excite on physics
PHYSICS_IDENTIFICATION = (2, 60.0)


def _physics_check(design, model, out: Path | None = None, *, quick: bool = False):
    """The physics check's runs (:func:`chairpilot.simulation.physics.check.physics_check`) and the
    chair identified on physics: excite the physics chair (the first experiment estimates, the
    second validates), identify, and compare the identified DC gain with the model's."""
    from chairpilot.simulation.physics.check import physics_check

    res = {"tasks": physics_check(design, model)}
    res["identification"] = _physics_identification(model, out, quick=quick)
    return res


def _physics_identification(model, out: Path | None, *, quick: bool) -> dict:
    from chairpilot.runtime.clock import SimClock
    from chairpilot.runtime.excite import excite_config, plan_excitation, run_excitation
    from chairpilot.simulation.physics.chair import PhysicsChair, dc_gain

    from chairpilot.design.identification.identifier import ChairIdentifier, read_experiment

    n, duration = PHYSICS_IDENTIFICATION
    duration = duration / 2 if quick else duration
    d = (out if out is not None else Path(tempfile.mkdtemp())) / "physics"
    d.mkdir(parents=True, exist_ok=True)
    plan = plan_excitation(model, kind="prbs", duration=duration, repeats=n, seed=0)
    logs = []
    for r, sig in enumerate(plan.signals):
        chair = PhysicsChair.from_model(model, seed=r)
        log = d / f"excite_{r + 1:02d}.csv"
        run_excitation(chair, sig, excite_config(model), clock=SimClock(model.ts), log=log)
        logs.append(log)
    exps = [read_experiment(p) for p in logs]
    ident = ChairIdentifier(base=model, seed=0).fit(exps[:1])
    fits = ident.fit_percent(exps[1:])["all"]
    return {"duration_s": duration, "fit_v_percent": fits["v"], "fit_w_percent": fits["w"],
            "dc_gain_identified": dc_gain(ident.plant_).tolist(),
            "dc_gain_model": dc_gain(model.plant).tolist(), "logs": [str(p) for p in logs]}


_PHYSICS_HEAD = ["task", "controller", "completed (linear / physics)",
                 "max cross-track (linear / physics)", "final position error (linear / physics)",
                 "min door clearance (linear / physics)", "min speed [m/s] (linear / physics)",
                 "max slip [mm/s]", "max pitch", "min wheel load [N]", "moved when held [mm]",
                 "device fault"]
_PHYSICS_KEYS = ("completed", "max_cross_track_m", "final_position_error_m",
                 "min_door_clearance_m", "min_speed_mps")
_PHYSICS_ONLY = ("max_slip_mps", "max_pitch_deg", "min_wheel_load_n", "held_mm", "device_fault",
                 "reasons")


def _section_physics(job: MainJob) -> tuple[str, dict]:
    """The design on the physics chair (MuJoCo) against the linear simulation."""
    res = job.physics
    if res is None or isinstance(res, str):
        return _not_run("The physics check", res or "it was not run")
    ident = res.get("identification")
    res = res["tasks"]
    rows: list[tuple] = []
    summary: dict[str, Any] = {}

    def pair(a, b, f):
        return f"{f(a)} / {f(b)}"
    for task, by_ctrl in res.items():
        summary[task] = {}
        for ctrl, mm in by_ctrl.items():
            lin, phy = mm["linear"], mm["physics"]
            rows.append((task, ctrl.upper(), pair(lin.get("completed"), phy.get("completed"), fmt),
                         pair(lin.get("max_cross_track_m"), phy.get("max_cross_track_m"), _cm),
                         pair(lin.get("final_position_error_m"),
                              phy.get("final_position_error_m"), _cm),
                         pair(lin.get("min_door_clearance_m"), phy.get("min_door_clearance_m"),
                              _cm),
                         pair(lin.get("min_speed_mps"), phy.get("min_speed_mps"),
                              lambda x: fmt(x, 3)),
                         fmt(1e3 * phy["max_slip_mps"], 3), fmt(phy["max_pitch_deg"], 3) + "&deg;",
                         fmt(phy.get("min_wheel_load_n"), 4), fmt(phy["held_mm"], 3),
                         esc(phy.get("device_fault") or "none")))
            summary[task][ctrl] = {"linear": {k: lin.get(k) for k in _PHYSICS_KEYS},
                                   "physics": {k: phy.get(k) for k in
                                               (*_PHYSICS_KEYS, *_PHYSICS_ONLY)}}
    body = ("<p>The trained design driven on the physics chair (a rigid body in MuJoCo built "
            "from the model file's <code>[body]</code>, <code>[wheels]</code>, "
            "<code>[casters]</code>, <code>[motors]</code> sections, its inputs mapped to "
            "wheel-speed set-points by the plant's DC gain) and on the linear simulated chair, "
            "through the same loop: the square, the door, and a course with a 6&deg; ramp (the "
            "chair climbs it and stops on the slope) and a 1.5 cm threshold followed by a "
            "low-friction patch (friction 0.3). A negative minimum speed is the chair moving "
            "backwards (a roll-back, or the tracker backing up to the end point after an "
            "overshoot: the linear run tells which); &laquo;moved when held&raquo; is the "
            "distance the physics chair moved in the second after the run, held by its "
            "backend.</p>" + table(_PHYSICS_HEAD, rows, left=2, text_cols=(11,)))
    if ident:
        gi, gm = np.asarray(ident["dc_gain_identified"]), np.asarray(ident["dc_gain_model"])
        body += (f"<p>Identified on physics (<code>excite --backend physics</code>, PRBS, "
                 f"{ident['duration_s']:g} s to estimate, {ident['duration_s']:g} s to "
                 f"validate; <code>identify</code>, two poles per entry): fit on the validation "
                 f"log v {ident['fit_v_percent']:.1f} %, &omega; {ident['fit_w_percent']:.1f} %; "
                 f"DC gain g11 {gi[0, 0]:.3g} (model {gm[0, 0]:.3g}), g22 {gi[1, 1]:.3g} "
                 f"(model {gm[1, 1]:.3g}).</p>")
        summary["identification"] = {k: v for k, v in ident.items() if k != "logs"}
    return body, summary


def _section_montecarlo(job: MainJob, out: Path) -> tuple[str, dict]:
    from chairpilot.design.report import figures as rf

    from chairpilot.design.report.experiments import summarise

    mc = job.montecarlo
    vals = {"square max cross-track": {c: mc["square"][c]["max_cross_track_m"]
                                       for c in ("nn", "pid")},
            "door max cross-track": {c: mc["door"][c]["max_cross_track_m"] for c in ("nn", "pid")},
            "door min clearance": {c: mc["door"][c]["min_door_clearance_m"]
                                   for c in ("nn", "pid")}}
    fig = rf.montecarlo_figure(vals, out, n_plants=mc["n_plants"])
    rows, summ = [], {}
    for task in ("square", "door"):
        for ctrl in ("nn", "pid"):
            m = mc[task][ctrl]
            s: dict[str, Any] = {k: summarise(m[k]) for k in ("max_cross_track_m", "rms_cross_track_m",
                                              "final_position_error_m", "min_door_clearance_m")
                 if k in m}
            s["completed_fraction"] = float(np.mean(m["completed"]))
            s["fallback_fraction"] = float(np.mean(m["fallback"]))
            summ[f"{task}_{ctrl}"] = s
            ct = s["max_cross_track_m"]
            cl = s.get("min_door_clearance_m")
            rows.append((task, ctrl.upper(), f"{100 * s['completed_fraction']:.1f} %",
                         _cm(ct["median"]), _cm(ct["p95"]), _cm(ct["max"]),
                         _cm(cl["min"]) if cl and cl.get("min") is not None else "&ndash;",
                         _cm(cl["median"]) if cl else "&ndash;",
                         f"{100 * s['fallback_fraction']:.1f} %"))
    t = mc["time_s"]
    body = (f"<p>{mc['n_plants']} plants of the uncertainty family ({mc['n_corners']} seeded "
            f"corners of the {mc['n_family_parameters']}-parameter box and {mc['n_samples']} "
            f"seeded uniform samples; {_family_words(job.model)}), "
            "both tasks, both controllers, simulated in one batch per task and controller with "
            "the runtime's step code (<code>chairpilot.simulation.batch</code>). Batched chairs have exact "
            "odometry and no supervisor, so nothing stops them at the end of the path: a run "
            "counts as completed when, 3 s after the reference ended, the chair is within "
            "10 cm of the end point and slower than 2 cm/s (and, for the door, never touched "
            "the frame). Simulation time: "
            + ", ".join(f"{esc(k)} {v:.1f} s" for k, v in t.items()) + ".</p>"
            + figure_html(fig)
            + table(["task", "controller", "completed", "max cross-track: median", "p95", "max",
                     "min door clearance: worst", "median", "NN fallback"], rows, left=2))
    return body, {"n_plants": mc["n_plants"], "time_s": t, **summ}


def _family_words(model) -> str:
    """The model's uncertainty family in words."""
    unc = getattr(model, "uncertainty", None)
    if unc is None:
        return "the default family"
    if getattr(unc, "lower", None) is not None:
        return "between the model's explicit bounds G1 and G2"
    return (f"every gain &plusmn;{100 * unc.gain:g} %, every time constant "
            f"&plusmn;{100 * unc.time_constant:g} %")


def _section_provenance(job: MainJob) -> str:
    rows = provenance_rows(job)
    timing = [(esc(k), f"{v:.1f}") for k, v in job.timing.items()]
    files = ["design.json", "calibration.json", "runs.csv", "metrics.json",
             "identify/identified.toml"]
    return (table(["item", "value"], [(esc(k), f"<code>{esc(v)}</code>") for k, v in rows],
                  left=2)
            + "<p>Artefacts of this run: "
            + ", ".join(f'<a href="{f}">{f}</a>' for f in files) + ".</p>"
            + table(["stage", "wall-clock [s]"], timing))


def _section_summary(summary: dict, job: MainJob) -> str:
    sq, door, mc = summary["square"], summary["door"], summary["montecarlo"]
    au = summary["audit"]["counts"]
    cal = summary["calibration"]
    audit = (f"{au['agrees']} agree / {au['rounding']} rounding / {au['inconsistent']} "
             "inconsistent" if summary["audit"]["applies"] else "not applicable (another chair)")
    true_wb = (f" (true {cal['true']['wheelbase']:.4f} m)" if "true" in cal
               else " (from the measured runs)")
    k = [
        _kpi("audit", audit),
        _kpi("square max cross-track NN / PID", f"{_cm(sq['nn']['max_cross_track_m'])} / "
                                                f"{_cm(sq['pid']['max_cross_track_m'])}"),
        _kpi("door min clearance NN / PID", f"{_cm(door['nn'].get('min_door_clearance_m'))} / "
                                            f"{_cm(door['pid'].get('min_door_clearance_m'))}"),
        _kpi("calibrated wheelbase", f"{cal['fitted']['wheelbase']:.4f} m{true_wb}"),
    ]
    if "tasks" in cal:
        b, a = cal["tasks"]["before"]["square"]["nn"], cal["tasks"]["after"]["square"]["nn"]
        k.append(_kpi(f"square final position error on {_true_chair(job)}, NN: nominal / "
                      "calibrated odometry", f"{_cm(b['final_position_error_m'])} / "
                                             f"{_cm(a['final_position_error_m'])}"))
    ident, drv = summary.get("identification"), summary.get("driving")
    if ident and "validation_fit_percent" in ident:
        fit = ident["validation_fit_percent"]
        k.append(_kpi("identified model: validation fit v / \u03c9",  # _kpi escapes labels
                      f"{fit['v']:.1f} % / {fit['w']:.1f} %"))
    if drv and "rms_mm" in drv:
        k.append(_kpi(f"calibration from driving ({drv['data']}): held-out end error nominal / "
                      "calibrated", f"{drv['rms_mm']['nominal']:.2f} mm / "
                                    f"{drv['rms_mm']['calibrated']:.2f} mm"))
    k += [
        _kpi(f"Monte Carlo ({mc['n_plants']} plants) door completed NN / PID",
             f"{100 * mc['door_nn']['completed_fraction']:.1f} % / "
             f"{100 * mc['door_pid']['completed_fraction']:.1f} %"),
    ]
    origin = ("the paper's nominal model" if job.paper_audit else
              f"the model <code>{esc(job.model_name)}</code> (not the paper's chair: no paper "
              "audit)")
    calibrated = ("on a simulated chair" if _required(job.calibration, "calibration").simulated else
                  f"from the runs measured on the chair (<code>{esc(job.runs_source)}</code>)")
    return (f"<p>Design regenerated from {origin}, odometry calibrated {calibrated}, "
            "controllers trained and evaluated; every number below was computed by this "
            "run.</p><p>" + "".join(k) + "</p>")


def assemble(job: MainJob) -> tuple[ReportPage, dict]:
    """The page and the metrics summary of a finished main job (writes the figures)."""
    out = job.out_dir
    summary: dict = {"schema": "chairpilot.report-metrics", "schema_version": 1,
                     "seed": job.seed, "quick": job.quick,
                     "design_sha256": _required(job.design, "training").sha256,
                     "model_sha256": _required(job.model, "design").sha256}
    bodies = {}
    bodies["model"], summary["design"] = _section_model(job, out)
    bodies["identification"], summary["identification"] = _section_identification(job, out)
    bodies["audit"], summary["audit"] = _section_audit(job)
    bodies["calibration"], summary["calibration"] = _section_calibration(job, out)
    bodies["driving"], summary["driving"] = _section_driving(job, out)
    bodies["drive"], summary["drive"] = _section_drive(job, out)
    bodies["square"], summary["square"] = _section_square(job, out)
    bodies["door"], summary["door"] = _section_door(job, out)
    bodies["metrics"], _ = _section_metrics(job)
    bodies["tracker"], summary["tracker"] = _section_tracker(job)
    bodies["physics"], summary["physics"] = _section_physics(job)
    bodies["montecarlo"], summary["montecarlo"] = _section_montecarlo(job, out)
    bodies["provenance"] = _section_provenance(job)
    bodies["summary"] = _section_summary(summary, job)
    sections = tuple(Section(a, h, bodies[a]) for a, h in SECTIONS)
    what = ("regenerated by chairpilot" if job.paper_audit else
            f"applied by chairpilot to <code>{esc(job.model_name)}</code>")
    sub = (f"Optimal path-following control of a smart powered wheelchair (Nguyen, Nguyen &amp; "
           f"Su, IEEE EMBS 2008), {what} &middot; seed {job.seed}"
           + (" &middot; quick" if job.quick else ""))
    page = ReportPage("chairpilot design report", sub, sections,
                      footer="Generated by <code>chairpilot report</code>. Figures: matplotlib "
                             "(Agg); data beside each figure.")
    return page, to_jsonable(summary)
