"""The Monte Carlo over the plant family in chunks on Dask (``dask.distributed``).

The work is the one batched closed-loop engine (:func:`chairpilot.simulation.batch.simulate_batch`), run on
chunks of plants; Dask only schedules the chunks:

* ``local`` (default): a scheduler and one worker thread in this process;
* ``processes``: a ``LocalCluster`` of worker processes on this machine (one thread each);
* an address (``tcp://host:8786``): an existing scheduler and its workers.

Seeded per plant, not per chunk or worker: plant ``i`` is drawn from its own generator
``numpy.random.default_rng(SeedSequence((seed, i)))`` -- a random corner of the family's
parameter box for ``i < n_corners``, a uniform sample of the box otherwise -- and every chair of
a batch is computed independently of the others (the engine gives a chair alone and inside a
batch the same bits), so the metrics are the same whichever scheduler, worker count or chunk
size ran them. The batched chairs have no sensor noise (exact odometry; see
:mod:`chairpilot.simulation.batch`), so nothing else is random.

A run that did not finish every chunk -- interrupted (Ctrl-C, SIGTERM), a chunk that failed, a
worker lost for good, the scheduler gone -- returns what finished with ``complete = False`` and
the counts and ranges of the missing plants; it is never reported as complete.

Dask is imported only inside :func:`open_client`; the rest is numpy and the runtime.

Example
-------
>>> spec = MonteCarloSpec(n_plants=200, seed=0, controller="pid")      # doctest: +SKIP
>>> res = run_montecarlo(design, traj, spec, scheduler="processes")    # doctest: +SKIP
>>> res.complete, res.metrics["max_cross_track_m"].shape               # doctest: +SKIP
(True, (200,))
"""

from __future__ import annotations

import os
import re
import signal
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from chairpilot.runtime.artefact import DriveDesign
from chairpilot.runtime.errors import ChairpilotError
from chairpilot.runtime.trajectory import Trajectory

from .batch import simulate_batch
from .family import PlantFamily, design_family
from .plant import SampledPlant

__all__ = ["DistributedError", "SchedulerSpec", "MonteCarloSpec", "ChunkResult",
           "MonteCarloResult", "parse_scheduler", "chunk_ranges", "plant_parameters",
           "run_chunk", "require_dask", "open_client", "run_montecarlo", "summarise",
           "distribution", "montecarlo_document", "plants_table", "CHUNK_DEFAULT",
           "PLANTS_MAX", "SUMMARY_METRICS", "QUANTILES", "HIST_BINS"]

#: plants per chunk by default (about 0.2 GB of recorded poses per chunk on the 10 m square)
CHUNK_DEFAULT = 1000
#: the largest Monte Carlo accepted (a bound on the work, SAFETY D5)
PLANTS_MAX = 10_000_000
#: the metrics summarised (those a task has)
SUMMARY_METRICS = ("max_cross_track_m", "rms_cross_track_m", "final_position_error_m",
                   "end_overshoot_m", "final_speed_mps", "min_door_clearance_m")
#: a pose is recorded every this many periods (as the report's Monte Carlo)
RECORD_EVERY = 2
_ADDRESS = re.compile(r"^(tcp|tls)://[A-Za-z0-9_.\-\[\]:]+:\d{1,5}$")
_POLL_S = 0.1
#: how long to try to reach a scheduler at an address [s]
CONNECT_TIMEOUT_S = 10.0


class DistributedError(ChairpilotError):
    """A bad Monte Carlo request or a scheduler that cannot be reached (one line, exit 2)."""


@dataclass(frozen=True)
class SchedulerSpec:
    """Where the chunks run: ``kind`` is ``local``, ``processes`` or ``address``."""

    kind: str
    address: str | None = None

    @property
    def label(self) -> str:
        return self.address if self.kind == "address" and self.address else self.kind


def parse_scheduler(text: str) -> SchedulerSpec:
    """``--scheduler``: ``local``, ``processes`` or an address ``tcp://host:port``.

    Raises
    ------
    DistributedError
        for anything else, naming the value.
    """
    t = str(text).strip()
    if t in ("local", "processes"):
        return SchedulerSpec(t)
    if _ADDRESS.match(t) and 0 < int(t.rsplit(":", 1)[1]) < 65536:
        return SchedulerSpec("address", t)
    raise DistributedError(f"option --scheduler: {text!r} is not local, processes or a "
                           "scheduler address tcp://HOST:PORT")


