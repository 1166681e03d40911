"""The figures of the design report (matplotlib, Agg backend only).

Each function draws one figure from plain data (numpy arrays and dicts computed by this run),
writes it as a PNG at modest resolution and writes the data behind it beside it (CSV when the
columns have equal length, JSON otherwise). Each returns a :class:`FigureFile` that the HTML
page references by relative file name. Nothing here computes a result: the numbers come in.

Example
-------
>>> f = coupling_figure(freq, {"G0": c0, "P0": c1, "P_D": c2}, out_dir)   # doctest: +SKIP
>>> f.png                                                                # doctest: +SKIP
'coupling.png'
"""

from __future__ import annotations

import csv
import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from chairpilot.runtime.atomicfile import AtomicFile, write_text_atomic
from chairpilot.runtime.metrics import footprint_corners
from chairpilot.runtime.trajectory import Door, Footprint

__all__ = [
    "FigureFile",
    "save_figure",
    "tight_bbox",
    "write_data",
    "coupling_figure",
    "step_figure",
    "drive_response_figure",
    "training_figure",
    "envelope_figure",
    "calibration_figure",
    "driving_residuals_figure",
    "square_figure",
    "door_figure",
    "montecarlo_figure",
]

DPI = 90
STYLES = {"G0": "-", "P0": "--", "P_D": ":", "G0 K": "--", "P_D model": ":"}
COLOURS = {"reference": "0.35", "nn": "#1f6fb4", "pid": "#d9541e", "before": "#b8860b",
           "after": "#2e8b57", "G0": "#7a3db8", "P0": "#d9541e", "P_D": "#1f6fb4"}


@dataclass(frozen=True)
class FigureFile:
    """A figure written to disk: ``png`` and ``data`` are file names relative to the report."""

    name: str
    png: str
    data: str
    caption: str


def report_pyplot():
    """matplotlib's pyplot on the file-only back-end, with the report's style and resolution
    (every report figure is drawn after this, so a figure does not depend on which ran first)."""
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    plt.rcParams.update({"font.size": 9, "axes.grid": True, "grid.alpha": 0.3,
                         "figure.dpi": DPI, "savefig.dpi": DPI, "legend.fontsize": 8})
    return plt


def _jsonable(x):
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, np.ndarray):
        return _jsonable(x.tolist())
    if isinstance(x, (np.floating, float)):
        return float(f"{float(x):.7g}") if math.isfinite(x) else None
    if isinstance(x, (np.integer,)):
        return int(x)
    if isinstance(x, (np.bool_,)):
        return bool(x)
    return x


def write_data(out_dir: Path, name: str, data: dict) -> str:
    """Write ``data`` beside the figure; CSV for equal-length 1-D columns, else JSON.

    Returns the file name (relative to ``out_dir``).
    """
    cols = {k: np.asarray(v) for k, v in data.items()
            if isinstance(v, (list, tuple, np.ndarray))}
    lengths = {c.shape[0] for c in cols.values() if c.ndim == 1}
    if cols and len(cols) == len(data) and all(c.ndim == 1 for c in cols.values()) \
            and len(lengths) == 1:
        fname = f"{name}.csv"
        with AtomicFile(out_dir / fname, newline="") as f:
            w = csv.writer(f.file)
            w.writerow(list(cols))
            for row in zip(*cols.values()):
                w.writerow([f"{float(v):.7g}" if np.isreal(v) else str(v) for v in row])
        return fname
    fname = f"{name}.json"
    write_text_atomic(out_dir / fname, json.dumps(_jsonable(data), separators=(",", ":")))
    return fname


