"""Figures of a run log: the CSV that ``chairpilot simulate --log`` and ``chairpilot run --log``
write (:mod:`chairpilot.runtime.log`; every column is described in ``docs/log.md``).

* :func:`load_run_log` reads and validates a log into a :class:`RunLog` (one line naming the
  file, the line and the column for anything that is not a chairpilot run log);
* :func:`summarise` gives the :class:`LogSummary`: duration, cross-track error, final state and
  mode, the fault flags seen;
* :func:`log_figure` draws every panel stacked in one figure; :func:`path_figure` and
  :func:`signals_figure` draw the same panels as two figures (the HTML page);
* :func:`write_log_plot` is the work behind ``chairpilot plot``: one PNG, or a self-contained
  HTML page (figures inlined as base64 PNG, and the summary table), written atomically.

The panels: the path in the plane (the logged reference, the odometry pose and, in a simulated
log, the chair's true pose; with ``door`` the door task's wall and the chair's footprint), the
cross-track error over time (distance to the logged reference path, for each pose), v and w
against their targets (reference, tracker target, limited target), the drive inputs (chair
inputs u1, u2 and the loop outputs u_v, u_w), the supervisor's lifecycle state and mode as a
step plot, and one row per flag bit raised (``chairpilot.runtime.supervisor.FLAG_*``) and per bad encoder
frame. A log of a real chair has no ground truth; its figures show the odometry alone.

matplotlib (Agg, object-oriented API, no pyplot state) is imported inside the functions.

Example
-------
>>> summary = write_log_plot("build/door.csv", "build/door.html")    # doctest: +SKIP
>>> summary.max_cross_track_m, summary.faults                        # doctest: +SKIP
(0.035, ())
"""

from __future__ import annotations

import base64
import csv
import dataclasses
import functools
import html
import io
import math
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from types import MappingProxyType

import numpy as np

from chairpilot.runtime.collision import Action, MonitorConfig
from chairpilot.runtime.atomicfile import OutputError, check_output_path, write_bytes_atomic, \
    write_text_atomic
from chairpilot.runtime.log import LogError, read_log
from chairpilot.runtime.mcaplog import read_mcap_log
from chairpilot.runtime.loop import FAULT_FLAGS, StepRecord
from chairpilot.runtime.metrics import extended_path, footprint_corners, min_door_clearance, \
    point_to_polyline
from chairpilot.runtime.supervisor import FRAME_BAD, FRAME_MISSING, Lifecycle, Mode, flag_names
from chairpilot.runtime.trajectory import Door, Footprint
from chairpilot.runtime.world import World
from chairpilot.simulation.harness import TRUTH_FIELDS

__all__ = ["REQUIRED_COLUMNS", "OUTPUT_KINDS", "CHORD_TOLERANCE", "CHORD_SPACING", "RunLog", "LogSummary", "load_run_log",
           "cross_track", "reference_polyline", "flag_label", "summarise", "draw_path", "draw_cross_track", "draw_v",
           "draw_w", "draw_drive_inputs", "draw_supervisor", "draw_flags", "log_figure",
           "path_figure", "signals_figure", "png_bytes", "log_page_html", "output_kind",
           "write_log_plot"]

#: the columns a log needs to be plotted (the others of ``chairpilot.runtime.loop.StepRecord`` and the
#: ground truth add traces when present)
REQUIRED_COLUMNS = ("t", "x_r", "y_r", "x", "y", "v", "w", "v_c", "w_c", "u1", "u2", "state",
                    "mode", "flags")
#: the output kinds by file extension
OUTPUT_KINDS = {".png": "png", ".html": "html", ".htm": "html"}

_TEXT_COLUMNS = ("state", "mode", "monitor")
#: the numeric columns the plot reads when present
_NUMERIC = tuple(c for c in (*StepRecord._fields, *TRUTH_FIELDS) if c not in _TEXT_COLUMNS)
_STATE_VALUES = tuple(s.value for s in Lifecycle)
_MODE_VALUES = tuple(m.value for m in Mode)
_MONITOR_VALUES = tuple(a.value for a in Action)
_FLAG_BITS = 32  # flags are a bit set of at most this many bits
DPI = 100
COLOURS = {"reference": "0.35", "odometry": "#1f6fb4", "true": "#d9541e", "target": "k",
           "tracker": "#2e8b57", "fault": "#c0392b", "info": "#5b7a99"}


# --------------------------------------------------------------------------- reading