@dataclass(frozen=True)
class MonteCarloSpec:
    """What to simulate.

    Attributes
    ----------
    n_plants : int
        plants of the family, numbered 0 .. n_plants - 1.
    seed : int
        the seed; plant i comes from ``SeedSequence((seed, i))``.
    n_corners : int or None
        plants 0 .. n_corners - 1 are random corners of the parameter box, the rest uniform
        samples (None: a fifth of the plants, the proportion of the report's Monte Carlo).
    controller : {"nn", "pid"}
    chunk : int
        plants per chunk (one batched simulation each).
    record_every : int
        periods between recorded poses (the metrics use the recorded poses).
    tail_s : float
        simulated time after the end of the reference [s].
    """

    n_plants: int
    seed: int = 0
    n_corners: int | None = None
    controller: str = "nn"
    chunk: int = CHUNK_DEFAULT
    record_every: int = RECORD_EVERY
    tail_s: float = 3.0

    def __post_init__(self) -> None:
        _check_int("--plants", self.n_plants, 1, PLANTS_MAX)
        _check_int("--chunk", self.chunk, 1, PLANTS_MAX)
        _check_int("--seed", self.seed, 0, 2**32 - 1)
        if self.n_corners is not None:
            _check_int("--corners", self.n_corners, 0, self.n_plants)
        if self.controller not in ("nn", "pid"):
            raise DistributedError(f"option --controller: {self.controller!r} is not nn or pid")

    @property
    def corners(self) -> int:
        """The number of corner plants."""
        return self.n_plants // 5 if self.n_corners is None else int(self.n_corners)


def _check_int(option: str, value: Any, lo: int, hi: int) -> None:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or not lo <= value <= hi:
        raise DistributedError(f"option {option}: {value!r} must be a whole number in "
                               f"[{lo}, {hi}]")


def chunk_ranges(n_plants: int, chunk: int) -> list[tuple[int, int]]:
    """``[(start, stop), ...]`` covering 0 .. n_plants - 1 in chunks of at most ``chunk``."""
    return [(a, min(a + chunk, n_plants)) for a in range(0, n_plants, chunk)]


def plant_parameters(n_params: int, spec: MonteCarloSpec, start: int, stop: int) -> np.ndarray:
    """Family parameters (stop - start, n_params) of plants ``start`` .. ``stop - 1``.

    Plant i: a generator of its own, ``default_rng(SeedSequence((seed, i)))``; a corner (a
    random sign vector) when ``i < spec.corners``, else a uniform sample of [-1, 1]^n_params.
    The same plant whatever chunk it falls in.
    """
    out = np.empty((stop - start, n_params))
    nc = spec.corners
    for row, i in enumerate(range(start, stop)):
        rng = np.random.default_rng(np.random.SeedSequence((spec.seed, i)))
        if i < nc:
            out[row] = 2.0 * rng.integers(0, 2, size=n_params) - 1.0
        else:
            out[row] = rng.uniform(-1.0, 1.0, size=n_params)
    return out


@dataclass(frozen=True)
class ChunkResult:
    """The metrics of plants ``start`` .. ``stop - 1`` (each an array of stop - start) and the
    wall time of the chunk [s] on its worker."""

    start: int
    stop: int
    metrics: dict
    time_s: float
    steps: int


def run_chunk(design: DriveDesign, traj: Trajectory, spec: MonteCarloSpec, start: int,
              stop: int) -> ChunkResult:
    """Simulate plants ``start`` .. ``stop - 1`` with the batched engine (one call)."""
    t0 = time.perf_counter()
    fam: PlantFamily = design_family(design)
    xs = plant_parameters(fam.n_params, spec, start, stop)
    sp = SampledPlant.stack([fam.plant_at(x) for x in xs], design.ts,
                            u_max=design.limits.u_max)
    res = simulate_batch(design, sp, traj, controller=spec.controller, tail_s=spec.tail_s,
                         record_every=spec.record_every)
    metrics = {k: np.asarray(v) for k, v in res.metrics.items()}
    return ChunkResult(start, stop, metrics, time.perf_counter() - t0, res.steps)


def require_dask() -> None:
    """Import ``dask.distributed`` now (before any work), so that a missing ``dask`` extra is
    reported first (ModuleNotFoundError, which the command line names the extra for)."""
    import distributed  # noqa: F401


@contextmanager
def _workers_ignore_sigint(enabled: bool) -> Iterator[None]:
    """Start worker processes with SIGINT ignored (inherited across exec): Ctrl-C on the
    terminal reaches the whole process group, and it is this process that ends the run and
    closes the cluster, not the workers (each would print its own traceback). A Ctrl-C during
    the cluster's start-up is ignored too."""
    if not enabled or threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)


