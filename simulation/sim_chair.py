"""The simulated chair: a full :class:`chairpilot.hw_io.base.Backend`, not a test double.

Physics per period (the loop owns time; the chair integrates up to the time of each ``read``):

* the 2x2 continuous drive model G(s) (nominal, from a ``--plant`` model file, or a member of
  the uncertainty family) is sampled exactly with zero-order hold (:mod:`chairpilot.simulation.plant`); the
  input written last is held (saturated at ``limits.u_max``) until the next ``write``;
* the body velocities (v, omega) = C x are integrated EXACTLY over each step (augmented matrix
  exponential) into the distance ds and heading change dth of the axle midpoint, and the TRUE
  pose advances along the constant-curvature arc (ds, dth);
* the wheels turn by dphi_r = (2 ds + b dth) / D_r and dphi_l = (2 ds - b dth) / D_l with the
  chair's TRUE geometry (which may differ from the nominal one the odometry uses); the encoders
  report floor(phi * ticks_per_rev / 2 pi) modulo 2**counter_bits (quantisation and 16/32-bit
  wrap), optionally with seeded white tick noise (``encoder_noise_ticks``) and wheel slip
  (``slip``: relative random error of each wheel's increment per period, which the encoder sees
  but the body does not);
* ``Command.enable = False`` (or a command older than the watchdog ``watchdog_s``, or a
  non-finite set-point, which is rejected and counted) engages the brakes: the body velocities
  ramp to zero at the brake limits ``brake_decel`` [m/s^2] / ``brake_alpha`` [rad/s^2] (the
  drive's physical limit, no jump), the drive state is reset, and the brakes release only once
  the chair is at rest;
* :meth:`stick_wheel` (fault injection) blocks one wheel: the chair then pivots about it.

``true_pose``, ``true_velocity`` and ``t`` give the ground truth for the metrics.

Example
-------
>>> from chairpilot.runtime.model import load_model
>>> from chairpilot.hw_io.base import Command
>>> chair = SimChair.from_model(load_model())
>>> with chair:
...     for k in range(100):                      # 2 s at Ts = 20 ms
...         m = chair.read(0.02 * k, 0.02)
...         chair.write(0.02 * k, 0.02, Command(1.0, 0.0, True))
>>> round(chair.true_velocity[0], 2), m.ticks_right > 0
(1.23, True)
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from chairpilot.simulation.family import PlantFamily
from chairpilot.runtime.lti import expm, mimo_tf_to_ss
from chairpilot.runtime.model import ChairModel, Geometry, Limits, Plant
from chairpilot.runtime.numerics import sinc

from chairpilot.hw_io.base import BackendContext, Command, Measurement
from chairpilot.hw_io.errors import HardwareError
from .plant import SampledPlant, plant_init

__all__ = ["SimChair"]

_REST = 1e-6  # [m/s], [rad/s]: at rest


class SimChair(BackendContext):
    """A simulated chair behind the Backend Protocol.

    Parameters
    ----------
    plant : Plant
        the TRUE 2x2 drive dynamics, inputs -> (v [m/s], omega [rad/s]).
    geometry : Geometry
        the TRUE wheel diameters and wheelbase [m], ticks_per_rev, counter_bits.
    ts : float
        the nominal period [s] (the plant is sampled exactly at ts; other step lengths are
        sampled on demand).
    limits : Limits
        ``u_max`` saturates the inputs; ``a_max``/``alpha_max`` set the default brake limits.
    seed : int
        seed of the encoder noise and slip (a non-negative integer).
    pose : (x, y, theta)
        initial true pose [m, m, rad] in the world frame (a run places the chair at its path's
        start pose).
    encoder_noise_ticks : float
        standard deviation of white noise on each reported counter [ticks] (0: none).
    slip : float
        relative standard deviation of each wheel's increment per period (0: none).
    watchdog_s : float
        the command watchdog: brakes when no command arrived for this long [s] (H5: <= 5 T).
    brake_decel, brake_alpha : float, optional
        brake limits [m/s^2], [rad/s^2]; default 1.5 x ``limits.a_max`` / ``alpha_max``.
    initial_ticks : (int, int)
        counter values at rest at the start (e.g. near the wrap to test H3).
    """

    def __init__(self, *, plant: Plant, geometry: Geometry, ts: float, limits: Limits,
                 seed: int = 0, pose: Sequence[float] = (0.0, 0.0, 0.0),
                 encoder_noise_ticks: float = 0.0, slip: float = 0.0,
                 watchdog_s: float | None = None, brake_decel: float | None = None,
                 brake_alpha: float | None = None, initial_ticks: Sequence[int] = (0, 0)):
        self.plant = plant
        self.geometry = geometry
        self.ts = float(ts)
        self.limits = limits
        if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
            raise HardwareError(f"SimChair: seed must be a non-negative integer, got {seed!r}")
        self.seed = int(seed)
        self.encoder_noise_ticks = float(encoder_noise_ticks)
        self.slip = float(slip)
        self.watchdog_s = 5.0 * self.ts if watchdog_s is None else float(watchdog_s)
        self.brake_decel = 1.5 * limits.a_max if brake_decel is None else float(brake_decel)
        self.brake_alpha = 1.5 * limits.alpha_max if brake_alpha is None else float(brake_alpha)
        for name in ("encoder_noise_ticks", "slip", "watchdog_s", "brake_decel", "brake_alpha"):
            val = getattr(self, name)
            if not math.isfinite(val) or val < 0 or (name.startswith("brake") and val == 0):
                raise HardwareError(f"SimChair: {name} must be a non-negative number "
                                    f"(positive for brakes), got {val!r}")
        self.sampled = SampledPlant.from_plant(plant, self.ts, u_max=limits.u_max)
        cont = mimo_tf_to_ss(plant.entries)
        self._Ac, self._Bc, self._Cc = cont.A, cont.B, cont.C
        self._cache: dict[float, tuple[np.ndarray, ...]] = {}
        init_pose = tuple(float(p) for p in pose)
        if len(init_pose) != 3 or not all(math.isfinite(p) for p in init_pose):
            raise HardwareError(f"SimChair: pose must be three finite numbers (x [m], y [m], "
                                f"theta [rad]), got {tuple(pose)!r}")
        self._init_pose: tuple[float, float, float] = init_pose
        self._init_ticks = (int(initial_ticks[0]), int(initial_ticks[1]))
        self.configured = False
        self.active = False
        self._reset()

    # ------------------------------------------------------------------ constructors

    @classmethod
    def from_model(cls, model: ChairModel, *, seed: int = 0, family=None,
                   geometry: Geometry | None = None, **kwargs) -> "SimChair":
        """The chair a model file describes: its plant and its (TRUE) geometry.

        Parameters
        ----------
        model : ChairModel
            from :func:`chairpilot.runtime.model.load_model` (None path: the paper's chair).
        family : None, "sample" or array_like
            None: the nominal plant; ``"sample"``: a uniform random member of the model's
            uncertainty family drawn with ``seed``; an array: the family parameters in
            [-1, 1]^n (see :class:`chairpilot.simulation.family.PlantFamily`).
        geometry : Geometry, optional
            override the model's geometry (the TRUE one).
        **kwargs
            passed to :class:`SimChair` (pose, encoder_noise_ticks, slip, ...).
        """
        if model.plant is None:
            raise HardwareError(f"{model.source}: [plant] is needed for a simulated chair")
        plant = model.plant
        if family is not None:
            fam = PlantFamily(model.plant, model.uncertainty)
            if isinstance(family, str):
                if family != "sample":
                    raise HardwareError(f"SimChair: family must be None, 'sample' or "
                                        f"parameters, got {family!r}")
                x = fam.sample_parameters(1, seed=seed)[0]
            else:
                x = np.asarray(family, dtype=float)
            plant = fam.plant_at(x)
        return cls(plant=plant, geometry=geometry or model.geometry, ts=model.ts,
                   limits=model.limits, seed=seed, **kwargs)

    # ------------------------------------------------------------------ state

    def _reset(self) -> None:
        self._x = plant_init(self.sampled)
        self._pose = self._init_pose
        self._vel = (0.0, 0.0)
        self._brake_vel: tuple[float, float] | None = (0.0, 0.0)  # braked at rest
        self._phi = [0.0, 0.0]  # continuous wheel angles [rad] since the start
        self._u = np.zeros(2)
        self._enable = False
        self._t: float | None = None
        self._last_cmd_t = -math.inf
        self._seq = 0
        self._stuck: str | None = None
        self._rng = np.random.default_rng(self.seed)
        self.rejected_commands = 0
        self.watchdog_trips = 0

    @property
    def t(self) -> float:
        """The chair's time [s] (of the last read)."""
        return 0.0 if self._t is None else self._t

    @property
    def initial_pose(self) -> tuple[float, float, float]:
        """(x [m], y [m], theta [rad]) where the chair stands after :meth:`configure`."""
        return self._init_pose

    @property
    def true_pose(self) -> tuple[float, float, float]:
        """(x [m], y [m], theta [rad]) of the axle midpoint, ground truth."""
        return self._pose

    @property
    def true_velocity(self) -> tuple[float, float]:
        """(v [m/s], omega [rad/s]) of the body, ground truth."""
        return self._vel

    @property
    def braking(self) -> bool:
        return self._brake_vel is not None

    @property
    def wheel_angles(self) -> tuple[float, float]:
        """(phi_right, phi_left) [rad] turned since the start."""
        return self._phi[0], self._phi[1]

    def stick_wheel(self, side: str | None) -> None:
        """Block the ``"right"`` or ``"left"`` wheel (None releases it)."""
        if side not in ("right", "left", None):
            raise HardwareError(f"SimChair: stick_wheel side must be right or left, got {side!r}")
        self._stuck = side

    # ------------------------------------------------------------------ Backend Protocol

    def configure(self) -> None:
        self._reset()
        self.configured = True

    def activate(self) -> None:
        if not self.configured:
            raise HardwareError("SimChair: activate() before configure()")
        self.active = True

    def deactivate(self) -> None:
        """Brakes on (velocity ramps to rest at the brake limits as time goes on)."""
        self.active = False
        self._enable = False
        self._engage_brakes()

    def read(self, t: float, dt: float) -> Measurement:
        """Advance the physics to time ``t`` [s] and return the encoder frame."""
        if not self.configured:
            raise HardwareError("SimChair: read() before configure()")
        t = float(t)
        if not math.isfinite(t):
            raise HardwareError(f"SimChair: read time must be finite, got {t!r}")
        if self._t is None:
            self._t = t
            self._last_cmd_t = t
        elif t > self._t:
            self._advance(t - self._t)
            self._t = t
        self._seq += 1
        tr, tl = self._ticks()
        return Measurement(t=self._t, ticks_right=tr, ticks_left=tl, seq=self._seq, valid=True)

    def write(self, t: float, dt: float, command: Command) -> None:
        """Hold ``command`` from now on (until the next write or the watchdog)."""
        u = np.array([command.u1, command.u2], dtype=float)
        if not np.all(np.isfinite(u)):
            self.rejected_commands += 1
            self._enable = False
            self._engage_brakes()
            return
        self._u = u
        self._enable = bool(command.enable) and self.active
        self._last_cmd_t = self.t
        if not self._enable:
            self._engage_brakes()

    # ------------------------------------------------------------------ physics

    def release_brakes(self) -> None:
        """Hand a braking chair back to its drive at the speed it has now (the drive model's
        steady state at that speed): a controller that brakes at neutral but follows the next
        command at once (the WHILL's). Nothing when not braking."""
        if self._brake_vel is None:
            return
        p = self.sampled
        n = p.A.shape[0]
        dc = p.C @ np.linalg.solve(np.eye(n) - p.A, p.B)  # the steady-state gain G(0)
        u_ss = np.linalg.lstsq(dc, np.asarray(self._brake_vel, dtype=float), rcond=None)[0]
        self._x = np.linalg.solve(np.eye(n) - p.A, p.B @ u_ss)
        self._brake_vel = None

    def _engage_brakes(self) -> None:
        if self._brake_vel is None:
            self._brake_vel = self._vel
            self._x = plant_init(self.sampled)

    def _matrices(self, h: float) -> tuple[np.ndarray, ...]:
        """Exact ZOH over h: x+ = Ad x + Bd u and the integral of y: Qx x + Qu u."""
        key = round(h, 9)
        m = self._cache.get(key)
        if m is None:
            n = self._Ac.shape[0]
            M = np.zeros((2 + n + 2, 2 + n + 2))
            M[0:2, 2:2 + n] = self._Cc
            M[2:2 + n, 2:2 + n] = self._Ac
            M[2:2 + n, 2 + n:] = self._Bc
            E = expm(M * h)
            Ad, Bd = E[2:2 + n, 2:2 + n], E[2:2 + n, 2 + n:]
            if abs(h - self.ts) < 1e-12:  # the plant module's exact sampling at ts
                Ad, Bd = self.sampled.A, self.sampled.B
            m = (Ad, Bd, E[0:2, 2:2 + n], E[0:2, 2 + n:])
            if len(self._cache) < 64:
                self._cache[key] = m
        return m

    def _advance(self, span: float) -> None:
        """Integrate ``span`` seconds in steps of at most ts."""
        n_full = int(span / self.ts + 1e-9)
        rest = span - n_full * self.ts
        steps = [self.ts] * n_full + ([rest] if rest > 1e-9 else [])
        t = self.t
        for h in steps:
            self._step(h, t)
            t += h

    def _step(self, h: float, t: float) -> None:
        """Integrate one step of length h [s] starting at time t [s]."""
        if self._enable and self._brake_vel is None and \
                t - self._last_cmd_t >= self.watchdog_s - 1e-9:
            self.watchdog_trips += 1
            self._enable = False
            self._engage_brakes()
        if self._brake_vel is not None:
            v0, w0 = self._brake_vel
            v1 = math.copysign(max(abs(v0) - self.brake_decel * h, 0.0), v0)
            w1 = math.copysign(max(abs(w0) - self.brake_alpha * h, 0.0), w0)
            ds = _ramp_distance(v0, self.brake_decel, h)
            dth = _ramp_distance(w0, self.brake_alpha, h)
            self._brake_vel = (v1, w1)
            vel = (v1, w1)
            if abs(v1) < _REST and abs(w1) < _REST and self._enable:
                self._brake_vel = None  # release only at rest, and only when enabled
        else:
            Ad, Bd, Qx, Qu = self._matrices(h)
            u = np.clip(self._u, -self.sampled.u_max, self.sampled.u_max)
            q = Qx @ self._x + Qu @ u
            self._x = Ad @ self._x + Bd @ u
            ds, dth = float(q[0]), float(q[1])
            y = self._Cc @ self._x
            vel = (float(y[0]), float(y[1]))
        g = self.geometry
        dphi_r = (2.0 * ds + g.wheelbase * dth) / g.d_right
        dphi_l = (2.0 * ds - g.wheelbase * dth) / g.d_left
        if self._stuck == "right":  # pivot about the right wheel
            dphi_r = 0.0
            ds, dth = 0.25 * g.d_left * dphi_l, -0.5 * g.d_left * dphi_l / g.wheelbase
            vel = (ds / h, dth / h)
        elif self._stuck == "left":
            dphi_l = 0.0
            ds, dth = 0.25 * g.d_right * dphi_r, 0.5 * g.d_right * dphi_r / g.wheelbase
            vel = (ds / h, dth / h)
        x, y, th = self._pose
        c = ds * sinc(0.5 * dth)
        a = th + 0.5 * dth
        self._pose = (x + c * math.cos(a), y + c * math.sin(a), th + dth)
        self._vel = vel
        if self.slip > 0:
            dphi_r *= 1.0 + self.slip * self._rng.standard_normal()
            dphi_l *= 1.0 + self.slip * self._rng.standard_normal()
        self._phi[0] += dphi_r
        self._phi[1] += dphi_l

    def _ticks(self) -> tuple[int, int]:
        g = self.geometry
        k = g.ticks_per_rev / (2.0 * math.pi)
        mod = 1 << g.counter_bits
        out = []
        for i in range(2):
            c = self._phi[i] * k
            if self.encoder_noise_ticks > 0:
                c += self.encoder_noise_ticks * self._rng.standard_normal()
            out.append((math.floor(c) + self._init_ticks[i]) % mod)
        return out[0], out[1]


def _ramp_distance(v0: float, decel: float, h: float) -> float:
    """Distance covered in h while |v| ramps from |v0| towards 0 at ``decel`` (signed)."""
    t_stop = abs(v0) / decel
    tau = min(h, t_stop)
    return math.copysign(abs(v0) * tau - 0.5 * decel * tau * tau, v0)