@dataclass(frozen=True)
class RunLog:
    """A validated run log.

    Attributes
    ----------
    source : the file it was read from
    columns : every numeric column by name (float arrays, NaN for empty cells)
    state : (n,) the supervisor's lifecycle state per row (``chairpilot.runtime.supervisor.Lifecycle``
        values)
    mode : (n,) the mode inside ACTIVE ("" outside; ``chairpilot.runtime.supervisor.Mode`` values)
    flags : (n,) int, the bits of ``chairpilot.runtime.supervisor.FLAG_*``
    cut_line : the line of a log cut off mid-row (a killed run: its last line has no line
        end), left out; None for a complete log
    monitor : (n,) the collision monitor's action per row (``chairpilot.runtime.collision.Action``
        values, "" without a monitor; all "" in a log without the column)
    """

    source: str
    columns: Mapping[str, np.ndarray]
    state: np.ndarray
    mode: np.ndarray
    flags: np.ndarray
    cut_line: int | None = None
    monitor: np.ndarray | None = None

    @property
    def name(self) -> str:
        """The log's file name."""
        return Path(self.source).name

    @property
    def t(self) -> np.ndarray:
        """Loop time [s]."""
        return self.columns["t"]

    @property
    def rows(self) -> int:
        """Periods logged."""
        return len(self.t)

    @property
    def ground_truth(self) -> bool:
        """The log holds the simulated chair's true pose (x_true, y_true)."""
        return "x_true" in self.columns and "y_true" in self.columns

    def get(self, name: str) -> np.ndarray | None:
        """A numeric column, or None when the log does not have it."""
        return self.columns.get(name)

    def reference_xy(self) -> np.ndarray:
        """(m, 2) the logged reference positions (x_r, y_r) [m], finite rows only."""
        xy = np.column_stack([self.columns["x_r"], self.columns["y_r"]])
        return xy[np.isfinite(xy).all(axis=1)]

    def poses(self) -> dict[str, np.ndarray]:
        """{"odometry": (n, 3)[, "true": (n, 3)]}: x [m], y [m], theta [rad] (NaN when the log
        has no heading)."""
        out = {"odometry": self._pose("x", "y", "theta")}
        if self.ground_truth:
            out["true"] = self._pose("x_true", "y_true", "theta_true")
        return out

    @functools.cached_property
    def cross_track_m(self) -> dict[str, np.ndarray]:
        """:func:`cross_track` of this log (computed on first use) [m]."""
        return _cross_track(self)

    def _pose(self, x: str, y: str, theta: str) -> np.ndarray:
        th = self.columns.get(theta)
        return np.column_stack([self.columns[x], self.columns[y],
                                th if th is not None else np.full(self.rows, np.nan)])


def _not_a_number(p: Path, name: str, cells: np.ndarray) -> LogError:
    for i, cell in enumerate(cells):
        if cell == "":
            continue  # an empty cell is NaN
        try:
            float(cell)
        except ValueError:
            return LogError(f"{p}: line {i + 2}: column {name}: {str(cell)!r} is not a number")
    return LogError(f"{p}: column {name} is not numeric")  # pragma: no cover - read_log's rule


def _check_header(p: Path, header: list[str]) -> None:
    need, names = set(REQUIRED_COLUMNS), set(header)
    if "t" not in names or len(need & names) < len(need) // 2:
        head = ", ".join(header[:6]) + (", ..." if len(header) > 6 else "")
        raise LogError(f"{p}: not a chairpilot run log (its columns are {head}; a run log "
                       f"written by `chairpilot simulate --log` has {', '.join(REQUIRED_COLUMNS)}"
                       ", ...)")
    missing = [c for c in REQUIRED_COLUMNS if c not in names]
    if missing:
        raise LogError(f"{p}: missing column{'s' if len(missing) > 1 else ''} "
                       f"{', '.join(missing)} (see docs/log.md)")