def tight_bbox(fig, dpi: float):
    """The area ``savefig(bbox_inches="tight", dpi=dpi)`` crops ``fig`` to (a Bbox in inches,
    padded by ``savefig.pad_inches``); None when it cannot be known before a draw.

    savefig draws a figure that has a layout engine once before it crops it, as that draw may
    move its artists. A figure laid out once by ``tight_layout()`` keeps a placeholder engine,
    which does nothing when drawn: it is removed here, and saving with this box then skips that
    draw and writes the same image as ``bbox_inches="tight"``. None for an engine that acts
    when drawn (e.g. constrained layout), when the rcParams would set one, or for a canvas
    without a renderer of its own: save with ``bbox_inches="tight"`` then."""
    import matplotlib
    from matplotlib.layout_engine import PlaceHolderLayoutEngine

    rc = matplotlib.rcParams
    engine = fig.get_layout_engine()
    get_renderer = getattr(fig.canvas, "get_renderer", None)
    if get_renderer is None or (engine is not None and (
            not isinstance(engine, PlaceHolderLayoutEngine)
            or rc["figure.autolayout"] or rc["figure.constrained_layout.use"])):
        return None
    fig.set_layout_engine(None)
    pad = rc["savefig.pad_inches"]
    original = fig.dpi
    if original != dpi:  # as savefig: the text's extents at the saved resolution
        fig.dpi = dpi
    try:
        return fig.get_tightbbox(get_renderer()).padded(pad, pad)
    finally:
        if original != dpi:
            fig.dpi = original


def save_figure(fig, out_dir: Path, name: str, *, data: dict, caption: str) -> FigureFile:
    """Write ``fig`` as ``name.png`` (atomically), cropped to its tight bounding box
    (:func:`tight_bbox`), and its data; close the figure."""
    plt = report_pyplot()
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    png = f"{name}.png"
    try:
        with AtomicFile(out_dir / png, binary=True) as f:
            fig.savefig(f.file, dpi=DPI, bbox_inches=tight_bbox(fig, DPI) or "tight",
                        format="png")
    finally:
        plt.close(fig)
    return FigureFile(name, png, write_data(out_dir, name, data), caption)


# --------------------------------------------------------------------------- model / decoupling

def coupling_figure(freq: np.ndarray, curves: dict[str, np.ndarray], out_dir: Path, *,
                    name: str = "fig_coupling", floor: float = 1e-8) -> FigureFile:
    """Coupling index vs frequency for several 2x2 systems (log-log).

    ``curves[label]`` is an array (n_freq, 2): the relative coupling of output v
    (|P12|/|P11|) and of output omega (|P21|/|P22|) at ``freq`` [rad/s].
    """
    plt = report_pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(8.4, 3.2), sharey=True)
    data = {"freq_rad_s": freq}
    for label, c in curves.items():
        c = np.maximum(np.asarray(c, dtype=float), floor)
        for k, ax in enumerate(axes):
            ax.loglog(freq, c[:, k], STYLES.get(label, "-"), label=label,
                      color=COLOURS.get(label), lw=1.6)
        data[f"{label}_v"] = c[:, 0]
        data[f"{label}_w"] = c[:, 1]
    axes[0].set_title("output v: |P12| / |P11|")
    axes[1].set_title("output \u03c9: |P21| / |P22|")
    for ax in axes:
        ax.set_xlabel("frequency [rad/s]")
    axes[0].set_ylabel("relative coupling [-]")
    axes[0].legend()
    fig.tight_layout()
    return save_figure(fig, out_dir, name, data=data, caption=(
        "Interaction vs frequency: the off-diagonal gain of each output relative to its "
        "diagonal gain, for the nominal chair G0, the triangularised P0 = G0 D and the "
        f"decoupled P_D = G0 D V (values below {floor:g} drawn at the floor)."))


