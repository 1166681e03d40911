"""The physics chair: a rigid-body chair in MuJoCo behind the :class:`chairpilot.hw_io.base.Backend`
Protocol -- the independent check of a design made from the linear model.

From the chair's two inputs to its wheels (the linear model is the small-signal description):
the input written last is held (saturated at ``limits.u_max``); the model file's plant maps it
to a steady-state body velocity through its DC gain, (v, omega) = G(0) u, and the wheel-speed
set-points are those of that motion, w_r = (v + omega track / 2) / radius_right and
w_l = (v - omega track / 2) / radius_left [rad/s], within ``[motors] velocity_max``
(``plant_dynamics``: the set-points follow the plant's own response G(s) u instead, its
dynamic coupling included -- the model file's chair where it names no motors). What the
wheels then do is physics:

* ``drive = "velocity"``: each wheel's controller filters the set-point with a first-order loop
  of ``[motors] bandwidth`` and tracks it with a stiff PI speed loop (:data:`INNER_BANDWIDTH_RATIO`
  times faster, gains from the chair's inertia at the wheel) plus the filtered set-point's
  acceleration times that inertia (feed-forward: the integrator keeps the slope's load through
  a stop, so a stop uphill does not roll back), its torque within
  ``torque_max`` (anti-windup: the integrator stops while the torque saturates);
* ``drive = "voltage"``: a DC motor, torque = gear kt (V - gear kt w) / R within ``torque_max``,
  V = gear kt w_set (the set-point is the no-load speed), within the supply
  ``voltage_per_u * max(u_max)``: load and slope slow it down;
* the chassis, passenger, casters (swivelling with trail), tyre friction, ramps, thresholds and
  obstacles are MuJoCo's (:mod:`chairpilot.simulation.physics.mjcf`); the physics runs in steps of
  :data:`chairpilot.simulation.physics.mjcf.TIMESTEP` up to the time of each ``read`` (lock-step with the
  loop's clock: faster than real time on a simulated clock).

Stopping and holding (S13): ``Command.enable = False``, ``deactivate()``, a command older than
the watchdog ``watchdog_s`` or a non-finite set-point (rejected and counted) make the chair hold:
each wheel's speed target ramps to zero at ``brake_decel`` (at the rim), the speed loop holds
zero speed against the slope (in either drive mode), and once both wheels are at rest the
parking brakes engage (a dry friction of :data:`BRAKE_TORQUE_RATIO` times ``torque_max`` on each
wheel). The brakes release only when enabled again.

Wheel lift-off (a drive wheel without load for :data:`LIFT_OFF_S`) is a device fault, reported
as the device backends do (once a read finds a wheel under :data:`LIFT_OFF_N`, its load is
checked at every physics step until it is back on the floor: a wheel that touched the floor
within a period was not off it -- a locked tyre skidding at speed hops at about 25 Hz, and a
load sampled once a period could read that chatter as a lift-off): :attr:`PhysicsChair.fault_reason` names it in one line, ``trip_t``
is when, every frame from then on is invalid (the loop performs its controlled stop and latches,
S2), the chair holds and brakes, and ``activate()`` is refused until ``configure()``.

:meth:`PhysicsChair.stick_wheel` (fault injection) locks one wheel with its brake: the chair
pivots about it, as the physics has it.

Ground truth: ``true_pose`` (the axle midpoint on the floor plan, the chassis heading unwrapped),
``true_velocity`` (speed along the heading, yaw rate); :meth:`PhysicsChair.run_metrics` gives
``max_slip_mps`` (the largest speed of a drive tyre's contact point over the floor),
``max_pitch_deg`` (the chassis' largest pitch, the ramp's slope included) and
``min_wheel_load_n`` (the smallest normal load on a drive wheel) since activation, and
``motor_work_j`` (the drives' mechanical work on the wheels since configure).
The encoders count ``floor(phi ticks_per_rev / 2 pi + 1/2)`` of each wheel's hinge angle phi
since the chair settled (standing mid-tick), modulo ``2**counter_bits``.

``mujoco`` is imported here only, when a chair is built (the ``physics`` extra).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from chairpilot.hw_io.base import BackendContext, Command, Measurement
from chairpilot.hw_io.errors import HardwareError
from chairpilot.runtime.errors import ChairpilotError
from chairpilot.runtime.lti import c2d_zoh, mimo_tf_to_ss
from chairpilot.runtime.model import ChairModel, Geometry, Limits, Plant
from chairpilot.runtime.physical import PhysicalChair, default_physical
from chairpilot.runtime.world import World

from .mjcf import TIMESTEP, WHEEL_MASS, chair_mjcf

__all__ = ["PhysicsChair", "import_mujoco", "dc_gain", "INNER_BANDWIDTH_RATIO",
           "BRAKE_TORQUE_RATIO", "LIFT_OFF_N", "LIFT_OFF_S", "SETTLE_S"]

#: the inner PI speed loop is this many times faster than the set-point loop (at least 15 rad/s)
INNER_BANDWIDTH_RATIO = 10.0
#: the parking brake's holding torque per wheel, in units of ``torque_max``
BRAKE_TORQUE_RATIO = 2.0
#: [N] a drive wheel carrying less than this is off the floor
LIFT_OFF_N = 1.0
#: [s] a drive wheel off the floor for this long is a fault (a tip or a fall; a hop off a
#: threshold is shorter and shows only in min_wheel_load_n)
LIFT_OFF_S = 0.15
#: [s] the chair settles onto its wheels (braked) when configured
SETTLE_S = 0.5
_REST_W = 0.02  # [rad/s] a wheel at rest (the brakes may engage)


def import_mujoco():
    """The mujoco module, or one line naming the extra to install."""
    try:
        import mujoco
    except ImportError as exc:
        raise ChairpilotError(f"the physics backend needs the mujoco package ({exc}); "
                              "pip install 'chairpilot[physics]'") from None
    return mujoco


def dc_gain(plant: Plant) -> np.ndarray:
    """G(0) of the 2x2 plant: (v [m/s], omega [rad/s]) per input unit at steady state."""
    return np.array([[g.dcgain() for g in row] for row in plant.entries], dtype=float)


def _step_within(timestep: float, ts: float) -> float:
    """The longest physics step up to ``timestep`` that divides the period ``ts`` [s]."""
    if not (math.isfinite(timestep) and timestep > 0.0 and math.isfinite(ts) and ts > 0.0):
        raise HardwareError(f"PhysicsChair: ts and timestep must be positive, got {ts!r}, "
                            f"{timestep!r}")
    return ts / max(1, math.ceil(ts / timestep - 1e-9))


def _sampled_plant(plant: Plant, h: float
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(A, B, C, D) of the 2x2 plant sampled with a zero-order hold at the physics step."""
    ss = c2d_zoh(mimo_tf_to_ss(plant.entries), h)
    return ss.A, ss.B, ss.C, ss.D