@contextmanager
def open_client(scheduler: SchedulerSpec, *, workers: int | None = None) -> Iterator[Any]:
    """A ``dask.distributed.Client`` on ``scheduler`` (closed, with its cluster, on exit).

    ``workers``: worker processes of ``processes`` (default: the CPU count); ignored otherwise.

    Raises
    ------
    ModuleNotFoundError
        without the ``dask`` extra (the command line names the extra).
    DistributedError
        when the scheduler at the address cannot be reached.
    """
    import logging

    from distributed import Client, LocalCluster

    cluster = None
    if scheduler.kind == "address":
        try:
            client = Client(scheduler.address, timeout=f"{CONNECT_TIMEOUT_S}s")
        except (OSError, TimeoutError) as exc:
            raise DistributedError(f"option --scheduler: cannot reach the scheduler at "
                                   f"{scheduler.address} ({exc.__class__.__name__})") from None
    else:
        n = 1 if scheduler.kind == "local" else int(workers or os.cpu_count() or 1)
        with _workers_ignore_sigint(scheduler.kind == "processes"):
            cluster = LocalCluster(n_workers=n, threads_per_worker=1,
                                   processes=scheduler.kind == "processes",
                                   dashboard_address=None, silence_logs=logging.CRITICAL,
                                   # no dashboard; the scheduler's small HTTP server on a free
                                   # port rather than the dashboard's 8787
                                   scheduler_kwargs={"dashboard_address": ":0"})
        client = Client(cluster)
    try:
        yield client
    finally:
        client.close()
        if cluster is not None:
            cluster.close()


@dataclass(frozen=True)
class MonteCarloResult:
    """The metrics of the plants that ran, and how the run went.

    Attributes
    ----------
    spec : MonteCarloSpec
    metrics : dict
        metric -> (n_plants,) array in plant order (NaN, or False, for a plant that did not run).
    done : ndarray of bool, (n_plants,)
        the plants that ran.
    complete : bool
        every chunk finished (and nothing stopped the run).
    stopped : str or None
        why the run ended early (None when complete).
    chunks : dict
        counts: ``total``, ``done``, ``failed``, ``cancelled``.
    missing : list of (start, stop)
        the plant ranges that did not run.
    scheduler : str
        ``local``, ``processes`` or the address.
    n_workers : int
    time_s : float
        wall time of the run [s] (cluster start excluded).
    worker_time_s : float
        sum of the chunks' wall times on their workers [s].
    steps : int
        simulated periods per chair.
    """

    spec: MonteCarloSpec
    metrics: dict
    done: np.ndarray
    complete: bool
    stopped: str | None
    chunks: dict
    missing: list
    scheduler: str
    n_workers: int
    time_s: float
    worker_time_s: float
    steps: int
    errors: list = field(default_factory=list)

    @property
    def n_done(self) -> int:
        return int(np.count_nonzero(self.done))


class _Collector:
    """Puts the chunk results into plant order as they arrive."""

    def __init__(self, n: int):
        self.n = n
        self.metrics: dict[str, np.ndarray] = {}
        self.done = np.zeros(n, bool)
        self.worker_time_s = 0.0
        self.steps = 0

    def add(self, r: ChunkResult) -> None:
        for k, v in r.metrics.items():
            if k not in self.metrics:
                fill = False if v.dtype == bool else np.nan
                self.metrics[k] = np.full(self.n, fill, dtype=v.dtype if v.dtype == bool
                                          else float)
            self.metrics[k][r.start:r.stop] = v
        self.done[r.start:r.stop] = True
        self.worker_time_s += r.time_s
        self.steps = r.steps


def run_montecarlo(design: DriveDesign, traj: Trajectory, spec: MonteCarloSpec, *,
                   scheduler: SchedulerSpec | str = "local", workers: int | None = None,
                   progress: Callable[[int, int], None] | None = None,
                   stop: Callable[[], bool] | None = None,
                   client: Any = None) -> MonteCarloResult:
    """Run the Monte Carlo of ``spec`` along ``traj`` in chunks on Dask.

    Parameters
    ----------
    design : DriveDesign
        a design with the controller ``spec.controller``.
    traj : Trajectory
        the reference of every chair.
    spec : MonteCarloSpec
    scheduler : SchedulerSpec or str
        ``local``, ``processes`` or an address (:func:`parse_scheduler`).
    workers : int, optional
        worker processes of ``processes``.
    progress : callable, optional
        ``progress(plants_done, n_plants)`` after each chunk.
    stop : callable, optional
        polled while waiting; True ends the run early (pending chunks cancelled).
    client : dask.distributed.Client, optional
        an open client to use instead of ``scheduler`` (it is left open).

    Returns
    -------
    MonteCarloResult
        ``complete`` only if every chunk finished; KeyboardInterrupt also ends the run early
        (``stopped = "interrupted"``) instead of propagating.
    """
    sched = parse_scheduler(scheduler) if isinstance(scheduler, str) else scheduler
    if client is not None:
        return _run_on(client, design, traj, spec, sched.label, progress, stop)
    with open_client(sched, workers=workers) as c:
        return _run_on(c, design, traj, spec, sched.label, progress, stop)