def _numeric_columns(p: Path, raw: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    out = {}
    for name in _NUMERIC:
        col = raw.get(name)
        if col is None:
            continue
        if col.dtype.kind not in "fiu":
            raise _not_a_number(p, name, col)
        out[name] = col.astype(float)
    t = out["t"]
    bad = np.flatnonzero(~np.isfinite(t))
    if bad.size:
        raise LogError(f"{p}: line {bad[0] + 2}: column t: {t[bad[0]]:g} is not a finite time")
    return out


def _text_column(p: Path, name: str, col: np.ndarray, allowed: tuple[str, ...]) -> np.ndarray:
    if col.dtype.kind == "f" and np.all(np.isnan(col)):
        col = np.full(len(col), "", dtype=str)  # every cell empty (read as NaN)
    col = col.astype(str)
    bad = np.flatnonzero(~np.isin(col, allowed))
    if bad.size:
        expected = ", ".join(repr(a) for a in allowed)
        what = "collision monitor action" if name == "monitor" else f"supervisor {name}"
        raise LogError(f"{p}: line {bad[0] + 2}: column {name}: {str(col[bad[0]])!r} is not a "
                       f"{what} (expected one of {expected})")
    return col


def _flag_column(p: Path, col: np.ndarray) -> np.ndarray:
    ok = np.isfinite(col) & (col >= 0) & (col < 2.0 ** _FLAG_BITS) & (col == np.round(col))
    bad = np.flatnonzero(~ok)
    if bad.size:
        raise LogError(f"{p}: line {bad[0] + 2}: column flags: {col[bad[0]]:g} is not a set of "
                       "flag bits (a non-negative integer)")
    return col.astype(np.int64)


def _ends_mid_row(p: Path) -> bool:
    """The file's last line has no line end: the writer was stopped mid-row."""
    try:
        with open(p, "rb") as f:
            f.seek(0, 2)
            if f.tell() == 0:
                return False
            f.seek(-1, 2)
            return f.read(1) not in (b"\n", b"\r")
    except OSError:
        return False  # read_log names the problem


def _read_complete_rows(p: Path) -> tuple[dict[str, np.ndarray], int]:
    """The columns of a log cut off mid-row, without its last (partial) line, and that
    line's number; cells become columns by :func:`chairpilot.runtime.log.read_log`'s rule (float where
    every cell is a number, empty cells NaN; text otherwise)."""
    try:
        with open(p, newline="") as f:
            rows = list(csv.reader(f))
    except (OSError, UnicodeDecodeError):
        return read_log(p), 0  # its one-line error
    cut = len(rows)
    rows = rows[:-1]
    if not rows or not rows[0]:
        raise LogError(f"{p}: line 1: missing header")
    header = rows[0]
    for i, row in enumerate(rows[1:], start=2):
        if len(row) != len(header):
            raise LogError(f"{p}: line {i}: {len(row)} cells, expected {len(header)}")
    out: dict[str, np.ndarray] = {}
    for j, name in enumerate(header):
        cells = [row[j] for row in rows[1:]]
        try:
            out[name] = np.array([float(x) if x != "" else np.nan for x in cells], dtype=float)
        except ValueError:
            out[name] = np.array(cells, dtype=str)
    return out, cut


def load_run_log(path: str | Path) -> RunLog:
    """Read and validate a run log.

    Parameters
    ----------
    path : the CSV written by ``chairpilot simulate --log`` or ``chairpilot run --log``, or the
        MCAP file they write for a ``.mcap`` path (its ``/log`` channel)

    Returns
    -------
    RunLog

    Raises
    ------
    chairpilot.runtime.log.LogError
        the file is missing or unreadable, is not a run log, lacks one of
        :data:`REQUIRED_COLUMNS`, has no rows, or a cell is not what its column holds (the
        message names the file, the line and the column). A log whose last line has no line
        end (a run killed mid-row) is read without that line (``cut_line``).
    """
    p = Path(path)
    if p.is_dir():
        raise LogError(f"{p}: is a directory, not a run log")
    cut: int | None = None
    if p.suffix.lower() == ".mcap":
        raw = read_mcap_log(p)
    elif _ends_mid_row(p):  # a killed run: the rows before its last line are drawn
        raw, cut = _read_complete_rows(p)
    else:
        raw = read_log(p)
    _check_header(p, list(raw))
    if len(raw["t"]) == 0:
        raise LogError(f"{p}: the log has a header but no "
                       + ("complete rows (it is cut off at line 2)" if cut else "rows"))
    cols = _numeric_columns(p, raw)
    state = _text_column(p, "state", raw["state"], _STATE_VALUES)
    mode = _text_column(p, "mode", raw["mode"], ("", *_MODE_VALUES))
    flags = _flag_column(p, cols.pop("flags"))
    monitor = (_text_column(p, "monitor", raw["monitor"], ("", *_MONITOR_VALUES))
               if "monitor" in raw else np.full(len(state), "", dtype=str))
    return RunLog(source=str(p), columns=MappingProxyType(cols), state=state, mode=mode,
                  flags=flags, cut_line=cut, monitor=monitor)


# --------------------------------------------------------------------------- numbers

#: [m] largest distance of the simplified reference polyline from the logged samples
CHORD_TOLERANCE = 1e-4
#: [m] longest straight piece of the simplified reference polyline
CHORD_SPACING = 0.2


def reference_polyline(log: RunLog, *, tolerance: float = CHORD_TOLERANCE,
                       spacing: float = CHORD_SPACING) -> np.ndarray:
    """The logged reference path as a polyline (m, 2) [m], simplified for the distances.

    A reference sample is kept when the chord from the last kept one would stray more than
    ``tolerance`` from the arc between them (chord length L times heading change dtheta
    >= 8 tolerance, with the logged heading theta_r) or is ``spacing`` long; the first and the
    last are always kept. The loop logs the reference every period (about 1 cm apart at walking
    speed), and an hour of laps would otherwise give hundreds of thousands of overlapping
    segments to search.
    """
    xy = np.column_stack([log.columns["x_r"], log.columns["y_r"]])
    theta = log.get("theta_r")
    ok = np.isfinite(xy).all(axis=1) & (np.isfinite(theta) if theta is not None else True)
    xy = xy[ok]
    if theta is None or len(xy) < 3:
        return xy
    th = theta[ok]
    keep = [0]
    x0, y0, t0 = xy[0, 0], xy[0, 1], th[0]
    for i in range(1, len(xy) - 1):
        d = math.hypot(xy[i, 0] - x0, xy[i, 1] - y0)
        if d >= spacing or d * abs(th[i] - t0) >= 8.0 * tolerance:
            keep.append(i)
            x0, y0, t0 = xy[i, 0], xy[i, 1], th[i]
    keep.append(len(xy) - 1)
    return xy[keep]


def cross_track(log: RunLog) -> dict[str, np.ndarray]:
    """Cross-track error per row [m]: the distance of each pose to the logged reference path.

    The reference path is :func:`reference_polyline` with its ends extended straight (as
    :func:`chairpilot.runtime.metrics.path_metrics` does), so that running past the end is not counted as
    lateral error. Computed once per log. Returns {"odometry": (n,)[, "true": (n,)]}.
    """
    return log.cross_track_m


def _cross_track(log: RunLog) -> dict[str, np.ndarray]:
    poly = reference_polyline(log)
    ref = extended_path(poly) if poly.size else None
    out = {}
    for label, q in log.poses().items():
        out[label] = (point_to_polyline(q[:, :2], ref) if ref is not None
                      else np.full(log.rows, np.nan))
    return out


@dataclass(frozen=True)
class LogSummary:
    """The summary numbers of a run log.

    Attributes
    ----------
    source : the log file
    out : the figure or page written ("" when not written)
    rows : periods logged
    duration_s : last minus first loop time [s]
    ground_truth : the log holds the simulated chair's true pose
    max_cross_track_m, rms_cross_track_m : of the true pose when recorded, else of the
        odometry pose [m] (NaN without a reference)
    max_cross_track_odometry_m : of the odometry pose [m]
    final_state, final_mode : the supervisor's state and mode in the last row
    faults : names of the fault flags raised (``chairpilot.runtime.loop.FAULT_FLAGS``), in bit order
    flags : names of every flag raised, in bit order
    first_fault_s : loop time of the first fault flag [s] (None: none)
    bad_frames, missing_frames : encoder frames classified bad / missing
    min_door_clearance_m : smallest footprint-to-door-frame distance [m] (with a door)
    cut_line, end_s : for a log cut off mid-row, the line left out and the loop time of the
        last complete row [s]
    """

    source: str
    rows: int
    duration_s: float
    ground_truth: bool
    max_cross_track_m: float
    rms_cross_track_m: float
    max_cross_track_odometry_m: float
    final_state: str
    final_mode: str
    faults: tuple[str, ...]
    flags: tuple[str, ...]
    first_fault_s: float | None
    bad_frames: int
    missing_frames: int
    min_door_clearance_m: float | None = None
    out: str = ""
    cut_line: int | None = None
    end_s: float | None = None

    def table(self) -> list[tuple[str, str]]:
        """(label, value) rows for the HTML page."""
        pose = "true pose" if self.ground_truth else "odometry"
        rows = [("log", self.source), ("periods", f"{self.rows}"),
                *([("cut off", self.cut_text())] if self.cut_line is not None else []),
                ("duration", f"{self.duration_s:.2f} s"),
                ("ground truth", "yes (simulated chair)" if self.ground_truth else
                 "no (odometry only)"),
                (f"max cross-track ({pose})", _cm(self.max_cross_track_m)),
                (f"rms cross-track ({pose})", _cm(self.rms_cross_track_m))]
        if self.ground_truth:
            rows.append(("max cross-track (odometry)", _cm(self.max_cross_track_odometry_m)))
        if self.min_door_clearance_m is not None:
            rows.append(("min door clearance", _cm(self.min_door_clearance_m)))
        rows += [("final state", self.final_state),
                 ("final mode", self.final_mode or "(none: not active)"),
                 ("faults seen", ", ".join(self.faults) or "none"),
                 ("first fault flag", "never" if self.first_fault_s is None
                  else f"t = {_seconds(self.first_fault_s)} s"),
                 ("flags raised", ", ".join(self.flags) or "none"),
                 ("encoder frames bad / missing", f"{self.bad_frames} / {self.missing_frames}")]
        return rows

    def cut_text(self) -> str:
        """Where a cut-off log ends, in words ("" for a complete log)."""
        if self.cut_line is None:
            return ""
        return (f"the log ends mid-row at line {self.cut_line} (a run stopped while writing); "
                f"drawn up to t = {_seconds(self.end_s or 0.0)} s")

    def line(self) -> str:
        """One line for the terminal."""
        pose = "true" if self.ground_truth else "odometry"
        final = self.final_state + (f"/{self.final_mode}" if self.final_mode else "")
        return (f"{self.rows} periods, {self.duration_s:.2f} s, max cross-track "
                f"{_cm(self.max_cross_track_m)} ({pose}), final {final}, faults: "
                f"{', '.join(self.faults) or 'none'}"
                + (f"; {self.cut_text()}" if self.cut_line is not None else ""))


def _seconds(x: float) -> str:
    """``x`` [s] with two decimals, never "-0.00"."""
    return f"{round(x, 2) + 0.0:.2f}"


def _cm(x: float) -> str:
    return "n/a" if not math.isfinite(x) else f"{100 * x:.2f} cm"


def _finite_stat(x: np.ndarray, how: str) -> float:
    x = x[np.isfinite(x)]
    if x.size == 0:
        return math.nan
    return float(np.max(x)) if how == "max" else float(np.sqrt(np.mean(x * x)))


def _flags_seen(flags: np.ndarray) -> tuple[int, ...]:
    """Bit numbers set in any row, ascending."""
    union = int(np.bitwise_or.reduce(flags)) if flags.size else 0
    return tuple(i for i in range(_FLAG_BITS) if union >> i & 1)


def flag_label(bit: int) -> str:
    """The flag's name (``chairpilot.runtime.supervisor.flag_names``) or ``bit N`` for an unknown bit."""
    names = flag_names(1 << bit)
    return names[0] if names else f"bit {bit}"


def _door_pose(log: RunLog) -> np.ndarray:
    poses = log.poses()
    return poses.get("true", poses["odometry"])


def summarise(log: RunLog, *, door: Door | None = None,
              footprint: Footprint = Footprint()) -> LogSummary:
    """The summary numbers of ``log`` (see :class:`LogSummary`); ``door`` adds the smallest
    door clearance of the true pose (the odometry pose without ground truth)."""
    ct = cross_track(log)
    main = ct.get("true", ct["odometry"])
    bits = _flags_seen(log.flags)
    fault_rows = np.flatnonzero(log.flags & FAULT_FLAGS)
    frame = log.get("frame")
    clearance = None
    if door is not None:
        q = _door_pose(log)
        q = q[np.isfinite(q).all(axis=1)]
        clearance = float(min_door_clearance(q, door, footprint)) if len(q) else math.nan
    return LogSummary(
        source=log.source, rows=log.rows, duration_s=float(log.t[-1] - log.t[0]),
        ground_truth=log.ground_truth, max_cross_track_m=_finite_stat(main, "max"),
        rms_cross_track_m=_finite_stat(main, "rms"),
        max_cross_track_odometry_m=_finite_stat(ct["odometry"], "max"),
        final_state=str(log.state[-1]), final_mode=str(log.mode[-1]),
        faults=tuple(flag_label(b) for b in bits if FAULT_FLAGS >> b & 1),
        flags=tuple(flag_label(b) for b in bits),
        first_fault_s=float(log.t[fault_rows[0]]) if fault_rows.size else None,
        bad_frames=int(np.sum(frame == FRAME_BAD)) if frame is not None else 0,
        missing_frames=int(np.sum(frame == FRAME_MISSING)) if frame is not None else 0,
        min_door_clearance_m=clearance, cut_line=log.cut_line,
        end_s=float(log.t[-1]) if log.cut_line is not None else None)


# --------------------------------------------------------------------------- panels

def _figure(width: float, height: float):
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(width, height), dpi=DPI, layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def _legend(ax) -> None:
    """The legend outside the axes, on the right (it never hides a trace)."""
    if ax.get_legend_handles_labels()[0]:
        ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=7, frameon=False,
                  borderaxespad=0.0)


