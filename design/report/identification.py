"""The identification report (``chairpilot identify --report DIR``): figures and one HTML page.

* ``outputs.png`` -- measured against simulated v and w on each validation log (the joint model
  from rest, period-mean outputs), with the fit per output;
* ``bode_magnitude.png``, ``bode_phase.png`` -- the four identified entries over 0.01-100 rad/s
  with the identified family's band (the envelope over its corners and seeded samples), the
  per-experiment fits and the base model; the excited band 0.1-10 rad/s is marked;
* ``index.html`` -- the fit table (gains and denominators with standard deviations, time
  constants), the fits per log and output, the family, the starts, the data's provenance.

matplotlib with the Agg backend; every figure's data is written beside it (JSON), every file
atomically (:func:`chairpilot.design.report.figures.save_figure`, :mod:`chairpilot.runtime.atomicfile`).

The design report's identification section (``chairpilot report``) is the same page in one
section: :func:`identification_study` generates the experiments on a simulated chair -- the
report's chair with its load varying between experiments (:data:`STUDY_LOAD`), encoder
quantisation and measurement noise (:data:`STUDY_NOISE`), the signals ``chairpilot excite``
plans -- runs the identification on them, checks the result against the experiments' true
chairs, and :func:`study_section` draws the figures (``fig_identify_*``) and writes the HTML.
"""

from __future__ import annotations

import dataclasses

import html
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from chairpilot.runtime.atomicfile import write_text_atomic
from chairpilot.runtime.model import ENTRY_NAMES, ChairModel, Plant, Uncertainty, nominal_plant
from chairpilot.simulation.family import PlantFamily, family_plants

from chairpilot.design.identification.identifier import ChairIdentifier, Experiment
from chairpilot.design.report.html import ReportPage, Section, render_html
from chairpilot.design.report.figures import FigureFile, report_pyplot, save_figure

__all__ = ["FREQUENCIES", "STUDY_FULL", "STUDY_QUICK", "STUDY_LOAD", "STUDY_NOISE",
           "IdentificationStudy", "family_envelope", "identification_study", "response_errors",
           "study_section", "write_report"]

#: the frequency grid of the Bode plots [rad/s]
FREQUENCIES = np.geomspace(0.01, 100.0, 300)
_BAND = (0.1, 10.0)
#: the report's experiments: (estimation experiments, seconds each); one more validates
STUDY_FULL = (4, 30.0)
STUDY_QUICK = (2, 20.0)
#: relative variation of the simulated chair's gains and time constants between experiments
STUDY_LOAD = 0.05
#: relative noise of each wheel's measured increment per period
STUDY_NOISE = 0.01


def family_envelope(plant: Plant, ident: ChairIdentifier, w: np.ndarray, *,
                    n_corners: int = 64, n_samples: int = 64, seed: int = 0
                    ) -> dict[str, tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]]:
    """Per entry: (lowest, highest magnitude, lowest, highest phase [deg]) over the identified
    family (seeded corners and samples, the nominal included) at the frequencies ``w``."""
    if ident.uncertainty_ is None:
        plants = [plant]
    else:
        fam = PlantFamily(plant, ident.uncertainty_)
        plants = family_plants(fam, n_corners=n_corners, n_samples=n_samples, seed=seed,
                               include_nominal=True)
    out = {}
    for name in ENTRY_NAMES:
        h = np.array([getattr(p, name)(1j * w) for p in plants])
        mag, ph = np.abs(h), np.degrees(np.unwrap(np.angle(h), axis=1))
        out[name] = (mag.min(axis=0), mag.max(axis=0), ph.min(axis=0), ph.max(axis=0))
    return out


def _outputs_figure(ident: ChairIdentifier, logs: Sequence[Experiment], fits: dict,
                    out_dir: Path, *, fig_name: str = "outputs") -> FigureFile:
    plt = report_pyplot()
    shown = list(logs)[:4]
    fig, axes = plt.subplots(len(shown), 2, figsize=(10, 2.3 * len(shown)), squeeze=False)
    data: dict = {}
    for r, e in enumerate(shown):
        yhat = ident.predict(e)
        t = e.t - e.t[0]
        f = fits["logs"].get(e.source, {})
        for i, (name, unit) in enumerate((("v", "m/s"), ("w", "rad/s"))):
            ax = axes[r, i]
            ax.plot(t, e.y[:, i], color="0.55", lw=0.8, label="measured")
            ax.plot(t, yhat[:, i], color="#1f6fb4", lw=0.9, label="model")
            ax.set_title(f"{Path(e.source).name}: {name}, fit {f.get(name, float('nan')):.1f} %",
                         fontsize=9)
            ax.set_ylabel(f"{name} [{unit}]")
            if r == len(shown) - 1:
                ax.set_xlabel("t [s]")
        data[Path(e.source).name] = {"t": t, "measured": e.y, "model": yhat}
    axes[0, 0].legend(loc="upper right")
    fig.tight_layout()
    return save_figure(fig, out_dir, fig_name, data=data,
                       caption="Measured (grey) and simulated (blue) period-mean speeds on the "
                       "validation logs: the identified model from rest, the logged inputs.")