def step_figure(t: np.ndarray, responses: dict[str, np.ndarray], out_dir: Path, *,
                name: str = "fig_steps", caption: str | None = None) -> FigureFile:
    """Unit-step responses of 2x2 systems: ``responses[label]`` (n, 2 inputs, 2 outputs)."""
    plt = report_pyplot()
    fig, axes = plt.subplots(2, 2, figsize=(8.4, 5.0), sharex=True)
    data = {"t_s": t}
    outs, ins = ("v [m/s]", "\u03c9 [rad/s]"), ("step on input 1", "step on input 2")
    styles = ["-", "--", ":", "-."]
    for n, (label, y) in enumerate(responses.items()):
        y = np.asarray(y, dtype=float)
        for j in range(2):
            for i in range(2):
                ax = axes[i, j]
                ax.plot(t, y[:, j, i], styles[n % 4], label=label, color=COLOURS.get(label))
                data[f"{label}_in{j + 1}_out{i + 1}"] = y[:, j, i]
    for j in range(2):
        axes[0, j].set_title(ins[j])
        axes[1, j].set_xlabel("t [s]")
    for i in range(2):
        axes[i, 0].set_ylabel(outs[i])
    axes[0, 0].legend()
    fig.tight_layout()
    return save_figure(fig, out_dir, name, data=data, caption=caption or (
        "Unit-step responses of the nominal chair G0 (inputs applied directly) and of G0 behind "
        "the exported discrete compensator K = D V (inputs u_v, u_\u03c9)."))


# --------------------------------------------------------------------------- drive level

def drive_response_figure(t: np.ndarray, ref: np.ndarray, runs: dict[str, np.ndarray],
                          out_dir: Path, *, name: str = "fig_drive_steps") -> FigureFile:
    """Closed velocity loops: targets ``ref`` (n, 2) and responses ``runs[label]`` (n, 2)."""
    plt = report_pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(8.4, 3.2), sharex=True)
    data = {"t_s": t, "target_v": ref[:, 0], "target_w": ref[:, 1]}
    for k, (ax, unit) in enumerate(zip(axes, ("v [m/s]", "\u03c9 [rad/s]"))):
        ax.step(t, ref[:, k], where="post", color=COLOURS["reference"], lw=1, label="target")
        for label, y in runs.items():
            ax.plot(t, y[:, k], color=COLOURS.get(label), label=label.upper())
            data[f"{label}_{'vw'[k]}"] = y[:, k]
        ax.set_xlabel("t [s]")
        ax.set_ylabel(unit)
    axes[0].legend()
    fig.tight_layout()
    return save_figure(fig, out_dir, name, data=data, caption=(
        "Drive level on the nominal chair: neural controllers vs the PID baseline following "
        "velocity targets (through the compensator K and the chair's limits)."))