def _style(ax, ylabel: str) -> None:
    ax.set_ylabel(ylabel)
    ax.grid(True, lw=0.3, alpha=0.6)
    _legend(ax)


def _door_frame(ax, door: Door, extent: float = 3.0) -> None:
    lo, hi = door.posts
    ax.plot([door.wall_x] * 2, [lo - extent, lo], color="k", lw=3, solid_capstyle="butt",
            label="door frame")
    ax.plot([door.wall_x] * 2, [hi, hi + extent], color="k", lw=3, solid_capstyle="butt")


def _footprints(ax, q: np.ndarray, door: Door, footprint: Footprint, colour: str,
                every_m: float = 0.8) -> None:
    q = q[np.isfinite(q).all(axis=1)]
    if len(q) < 2:
        return
    travelled = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(q[:, :2], axis=0).T))])
    marks = np.arange(0.0, travelled[-1] + 1e-9, every_m)
    idx = set(np.unique(np.searchsorted(travelled, marks)).clip(0, len(q) - 1).tolist())
    k_door = int(np.argmin(np.abs(q[:, 0] - door.wall_x)))
    if abs(q[k_door, 0] - door.wall_x) > footprint.length:
        k_door = -1  # the chair never reached the wall: no footprint "at the door"
    else:
        idx.add(k_door)
    for i, k in enumerate(sorted(idx)):
        c = footprint_corners(q[k], footprint)[0]
        c = np.vstack([c, c[:1]])
        at_door = k == k_door
        ax.plot(c[:, 0], c[:, 1], color=colour, lw=1.0 if at_door else 0.5,
                alpha=1.0 if at_door else 0.5, label="footprint" if i == 0 else None)


