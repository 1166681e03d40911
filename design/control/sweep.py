"""Design sweeps: a grid or a seeded random sample over named design parameters, each point
through design -> train -> Monte Carlo on the one batched engine, a table and a Pareto plot.

The parameters (:data:`PARAMETERS`):

* ``ms`` -- the robustness bound: the sensitivity peak Ms every loop is designed to on the
  plant family (the PID synthesis :func:`chairpilot.design.control.pid.design_pids`; the network's training
  ``ms_max``). The S9 acceptance gate of the neural pair keeps its own bound
  (:data:`chairpilot.design.control.bounds.MS_MAX`), so a network trained to a looser bound may be refused.
* ``kx``, ``ky``, ``ktheta`` -- the tracking-law gains written into the design.
* ``overshoot`` -- the comfort bound [%] on the v step overshoot of the nominal chair. The
  synthesis itself keeps the bound of :mod:`chairpilot.design.control.bounds`; a sweep point MEETS this bound when
  its measured overshoot (raw and commanded step) is within it (``comfort_ok``).
* ``seed`` -- the seed of the design step (the PID synthesis' plants, the network's weights).

Per point: the design artefact with the point's tracker gains (validated by the artefact's own
loader); the PID pair designed (``--controller pid``) or the network trained and accepted
(``nn``: :func:`chairpilot.design.control.acceptance.train_design`); its robustness (the largest sensitivity peak
over a seeded subset of the family, :func:`chairpilot.design.control.evaluation.stability_report`) and comfort
(:func:`chairpilot.design.control.evaluation.comfort_report`, nominal chair); then the Monte Carlo of
:mod:`chairpilot.simulation.distributed` -- the same plants (the sweep's Monte Carlo seed) for every point,
so the points are compared on common random numbers. A point the design or the training refuses
is a row with ``status = "refused"`` and the reason.

Three figures of merit, all minimised, make the Pareto front: ``tracking`` (95th percentile of
the Monte Carlo's max cross-track error [m]), ``robustness`` (the largest Ms) and ``comfort``
(the nominal v step overshoot [%]).
"""

from __future__ import annotations

import csv
import io
import itertools
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from chairpilot.runtime.errors import ChairpilotError

__all__ = ["PARAMETERS", "ParameterSpec", "SweepError", "parse_parameter", "grid_points",
           "sample_points", "evaluate_point", "pareto_mask", "run_sweep", "table_columns",
           "table_csv", "sweep_document", "pareto_figure", "MERITS"]

#: the figures of merit of the Pareto front (row key, all minimised)
MERITS = ("tracking_m", "robustness_ms", "comfort_overshoot_pct")
#: plants of the family on which each point's robustness is measured (corners, samples)
ROBUSTNESS_PLANTS = (16, 8)


class SweepError(ChairpilotError):
    """A bad sweep request (one line naming the option and the value, exit 2)."""


@dataclass(frozen=True)
class ParameterSpec:
    """A named sweep parameter: its range and meaning (units in ``description``)."""

    name: str
    lo: float
    hi: float
    integer: bool
    description: str


PARAMETERS = {p.name: p for p in (
    ParameterSpec("ms", 1.05, 5.0, False, "robustness bound: sensitivity peak Ms of every loop"),
    ParameterSpec("kx", 1e-3, 1e3, False, "tracker along-track gain K_x [1/s]"),
    ParameterSpec("ky", 1e-3, 1e3, False, "tracker cross-track gain K_y [1/m^2]"),
    ParameterSpec("ktheta", 1e-3, 1e3, False, "tracker heading gain K_theta [1/m]"),
    ParameterSpec("overshoot", 0.1, 100.0, False, "comfort bound: v step overshoot [%]"),
    ParameterSpec("seed", 0, 2**32 - 1, True, "seed of the design step"),
)}