def training_figure(history: list[dict], out_dir: Path, *, name: str = "fig_training",
                    tol: float | None = None) -> FigureFile | None:
    """Training convergence from the training provenance ``history``.

    Two record formats are drawn: per-epoch records (``iae_v``, ``iae_w``, ``weight_change``)
    and per-loop optimisation records (``loop``, ``objective_trace``). Returns None when the
    history has neither (nothing to draw).
    """
    plt = report_pyplot()
    traces = [h for h in history if isinstance(h.get("objective_trace"), list)]
    epochs = [h for h in history if "iae_v" in h or "weight_change" in h]
    if traces:
        fig, ax = plt.subplots(1, 1, figsize=(5.6, 2.8))
        data = {}
        for i, h in enumerate(traces):
            y = np.asarray(h["objective_trace"], float)
            lab = f"loop {h.get('loop', i)}" + (f", attempt {h['attempt']}" if "attempt" in h
                                                 else "")
            ax.semilogy(np.arange(len(y)), y, "o-", ms=2.5, label=lab,
                        color=COLOURS["nn"] if h.get("loop") == "v" else COLOURS["pid"])
            data[lab.replace(" ", "_").replace(",", "")] = y
        ax.set_xlabel("iteration")
        ax.set_ylabel("training objective")
        ax.legend()
        fig.tight_layout()
        return save_figure(fig, out_dir, name, data=data, caption=(
            "Training of NNC_v and NNC_\u03c9 on the nominal chair: the training objective per "
            "iteration of each loop (from the training provenance in design.json)."))
    if not epochs:
        return None
    ep = np.array([h.get("epoch", i + 1) for i, h in enumerate(epochs)], float)
    data = {"epoch": ep}
    fig, axes = plt.subplots(1, 2, figsize=(8.4, 2.8))
    for key, lab, col in (("iae_v", "IAE v [m]", COLOURS["nn"]),
                          ("iae_w", "IAE \u03c9 [rad]", COLOURS["pid"])):
        vals = np.array([h.get(key, np.nan) for h in epochs], float)
        axes[0].plot(ep, vals, "o-", ms=3, color=col, label=lab)
        data[key] = vals
    axes[0].set_xlabel("epoch")
    axes[0].set_ylabel("IAE per epoch")
    axes[0].legend()
    wc = np.array([h.get("weight_change", np.nan) for h in epochs], float)
    data["weight_change"] = wc
    axes[1].semilogy(ep[1:], np.maximum(wc[1:], 1e-12), "o-", ms=3, color="0.3")
    if tol:
        axes[1].axhline(tol, color=COLOURS["after"], ls="--", lw=1, label=f"tolerance {tol:g}")
        axes[1].legend()
    axes[1].set_xlabel("epoch")
    axes[1].set_ylabel("relative weight change")
    fig.tight_layout()
    return save_figure(fig, out_dir, name, data=data, caption=(
        "Training of NNC_v and NNC_\u03c9 on the nominal chair (paper Steps 1-4): integrated "
        "absolute error of each excitation epoch and the relative change of the weights."))


def envelope_figure(t: np.ndarray, ref: np.ndarray, bands: dict[str, dict[str, np.ndarray]],
                    out_dir: Path, *, name: str = "fig_drive_envelope",
                    n_plants: int | None = None) -> FigureFile:
    """Robustness envelope: per controller, min/median/max response (n, 2) over the family."""
    plt = report_pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(8.4, 3.2), sharex=True)
    data = {"t_s": t, "target_v": ref[:, 0], "target_w": ref[:, 1]}
    for k, (ax, unit) in enumerate(zip(axes, ("v [m/s]", "\u03c9 [rad/s]"))):
        ax.step(t, ref[:, k], where="post", color=COLOURS["reference"], lw=1, label="target")
        for label, b in bands.items():
            col = COLOURS.get(label)
            ax.fill_between(t, b["min"][:, k], b["max"][:, k], color=col, alpha=0.2, lw=0)
            ax.plot(t, b["median"][:, k], color=col, label=f"{label.upper()} (median, range)")
            for q in ("min", "median", "max"):
                data[f"{label}_{'vw'[k]}_{q}"] = b[q][:, k]
        ax.set_xlabel("t [s]")
        ax.set_ylabel(unit)
    axes[0].legend()
    fig.tight_layout()
    n = f" over {n_plants} plants of the family (corners and samples)" if n_plants else ""
    return save_figure(fig, out_dir, name, data=data, caption=(
        f"Robustness envelope of the velocity loops{n}: median and full range."))


# --------------------------------------------------------------------------- calibration