def _world_map(ax, log: RunLog, world: World, footprint: Footprint) -> None:
    """The world's obstacles, and where the collision monitor started a stop: the footprint,
    its stop zone and the scan a lidar at that pose sees (cast from the world)."""
    from chairpilot.simulation.lidar import Lidar

    for i, o in enumerate(world.obstacles):
        xy = np.asarray(o.polygon + o.polygon[:1])
        ax.fill(xy[:, 0], xy[:, 1], color="0.75", ec="0.35", lw=0.6,
                label="obstacles (world)" if i == 0 else None)
    poses = log.poses()
    q = poses.get("true", poses["odometry"])
    act = log.monitor if log.monitor is not None else np.full(len(q), "")
    stop = act == Action.STOP.value
    starts = np.flatnonzero(stop & ~np.r_[False, stop[:-1]])[:6]
    margin = MonitorConfig().stop_margin
    grown = Footprint(width=footprint.width + 2 * margin, length=footprint.length + 2 * margin,
                      axle_from_rear=footprint.axle_from_rear + margin)
    lidar = Lidar(world, noise_m=0.0)
    for n, k in enumerate(starts):
        pose = tuple(q[k, :3])
        for fp, style, label in ((footprint, "-", "footprint at a monitor stop"),
                                 (grown, ":", "stop zone")):
            c = footprint_corners(np.asarray(pose)[None], fp)[0]
            c = np.vstack([c, c[:1]])
            ax.plot(c[:, 0], c[:, 1], ls=style, color=COLOURS["fault"], lw=0.9,
                    label=label if n == 0 else None)
        scan = lidar.measure(0.0, pose)
        hit = np.isfinite(scan.ranges)
        a = scan.angles[hit] + pose[2]
        ax.plot(pose[0] + scan.ranges[hit] * np.cos(a), pose[1] + scan.ranges[hit] * np.sin(a),
                ".", ms=1.5, color=COLOURS["info"], label="scan there" if n == 0 else None)