def _bode_figure(ident: ChairIdentifier, out_dir: Path, *, phase: bool,
                 prefix: str = "") -> FigureFile:
    plt = report_pyplot()
    w = FREQUENCIES
    env = family_envelope(ident.plant_, ident, w)
    fig, axes = plt.subplots(2, 2, figsize=(10, 6.5), sharex=True)
    data: dict = {"w": w}
    for ax, name in zip(axes.ravel(), ENTRY_NAMES):
        lo_m, hi_m, lo_p, hi_p = env[name]
        g = getattr(ident.plant_, name)(1j * w)
        val = np.degrees(np.unwrap(np.angle(g))) if phase else np.abs(g)
        lo, hi = (lo_p, hi_p) if phase else (lo_m, hi_m)
        ax.fill_between(w, lo, hi, color="#1f6fb4", alpha=0.18, lw=0, label="family")
        for k, pe in enumerate(ident.per_experiment_):
            h = pe[name].tf(1j * w)
            ax.plot(w, np.degrees(np.unwrap(np.angle(h))) if phase else np.abs(h),
                    color="0.4", lw=0.6, ls=":", label="per experiment" if k == 0 else None)
        base = getattr(ident.base.plant, name) if ident.base.plant is not None else None
        if base is not None:
            hb = base(1j * w)
            ax.plot(w, np.degrees(np.unwrap(np.angle(hb))) if phase else np.abs(hb),
                    color="#d9541e", lw=0.9, ls="--", label="base model")
        ax.plot(w, val, color="#1f6fb4", lw=1.3, label="identified")
        for edge in _BAND:
            ax.axvline(edge, color="0.6", lw=0.6)
        ax.set_xscale("log")
        if not phase:
            ax.set_yscale("log")
        ax.set_title(name, fontsize=9)
        ax.set_ylabel("phase [deg]" if phase else "|g(jw)|")
        data[name] = {"identified": val, "family_low": lo, "family_high": hi}
    for ax in axes[1]:
        ax.set_xlabel("w [rad/s]")
    axes[0, 0].legend(loc="lower left")
    fig.tight_layout()
    kind = "phase" if phase else "magnitude"
    return save_figure(fig, out_dir, f"{prefix}bode_{kind}", data=data,
                       caption=f"Bode {kind} of the identified entries (blue) with the "
                       "identified family's band, the per-experiment fits (dotted) and the "
                       "base model (dashed); the excited band 0.1-10 rad/s between the lines.")


def _table(headers: Sequence[str], rows: Sequence[Sequence[object]]) -> str:
    head = "".join(f"<th>{html.escape(str(h))}</th>" for h in headers)
    body = "".join("<tr>" + "".join(f"<td>{html.escape(str(c))}</td>" for c in row) + "</tr>"
                   for row in rows)
    return f"<table><thead><tr>{head}</tr></thead><tbody>{body}</tbody></table>"


def _fit_rows(ident: ChairIdentifier) -> list[list[str]]:
    rows = []
    for name, e in ident.entries_.items():
        den = ", ".join(f"{x:.5g} ± {s:.2g}" for x, s in zip(e.den[:0:-1], e.den_std[:0:-1]))
        rows.append([name, f"{e.gain:.6g} ± {e.gain_std:.2g}", f"[{den}, 1]",
                     ", ".join(f"{t:.4g}" for t in e.time_constants)
                     + (" (held at the fastest bound)" if e.at_bound else "")])
    return rows


def _figure_html(f: FigureFile) -> str:
    return (f'<figure><img src="{html.escape(f.png)}" alt="{html.escape(f.name)}">'
            f'<figcaption>{html.escape(f.caption)} Data: <a href="{html.escape(f.data)}">'
            f"{html.escape(f.data)}</a>.</figcaption></figure>")