def calibration_figure(runs: dict[str, list[np.ndarray]], out_dir: Path, *,
                       name: str = "fig_calibration", side: float) -> FigureFile:
    """Paper Fig. 3: true trajectories of the bidirectional square before/after calibration.

    ``runs`` maps "before_cw", "before_ccw", "after_cw", "after_ccw" to lists of (n, 2) true
    (x, y) paths [m] in the start frame.
    """
    plt = report_pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(8.4, 4.0), sharex=True, sharey=True)
    data: dict = {}
    for ax, phase in zip(axes, ("before", "after")):
        ref = np.array([[0, 0], [side, 0], [side, side], [0, side], [0, 0]], float)
        ax.plot(ref[:, 0], ref[:, 1], color=COLOURS["reference"], lw=0.8, ls="--",
                label="odometry square")
        ax.plot(ref[:, 0], -ref[:, 1], color=COLOURS["reference"], lw=0.8, ls="--")  # CW
        for direction, col in (("ccw", COLOURS["nn"]), ("cw", COLOURS["pid"])):
            for i, p in enumerate(runs.get(f"{phase}_{direction}", [])):
                p = np.asarray(p)
                ax.plot(p[:, 0], p[:, 1], color=col, lw=0.8,
                        label=direction.upper() if i == 0 else None)
                ax.plot(p[-1, 0], p[-1, 1], "o", ms=3, color=col)
                data[f"{phase}_{direction}_{i}"] = p
        ax.set_title(f"{phase} calibration")
        ax.set_aspect("equal")
        ax.set_xlabel("x [m]")
    axes[0].set_ylabel("y [m]")
    axes[0].legend(loc="center")
    fig.tight_layout()
    return save_figure(fig, out_dir, name, data=data, caption=(
        f"Bidirectional square ({side:g} m) on the simulated chair with the true geometry, "
        "driven by odometry with the nominal geometry (left) and with the calibrated geometry "
        "(right); dots mark the return positions."))


def driving_residuals_figure(errors: dict[str, np.ndarray], datasets: list[tuple[str, int]],
                             rms: dict[str, dict[str, float]], out_dir: Path, *,
                             name: str = "fig_driving_residuals", what: str = "datasets"
                             ) -> FigureFile:
    """Calibration from driving: held-out segment errors before and after calibration.

    ``errors[label]`` is the end-position error [m] of every held-out segment (the datasets one
    after another, ``datasets`` gives (name, number of segments) in that order) with that
    label's geometry (``"nominal"`` and ``"chairpilot"`` are drawn per segment); ``rms[label]``
    maps each dataset name to its RMS error [m] (every label, drawn as bars; NaN: not
    available for that dataset).
    """
    plt = report_pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(10.5, 3.6), gridspec_kw={"width_ratios": [3, 2]})
    ax = axes[0]
    styles = {"nominal": ("#b8860b", "before (nominal)"), "chairpilot": ("#2e8b57",
                                                                         "after (chairpilot)")}
    data: dict = {"datasets": [n for n, _ in datasets], "segments": [k for _, k in datasets]}
    for label, (col, text) in styles.items():
        if label in errors:
            e = 1e3 * np.asarray(errors[label], dtype=float)
            ax.plot(np.arange(len(e)), np.maximum(e, 1e-3), ".", ms=3, color=col, label=text)
            data[f"{label}_mm"] = e
    edge = 0
    for _, k in datasets[:-1]:
        edge += k
        ax.axvline(edge - 0.5, color="0.8", lw=0.6)
    ax.set_yscale("log")
    ax.set_xlabel(f"held-out segment (the {what} one after another)")
    ax.set_ylabel("end-position error [mm]")
    ax.legend(loc="upper right")
    ax = axes[1]
    labels = list(rms)
    names = [n for n, _ in datasets]
    width = 0.8 / max(len(labels), 1)
    for i, label in enumerate(labels):
        vals = np.array([1e3 * rms[label].get(n, math.nan) for n in names], dtype=float)
        bar_colour = {"nominal": "#b8860b", "chairpilot": "#2e8b57"}.get(label)
        ax.bar(np.arange(len(names)) + (i - (len(labels) - 1) / 2) * width, vals, width,
               label=label, color=bar_colour)
        data[f"rms_mm_{label}"] = vals
    ax.set_xticks(np.arange(len(names)))
    ax.set_xticklabels([n.split("/")[-1] for n in names], rotation=90, fontsize=6)
    ax.set_ylabel("RMS end-position error [mm]")
    ax.legend(fontsize=6, loc="upper left")
    fig.tight_layout()
    return save_figure(fig, out_dir, name, data=data, caption=(
        f"Calibration from driving, held out: the end-position error of every segment "
        f"re-anchored at the ground truth at its start (left; vertical lines separate the "
        f"{what}), with the nominal geometry and with the geometry chairpilot fitted without "
        f"that {what[:-1]}; right: the RMS per {what[:-1]} of every geometry compared."))