def draw_path(ax, log: RunLog, *, door: Door | None = None,
              footprint: Footprint = Footprint(), world: World | None = None) -> None:
    """The path in the plane: reference, odometry pose and (simulated) true pose [m]; with
    ``world`` its obstacles and, where the collision monitor stopped, the zones and the scan."""
    if world is not None:
        _world_map(ax, log, world, footprint)
    ref = log.reference_xy()
    ax.plot(ref[:, 0], ref[:, 1], color=COLOURS["reference"], lw=1.2, ls="--",
            label="reference (x_r, y_r)")
    poses = log.poses()
    ax.plot(poses["odometry"][:, 0], poses["odometry"][:, 1], color=COLOURS["odometry"],
            lw=1.2, label="odometry (x, y)")
    if "true" in poses:
        ax.plot(poses["true"][:, 0], poses["true"][:, 1], color=COLOURS["true"], lw=1.2,
                label="true pose (x_true, y_true)")
    main = poses.get("true", poses["odometry"])
    ax.plot(main[:1, 0], main[:1, 1], "o", color="k", ms=5, label="start")
    ax.plot(main[-1:, 0], main[-1:, 1], "s", color="k", ms=5, mfc="none", label="end")
    fault = np.flatnonzero(log.flags & FAULT_FLAGS)
    if fault.size:
        k = fault[0]
        ax.plot([main[k, 0]], [main[k, 1]], "X", color=COLOURS["fault"], ms=9,
                label=f"first fault flag (t = {log.t[k]:.2f} s)")
    if door is not None:
        _door_frame(ax, door)
        _footprints(ax, _door_pose(log), door, footprint, COLOURS["true" if "true" in poses
                                                                  else "odometry"])
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.grid(True, lw=0.3, alpha=0.6)
    _legend(ax)


def _fault_line(ax, log: RunLog) -> None:
    fault = np.flatnonzero(log.flags & FAULT_FLAGS)
    if fault.size:
        ax.axvline(log.t[fault[0]], color=COLOURS["fault"], lw=0.9, ls=":")


def draw_cross_track(ax, log: RunLog) -> None:
    """Cross-track error over time [cm] of each pose."""
    for label, ct in cross_track(log).items():
        name = "true pose" if label == "true" else "odometry"
        finite = ct[np.isfinite(ct)]
        peak = f", max {100 * finite.max():.2f} cm" if finite.size else ""
        ax.plot(log.t, 100 * ct, color=COLOURS[label], lw=1.0, label=f"{name}{peak}")
    _fault_line(ax, log)
    _style(ax, "cross-track [cm]")


def _draw_velocity(ax, log: RunLog, sym: str, unit: str) -> None:
    traces = ((f"{sym}_r", "reference", COLOURS["reference"], ":", 1.0),
              (f"{sym}_t", "tracker target", COLOURS["tracker"], "--", 0.9),
              (f"{sym}_c", "limited target", COLOURS["target"], "-", 0.8),
              (sym, "measured (odometry)", COLOURS["odometry"], "-", 1.1),
              (f"{sym}_true", "true", COLOURS["true"], "-", 0.9))
    for col, label, colour, ls, lw in traces:
        y = log.get(col)
        if y is not None:
            ax.plot(log.t, y, color=colour, ls=ls, lw=lw, label=f"{col}: {label}")
    _fault_line(ax, log)
    _style(ax, f"{sym} [{unit}]")


def draw_v(ax, log: RunLog) -> None:
    """Linear speed and its targets [m/s]."""
    _draw_velocity(ax, log, "v", "m/s")


def draw_w(ax, log: RunLog) -> None:
    """Angular speed and its targets [rad/s]."""
    _draw_velocity(ax, log, "w", "rad/s")


def _spans(mask: np.ndarray) -> list[tuple[int, int]]:
    """(first, last) row indices of each run of True in ``mask``."""
    m = np.concatenate([[False], np.asarray(mask, bool), [False]])
    edges = np.flatnonzero(np.diff(m.astype(np.int8)))
    return list(zip(edges[::2], edges[1::2] - 1))


def _bar(ax, log: RunLog, mask: np.ndarray, y: float, colour: str, height: float = 0.6) -> None:
    t = log.t
    dt = float(np.median(np.diff(t))) if len(t) > 1 else 0.02
    spans = [(t[a], max(t[b] - t[a] + dt, dt)) for a, b in _spans(mask)]
    if spans:
        ax.broken_barh(spans, (y - height / 2, height), facecolors=colour, edgecolors=colour,
                       linewidth=0.6)
        ax.plot([s for s, _ in spans], [y] * len(spans), "|", color=colour, ms=8, mew=1.2)


def draw_drive_inputs(ax, log: RunLog) -> None:
    """Chair inputs u1, u2 and loop outputs u_v, u_w [input units]; shaded where the drive is
    disabled (enable = 0)."""
    traces = (("u1", "chair input 1", "#1f6fb4", "-"), ("u2", "chair input 2", "#d9541e", "-"),
              ("u_v", "v-loop output", "#1f6fb4", ":"), ("u_w", "w-loop output", "#d9541e", ":"))
    for col, label, colour, ls in traces:
        y = log.get(col)
        if y is not None:
            ax.plot(log.t, y, color=colour, ls=ls, lw=1.0, label=f"{col}: {label}")
    enable = log.get("enable")
    if enable is not None:
        t = log.t
        for i, (a, b) in enumerate(_spans(enable < 0.5)):
            ax.axvspan(t[a], t[b], color="0.85", lw=0, zorder=0,
                       label="enable = 0 (brakes)" if i == 0 else None)
    _fault_line(ax, log)
    _style(ax, "drive input [input units]")