def write_report(out_dir: str | Path, ident: ChairIdentifier, logs: Sequence[Experiment], *,
                 fits: dict, model_file: str) -> Path:
    """Write the figures and ``index.html`` into ``out_dir`` (created); returns the page."""
    d = Path(out_dir)
    d.mkdir(parents=True, exist_ok=True)
    figs = [_outputs_figure(ident, logs, fits, d), _bode_figure(ident, d, phase=False),
            _bode_figure(ident, d, phase=True)]
    kind = fits.get("kind", "validation")
    fit_rows = [[Path(src).name, f"{f['v']:.2f}", f"{f['w']:.2f}"]
                for src, f in fits["logs"].items()]
    fit_rows.append([f"all {kind} logs", f"{fits['all']['v']:.2f}", f"{fits['all']['w']:.2f}"])
    s = ident.spread_
    family = ("<p>One experiment: no family identified (the model file takes the default "
              "family).</p>" if s is None else
              _table(["", "gain", "time constants"],
                     [["written (± relative)", f"{s.gain:.4g}", f"{s.time_constant:.4g}"],
                      ["spread of the per-experiment fits", f"{s.gain_seen:.4g}",
                       f"{s.time_constant_seen:.4g}"],
                      ["set by", s.worst.get("gain", "-"), s.worst.get("time_constant", "-")]])
              + (f"<p>Left out (gain not significantly non-zero): {', '.join(s.excluded)}.</p>"
                 if s.excluded else ""))
    data_rows = [[Path(e.source).name, f"{e.duration:.1f}", f"{1e3 * e.ts:g}", e.sha256[:16]]
                 for e in ident.experiments_]
    starts = ", ".join(f"{k}: {a} of {n}" for k, (a, n) in ident.starts_.items())
    sections = (
        Section("fit", "Identified model",
                _table(["entry", "K", "den (a_n … a_1, 1)", "time constants [s]"],
                       _fit_rows(ident))
                + f"<p>{ident.order} poles, no finite zeros per entry; output-error least "
                "squares on the exact ZOH period-mean simulation, all logs jointly. Starts "
                f"that reached the best fit: {html.escape(starts)}. Model file: "
                f"{html.escape(model_file)}.</p>"),
        Section("outputs", f"Fit on the {kind} logs",
                _table(["log", "v fit [%]", "w fit [%]"], fit_rows) + _figure_html(figs[0])),
        Section("bode", "Frequency responses and the family",
                family + _figure_html(figs[1]) + _figure_html(figs[2])),
        Section("data", "Data", _table(["estimation log", "length [s]", "period [ms]",
                                        "sha256"], data_rows)),
    )
    page = ReportPage(title="chairpilot: the identified chair model",
                      subtitle=html.escape(f"{len(ident.experiments_)} estimation logs, "
                                           f"{len(logs)} {kind} logs"),
                      sections=sections,
                      footer="Fit = 100 (1 - |y - yhat| / |y - mean y|) per output.")
    index = d / "index.html"
    write_text_atomic(index, render_html(page))
    return index


# --------------------------------------------------------------------------- the report's study

@dataclass(frozen=True)
class IdentificationStudy:
    """The identification experiments of the design report and their result.

    Attributes
    ----------
    chair : the model file the simulated chair comes from
    ident : the fitted identifier (estimation logs)
    validation : the validation experiments (another load, another signal)
    fits : fit per output on the validation logs [%] (:meth:`ChairIdentifier.fit_percent`)
    true_plants : each estimation experiment's true chair
    validation_plants : each validation experiment's true chair
    duration : length of each experiment [s]
    model_file : the identified model file written (accepted by ``chairpilot design``)
    logs : the excite logs written (estimation, then validation)
    time_s : wall-clock time of the experiments and of the identification [s]
    """

    chair: str
    ident: ChairIdentifier
    validation: tuple[Experiment, ...]
    fits: dict
    true_plants: tuple[Plant, ...]
    validation_plants: tuple[Plant, ...]
    duration: float
    model_file: Path
    logs: tuple[Path, ...]
    time_s: dict

    @property
    def covers(self) -> list[bool]:
        """Per experiment's chair (estimation and validation): inside the identified family."""
        from chairpilot.design.identification.identifier import family_covers

        unc = self.ident.uncertainty_
        if unc is None:
            return []
        return [family_covers(self.ident.plant_, unc, p)
                for p in self.true_plants + self.validation_plants]