class PhysicsChair(BackendContext):
    """The chair as a rigid body in MuJoCo (see the module docstring).

    Parameters
    ----------
    physical : PhysicalChair
        body, wheels, casters and motors (:mod:`chairpilot.runtime.physical`).
    plant : Plant
        the model file's plant: its DC gain maps the inputs to the wheel-speed set-points.
    geometry : Geometry
        the encoders' ``ticks_per_rev`` and ``counter_bits`` (the wheels' size is
        ``physical.wheels``); :attr:`geometry` is the chair's TRUE odometry geometry.
    ts : float
        the loop period [s].
    limits : Limits
        ``u_max`` saturates the inputs (and sets the voltage drive's supply); ``a_max`` and
        ``alpha_max`` set the default hold deceleration.
    world : World, optional
        the floor, ramps, thresholds, obstacles and friction patches (default: a flat floor).
    pose : (x, y, theta)
        where the chair stands [m, m, rad] (on the ground there: a ramp tilts it).
    seed : int
        kept for the metrics (the physics is deterministic).
    plant_dynamics : bool
        (the velocity drive) the set-point loop is the plant itself: the wheel-speed set-points follow the body
        velocity G(s) u of the model file's 2x2 plant (its dynamics and its dynamic coupling,
        sampled exactly at the physics step) instead of G(0) u through one lag of ``[motors]
        bandwidth`` per wheel (the default, the chair's own controller of ``[motors]``): the
        model file's chair where it has no ``[motors]`` section.
    watchdog_s : float, optional
        hold when no command arrived for this long [s] (default 5 ts, H5).
    brake_decel : float, optional
        [m/s^2] at the rim when holding (default 1.5 ``limits.a_max``).
    initial_ticks : (int, int)
        the counters at the start.
    timestep : float
        the longest physics step [s]: the step is the longest that divides ``ts`` (each
        period is a whole number of steps: 0.004 s stepped a 30 ms period 8 times, a 10 ms one
        twice: the chair ran 7 % ahead of the loop's clock, 20 % behind it).
    """

    def __init__(self, *, physical: PhysicalChair, plant: Plant, geometry: Geometry, ts: float,
                 limits: Limits, world: World | None = None,
                 pose: Sequence[float] = (0.0, 0.0, 0.0), seed: int = 0,
                 plant_dynamics: bool = False, watchdog_s: float | None = None,
                 brake_decel: float | None = None,
                 initial_ticks: Sequence[int] = (0, 0), timestep: float = TIMESTEP):
        mujoco = import_mujoco()
        self._mj = mujoco
        self.physical = physical
        self.plant = plant
        self.world = world if world is not None else World()
        self.ts = float(ts)
        self.limits = limits
        if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
            raise HardwareError(f"PhysicsChair: seed must be a non-negative integer, got {seed!r}")
        self.seed = int(seed)
        w = physical.wheels
        self.geometry = Geometry(2.0 * w.radius_right, 2.0 * w.radius_left, w.track,
                                 geometry.ticks_per_rev, geometry.counter_bits)
        self.watchdog_s = 5.0 * self.ts if watchdog_s is None else float(watchdog_s)
        self.brake_decel = 1.5 * limits.a_max if brake_decel is None else float(brake_decel)
        if not (math.isfinite(self.watchdog_s) and self.watchdog_s > 0
                and math.isfinite(self.brake_decel) and self.brake_decel > 0):
            raise HardwareError("PhysicsChair: watchdog_s and brake_decel must be positive")
        init_pose = tuple(float(p) for p in pose)
        if len(init_pose) != 3 or not all(math.isfinite(p) for p in init_pose):
            raise HardwareError(f"PhysicsChair: pose must be three finite numbers, got {pose!r}")
        self._init_pose: tuple[float, float, float] = init_pose
        self._init_ticks = (int(initial_ticks[0]), int(initial_ticks[1]))
        self._gain = dc_gain(plant)
        self._gain_rows = tuple(tuple(float(g) for g in row) for row in self._gain)
        self._u_max = np.asarray(limits.u_max, dtype=float)
        self._u_lim = (float(limits.u_max[0]), float(limits.u_max[1]))
        self.h = _step_within(float(timestep), self.ts)
        self._plant_ss = _sampled_plant(plant, self.h) if plant_dynamics else None
        self.xml = chair_mjcf(physical, self.world, pose=init_pose, timestep=self.h)
        try:
            self._m = mujoco.MjModel.from_xml_string(self.xml)
        except ValueError as exc:  # a world MuJoCo cannot build (e.g. a degenerate mesh)
            raise ChairpilotError(f"{self.world.source}: the physics world cannot be built "
                                  f"({exc})") from None
        self._d = mujoco.MjData(self._m)
        self._ids()
        self._gains()
        self._settled: tuple[np.ndarray, np.ndarray] | None = None
        self._stuck: str | None = None
        self._f6, self._v6 = np.zeros(6), np.zeros(6)  # contact force, body velocity buffers
        self.configured = False
        self.active = False
        self._reset()

    @classmethod
    def from_model(cls, model: ChairModel, *, world: World | None = None,
                   ts: float | None = None, **kwargs) -> "PhysicsChair":
        """The chair a model file describes: its plant (DC gain), physical sections, encoder
        (``ts``: the loop's period, default the model's)."""
        if model.plant is None:
            raise HardwareError(f"{model.source}: [plant] is needed for the physics chair")
        physical = model.physical or default_physical(model.geometry)
        return cls(physical=physical, plant=model.plant, geometry=model.geometry,
                   ts=model.ts if ts is None else ts, limits=model.limits, world=world,
                   **kwargs)

    # ------------------------------------------------------------------ set-up

    def _ids(self) -> None:
        mj, m = self._mj, self._m

        def jid(name: str) -> int:
            return mj.mj_name2id(m, mj.mjtObj.mjOBJ_JOINT, name)

        self._qadr = [int(m.jnt_qposadr[jid(f"wheel_{s}")]) for s in ("right", "left")]
        self._vadr = [int(m.jnt_dofadr[jid(f"wheel_{s}")]) for s in ("right", "left")]
        self._tyres = [mj.mj_name2id(m, mj.mjtObj.mjOBJ_GEOM, f"tyre_{s}")
                       for s in ("right", "left")]
        self._wheel_bodies = [mj.mj_name2id(m, mj.mjtObj.mjOBJ_BODY, f"wheel_{s}")
                              for s in ("right", "left")]
        self._casters = [mj.mj_name2id(m, mj.mjtObj.mjOBJ_GEOM, f"caster{i}_tyre")
                         for i in range(self.physical.casters.count)]
        self._chassis = mj.mj_name2id(m, mj.mjtObj.mjOBJ_BODY, "chassis")
        self._brakes = [mj.mj_name2id(m, mj.mjtObj.mjOBJ_EQUALITY, f"brake_{s}")
                        for s in ("right", "left")]
        self._radius = (self.physical.wheels.radius_right, self.physical.wheels.radius_left)

    def _gains(self) -> None:
        """The inner PI speed loop's gains from the chair's inertia seen by one wheel."""
        p = self.physical
        r = 0.5 * sum(self._radius)
        mass = p.body.total_mass + 2 * WHEEL_MASS
        inertia = 0.5 * mass * r * r + 0.5 * WHEEL_MASS * r * r
        wi = max(INNER_BANDWIDTH_RATIO * p.motors.bandwidth, 15.0)
        self._inertia = inertia  # [kg m^2]: the set-point's acceleration feed-forward
        self._kp = 1.6 * wi * inertia  # damping ratio 0.8
        self._ki = wi * wi * inertia
        mo = p.motors
        self._tau_max = mo.torque_max
        self._brake_torque = BRAKE_TORQUE_RATIO * mo.torque_max
        self._ke = mo.gear * mo.kt  # [V s/rad] = [N m/A] at the wheel
        self._v_supply = mo.voltage_per_u * float(np.max(self._u_max))
        self._alpha = 1.0 - math.exp(-mo.bandwidth * self.h)

    def _reset(self) -> None:
        mj, m, d = self._mj, self._m, self._d
        if self._settled is None:
            mj.mj_resetData(m, d)
            self._set_brakes(True)
            mj.mj_forward(m, d)
            for _ in range(int(round(SETTLE_S / self.h))):
                mj.mj_step(m, d)
            self._settled = (d.qpos.copy(), d.qvel.copy())
        else:
            mj.mj_resetData(m, d)
            d.qpos[:] = self._settled[0]
            d.qvel[:] = self._settled[1]
            mj.mj_forward(m, d)
        self._set_brakes(True)
        self._phi0 = [float(d.qpos[a]) for a in self._qadr]
        self._theta = self._init_pose[2]
        self._theta = self._heading()
        self._u = np.zeros(2)
        self._w_set = [0.0, 0.0]
        self._w_ref = [0.0, 0.0]
        self._xp = None if self._plant_ss is None else np.zeros(self._plant_ss[0].shape[0])
        self._integ = [0.0, 0.0]
        self._hold = True
        self._holding = True  # the drive law of the last physics step was the hold's
        self._braked = True
        self._enable = False
        self._t: float | None = None
        self._last_cmd_t = -math.inf
        self._seq = 0
        self._off_floor = [0.0, 0.0]
        self._touched = [False, False]  # a wheel read off the floor touched it since that read
        self.fault_reason: str | None = None
        self.trip_t: float | None = None
        self.device_trips = 0
        self.motor_work_j = 0.0  # [J] the drives' mechanical work on the wheels since configure
        self.rejected_commands = 0
        self.watchdog_trips = 0
        self._stats = {"max_slip_mps": 0.0, "max_pitch_deg": 0.0, "min_wheel_load_n": math.inf}
        self._pose = self._measure_pose()

    # ------------------------------------------------------------------ ground truth

    @property
    def t(self) -> float:
        return 0.0 if self._t is None else self._t

    @property
    def initial_pose(self) -> tuple[float, float, float]:
        return self._init_pose

    def _heading(self) -> float:
        R = self._d.xmat[self._chassis]
        raw = math.atan2(R[3], R[0])
        return self._theta + math.remainder(raw - self._theta, 2.0 * math.pi)

    def _measure_pose(self) -> tuple[float, float, float]:
        p = self._d.xpos[self._chassis]
        return (float(p[0]), float(p[1]), self._theta)

    @property
    def true_pose(self) -> tuple[float, float, float]:
        """(x [m], y [m], theta [rad]) of the axle midpoint, ground truth."""
        return self._pose

    @property
    def true_velocity(self) -> tuple[float, float]:
        """(v [m/s] along the heading, omega [rad/s] yaw rate), ground truth."""
        d = self._d
        th = self._theta
        v = float(d.qvel[0] * math.cos(th) + d.qvel[1] * math.sin(th))
        R = d.xmat[self._chassis]
        w = float(R[6] * d.qvel[3] + R[7] * d.qvel[4] + R[8] * d.qvel[5])
        return v, w

    @property
    def braking(self) -> bool:
        """The parking brakes are on (or the chair is holding towards them)."""
        return self._hold

    @property
    def wheel_angles(self) -> tuple[float, float]:
        d = self._d
        return (float(d.qpos[self._qadr[0]]) - self._phi0[0],
                float(d.qpos[self._qadr[1]]) - self._phi0[1])

    @property
    def height(self) -> float:
        """The axle centre's height above the world floor [m] (a ramp or a threshold lifts it)."""
        return float(self._d.xpos[self._chassis][2])

    def rangefinder(self, **kwargs):
        """A 2D lidar on this chair, cast by MuJoCo
        (:class:`chairpilot.simulation.physics.rangefinder.Rangefinder`; ``kwargs``: beams,
        range_max, rate_hz, noise_m, seed, height_m)."""
        from .rangefinder import Rangefinder

        return Rangefinder(self, **kwargs)

    def stick_wheel(self, side: str | None) -> None:
        """Block the ``"right"`` or ``"left"`` wheel (fault injection: its brake locks it
        whatever the drive does); None releases it."""
        if side not in ("right", "left", None):
            raise HardwareError(f"PhysicsChair: stick_wheel side must be right or left, "
                                f"got {side!r}")
        self._stuck = side
        self._lock_stuck()

    def _lock_stuck(self) -> None:
        m, d = self._m, self._d
        for k, s in enumerate(("right", "left")):
            if s == self._stuck:
                m.eq_data[self._brakes[k], 0] = d.qpos[self._qadr[k]]
                d.eq_active[self._brakes[k]] = 1

    def run_metrics(self) -> dict:
        """The physics metrics since activation and the device-fault report."""
        load = self._stats["min_wheel_load_n"]
        return {"backend": "physics",
                "max_slip_mps": self._stats["max_slip_mps"],
                "max_pitch_deg": self._stats["max_pitch_deg"],
                "motor_work_j": self.motor_work_j,
                "min_wheel_load_n": None if not math.isfinite(load) else load,
                "device_trips": self.device_trips, "device_fault": self.fault_reason,
                "device_trip_t_s": self.trip_t, "port": "physics chair",
                "world": self.world.source}

    # ------------------------------------------------------------------ Backend Protocol

    def configure(self) -> None:
        self._reset()
        self.configured = True

    def activate(self) -> None:
        if not self.configured:
            raise HardwareError("PhysicsChair: activate() before configure()")
        if self.fault_reason is not None:
            raise HardwareError(f"physics chair: {self.fault_reason}; configure() again "
                                "before driving (no restart into motion after a fault)")
        self.active = True

    def deactivate(self) -> None:
        """Hold: zero speed at the brake deceleration, then the parking brakes."""
        self.active = False
        self._enable = False
        self._hold = True

    def read(self, t: float, dt: float) -> Measurement:
        """Advance the physics to time ``t`` [s] and return the encoder frame."""
        if not self.configured:
            raise HardwareError("PhysicsChair: read() before configure()")
        t = float(t)
        if not math.isfinite(t):
            raise HardwareError(f"PhysicsChair: read time must be finite, got {t!r}")
        span = 0.0
        if self._t is None:
            self._t = t
            self._last_cmd_t = t
        elif t > self._t:
            span = t - self._t
            self._advance(span)
            self._t = t
        self._seq += 1
        self._observe(span)
        tr, tl = self._ticks()
        return Measurement(t=self._t, ticks_right=tr, ticks_left=tl, seq=self._seq,
                           valid=self.fault_reason is None)

    def write(self, t: float, dt: float, command: Command) -> None:
        """Hold ``command`` from now on (until the next write or the watchdog)."""
        try:
            u1, u2 = float(command.u1), float(command.u2)
        except (TypeError, ValueError):
            u1 = u2 = math.nan
        if not (math.isfinite(u1) and math.isfinite(u2)):
            self.rejected_commands += 1
            self._enable = False
            self._hold = True
            return
        m1, m2 = self._u_lim
        u1, u2 = max(-m1, min(m1, u1)), max(-m2, min(m2, u2))
        self._u = np.array([u1, u2])
        self._enable = bool(command.enable) and self.active and self.fault_reason is None
        self._last_cmd_t = self.t
        if self._enable:
            (g11, g12), (g21, g22) = self._gain_rows
            v, w = g11 * u1 + g12 * u2, g21 * u1 + g22 * u2
            half = 0.5 * self.physical.wheels.track
            vmax = self.physical.motors.velocity_max
            self._w_set = [max(-vmax, min(vmax, (v + w * half) / self._radius[0])),
                           max(-vmax, min(vmax, (v - w * half) / self._radius[1]))]
            self._hold = False
        else:
            self._hold = True

    # ------------------------------------------------------------------ physics

    def _set_brakes(self, on: bool) -> None:
        """The parking brakes lock each wheel where it stands (a joint equality)."""
        m, d = self._m, self._d
        for e, a in zip(self._brakes, self._qadr):
            m.eq_data[e, 0] = d.qpos[a]
            d.eq_active[e] = 1 if on else 0
        self._braked = on
        if self._stuck is not None:
            self._lock_stuck()

    def _advance(self, span: float) -> None:
        n = int(round(span / self.h))
        mj, m, d = self._mj, self._m, self._d
        self._floor_friction()
        t = self.t
        watch = [f > 0.0 for f in self._off_floor]  # wheels the last read found off the floor
        touched = self._touched
        touched[0] = touched[1] = False
        for _ in range(n):
            if not self._hold and t - self._last_cmd_t >= self.watchdog_s - 1e-9:
                self.watchdog_trips += 1
                self._enable = False
                self._hold = True
            self._drive()
            mj.mj_step(m, d)
            t += self.h
            if watch[0] or watch[1]:
                loads = self._tyre_loads()
                for k in (0, 1):
                    touched[k] = touched[k] or (watch[k] and loads[k] >= LIFT_OFF_N)

    def _drive(self) -> None:
        """One physics step of both wheel drives (torques into ``ctrl``)."""
        d = self._d
        qvel, ctrl = d.qvel, d.ctrl
        h = self.h
        hold = self._hold
        voltage = self.physical.motors.drive == "voltage" and not hold
        w_ref, w_set, integ_s = self._w_ref, self._w_set, self._integ
        tau_max = self._tau_max
        if hold and not self._holding:
            self._enter_hold()
        self._holding = hold
        if self._xp is not None and not voltage:
            self._plant_step(hold)
        rest = True
        for i in (0, 1):
            w = float(qvel[self._vadr[i]])
            ref = w_ref[i]
            if hold:
                step = self.brake_decel / self._radius[i] * h
                new = math.copysign(max(abs(ref) - step, 0.0), ref)
                rest = rest and new == 0.0 and abs(w) < _REST_W
            elif self._xp is not None and not voltage:
                new = self._w_plant[i]
            else:
                new = ref + self._alpha * (w_set[i] - ref)
            w_ref[i] = new
            if voltage:
                volts = max(-self._v_supply, min(self._v_supply, self._ke * w_set[i]))
                tau = self._ke * (volts - self._ke * w) / self.physical.motors.resistance
                integ_s[i] = 0.0
            else:
                e = new - w
                integ = integ_s[i] + e * h
                tau = self._inertia * (new - ref) / h + self._kp * e + self._ki * integ
                if abs(tau) <= tau_max:
                    integ_s[i] = integ
            tau = max(-tau_max, min(tau_max, tau))
            ctrl[i] = tau
            self.motor_work_j += tau * w * h
        if hold and rest and not self._braked:
            self._set_brakes(True)
        elif not hold and self._braked:
            self._hill_hold()
            self._set_brakes(False)

    def _plant_step(self, hold: bool) -> None:
        """``plant_dynamics``: one physics step of the plant on the held inputs, and the
        wheel-speed set-points of its body velocity (within ``[motors] velocity_max``). A hold
        resets its states (the drive re-enabled starts from rest: the hold ramps the wheels
        down from their own set-points)."""
        xp, ss = self._xp, self._plant_ss
        assert xp is not None and ss is not None
        if hold:
            xp[:] = 0.0
            return
        A, B, C, D = ss
        v, w = C @ xp + D @ self._u
        self._xp = A @ xp + B @ self._u
        half = 0.5 * self.physical.wheels.track
        vmax = self.physical.motors.velocity_max
        self._w_plant = (max(-vmax, min(vmax, (v + w * half) / self._radius[0])),
                         max(-vmax, min(vmax, (v - w * half) / self._radius[1])))

    def _enter_hold(self) -> None:
        """The hold takes over from the drive (bumpless): its speed target ramps down from
        each wheel's own speed, and the speed loop's integrator starts with the torque the
        wheel carried, less what accelerated it (its load: the slope's share). A voltage
        drive's filtered set-point is not its speed (load and slope move it off its no-load
        speed: downhill a stopping chair rolls faster than the set-point, which may already
        be below zero); a hold ramping from that set-point would drive the wheel backwards."""
        if self.physical.motors.drive != "voltage":
            return
        d = self._d
        for i, a in enumerate(self._vadr):
            self._w_ref[i] = float(d.qvel[a])
            load = float(d.ctrl[i]) - self._inertia * float(d.qacc[a])
            self._integ[i] = max(-self._tau_max, min(self._tau_max, load)) / self._ki

    def _hill_hold(self) -> None:
        """Before the brakes release, the speed loop takes over the torque they carry (its
        integrator preloaded), so a chair on a slope does not sag when it starts."""
        mj, d = self._mj, self._d
        for i, e in enumerate(self._brakes):
            rows = np.nonzero((d.efc_type[:d.nefc] == mj.mjtConstraint.mjCNSTR_EQUALITY)
                              & (d.efc_id[:d.nefc] == e))[0]
            if rows.size:
                held = float(d.ctrl[i]) + float(d.efc_force[rows[0]])
                self._integ[i] = max(-self._tau_max, min(self._tau_max, held)) / self._ki

    def _floor_friction(self) -> None:
        """Each tyre's friction: the smaller of the tyre's and the floor's under it."""
        world, m, d = self.world, self._m, self._d
        tyre = self.physical.wheels.friction
        for g in (*self._tyres, *self._casters):
            p = d.geom_xpos[g]
            m.geom_friction[g, 0] = min(tyre, world.friction_at(float(p[0]), float(p[1])))

    def _observe(self, span: float) -> None:
        """Pose, loads, slip and pitch after a read; a drive wheel off the floor is a fault."""
        mj, m, d = self._mj, self._m, self._d
        self._theta = self._heading()
        self._pose = self._measure_pose()
        loads = self._tyre_loads()
        if not self.active:
            return
        st = self._stats
        vel = self._v6
        for k in (0, 1):
            if loads[k] >= LIFT_OFF_N:
                mj.mj_objectVelocity(m, d, mj.mjtObj.mjOBJ_BODY, self._wheel_bodies[k], vel, 0)
                r = self._radius[k]
                slip = math.hypot(vel[3] - r * vel[1], vel[4] + r * vel[0])
                st["max_slip_mps"] = max(st["max_slip_mps"], slip)
        st["min_wheel_load_n"] = min(st["min_wheel_load_n"], *loads)
        R = d.xmat[self._chassis]
        st["max_pitch_deg"] = max(st["max_pitch_deg"],
                                  abs(math.degrees(math.asin(max(-1.0, min(1.0, R[6]))))))
        for k, side in ((0, "right"), (1, "left")):
            off = loads[k] < LIFT_OFF_N and not self._touched[k]
            self._off_floor[k] = self._off_floor[k] + span if off else 0.0
            if self._off_floor[k] >= LIFT_OFF_S - 1e-9 and self.fault_reason is None:
                self.fault_reason = (f"the {side} drive wheel lifted off the floor (under "
                                     f"{LIFT_OFF_N:g} N for {1e3 * self._off_floor[k]:.0f} ms)")
                self.device_trips += 1
                self.trip_t = self._t
                self._enable = False
                self._hold = True

    def _tyre_loads(self) -> list[float]:
        """The normal loads on the two drive tyres now [N] (right, left)."""
        mj, m, d = self._mj, self._m, self._d
        loads = [0.0, 0.0]
        f = self._f6
        for i in range(d.ncon):
            c = d.contact[i]
            for k in (0, 1):
                if self._tyres[k] in (c.geom1, c.geom2):
                    mj.mj_contactForce(m, d, i, f)
                    loads[k] += abs(float(f[0]))
        return loads

    def _ticks(self) -> tuple[int, int]:
        k = self.geometry.ticks_per_rev / (2.0 * math.pi)
        mod = 1 << self.geometry.counter_bits
        phi = self.wheel_angles
        # the wheels stand mid-tick after settling (+ 0.5): micro-motion at rest never flickers
        return ((math.floor(phi[0] * k + 0.5) + self._init_ticks[0]) % mod,
                (math.floor(phi[1] * k + 0.5) + self._init_ticks[1]) % mod)