def _lifecycle_levels(log: RunLog) -> tuple[list[str], np.ndarray]:
    """Category names (bottom to top) and the level of each row for the state/mode plot."""
    names = [s for s in _STATE_VALUES if s not in (Lifecycle.ACTIVE, Lifecycle.FAULT)]
    names += [f"active: {m}" for m in _MODE_VALUES] + ["active", Lifecycle.FAULT.value]
    label = np.where(log.state == Lifecycle.ACTIVE.value,
                     np.char.add("active: ", log.mode.astype(str)), log.state)
    label = np.where(label == "active: ", "active", label)
    index = {n: i for i, n in enumerate(names)}
    return names, np.array([index[x] for x in label.tolist()], dtype=float)


def draw_supervisor(ax, log: RunLog) -> None:
    """The lifecycle state and mode as a step plot (ACTIVE split by mode)."""
    names, level = _lifecycle_levels(log)
    # every level, so that logs compare at a glance; "active" without a mode only when used
    shown = [i for i, n in enumerate(names) if n != "active" or np.any(level == i)]
    position = np.empty(len(names))
    position[shown] = np.arange(len(shown))
    ax.step(log.t, position[level.astype(int)], where="post", color="k", lw=1.2)
    fault = log.state == Lifecycle.FAULT.value
    for i, (a, b) in enumerate(_spans(fault)):
        ax.axvspan(log.t[a], log.t[b], color=COLOURS["fault"], alpha=0.15, lw=0,
                   label="FAULT (latched)" if i == 0 else None)
    ax.set_yticks(range(len(shown)), [names[i] for i in shown])
    ax.set_ylim(-0.6, len(shown) - 0.4)
    _fault_line(ax, log)
    _style(ax, "state / mode")


def _event_rows(log: RunLog) -> list[tuple[str, np.ndarray, str]]:
    rows = []
    for bit in _flags_seen(log.flags):
        colour = COLOURS["fault"] if FAULT_FLAGS >> bit & 1 else COLOURS["info"]
        rows.append((f"{flag_label(bit)} ({1 << bit})", (log.flags >> bit & 1) == 1, colour))
    frame = log.get("frame")
    if frame is not None:
        for code, name in ((FRAME_MISSING, "missing"), (FRAME_BAD, "bad")):
            mask = frame == code
            if mask.any():
                rows.append((f"frame = {code} ({name})", mask, COLOURS["fault"]))
    return rows


def draw_flags(ax, log: RunLog) -> None:
    """One row per flag bit raised (label: name and bit value) and per bad encoder frame."""
    rows = _event_rows(log)
    for i, (_, mask, colour) in enumerate(rows):
        _bar(ax, log, mask, float(i), colour)
    if rows:
        ax.set_yticks(range(len(rows)), [r[0] for r in rows])
        ax.set_ylim(len(rows) - 0.3, -0.7)  # the first bit on top
    else:
        ax.set_yticks([])
        ax.text(0.5, 0.5, "no supervisor flag raised, every encoder frame good",
                transform=ax.transAxes, ha="center", va="center", fontsize=9, color="0.3")
    ax.set_xlabel("t [s]")
    _fault_line(ax, log)
    ax.grid(True, axis="x", lw=0.3, alpha=0.6)
    ax.set_ylabel("flags (bit value)")
    if rows:
        from matplotlib.patches import Patch

        ax.legend(handles=[Patch(color=COLOURS["fault"], label="fault"),
                           Patch(color=COLOURS["info"], label="information")],
                  loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=7, frameon=False,
                  borderaxespad=0.0)


_TIME_PANELS = (draw_cross_track, draw_v, draw_w, draw_drive_inputs, draw_supervisor,
                draw_flags)


def _flag_panel_height(log: RunLog) -> float:
    return 0.6 + 0.22 * max(len(_event_rows(log)), 1)


def _time_panels(fig, grid, log: RunLog, first: int) -> None:
    axes: list = []
    for i, draw in enumerate(_TIME_PANELS):
        ax = fig.add_subplot(grid[first + i], sharex=axes[0] if axes else None)
        draw(ax, log)
        if draw is not draw_flags:
            ax.tick_params(labelbottom=False)
        axes.append(ax)
    axes[0].set_xlim(float(log.t[0]), float(log.t[-1]))


def _path_height(log: RunLog, door: Door | None = None) -> float:
    """[in] the path panel's height for its x-y extent in a 10 in wide figure."""
    extra = [] if door is None else [np.array([[door.wall_x, door.posts[0] - 1.0],
                                               [door.wall_x, door.posts[1] + 1.0]])]
    xy = np.vstack([q[:, :2] for q in log.poses().values()] + [log.reference_xy()] + extra)
    xy = xy[np.isfinite(xy).all(axis=1)]
    if not len(xy):
        return 4.0
    span = np.ptp(xy, axis=0) + 1.0
    return float(np.clip(8.0 * span[1] / span[0], 2.8, 6.0))


def _title(log: RunLog, summary: LogSummary) -> str:
    truth = "simulated chair, with ground truth" if log.ground_truth else "no ground truth"
    return f"run log {log.name} ({truth})\n{summary.line()}"


def log_figure(log: RunLog, *, summary: LogSummary | None = None, door: Door | None = None,
               footprint: Footprint = Footprint(), world: World | None = None):
    """Every panel stacked in one figure: the path, then the time panels on a shared t axis.

    Returns
    -------
    matplotlib.figure.Figure (Agg canvas)
    """
    summary = summary or summarise(log, door=door, footprint=footprint)
    heights = [_path_height(log, door), 2.0, 1.9, 1.9, 1.9, 1.8, _flag_panel_height(log)]
    fig = _figure(10.0, sum(heights) + 0.6)
    grid = fig.add_gridspec(len(heights), 1, height_ratios=heights)
    draw_path(fig.add_subplot(grid[0]), log, door=door, footprint=footprint, world=world)
    _time_panels(fig, grid, log, 1)
    fig.suptitle(_title(log, summary), fontsize=10)
    return fig


