"""The bidirectional-square procedure (UMBmark) on a simulated chair.

The chair drives an L x L square using its OWN odometry with the NOMINAL geometry, while its
TRUE geometry differs: straight legs between odometric waypoints and on-the-spot 90 degree turns
at each corner, right turns for ``cw`` and left turns for ``ccw``, and a final turn back to the
start heading. Simulation is at the wheel level, one step per sampling period ``ts``:

* the controller reads the odometry (:mod:`chairpilot.runtime.odometry`, nominal geometry, integer encoder
  counters that wrap), and commands (v, w) in *nominal* terms: accelerate to ``speed``, hold the
  odometric line (heading and lateral feedback), decelerate and stop when the odometry says the
  leg is done (within ``stop_tolerance``: like a real controller it stops a little short); turns
  likewise with ``turn_rate`` and ``angle_tolerance``;
* the commanded wheel rates come from the nominal geometry (what the chair believes), the wheels
  turn by exactly that angle, the TRUE diameters and wheelbase turn wheel angles into motion
  (exact arc per period), and the encoders count ``floor`` of the true wheel angle in ticks;
* optional non-systematic errors, scaled by ``noise`` (0 = none, 1 = typical) and driven by a
  seed: wheel slip (per-period relative error of each wheel's rolling distance), uneven floor
  (random bumps, a few per metre, that shorten one wheel's ground distance) and the measurement
  of the final position (tape / motion capture).

Each run reports the true return position of the axle midpoint in the start frame (x forward,
y left), where the odometry believed it ended (x_odo, y_odo), and the true and odometric
trajectories for plotting. :func:`write_runs_csv` writes the runs file, with the square side
and the nominal geometry on every row when given (so that a calibration with another side or
nominal geometry is refused). :func:`simulated_true_geometry` is the default truth of a
simulated chair (the paper's deviations of (3.7) from (3.6), applied to any nominal geometry);
:func:`check_plan` refuses a square the chair cannot drive (speed above v_max, a side shorter
than two wheelbases) or beyond the bound of the simulated driving (:data:`MAX_PERIODS`).

Example
-------
>>> from chairpilot.runtime.model import Geometry
>>> res = bidirectional_square(Geometry(0.3497, 0.3503, 0.53), Geometry(0.35, 0.35, 0.55),
...                            side=2.0, runs=1, record=False)
>>> [r.direction for r in res.runs]
['cw', 'ccw']
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Sequence

import numpy as np

from chairpilot.runtime.artefact import write_text_atomic
from chairpilot.runtime.model import Geometry
from chairpilot.runtime.numerics import wrap_angle
from chairpilot.runtime.odometry import body_to_wheel_rates, odometry_init, odometry_step, pose_update

from chairpilot.hw_io.errors import HardwareError

__all__ = ["BspRun", "BspResult", "NoiseModel", "drive_square", "bidirectional_square",
           "write_runs_csv", "simulated_true_geometry", "check_plan", "estimated_periods",
           "MAX_PERIODS", "MIN_SIDE_WHEELBASES", "MAX_SIDE", "RUNS_HEADER"]

# The SIMULATED TRUTH of the paper's experiment (its calibrated result (3.7)) for `bsp` only;
# never used as a fit result.
PAPER_TRUE_GEOMETRY = (0.349734, 0.350266, 0.528661)
# ... and the nominal geometry (3.6) it belongs to
PAPER_NOMINAL_GEOMETRY = (0.35, 0.35, 0.55)

#: bound of the simulated driving of one ``bidirectional_square`` call [periods] (about a minute
#: of computing here)
MAX_PERIODS = 5_000_000
#: the shortest square side, in wheelbases (about the chair's own length) [-]
MIN_SIDE_WHEELBASES = 2.0
#: the longest square side [m]
MAX_SIDE = 100.0
#: a square side below this is possible but unusual (the return errors grow with it) [m]
SHORT_SIDE = 2.0
#: the runs file's columns as ``write_runs_csv`` writes them with the side and nominal geometry
RUNS_HEADER = ("direction", "x", "y", "x_odo", "y_odo", "side", "d_right_nominal",
               "d_left_nominal", "wheelbase_nominal")


def simulated_true_geometry(nominal: Geometry) -> Geometry:
    """The TRUE geometry of a simulated chair whose odometry uses ``nominal``: the nominal
    diameters and wheelbase with the paper's relative deviations of (3.7) from (3.6) (right
    wheel -0.076 %, left +0.076 %, wheelbase -3.9 %); exactly (3.7) for the paper's chair.
    The encoder is the nominal one."""
    dims = (nominal.d_right, nominal.d_left, nominal.wheelbase)
    if dims == PAPER_NOMINAL_GEOMETRY:
        d_right, d_left, wheelbase = PAPER_TRUE_GEOMETRY
    else:
        d_right, d_left, wheelbase = (n * t / p for n, t, p in zip(dims, PAPER_TRUE_GEOMETRY,
                                                                   PAPER_NOMINAL_GEOMETRY))
    return Geometry(d_right, d_left, wheelbase, nominal.ticks_per_rev, nominal.counter_bits)


def estimated_periods(*, side: float, speed: float, runs: int, ts: float,
                      accel: float = 0.3, turn_rate: float = 0.5,
                      angular_accel: float = 1.0) -> int:
    """Periods of simulated driving of ``runs`` CW + ``runs`` CCW squares (legs at ``speed``
    with their ramps, on-the-spot quarter turns)."""
    leg = side / speed + speed / accel
    turn = 0.5 * math.pi / turn_rate + turn_rate / angular_accel
    return int(math.ceil(2 * runs * 4 * (leg + turn) / ts))


def check_plan(*, side: float, speed: float, runs: int, ts: float, nominal: Geometry,
               v_max: float, source: str = "the model") -> list[str]:
    """Refuse a bidirectional square a wheelchair cannot drive, or that is beyond the bound of
    the simulated driving (SAFETY D5); the range is in the message.

    Returns the warnings (one line each) for values that are possible but unusual.

    Raises
    ------
    HardwareError
        ``speed`` not in (0, v_max] [m/s]; ``side`` not in [2 wheelbases, 100 m]; ``runs`` not
        in [1, 1000]; more than :data:`MAX_PERIODS` periods of simulated driving.
    """
    if not (isinstance(speed, (int, float)) and math.isfinite(speed) and 0.0 < speed <= v_max):
        raise HardwareError(f"bsp: speed {speed!r} m/s is not in (0, {v_max:g}] m/s (v_max of "
                            f"{source})")
    lo = MIN_SIDE_WHEELBASES * nominal.wheelbase
    if not (isinstance(side, (int, float)) and math.isfinite(side) and lo <= side <= MAX_SIDE):
        raise HardwareError(f"bsp: side {side!r} m is not in [{lo:g}, {MAX_SIDE:g}] m (at least "
                            f"{MIN_SIDE_WHEELBASES:g} wheelbases of {nominal.wheelbase:g} m, "
                            f"about the chair's length)")
    if isinstance(runs, bool) or not isinstance(runs, int) or not 1 <= runs <= 1000:
        raise HardwareError(f"bsp: runs {runs!r} is not a whole number in [1, 1000]")
    n = estimated_periods(side=side, speed=speed, runs=runs, ts=ts)
    if n > MAX_PERIODS:
        raise HardwareError(_bound_message(n, side=side, speed=speed, runs=runs, ts=ts))
    warnings = []
    if side < SHORT_SIDE:
        warnings.append(f"bsp: side {side:g} m is short for the bidirectional square (its "
                        f"return errors grow with the side; {SHORT_SIDE:g} m or more is usual)")
    return warnings


def _bound_message(n: int, *, side: float, speed: float, runs: int, ts: float) -> str:
    return (f"bsp: {runs} + {runs} runs of a {side:g} m square at {speed:g} m/s are about "
            f"{n:.2g} periods of simulated driving at ts = {1e3 * ts:g} ms (the bound is "
            f"{MAX_PERIODS:.0e}); use fewer runs, a shorter side or a higher speed")


@dataclass(frozen=True)
class NoiseModel:
    """Non-systematic errors at ``noise = 1`` (each is multiplied by the noise level).

    slip : relative sd of each wheel's rolling distance per period [-]
    bump_rate : floor bumps per metre travelled by a wheel [1/m]
    bump_size : sd of the ground distance a bump takes from that wheel [m]
    measurement : sd of the measured final position, per coordinate [m]
    """

    slip: float = 0.002
    bump_rate: float = 0.3
    bump_size: float = 0.001
    measurement: float = 0.0005


@dataclass(frozen=True)
class BspRun:
    """One run of the square.

    x, y : true final axle-midpoint position in the start frame [m]
    x_odo, y_odo : where the odometry believed it ended [m]
    theta : true heading change over the run [rad]; theta_odo : the odometry's
    trajectory, odometry : (N, 3) true and odometric poses (x, y, theta) per period, or None
    """

    direction: str
    x: float
    y: float
    x_odo: float
    y_odo: float
    theta: float
    theta_odo: float
    steps: int
    trajectory: np.ndarray | None = None
    odometry: np.ndarray | None = None


@dataclass(frozen=True)
class BspResult:
    runs: tuple[BspRun, ...]
    true: Geometry
    nominal: Geometry
    side: float
    speed: float
    noise: float
    seed: int


class _Chair:
    """Wheel-level kinematic chair with integer, wrapping encoders (private helper)."""

    def __init__(self, true: Geometry, *, phase, counter_offset, noise: float,
                 noise_model: NoiseModel, rng):
        self.g = true
        self.pose = (0.0, 0.0, 0.0)
        self.cpr = true.ticks_per_rev / (2.0 * math.pi)  # ticks per radian
        self.angle = [phase[0] / self.cpr, phase[1] / self.cpr]  # [rad], true wheel angles
        self.offset = counter_offset
        self.noise, self.nm, self.rng = noise, noise_model, rng
        self.mod = 1 << true.counter_bits

    def ticks(self) -> tuple[int, int]:
        return tuple((math.floor(a * self.cpr) + o) % self.mod
                     for a, o in zip(self.angle, self.offset))

    def move(self, d_phi_r: float, d_phi_l: float) -> None:
        self.angle[0] += d_phi_r
        self.angle[1] += d_phi_l
        s_r = 0.5 * self.g.d_right * d_phi_r
        s_l = 0.5 * self.g.d_left * d_phi_l
        if self.noise > 0.0:
            nm, rng, k = self.nm, self.rng, self.noise
            e = rng.normal(0.0, k * nm.slip, 2)
            s_r, s_l = s_r * (1.0 + e[0]), s_l * (1.0 + e[1])
            for i, s in enumerate((s_r, s_l)):
                if rng.random() < nm.bump_rate * abs(s):
                    lost = abs(rng.normal(0.0, k * nm.bump_size)) * math.copysign(1.0, s)
                    if i == 0:
                        s_r -= lost
                    else:
                        s_l -= lost
        ds, dth = 0.5 * (s_r + s_l), (s_r - s_l) / self.g.wheelbase
        self.pose = pose_update(self.pose, ds, dth, method="arc")


def drive_square(true: Geometry, nominal: Geometry, *, direction: str, side: float = 8.0,
                 speed: float = 0.3, ts: float = 0.02, accel: float = 0.3,
                 turn_rate: float = 0.5, angular_accel: float = 1.0,
                 stop_tolerance: float = 0.003, angle_tolerance: float = 0.001,
                 noise: float = 0.0, noise_model: NoiseModel = NoiseModel(),
                 rng: np.random.Generator | None = None, record: bool = True,
                 max_time: float | None = None) -> BspRun:
    """Drive one square (4 legs, 4 turns) by odometry waypoints; see the module docstring.

    Parameters
    ----------
    true, nominal : Geometry
        The chair's true geometry and the geometry its odometry uses [m].
    direction : {"cw", "ccw"}
    side, speed, ts : float
        Square side [m], leg speed [m/s], sampling period [s].
    accel, turn_rate, angular_accel : float
        [m/s^2], [rad/s], [rad/s^2].
    stop_tolerance, angle_tolerance : float
        A leg is done when the odometric remaining distance is below this [m], a turn when
        the remaining heading is below this [rad].
    noise : float
        Non-systematic error level (0 none, 1 typical); needs ``rng`` when > 0.
    """
    if direction not in ("cw", "ccw"):
        raise HardwareError(f"bsp: unknown direction {direction!r} (expected cw or ccw)")
    for name, v in (("side", side), ("speed", speed), ("ts", ts), ("accel", accel),
                    ("turn_rate", turn_rate), ("angular_accel", angular_accel)):
        if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
            raise HardwareError(f"bsp: {name} = {v!r} must be a positive finite number")
    if not (math.isfinite(noise) and noise >= 0):
        raise HardwareError(f"bsp: noise = {noise!r} must be >= 0")
    rng = rng if rng is not None else np.random.default_rng(0)
    phase = rng.random(2)
    offset = tuple(int(v) for v in rng.integers(0, 1 << true.counter_bits, 2))
    chair = _Chair(true, phase=phase, counter_offset=offset, noise=noise,
                   noise_model=noise_model, rng=rng)
    odo = odometry_step(nominal, odometry_init(), *chair.ticks(), ts)[0]
    turn = -0.5 * math.pi if direction == "cw" else 0.5 * math.pi
    max_steps = int((max_time or 20.0 * (4 * side / speed + 4 * math.pi / turn_rate)) / ts)
    traj, otraj = [chair.pose], [odo.pose]  # returned when ``record``
    steps = 0

    def advance(v_cmd: float, w_cmd: float):
        nonlocal odo, steps
        wr, wl = body_to_wheel_rates(nominal, v_cmd, w_cmd)
        chair.move(wr * ts, wl * ts)
        odo = odometry_step(nominal, odo, *chair.ticks(), ts)[0]
        steps += 1
        if steps > max_steps:
            raise HardwareError("bsp: the simulated run did not finish (controller stuck)")
        if record:
            traj.append(chair.pose)
            otraj.append(odo.pose)

    corner = np.zeros(2)
    heading = 0.0
    for k in range(4):
        # ---- leg: from waypoint `corner` along `heading`, length `side` (odometric)
        u = np.array([math.cos(heading), math.sin(heading)])
        n = np.array([-u[1], u[0]])
        v = 0.0
        while True:
            rel = np.array([odo.x, odo.y]) - corner
            rem = side - float(rel @ u)
            if rem <= stop_tolerance:
                break
            v = min(speed, v + accel * ts, math.sqrt(2.0 * accel * rem))
            if v * ts > rem:
                v = rem / ts
            lat = float(rel @ n)
            w = -2.0 * wrap_angle(odo.theta - heading) - 1.0 * lat * max(v, 0.05)
            w = max(-turn_rate, min(turn_rate, w))
            advance(v, w)
        corner = corner + side * u
        # ---- turn on the spot to the next odometric heading
        heading = heading + turn
        w = 0.0
        while True:
            rem = heading - odo.theta
            if abs(rem) <= angle_tolerance:
                break
            mag = min(turn_rate, abs(w) + angular_accel * ts,
                      math.sqrt(2.0 * angular_accel * abs(rem)))
            if mag * ts > abs(rem):
                mag = abs(rem) / ts
            w = math.copysign(mag, rem)
            advance(0.0, w)
    x, y, th = chair.pose
    if noise > 0.0:
        x, y = (float(c) for c in np.array([x, y]) +
                rng.normal(0.0, noise * noise_model.measurement, 2))
    return BspRun(direction, float(x), float(y), float(odo.x), float(odo.y), float(th),
                  float(odo.theta), steps,
                  np.array(traj) if record else None, np.array(otraj) if record else None)


def bidirectional_square(true: Geometry, nominal: Geometry, *, side: float = 8.0,
                         speed: float = 0.3, runs: int = 5, noise: float = 0.0, seed: int = 0,
                         ts: float = 0.02, record: bool = True,
                         progress: Callable[[int, int], None] | None = None,
                         **options) -> BspResult:
    """``runs`` CW runs then ``runs`` CCW runs; every run seeded from ``seed``.

    ``progress(done, total)`` is called after each run. Refused (:class:`HardwareError`) beyond
    :data:`MAX_PERIODS` periods of simulated driving. Extra keyword options go to
    :func:`drive_square`.
    """
    if isinstance(runs, bool) or not isinstance(runs, int) or not 1 <= runs <= 1000:
        raise HardwareError(f"bsp: runs = {runs!r} must be a whole number in [1, 1000]")
    if all(isinstance(v, (int, float)) and math.isfinite(v) and v > 0
           for v in (side, speed, ts)):
        n = estimated_periods(side=side, speed=speed, runs=runs, ts=ts,
                              **{k: options[k] for k in ("accel", "turn_rate", "angular_accel")
                                 if k in options})
        if n > MAX_PERIODS:
            raise HardwareError(_bound_message(n, side=side, speed=speed, runs=runs, ts=ts))
    seeds = np.random.SeedSequence(seed).spawn(2 * runs)
    out = []
    for i, d in enumerate(["cw"] * runs + ["ccw"] * runs):
        out.append(drive_square(true, nominal, direction=d, side=side, speed=speed, ts=ts,
                                noise=noise, rng=np.random.default_rng(seeds[i]),
                                record=record, **options))
        if progress is not None:
            progress(i + 1, 2 * runs)
    return BspResult(tuple(out), true, nominal, float(side), float(speed), float(noise),
                     int(seed))


def write_runs_csv(path: str | Path, runs: Sequence[BspRun], *, odometry: bool = True,
                   side: float | None = None, nominal: Geometry | None = None) -> None:
    """Write the runs file (``direction,x,y[,x_odo,y_odo]``, metres) atomically.

    With ``side`` [m] and ``nominal`` (the geometry the odometry used) every row also records
    them (columns ``side,d_right_nominal,d_left_nominal,wheelbase_nominal``, exact decimal
    forms), so that a calibration with another side or nominal geometry can be refused.
    """
    header = ["direction", "x", "y"] + (["x_odo", "y_odo"] if odometry else [])
    meta: list[str] = []
    if side is not None:
        header.append("side")
        meta.append(repr(float(side)))
    if nominal is not None:
        header += ["d_right_nominal", "d_left_nominal", "wheelbase_nominal"]
        meta += [repr(float(v)) for v in (nominal.d_right, nominal.d_left, nominal.wheelbase)]
    lines = [",".join(header)]
    for r in runs:
        row = [r.direction, f"{r.x:.9f}", f"{r.y:.9f}"]
        if odometry:
            row += [f"{r.x_odo:.9f}", f"{r.y_odo:.9f}"]
        lines.append(",".join(row + meta))
    write_text_atomic(path, "\n".join(lines) + "\n")