# --------------------------------------------------------------------------- tracking

def _xy_panel(ax, ref, runs):
    ax.plot(ref[:, 0], ref[:, 1], color=COLOURS["reference"], lw=1.0, ls="--", label="reference")
    for label, r in runs.items():
        ax.plot(r[:, 0], r[:, 1], color=COLOURS.get(label), lw=1.2, label=label.upper())
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")


def square_figure(ref: np.ndarray, runs: dict[str, dict], out_dir: Path, *,
                  name: str = "fig_square", title: str = "", data_stride: int = 5
                  ) -> FigureFile:
    """Paper Fig. 4: the square path, reference and each controller's true trajectory.

    ``runs[label]`` has ``t`` (n,), ``xy`` (n, 2) true positions and ``cross_track`` (n,) [m].
    """
    plt = report_pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(9.0, 4.0), gridspec_kw={"width_ratios": [1, 1.2]})
    _xy_panel(axes[0], ref, {k: v["xy"] for k, v in runs.items()})
    axes[0].legend(loc="center")
    if title:
        axes[0].set_title(title)
    data: dict = {"reference": ref[::data_stride]}
    for label, r in runs.items():
        axes[1].plot(r["t"], 100 * np.asarray(r["cross_track"]), color=COLOURS.get(label),
                     label=label.upper())
        k = slice(None, None, data_stride)
        data[label] = {"t_s": r["t"][k], "x_m": r["xy"][k, 0], "y_m": r["xy"][k, 1],
                       "cross_track_m": np.asarray(r["cross_track"])[k]}
    axes[1].set_xlabel("t [s]")
    axes[1].set_ylabel("distance to the path [cm]")
    axes[1].legend()
    fig.tight_layout()
    return save_figure(fig, out_dir, name, data=data, caption=(
        "Square path (paper Fig. 4): reference and the chair's true trajectory with the neural "
        "and the PID drive controllers; right: cross-track error (distance of the true axle "
        "midpoint to the reference path)."))