def path_figure(log: RunLog, *, door: Door | None = None, footprint: Footprint = Footprint(),
                world: World | None = None):
    """The path panel alone (the HTML page's first figure)."""
    fig = _figure(10.0, _path_height(log, door) + 0.6)
    draw_path(fig.add_subplot(), log, door=door, footprint=footprint, world=world)
    fig.suptitle(f"{log.name}: path in the plane", fontsize=10)
    return fig


def signals_figure(log: RunLog):
    """The time panels (cross-track, v, w, drive inputs, state/mode, flags) on a shared t."""
    heights = [2.0, 1.9, 1.9, 1.9, 1.8, _flag_panel_height(log)]
    fig = _figure(10.0, sum(heights) + 0.5)
    grid = fig.add_gridspec(len(heights), 1, height_ratios=heights)
    _time_panels(fig, grid, log, 0)
    fig.suptitle(f"{log.name}: signals over time", fontsize=10)
    return fig


def png_bytes(fig) -> bytes:
    """The figure rendered as PNG."""
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=DPI)
    return buf.getvalue()


# --------------------------------------------------------------------------- the page

_CSS = ("body{font-family:sans-serif;max-width:1040px;margin:1.5em auto;color:#222}"
        "table{border-collapse:collapse;margin:1em 0}td,th{border:1px solid #ccc;"
        "padding:3px 9px;text-align:left;font-size:14px}th{background:#f3f3f3}"
        "img{max-width:100%}figcaption{font-size:13px;color:#555}")


def log_page_html(log: RunLog, summary: LogSummary, figures: list[tuple[bytes, str]]) -> str:
    """A self-contained HTML page: the summary table and each (PNG, caption) inlined."""
    esc = html.escape
    rows = "".join(f"<tr><th>{esc(k)}</th><td>{esc(v)}</td></tr>" for k, v in summary.table())
    figs = "".join(
        f'<figure><img alt="{esc(cap)}" src="data:image/png;base64,'
        f'{base64.b64encode(png).decode("ascii")}"><figcaption>{esc(cap)}</figcaption></figure>'
        for png, cap in figures)
    return (f'<!DOCTYPE html>\n<html lang="en"><head><meta charset="utf-8">'
            f"<title>chairpilot run log {esc(log.name)}</title><style>{_CSS}</style></head>"
            f"<body><h1>Run log {esc(log.name)}</h1><table>{rows}</table>{figs}"
            "<p>Columns and flags: docs/log.md of chairpilot.</p></body></html>\n")


def output_kind(out: str | Path) -> str:
    """"png" or "html" from the output's extension.

    Raises
    ------
    chairpilot.runtime.atomicfile.OutputError
        any other extension.
    """
    kind = OUTPUT_KINDS.get(Path(out).suffix.lower())
    if kind is None:
        raise OutputError(out, f"unknown output extension {Path(out).suffix or '(none)'!r} "
                          "(expected .png or .html)")
    return kind


def _check_paths(log_path: Path, out: Path) -> str:
    kind = output_kind(out)
    check_output_path(out)
    try:
        same = out.exists() and log_path.exists() and out.samefile(log_path)
    except OSError:
        same = False
    if same:
        raise OutputError(out, "is the log itself; choose another --out")
    return kind


def write_log_plot(log_path: str | Path, out: str | Path | None = None, *,
                   door: Door | None = None, footprint: Footprint = Footprint(),
                   world: World | None = None) -> LogSummary:
    """Plot a run log into ``out`` (the work behind ``chairpilot plot``).

    Parameters
    ----------
    log_path : the run log (CSV)
    out : ``*.png`` (one PNG, every panel stacked) or ``*.html`` (a self-contained page with
        the summary table and the figures inlined); default: the log's name with ``.png``
    door : draw this door's frame and the chair's footprint along the path (the door task)
    world : draw its obstacles, and where the collision monitor stopped the chair the
        footprint, the stop zone and the scan there

    Returns
    -------
    LogSummary, with ``out`` set

    Raises
    ------
    chairpilot.runtime.log.LogError, chairpilot.runtime.atomicfile.OutputError
        bad log or output path; nothing is written (the output is written atomically, after
        every check).
    """
    p = Path(log_path)
    target = Path(out) if out is not None else p.with_suffix(".png")
    kind = _check_paths(p, target)
    log = load_run_log(p)
    summary = summarise(log, door=door, footprint=footprint)
    if kind == "png":
        write_bytes_atomic(target, png_bytes(log_figure(log, summary=summary, door=door,
                                                        footprint=footprint, world=world)))
    else:
        figures = [(png_bytes(path_figure(log, door=door, footprint=footprint, world=world)),
                    "The path in the plane: the logged reference, the odometry pose"
                    + (" and the simulated chair's true pose" if log.ground_truth else "")
                    + "."),
                   (png_bytes(signals_figure(log)),
                    "Cross-track error, v and w against their targets, the drive inputs, the "
                    "supervisor's state and mode, and the flags raised (red: faults).")]
        write_text_atomic(target, log_page_html(log, summary, figures))
    return dataclasses.replace(summary, out=str(target))