def _run_on(client: Any, design: DriveDesign, traj: Trajectory, spec: MonteCarloSpec,
            label: str, progress: Callable[[int, int], None] | None,
            stop: Callable[[], bool] | None) -> MonteCarloResult:
    ranges = chunk_ranges(spec.n_plants, spec.chunk)
    n_workers = max(1, len(client.scheduler_info().get("workers", {})))
    t0 = time.perf_counter()
    # unique keys: a hashed key could be released by the previous run while this one uses it
    d_f, t_f = client.scatter([design, traj], broadcast=True, hash=False)
    futures = {client.submit(run_chunk, d_f, t_f, spec, a, b, pure=False,
                             key=f"chairpilot-mc-{spec.seed}-{a}-{b}-{time.time_ns()}"): (a, b)
               for a, b in ranges}
    col = _Collector(spec.n_plants)
    stopped, errors = _collect(futures, col, progress, _stop_or_lost(client, stop),
                               spec.n_plants)
    pending = [f for f in futures if not f.done()]
    if pending:
        client.cancel(pending)
    n_done = int(sum(1 for a, _ in ranges if col.done[a]))
    failed = int(sum(1 for f in futures if f.status == "error"))
    counts = {"total": len(ranges), "done": n_done, "failed": failed,
              "cancelled": len(ranges) - n_done - failed}
    missing = [[a, b] for a, b in ranges if not col.done[a]]
    if missing and stopped is None:
        stopped = "chunks did not finish"
    return MonteCarloResult(spec, col.metrics, col.done, not missing and stopped is None,
                            stopped, counts, missing, label, n_workers,
                            time.perf_counter() - t0, col.worker_time_s, col.steps, errors)


class _StopOrLost:
    """The stop request, or the client's connection to the scheduler gone (``reason``)."""

    def __init__(self, client: Any, stop: Callable[[], bool] | None):
        self.client, self.stop, self.reason = client, stop, "stop requested"

    def __call__(self) -> bool:
        if self.stop is not None and self.stop():
            return True
        if getattr(self.client, "status", "running") in ("closed", "closing"):
            self.reason = "the connection to the scheduler was lost"
            return True
        return False


def _stop_or_lost(client: Any, stop: Callable[[], bool] | None) -> "_StopOrLost":
    return _StopOrLost(client, stop)


def _collect(futures: dict, col: _Collector, progress: Callable[[int, int], None] | None,
             stop: Callable[[], bool] | None, total: int) -> tuple[str | None, list]:
    """Wait for the chunks, adding each result as it arrives; returns (why it stopped, errors).

    Polls (``_POLL_S``) so that a stop request or Ctrl-C is seen within a fraction of a second
    even while a long chunk runs."""
    waiting = set(futures)
    errors: list[str] = []
    try:
        while waiting:
            if stop is not None and stop():
                return getattr(stop, "reason", "stop requested"), errors
            ready = [f for f in waiting if f.done()]
            if not ready:
                time.sleep(_POLL_S)
                continue
            for f in ready:
                waiting.discard(f)
                if f.status == "finished":
                    col.add(f.result())
                    f.release()  # the worker may forget the chunk's result
                    if progress is not None:
                        progress(int(np.count_nonzero(col.done)), total)
                else:
                    errors.append(_failure(f, futures[f]))
        return (f"{len(errors)} chunk(s) failed: {errors[0]}" if errors else None), errors
    except KeyboardInterrupt:
        return "interrupted", errors


def _failure(f: Any, rng: tuple[int, int]) -> str:
    """One line for a chunk that did not finish (the worker's error, a lost worker)."""
    where = f"plants {rng[0]}-{rng[1] - 1}"
    try:
        exc = f.exception(timeout=1)
    except Exception as e:  # cancelled futures raise here
        exc = e
    if exc is None:  # cancelled or lost without an error of its own
        return f"{where}: {f.status}"
    return f"{where}: {exc.__class__.__name__}: " + " ".join(str(exc).split())[:200]