def identification_study(model: ChairModel, out_dir: str | Path, *, seed: int = 0,
                         quick: bool = False) -> IdentificationStudy:
    """Excite a simulated chair and identify its model (the report's identification section).

    The chair is ``model``'s plant and geometry; each experiment's chair is a member of the
    family +-:data:`STUDY_LOAD` around it (drawn with ``seed``: load and floor vary between
    experiments), with encoder quantisation and :data:`STUDY_NOISE` noise on each wheel's
    increment. The signals are those ``chairpilot excite`` plans (PRBS, seeded) and run through
    the same runner (:func:`chairpilot.runtime.excite.run_excitation`); :data:`STUDY_FULL` or
    :data:`STUDY_QUICK` estimation experiments and one validation experiment. Writes the logs
    (``identify/excite_NN.csv``) and the identified model file (``identify/identified.toml``)
    under ``out_dir``.
    """
    from chairpilot.runtime.clock import SimClock
    from chairpilot.runtime.excite import excite_config, plan_excitation, run_excitation
    from chairpilot.simulation.sim_chair import SimChair

    from chairpilot.design.identification.identifier import IdentificationError, read_experiment

    n_est, duration = STUDY_QUICK if quick else STUDY_FULL
    d = Path(out_dir) / "identify"
    d.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    fam = PlantFamily(nominal_plant(model), Uncertainty(STUDY_LOAD, STUDY_LOAD))
    plants = [fam.plant_at(x) for x in fam.sample_parameters(n_est + 1, seed=seed)]
    plan = plan_excitation(model, kind="prbs", duration=duration, repeats=n_est + 1, seed=seed)
    cfg = excite_config(model)
    logs = []
    for r, (plant, sig) in enumerate(zip(plants, plan.signals)):
        chair = SimChair(plant=plant, geometry=model.geometry, ts=model.ts, limits=model.limits,
                         seed=seed + r, slip=STUDY_NOISE)
        log = d / f"excite_{r + 1:02d}.csv"
        res = run_excitation(chair, sig, cfg, clock=SimClock(model.ts), log=log)
        if not res.completed:
            raise IdentificationError(f"{log}: the report's excitation ended early "
                                      f"({res.reason})")
        logs.append(log)
    t1 = time.perf_counter()
    # named relative to the report (it is built in a staging directory, then moved)
    exps = [dataclasses.replace(read_experiment(p), source=f"identify/{p.name}") for p in logs]
    ident = ChairIdentifier(base=model, seed=seed).fit(exps[:n_est])
    fits = ident.fit_percent(exps[n_est:])
    fits["kind"] = "validation"
    model_file = d / "identified.toml"
    write_text_atomic(model_file, ident.model_text(validation=fits, out=str(model_file)))
    t2 = time.perf_counter()
    return IdentificationStudy(chair=str(model.source), ident=ident,
                               validation=tuple(exps[n_est:]), fits=fits,
                               true_plants=tuple(plants[:n_est]),
                               validation_plants=tuple(plants[n_est:]), duration=duration,
                               model_file=model_file, logs=tuple(logs),
                               time_s={"experiments": round(t1 - t0, 3),
                                       "identify": round(t2 - t1, 3)})


def response_errors(plant: Plant, truths: Sequence[Plant], w: np.ndarray | None = None
                    ) -> dict[str, float]:
    """Largest error of each entry of ``plant`` over 0.1-10 rad/s against the mean response of
    ``truths``: relative for g11, g22; for g12, g21 relative to the diagonal entry of the same
    output (the cross-couplings are small: their own relative error means little)."""
    w = np.geomspace(*_BAND, 200) if w is None else w
    out = {}
    for name in ENTRY_NAMES:
        h0 = np.mean([getattr(q, name)(1j * w) for q in truths], axis=0)
        diag = "g11" if name[1] == "1" else "g22"
        scale = np.abs(np.mean([getattr(q, diag)(1j * w) for q in truths], axis=0))
        err = np.abs(getattr(plant, name)(1j * w) - h0)
        out[name] = float(np.max(err / (np.abs(h0) if name in ("g11", "g22") else scale)))
    return out