def door_figure(ref: np.ndarray, runs: dict[str, dict], out_dir: Path, *, door: Door,
                footprint: Footprint, name: str = "fig_door", every_m: float = 0.8,
                wall_extent: float = 3.0, data_stride: int = 5) -> FigureFile:
    """Paper Fig. 5: door passing with the door frame and the footprint drawn at intervals.

    ``runs[label]`` has ``t`` (n,), ``pose`` (n, 3) true (x, y, theta) and optionally
    ``clearance`` (n,) [m].
    """
    plt = report_pyplot()
    labels = list(runs)
    fig, axes = plt.subplots(len(labels) + 1, 1, figsize=(8.4, 2.3 * len(labels) + 2.4),
                             gridspec_kw={"height_ratios": [2] * len(labels) + [1.3]})
    data: dict = {"reference": ref[::data_stride], "door": door.__dict__,
                  "footprint": footprint.__dict__}
    lo, hi = door.posts
    for ax, label in zip(axes, labels):
        r = runs[label]
        pose = np.asarray(r["pose"])
        t = np.asarray(r["t"])
        ax.plot([door.wall_x] * 2, [lo - wall_extent, lo], color="k", lw=3)
        ax.plot([door.wall_x] * 2, [hi, hi + wall_extent], color="k", lw=3)
        ax.plot(ref[:, 0], ref[:, 1], color=COLOURS["reference"], lw=1, ls="--")
        ax.plot(pose[:, 0], pose[:, 1], color=COLOURS.get(label), lw=1.2, label=label.upper())
        travelled = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(pose[:, :2], axis=0).T))])
        marks = np.arange(0.0, travelled[-1] + 1e-9, every_m)
        idx = list(np.unique(np.searchsorted(travelled, marks)).clip(0, len(t) - 1))
        k_door = int(np.argmin(np.abs(pose[:, 0] - door.wall_x)))
        for k in sorted(set(idx + [k_door])):
            c = footprint_corners(pose[k], footprint)[0]
            c = np.vstack([c, c[:1]])
            ax.plot(c[:, 0], c[:, 1], color=COLOURS.get(label), lw=0.9 if k == k_door else 0.5,
                    alpha=1.0 if k == k_door else 0.55)
        ax.set_aspect("equal")
        ax.set_xlim(-1.0, max(pose[:, 0].max(), ref[:, 0].max()) + 1.0)
        ax.set_ylim(-0.9, 3.0)
        ax.set_ylabel("y [m]")
        ax.legend(loc="upper left")
        k = slice(None, None, data_stride)
        data[label] = {"t_s": t[k], "x_m": pose[k, 0], "y_m": pose[k, 1],
                       "theta_rad": pose[k, 2]}
    axes[len(labels) - 1].set_xlabel("x [m]")
    ax = axes[-1]
    for label in labels:
        r = runs[label]
        if r.get("clearance") is not None:
            cl = np.asarray(r["clearance"], dtype=float)
            ax.plot(r["t"], 100 * cl, color=COLOURS.get(label), label=label.upper())
            data[label]["clearance_m"] = cl[::data_stride]
    ax.axhline(0.0, color="k", lw=0.8)
    ax.axhline(50.0 * (door.width - footprint.width), color="0.5", lw=0.8, ls="--",
               label="centred")
    ax.set_xlabel("t [s]")
    ax.set_ylabel("clearance [cm]")
    ax.set_ylim(-1.0, 40.0)
    ax.legend()
    fig.tight_layout()
    return save_figure(fig, out_dir, name, data=data, caption=(
        f"Door passing (paper Fig. 5): a {door.width:g} m opening at x = {door.wall_x:g} m; the "
        f"chair's {footprint.width:g} x {footprint.length:g} m footprint every {every_m:g} m "
        "and at the door (bold); bottom: clearance between footprint and frame near the wall."))


def montecarlo_figure(values: dict[str, dict[str, np.ndarray]], out_dir: Path, *,
                      name: str = "fig_montecarlo", n_plants: int) -> FigureFile:
    """Distributions over the plant family: ``values[metric][controller]`` arrays [m]."""
    plt = report_pyplot()
    metrics = list(values)
    fig, axes = plt.subplots(2, len(metrics), figsize=(4.2 * len(metrics), 5.4), squeeze=False)
    data: dict = {}
    for j, m in enumerate(metrics):
        per = values[m]
        finite = [np.asarray(v, float)[np.isfinite(v)] for v in per.values()]
        allv = np.concatenate(finite) if finite else np.zeros(1)
        bins = np.linspace(allv.min(), allv.max() + 1e-12, 30) if allv.size else 10
        for (label, v), fv in zip(per.items(), finite):
            axes[0, j].hist(100 * fv, bins=100 * bins if not isinstance(bins, int) else bins,
                            alpha=0.55, color=COLOURS.get(label), label=label.upper())
            data[f"{m}_{label}"] = v
        axes[0, j].set_xlabel(f"{m.replace('_', ' ')} [cm]")
        axes[0, j].set_ylabel("plants")
        axes[0, j].legend()
        axes[1, j].boxplot([100 * fv for fv in finite], orientation="horizontal",
                           tick_labels=[k.upper() for k in per])
        axes[1, j].set_xlabel(f"{m.replace('_', ' ')} [cm]")
    fig.tight_layout()
    return save_figure(fig, out_dir, name, data=data, caption=(
        f"Monte Carlo over {n_plants} plants of the uncertainty family (corners and seeded "
        "samples): histograms and box plots per controller."))