# --------------------------------------------------------------------------- the document

def summarise(values: np.ndarray) -> dict:
    """median, 95th percentile, max, min and mean of the finite values, and how many are not
    finite (as the report's Monte Carlo section)."""
    v = np.asarray(values, dtype=float)
    f = v[np.isfinite(v)]
    if f.size == 0:
        return {"median": None, "p95": None, "max": None, "min": None, "mean": None,
                "n_nonfinite": int(v.size)}
    return {"median": float(np.median(f)), "p95": float(np.percentile(f, 95)),
            "max": float(f.max()), "min": float(f.min()), "mean": float(f.mean()),
            "n_nonfinite": int(v.size - f.size)}


#: quantiles of every distribution [%]
QUANTILES = (1, 5, 25, 50, 75, 95, 99)
#: histogram bins of every distribution
HIST_BINS = 40


def distribution(values: np.ndarray) -> dict:
    """The distribution of the finite values: quantiles and a histogram (``edges`` has one
    more entry than ``counts``)."""
    v = np.asarray(values, dtype=float)
    f = v[np.isfinite(v)]
    if f.size == 0:
        return {"quantiles": None, "edges": [], "counts": []}
    counts, edges = np.histogram(f, bins=HIST_BINS)
    return {"quantiles": {f"p{q}": float(x) for q, x in zip(QUANTILES,
                                                           np.percentile(f, QUANTILES))},
            "edges": [float(e) for e in edges], "counts": [int(c) for c in counts]}


def montecarlo_document(result: MonteCarloResult, *, setup: dict) -> dict:
    """The JSON document of a Monte Carlo: how it ran, the summary and the distributions.

    ``summary`` and ``distributions`` cover the plants that ran only; ``complete`` is False
    whenever a plant did not run (``counts`` and ``missing`` say which).
    """
    done = result.done
    n_done = int(np.count_nonzero(done))
    m = {k: v[done] for k, v in result.metrics.items()}
    summary: dict = {k: summarise(m[k]) for k in SUMMARY_METRICS if k in m}
    if n_done:
        summary["completed_fraction"] = float(np.mean(m["completed"]))
        summary["fallback_fraction"] = float(np.mean(m["fallback"]))
    wall = result.time_s
    spec = result.spec
    return {
        "kind": "chairpilot.montecarlo",
        "schema_version": 1,
        "complete": bool(result.complete),
        "stopped": result.stopped,
        "counts": {"plants_requested": spec.n_plants, "plants_done": n_done,
                   "plants_missing": spec.n_plants - n_done, "chunks": dict(result.chunks)},
        "missing": [list(r) for r in result.missing],
        "errors": list(result.errors[:20]),
        "setup": {**setup, "plants": spec.n_plants, "corners": spec.corners, "seed": spec.seed,
                  "controller": spec.controller, "chunk": spec.chunk,
                  "record_every": spec.record_every, "tail_s": spec.tail_s,
                  "periods_per_chair": result.steps,
                  "seeding": "plant i: numpy default_rng(SeedSequence((seed, i))); a random "
                             "corner for i < corners, a uniform sample otherwise"},
        "scheduler": {"name": result.scheduler, "workers": result.n_workers},
        "timing": {"wall_s": round(wall, 3), "worker_s": round(result.worker_time_s, 3),
                   "plants_per_s": round(n_done / wall, 3) if wall > 0 else None,
                   "plants_per_s_per_worker": (round(n_done / result.worker_time_s, 3)
                                               if result.worker_time_s > 0 else None)},
        "summary": summary,
        "distributions": {k: distribution(m[k]) for k in SUMMARY_METRICS if k in m},
    }


def plants_table(result: MonteCarloResult) -> str:
    """The per-plant metrics of the plants that ran as CSV text (``plant`` = the index i;
    ``nan`` for a diverged chair; ``repr`` precision, so two runs compare exactly)."""
    names = list(result.metrics)
    lines = [",".join(["plant", *names])]
    cols = [result.metrics[k] for k in names]
    for i in np.flatnonzero(result.done):
        lines.append(",".join([str(int(i)), *(_cell(c[i]) for c in cols)]))
    return "\n".join(lines) + "\n"


def _cell(x: Any) -> str:
    if isinstance(x, (bool, np.bool_)):
        return "1" if x else "0"
    return repr(float(x))