def study_section(study: IdentificationStudy, out_dir: str | Path) -> tuple[str, dict]:
    """The identification section of the design report: HTML body and its summary.

    Figures ``fig_identify_outputs`` (measured against simulated outputs on the validation
    log), ``fig_identify_bode_magnitude`` and ``fig_identify_bode_phase`` (the identified
    entries with the family band), and the tables: the fit, the fit per output, the family,
    the errors against the experiments' true chairs.
    """
    from chairpilot.design.report.html import esc, figure_html, fmt, table

    d = Path(out_dir)
    ident = study.ident
    figs = [_outputs_figure(ident, study.validation, study.fits, d,
                            fig_name="fig_identify_outputs"),
            _bode_figure(ident, d, phase=False, prefix="fig_identify_"),
            _bode_figure(ident, d, phase=True, prefix="fig_identify_")]
    fit_rows = [[esc(r[0]), esc(r[1]), esc(r[2]), esc(r[3])] for r in _fit_rows(ident)]
    val_rows = [(esc(Path(src).name), fmt(f["v"], 4), fmt(f["w"], 4))
                for src, f in study.fits["logs"].items()]
    errs = response_errors(ident.plant_, study.true_plants)
    err_rows = [(name, f"{100 * errs[name]:.2f} %",
                 "relative" if name in ("g11", "g22") else "relative to the diagonal entry")
                for name in ENTRY_NAMES]
    covers = study.covers
    s = ident.spread_
    if s is None:
        fam_html = "<p>One estimation experiment: no family identified.</p>"
    else:
        fam_html = table(["family", "gain (&plusmn; relative)", "time constants (&plusmn; "
                          "relative)"],
                         [("written to the model file", fmt(s.gain, 4), fmt(s.time_constant, 4)),
                          ("spread of the per-experiment fits", fmt(s.gain_seen, 4),
                           fmt(s.time_constant_seen, 4))])
    n_est = len(ident.experiments_)
    starts = ", ".join(f"{k}: {a} of {n}" for k, (a, n) in ident.starts_.items())
    body = (
        f"<p>Where a model file comes from (<code>chairpilot excite</code> + <code>chairpilot "
        f"identify</code>): {n_est} estimation experiments and {len(study.validation)} "
        f"validation experiment of {study.duration:g} s each on a simulated chair, this "
        f"report's model (<code>{esc(Path(study.chair).name)}</code>) whose gains and time "
        "constants vary by "
        f"&plusmn;{100 * STUDY_LOAD:g} % between experiments (load, floor), with encoder "
        f"quantisation and {100 * STUDY_NOISE:g} % noise on each wheel's increment; PRBS on "
        "both inputs as <code>chairpilot excite</code> plans it. The fit: "
        f"{ident.order} poles and no finite zeros per entry, output-error least squares on "
        f"the exact ZOH period-mean simulation, all logs jointly (starts that reached the best "
        f"fit: {esc(starts)}). The identified model file: "
        f'<a href="identify/identified.toml">identify/identified.toml</a>.</p>'
        + table(["entry", "K", "den (a<sub>n</sub> &hellip; a<sub>1</sub>, 1)",
                 "time constants [s]"], fit_rows, left=1, text_cols=(2, 3))
        + "<p>Fit per output on the validation log, 100 (1 &minus; |y &minus; &#375;| / "
          "|y &minus; mean y|) [%]:</p>"
        + table(["validation log", "v fit [%]", "&omega; fit [%]"], val_rows)
        + figure_html(figs[0])
        + fam_html
        + (f"<p>The family holds {sum(covers)} of {len(covers)} experiments' chairs "
           "(estimation and validation).</p>" if covers else "")
        + figure_html(figs[1]) + figure_html(figs[2])
        + "<p>Largest error of the identified frequency response over 0.1&ndash;10 rad/s "
          "against the mean of the estimation experiments' true chairs:</p>"
        + table(["entry", "largest error", "measured"], err_rows, text_cols=(2,)))
    summary = {"chair": study.chair, "n_estimation": n_est,
               "n_validation": len(study.validation), "duration_s": study.duration,
               "load_variation": STUDY_LOAD, "noise": STUDY_NOISE,
               "validation_fit_percent": study.fits["all"],
               "response_error": errs,
               "family": None if s is None else {"gain": s.gain,
                                                 "time_constant": s.time_constant},
               "family_covers": covers,
               "entries": {name: {"gain": e.gain, "gain_std": e.gain_std,
                                  "time_constants_s": list(e.time_constants)}
                           for name, e in ident.entries_.items()},
               "time_s": study.time_s}
    return body, summary