def _value(spec: ParameterSpec, text: str, where: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise SweepError(f"option --param {where}: {text!r} is not a number") from None
    if not math.isfinite(v) or not spec.lo <= v <= spec.hi or (spec.integer and v != int(v)):
        kind = "a whole number" if spec.integer else "a number"
        raise SweepError(f"option --param {where}: {text!r} must be {kind} in "
                         f"[{spec.lo:g}, {spec.hi:g}] ({spec.description})")
    return int(v) if spec.integer else v


def parse_parameter(text: str) -> tuple[str, tuple[float, ...] | tuple[str, float, float]]:
    """``NAME=V1,V2,...`` (values) or ``NAME=LO:HI`` (a range, for random samples).

    Returns ``(name, values)`` or ``(name, ("range", lo, hi))``.

    Raises
    ------
    SweepError
        an unknown name, a value out of its range, an empty list, LO > HI.
    """
    name, sep, rest = str(text).partition("=")
    name = name.strip()
    if not sep or name not in PARAMETERS:
        raise SweepError(f"option --param: {text!r} is not NAME=V1,V2,... or NAME=LO:HI with "
                         f"NAME one of {', '.join(PARAMETERS)}")
    spec = PARAMETERS[name]
    if ":" in rest:
        lo_t, _, hi_t = rest.partition(":")
        lo, hi = _value(spec, lo_t.strip(), name), _value(spec, hi_t.strip(), name)
        if lo > hi:
            raise SweepError(f"option --param {name}: range {rest!r} has LO > HI")
        return name, ("range", lo, hi)
    items = [t.strip() for t in rest.split(",")]
    if not rest.strip() or any(not t for t in items):
        raise SweepError(f"option --param {name}: {rest!r} is not a list of values")
    return name, tuple(_value(spec, t, name) for t in items)


def grid_points(params: dict[str, tuple]) -> list[dict[str, float]]:
    """Every combination of the listed values (the first parameter varies slowest)."""
    for name, values in params.items():
        if values and values[0] == "range":
            raise SweepError(f"option --param {name}: a range LO:HI needs --samples N")
    names = list(params)
    return [dict(zip(names, combo)) for combo in itertools.product(*params.values())]


def sample_points(params: dict[str, tuple], n: int, *, seed: int) -> list[dict[str, float]]:
    """``n`` random points: a range is sampled uniformly (integers: uniformly among the whole
    numbers), a list by an equally likely choice; point j from ``SeedSequence((seed, j))``."""
    out = []
    for j in range(n):
        rng = np.random.default_rng(np.random.SeedSequence((seed, j)))
        point: dict[str, float] = {}
        for name, values in params.items():
            spec = PARAMETERS[name]
            if values and values[0] == "range":
                lo, hi = values[1], values[2]
                point[name] = (int(rng.integers(int(lo), int(hi) + 1)) if spec.integer
                               else float(rng.uniform(lo, hi)))
            else:
                point[name] = values[int(rng.integers(len(values)))]
        out.append(point)
    return out


# --------------------------------------------------------------------------- one point

def _with_tracker(doc: dict, point: dict) -> dict:
    """``doc`` (unsealed) with the point's tracker gains."""
    doc = {k: v for k, v in doc.items() if k != "sha256"}
    tr = dict(doc["tracker"])
    for k in ("kx", "ky", "ktheta"):
        if k in point:
            tr[k] = float(point[k])
    doc["tracker"] = tr
    return doc


def _point_design(base_doc: dict, point: dict, controller: str, *, ms: float, seed: int,
                  cache: dict | None = None):
    """The design of a point: its tracker gains, then the PID pair designed or the network
    trained (TrainingError / ArtefactError when refused).

    The drive-level design and training do not read the tracker gains, so ``cache`` keeps the
    trained document per (controller, ms, seed) and a point that differs only in the gains
    reuses it."""
    from chairpilot.design.control.training import as_design

    key = (controller, ms, seed)
    if cache is not None and key in cache:
        return as_design(_with_tracker(cache[key], point))
    doc = _with_tracker(base_doc, point)
    design = as_design(doc)
    if controller == "pid":
        from chairpilot.design.control.pid import design_pids

        doc["pid"] = design_pids(design, seed=seed, ms=ms)
    else:
        from chairpilot.design.control.acceptance import train_design
        from chairpilot.design.control.training import NeuralTrainer

        doc, _ = train_design(design, seed=seed,
                              trainer=NeuralTrainer(seed=seed, ms_max=ms, progress=False))
    if cache is not None:
        cache[key] = doc
    return as_design(doc)


def _pair(design, controller: str) -> tuple[dict, dict]:
    """The (v, w) incremental-PID gains of the controller (the network's zero-error
    linearisation for ``nn``)."""
    if controller == "pid":
        p = design.pid
        return ({"kp": p.v.kp, "ki": p.v.ki, "kd": p.v.kd},
                {"kp": p.w.kp, "ki": p.w.ki, "kd": p.w.kd})
    from chairpilot.design.control.evaluation import nn_equivalent_gains

    nn = design.nn
    return tuple(nn_equivalent_gains(loop.hidden, loop.output, loop.input_scale, design.ts)
                 for loop in (nn.v, nn.w))  # type: ignore[return-value]


def _measures(design, controller: str, *, seed: int) -> dict:
    """Robustness (largest Ms over a seeded subset of the family) and comfort (nominal v step)
    of the point's controller."""
    from chairpilot.runtime.drive import drive_coeffs
    from chairpilot.simulation.family import design_family, family_plants

    from chairpilot.design.control.evaluation import comfort_report, stability_report

    nc, ns = ROBUSTNESS_PLANTS
    plants = family_plants(design_family(design), n_corners=nc, n_samples=ns, seed=seed,
                           include_nominal=True)
    st = stability_report(design, {controller: _pair(design, controller)}, plants)[controller]
    cf = comfort_report(design, {controller: drive_coeffs(design, controller)},
                        [design.plant])[controller]["tests"]
    v, w = cf["step_v"], cf["step_w"]
    return {"robustness_ms": float(max(st["max_ms"])), "ms_v": float(st["max_ms"][0]),
            "ms_w": float(st["max_ms"][1]), "stable_all": bool(st["stable_all"]),
            "comfort_overshoot_pct": float(max(v["overshoot_raw_pct_nominal"],
                                               v["overshoot_commanded_pct_nominal"])),
            "jerk_v": float(v["jerk_nominal"]), "jerk_w": float(w["jerk_nominal"]),
            "jerk_ok": bool(v["jerk_nominal"] <= v["jerk_bound"]
                            and w["jerk_nominal"] <= w["jerk_bound"])}


def evaluate_point(base_doc: dict, point: dict, *, controller: str, traj, mc_spec,
                   client: Any, cache: dict | None = None,
                   stop: Callable[[], bool] | None = None) -> dict:
    """One row of the sweep: the point, its design, robustness, comfort and Monte Carlo
    (``cache``: see :func:`_point_design`; ``stop`` ends the Monte Carlo early: ``partial``)."""
    from chairpilot.simulation.distributed import run_montecarlo, summarise

    from chairpilot.design.control.bounds import MS_MAX, OVERSHOOT_MAX_PCT

    t0 = time.perf_counter()
    ms = float(point.get("ms", MS_MAX))
    seed = int(point.get("seed", 0))
    bound = float(point.get("overshoot", OVERSHOOT_MAX_PCT))
    row: dict[str, Any] = {**point, "ms": ms, "seed": seed, "overshoot": bound,
                           "controller": controller}
    try:
        design = _point_design(base_doc, point, controller, ms=ms, seed=seed, cache=cache)
    except ChairpilotError as exc:  # TrainingError, ArtefactError: the point is refused
        return {**row, "status": "refused", "reason": " ".join(str(exc).split()),
                "time_s": round(time.perf_counter() - t0, 3)}
    tr = design.tracker
    row.update(kx=tr.kx, ky=tr.ky, ktheta=tr.ktheta)
    row.update(_measures(design, controller, seed=seed))
    row["comfort_ok"] = bool(row["comfort_overshoot_pct"] <= bound and row["jerk_ok"])
    res = run_montecarlo(design, traj, replace(mc_spec, controller=controller), client=client,
                         stop=stop)
    done = res.done
    ct = summarise(res.metrics["max_cross_track_m"][done])
    row.update(status="ok" if res.complete else "partial", reason=res.stopped or "",
               mc_plants=res.n_done, mc_complete=bool(res.complete),
               tracking_m=ct["p95"], max_cross_track_median_m=ct["median"],
               max_cross_track_max_m=ct["max"],
               completed_fraction=(float(np.mean(res.metrics["completed"][done]))
                                   if res.n_done else None),
               time_s=round(time.perf_counter() - t0, 3))
    return row


# --------------------------------------------------------------------------- the sweep

def pareto_mask(rows: Sequence[dict], merits: Sequence[str] = MERITS) -> list[bool]:
    """Which rows are on the Pareto front: evaluated, and no other evaluated row is at least
    as good in every merit and better in one (all minimised)."""
    pts = [tuple(_merit(r.get(m)) for m in merits) for r in rows]
    ok = [r.get("status") == "ok" and all(math.isfinite(v) for v in p)
          for r, p in zip(rows, pts)]
    out = []
    for i, p in enumerate(pts):
        if not ok[i]:
            out.append(False)
            continue
        dominated = any(ok[j] and all(a <= b for a, b in zip(pts[j], p))
                        and any(a < b for a, b in zip(pts[j], p))
                        for j in range(len(pts)) if j != i)
        out.append(not dominated)
    return out


def _merit(v: Any) -> float:
    return float(v) if isinstance(v, (int, float)) and not isinstance(v, bool) else math.nan


def run_sweep(base_doc: dict, points: list[dict], *, controller: str, traj, mc_spec,
              client: Any, progress: Callable[[int, int, dict], None] | None = None,
              stop: Callable[[], bool] | None = None) -> tuple[list[dict], bool]:
    """Evaluate ``points`` in order; returns (rows, complete). A stop request or Ctrl-C ends
    the sweep after the current point (complete False)."""
    rows: list[dict] = []
    cache: dict = {}
    try:
        for k, point in enumerate(points):
            if stop is not None and stop():
                break
            rows.append({"point": k, **evaluate_point(base_doc, point, controller=controller,
                                                      traj=traj, mc_spec=mc_spec,
                                                      client=client, cache=cache,
                                                      stop=stop)})
            if progress is not None:
                progress(k + 1, len(points), rows[-1])
    except KeyboardInterrupt:
        pass
    for r, p in zip(rows, pareto_mask(rows)):
        r["pareto"] = p
    complete = len(rows) == len(points) and all(r["status"] != "partial" for r in rows)
    return rows, complete


def table_columns(rows: Sequence[dict]) -> list[str]:
    """The columns of the table: the fixed leading ones, then every other key in first-seen
    order."""
    lead = ["point", "status", "pareto", "controller", "ms", "kx", "ky", "ktheta", "overshoot",
            "seed", *MERITS, "comfort_ok"]
    seen = [c for c in lead if any(c in r for r in rows)]
    for r in rows:
        seen += [k for k in r if k not in seen]
    return seen


def table_csv(rows: Sequence[dict]) -> str:
    """The sweep table as CSV text (empty cells for values a row does not have)."""
    cols = table_columns(rows)
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(cols)
    for r in rows:
        w.writerow(["" if r.get(c) is None else _csv_cell(r.get(c)) for c in cols])
    return buf.getvalue()


def _csv_cell(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return repr(v)
    return str(v)


def sweep_document(rows: list[dict], *, complete: bool, setup: dict) -> dict:
    """The JSON document of a sweep (NaN written as null)."""
    def clean(v: Any) -> Any:
        return None if isinstance(v, float) and not math.isfinite(v) else v
    return {"kind": "chairpilot.sweep", "schema_version": 1, "complete": bool(complete),
            "setup": setup, "merits": {"tracking_m": "95th percentile of the Monte Carlo's "
                                       "max cross-track error [m]",
                                       "robustness_ms": "largest sensitivity peak Ms of the "
                                       "two loops over the family",
                                       "comfort_overshoot_pct": "v step overshoot, nominal "
                                       "chair (raw and commanded step) [%]"},
            "columns": table_columns(rows),
            "rows": [{k: clean(v) for k, v in r.items()} for r in rows]}


def pareto_figure(rows: Sequence[dict], path: str | Path) -> None:
    """Tracking vs robustness (colour: comfort) of the evaluated points, the Pareto front
    ringed; the PNG at ``path`` and its data beside it."""
    from chairpilot.design.report.figures import report_pyplot, save_figure

    plt = report_pyplot()
    ok = [r for r in rows if r.get("status") == "ok" and r.get("tracking_m") is not None]
    fig, ax = plt.subplots(figsize=(6.4, 4.6))
    data: dict = {k: [r.get(k) for r in ok] for k in ("point", *MERITS, "pareto")}
    if ok:
        x = 100 * np.array([r["tracking_m"] for r in ok])
        y = np.array([r["robustness_ms"] for r in ok])
        c = np.array([r["comfort_overshoot_pct"] for r in ok])
        sc = ax.scatter(x, y, c=c, cmap="viridis", s=40, zorder=3)
        fig.colorbar(sc, ax=ax, label="v step overshoot [%] (comfort)")
        front = np.array([bool(r.get("pareto")) for r in ok])
        if front.any():
            ax.scatter(x[front], y[front], s=140, facecolors="none", edgecolors="#d9541e",
                       lw=1.6, label="Pareto front", zorder=4)
            ax.legend(loc="best")
        for r, xi, yi in zip(ok, x, y):
            ax.annotate(str(r["point"]), (xi, yi), textcoords="offset points", xytext=(4, 4),
                        fontsize=7)
    ax.set_xlabel("tracking: p95 of max cross-track over the Monte Carlo [cm]")
    ax.set_ylabel("robustness: largest sensitivity peak Ms")
    ax.grid(alpha=0.3)
    fig.tight_layout()
    p = Path(path)
    save_figure(fig, p.parent, p.stem, data=data, caption=(
        f"Design sweep: {len(ok)} evaluated points of {len(rows)}; lower is better on both "
        "axes and in colour; ringed: not dominated in tracking, robustness and comfort."))
