"""The fault matrix: every backend x every chair of the test set x every fault (SAFETY S2, S3,
S5, S10, S13, S17, S18; H4).

Backends: the simulated chair (``sim``), the MuJoCo chair (``physics``) and the device backends
on their lock-step emulators (``serial``, ``whill``, ``odrive``: deterministic, on a simulated
clock, never the wall clock). Chairs: the nine model files of tests/data/chairs, each with the
test design of :func:`loop_fixtures.chair_design_doc` (static decoupler, PI by pole-zero
cancellation). Faults: those of the simulation's ``--fault`` list on every backend: on
``sim`` and ``physics`` through :class:`chairpilot.simulation.faults.FaultyBackend`; on the
device backends each emulator injects them at its boundary, as the device would show them
(counter faults in its own frames: frozen, a plausible jump, swapped, a jump beyond the
plausibility limit, the right counter reversed; the right wheel of its chair stuck; no encoder
frames; ``encoder_nan`` as NaN estimates on the ODrive's CAN floats and, where the protocol
carries integers only, as frames failing their CRC / checksum; its port closed or its nodes
off the bus), the overrun on the host's simulated clock (before each late read the lock-step
device holds its set-point up to the host's time and streams the frames of the periods' ends
on the way, as a free-running device does: :func:`_held`), and the control faults of
:class:`chairpilot.simulation.faults.FaultyEngine` (a reverse target, a pinned output).

Every fault at cruise speed (0.9 v_max) is stopped within v0/a_dec + 0.5 s (on a device, plus
the time the backend needs to see the stop: one period on the serial link, three on the
WHILL's 60 ms stream), the true speed never beyond 1.05 v_max, the brakes (or IDLE) only at
<= 0.15 m/s, never reversing, and the reasons name the real cause. The overrun is no stop: the
S5 fallback halves the speed and the run goes on. Swapped counters are latent on a straight
line: the chair turns, and the stop is timed from the moment it turns at 0.3 rad/s.

The physics chair stands in for a model file's chair, its wheels following the model's plant
(:func:`physics_chair`): where that is not the chair (a fault-free run trips) the pair is
:data:`NOT_HOSTED`, with the reason. The cases that fail and are not fixed would be
:data:`KNOWN` (strict xfail, with what was measured): none now, the overrun included on
every device backend. The full product is marked slow; the default suite runs
:data:`DEFAULT`, a deterministic covering subset (every backend x every chair, every fault x
every backend, every fault x every chair at least once; none of the known). ``python
benchmarks/bench_safety.py --matrix`` prints the figures.
"""

from __future__ import annotations

import contextlib
import functools
import math
import uuid
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from loop_fixtures import chair_design_doc, decoupled_loops, write_design  # (on sys.path)
from chairpilot.runtime.clock import SimClock
from chairpilot.runtime.model import load_model
from chairpilot.runtime.trajectory import waypoint_trajectory

CHAIR_DIR = Path(__file__).resolve().parents[1] / "data" / "chairs"
CHAIRS = tuple(sorted(p.stem for p in CHAIR_DIR.glob("*.toml")))
BACKENDS = ("sim", "physics", "serial", "whill", "odrive")
ENCODER = ("encoder_freeze", "encoder_glitch", "swapped_encoders")
CONTROL = ("target_reverse", "output_pinned")
OLD = ("encoder_dropout", "encoder_nan", "encoder_jump", "disconnect", "overrun",
       "stuck_wheel", "reversed_encoder")
FAULTS = {b: OLD + ENCODER + CONTROL for b in BACKENDS}
#: the words of the first reason per fault (the real cause, not "stop requested")
WORDS = {"encoder_dropout": "stale encoder data", "encoder_nan": "implausible encoder frame",
         "encoder_jump": "implausible", "disconnect": "disconnected",
         "stuck_wheel": "implausible motion", "reversed_encoder": "implausible motion",
         "encoder_freeze": "implausible motion", "encoder_glitch": "implausible",
         "swapped_encoders": "turn against the commanded one",
         "target_reverse": "against the path", "output_pinned": "bad controller output"}
#: the words where a backend's protocol shows a fault otherwise: the serial link and the WHILL
#: carry integer counters only, so their ``encoder_nan`` is the nearest thing the protocol can
#: carry, frames that fail their CRC / checksum; the host drops them, and the stop is the one
#: of no valid encoder data
BACKEND_WORDS = {("serial", "encoder_nan"): "stale encoder data",
                 ("whill", "encoder_nan"): "stale encoder data",
                 # the ODrive client drops non-finite estimates as bad frames: the same stop
                 ("odrive", "encoder_nan"): "stale encoder data",
                 # nodes gone off the bus are first missing estimates (the loop's stop after
                 # 3 T); the client's silent-axis check names them after 5 T, later
                 ("odrive", "disconnect"): "stale encoder data"}
#: what a device backend needs beyond the budget to see the stop [periods of the design]
SEEN = {"sim": 0, "physics": 0, "serial": 1, "whill": 3, "odrive": 1}
T_FAULT = 9.0
REST_V, REST_W = 0.02, 0.05  # [m/s], [rad/s]


@dataclass
class Trace:
    """What a run did: the TRUE chair per period (t, v, w, drive enabled), its reasons and
    warnings, and whether the loop tracked the path to its end."""

    t: np.ndarray
    v: np.ndarray
    w: np.ndarray
    enable: np.ndarray
    reasons: list[str]
    warnings: list[str]
    completed: bool
    detected: float | None  # [s] from the fault's time to its detection (None: never)


@functools.lru_cache(maxsize=None)
def chair_design(chair: str, folder: str):
    """(model, design) of ``chair`` (its design written once into ``folder``)."""
    model = load_model(CHAIR_DIR / f"{chair}.toml")
    return model, write_design(model, Path(folder) / f"{chair}.json", chair_design_doc(model))


def path_for(design, fault: str):
    """A straight at the chair's top speed; an L for swapped counters (latent on a line)."""
    lim, wb = design.limits, design.geometry.wheelbase
    if fault == "swapped_encoders":
        pts = np.array([[0.0, 0.0], [12.0, 0.0], [12.0, 8.0]])
    else:
        pts = np.array([[0.0, 0.0], [24.0 if fault == "overrun" else 20.0, 0.0]])
    return waypoint_trajectory(pts, limits=lim, speed=lim.v_max, wheelbase=wb, name="matrix")


def glitch_ticks(model) -> int:
    """The right counter's ``encoder_glitch`` on ``model``'s chair [ticks]: the jump that
    implies the rim-speed change in one period the default glitch
    (:data:`chairpilot.simulation.encoder_faults.GLITCH_TICKS`) implies on the paper's chair
    (~72 m/s^2). The same 107 ticks on the 40 ms chair (luci_quickie) imply 17 m/s^2, within
    the supervisor's 25 m/s^2: no fault, and the run went on to the end of its path."""
    from chairpilot.simulation.encoder_faults import GLITCH_TICKS

    def accel_per_tick(m) -> float:  # [m/s^2] of one tick's jump within one period
        return math.pi * m.geometry.d_right / m.geometry.ticks_per_rev / m.ts**2
    paper = load_model(CHAIR_DIR / "paper_nguyen2008.toml")
    return max(1, round(GLITCH_TICKS[0] * accel_per_tick(paper) / accel_per_tick(model)))


def fault_time(fault: str) -> float:
    """The fault's onset [s] (swapped counters from the start of the L's first leg)."""
    return 2.0 if fault == "swapped_encoders" else T_FAULT


# --------------------------------------------------------------------------------- the runs

def _sim_trace(backend: str, model, design, fault: str) -> Trace:
    """A run over the simulated or the physics chair (the glitch sized for the chair)."""
    import chairpilot.simulation.harness as harness
    from chairpilot.simulation.faults import FaultyBackend

    chair = physics_chair(model, design.ts) if backend == "physics" else None
    sized = harness.FaultyBackend
    harness.FaultyBackend = functools.partial(FaultyBackend,
                                              glitch_ticks=(glitch_ticks(model), 0))
    try:
        run = harness.simulate_run(design, path_for(design, fault), controller="pid",
                                   chair=chair, faults=[f"{fault}@{fault_time(fault):g}"])
    finally:
        harness.FaultyBackend = sized
    m = run.metrics
    enable = np.array([r.enable for r in run.result.records], dtype=float)
    return Trace(run.t, run.truth[:, 3], run.truth[:, 4], enable, list(m["reasons"]),
                 list(m.get("warnings") or []), bool(m["loop_completed"]),
                 m["fault_detected_s"])


def physics_chair(model, ts: float):
    """The MuJoCo chair of ``model``. The model files of the set have no physical sections,
    and the defaults' drive (a set-point loop of 1.16 rad/s, wheels up to 10 rad/s) is the
    paper's chair, not theirs: a stop fed forward through a model whose speed loop is twice as
    slow (heavy_slow) reversed that chair at 0.31 m/s, and the 0.265 m wheels of whill_cr did
    not reach its speed. So its wheels follow the model file's plant itself (its dynamics and
    its coupling: one lag per wheel and G(0) let a fault-free straight trip on fast_10ms and
    heavy_slow, and the strongly coupled chair roll on at 0.167 m/s where the open-loop stop
    braked), their inner speed loops 10 times faster than the slow speed pole, and they turn
    up to 1.25 wheel_speed_max."""
    pytest.importorskip("mujoco")
    from dataclasses import replace

    from chairpilot.simulation.physics.chair import PhysicsChair

    g, physical = model.geometry, model.physical
    own = "motors" not in physical.given
    if own:
        top = 1.25 * model.limits.wheel_speed_max / (0.5 * min(g.d_right, g.d_left))
        physical = replace(physical, motors=replace(
            physical.motors, bandwidth=1.0 / sum(decoupled_loops(model)[0][1:]),
            velocity_max=top))
    return PhysicsChair(physical=physical, plant=model.plant, geometry=g, ts=ts,
                        limits=model.limits, plant_dynamics=own)


def _control_engine(fault: str, design, clock):
    from chairpilot.simulation.faults import FaultyEngine, parse_fault

    if fault not in CONTROL:
        return {}
    lim = design.limits
    return {"engine": FaultyEngine([parse_fault(f"{fault}@{fault_time(fault):g}")],
                                   v_max=lim.v_max, u_max=lim.u_max, now=clock.now)}


def _recorded(dev, now, truth):
    """Wrap the lock-step device's ``advance`` and ``hold_to`` to record the TRUE chair
    after each period and each hold."""
    def record():
        if not truth or now() > truth[-1][0]:
            v, w = dev.chair.true_velocity
            truth.append((now(), v, w, float(dev.command.enable)))

    advance, hold_to = dev.advance, dev.hold_to

    def advancing():
        frame = advance()
        record()
        return frame

    def holding(t: float) -> bytes:
        frames = hold_to(t)
        record()
        return frames
    dev.advance, dev.hold_to = advancing, holding


def _device_faults(fault: str) -> list[tuple[str, float]]:
    """The faults a device emulator injects at its boundary (all but the control faults and
    the host's overrun)."""
    return [] if fault in CONTROL or fault == "overrun" else [(fault, fault_time(fault))]


def _clock(design, fault: str) -> SimClock:
    """The loop's simulated clock (the overrun: the host's cycles from the fault on)."""
    from chairpilot.simulation.faults import Fault, overrun_delay_fn

    return SimClock(design.ts, delay_fn=overrun_delay_fn([Fault(fault, fault_time(fault))],
                                                         design.ts))


def _held(backend, emu, device_now) -> None:
    """Pace the lock-step device to a host whose cycles overrun: wrap the host backend's
    ``read`` so that, in the host's thread and before it reads, the device holds the set-point
    it has up to the host's simulated time (``emu.hold_to``) and sends the frames of the
    periods' ends on the way. That is what such a host does to a device that keeps its own
    time: the device applies the last set-point until the next one comes and streams on; the
    host reads what came by then, and its next set-point holds to the end of the device's
    period. Without an overrun it changes nothing.

    Deterministic: the host's time is taken where the host keeps it; the emulator handles
    every byte or frame the host sent before it holds (``emu.settle``), so the device's time
    at the first read is that of the answered activation; and on a pty the host reads only
    once every byte the emulator wrote has reached its side (:func:`_arrived`). How this
    came about: docs/design-notes.md, "The overrun on a lock-step device"."""
    read, origin = backend.read, []
    arrived = _arrived(backend, emu) if hasattr(emu, "sent_bytes") else (lambda: None)

    def held(t: float, dt: float):
        if not origin:  # the device's time at the host's first read
            emu.settle()
            origin.append(device_now() - t)
        emu.hold_to(t + origin[0])
        arrived()
        return read(t, dt)
    backend.read = held


def _arrived(backend, emu, grace_s: float = 5.0):
    """``arrived()``: wait until every byte the pty emulator ``emu`` wrote is on the side of
    the host ``backend`` (what it read plus what waits for it; at most ``grace_s`` of wall
    time): the kernel passes a write on to the other side a little later, and a read before
    that took an older frame."""
    import time

    took, read_available = [0], backend._read_available

    def counted() -> bytes:
        data = read_available()
        took[0] += len(data)
        return data
    backend._read_available = counted

    def arrived() -> None:
        end = time.monotonic() + grace_s
        while (backend._serial is not None and time.monotonic() < end
               and took[0] + backend._serial.in_waiting < emu.sent_bytes):
            time.sleep(0.0002)
    return arrived


def _serial_trace(model, design, fault: str) -> Trace:
    pytest.importorskip("serial")
    from chairpilot.hw_io.device_run import device_run
    from chairpilot.hw_io.serial_chair import SerialChair
    from chairpilot.simulation.emulators.serial import Emulator

    emu = Emulator.from_model(model, lockstep=True, faults=_device_faults(fault))
    dev, truth = emu.device, []
    dev.encoder_faults.glitch = (glitch_ticks(model), 0)
    _recorded(dev, lambda: dev._k * dev.ts, truth)
    clock = _clock(design, fault)
    emu.start()
    try:
        g = model.geometry
        chair = SerialChair(emu.path, ts=design.ts, read_timeout_s=design.ts,
                            counter_bits=g.counter_bits, ticks_per_rev=g.ticks_per_rev,
                            clock=emu.device_time(clock))
        if fault == "overrun":
            _held(chair, emu, lambda: dev._k * dev.ts)
        run = device_run(design, path_for(design, fault), port=emu.path, backend=chair,
                         controller="pid", clock=clock, **_control_engine(fault, design, clock))
    finally:
        emu.settle()  # what the host sent as it let go, handled before the device stops
        emu.stop()
    for _ in range(100):  # the chair goes on after the host let go (lock-step: step it here)
        dev.advance()
    return _device_trace(truth, run.metrics, fault)


def _whill_trace(model, design, fault: str) -> Trace:
    pytest.importorskip("serial")
    from chairpilot.hw_io.device_run import device_run
    from chairpilot.hw_io.whill import WhillChair, WhillSettings
    from chairpilot.simulation.emulators.whill import WhillEmulator

    emu = WhillEmulator.from_model(model, lockstep=True, faults=_device_faults(fault))
    dev, truth = emu.device, []
    dev.encoder_faults.glitch = (glitch_ticks(model) * _rad_per_tick(model), 0.0)
    _recorded(dev, lambda: dev._lock_t, truth)
    clock = _clock(design, fault)
    emu.start()
    try:
        g = model.geometry  # the host counts what the odometry counts
        settings = WhillSettings.from_section(
            {**model.backends.get("whill", {}), "ticks_per_rev": g.ticks_per_rev},
            source=str(model.source))
        chair = WhillChair(emu.path, ts=design.ts, settings=settings,
                           ticks_per_rev=g.ticks_per_rev, counter_bits=g.counter_bits,
                           read_timeout_s=design.ts, power_on_wait_s=0.01,
                           clock=emu.device_time(clock))
        if fault == "overrun":
            _held(chair, emu, lambda: dev._lock_t)
        run = device_run(design, path_for(design, fault), port=emu.path, backend=chair,
                         controller="pid", clock=clock, **_control_engine(fault, design, clock))
    finally:
        emu.settle()  # what the host sent as it let go, handled before the device stops
        emu.stop()
    for _ in range(150):
        dev.advance()
    return _device_trace(truth, run.metrics, fault)


def _rad_per_tick(model) -> float:
    """[rad] of one encoder tick (the emulators that report wheel angles)."""
    return 2.0 * math.pi / model.geometry.ticks_per_rev


def _device_trace(truth, metrics, fault: str) -> Trace:
    """The trace of a device run (its detection on the loop's clock, from the fault)."""
    q, det = np.array(truth), metrics["fault_detected_s"]
    return Trace(q[:, 0], q[:, 1], q[:, 2], q[:, 3], list(metrics["reasons"]),
                 list(metrics.get("warnings") or []), bool(metrics["completed"]),
                 None if det is None else det - fault_time(fault))


def _odrive_trace(model, design, fault: str) -> Trace:
    pytest.importorskip("can")
    from chairpilot.hw_io.odrive import OdriveChair, OdriveNotice, OdriveSettings
    from chairpilot.runtime.loop import make_loop_config, run_loop
    from chairpilot.simulation.emulators.odrive import CLOSED_LOOP, OdriveEmulator

    g, ts = model.geometry, design.ts
    sec = {"interface": "virtual", "channel": "odrive-" + uuid.uuid4().hex, "right_node": 0,
           "left_node": 1, "right_direction": 1, "left_direction": -1, "firmware": "0.6",
           "vel_per_u": 1.0, "watchdog_timeout": min(0.1, 5 * ts)}  # (H5: <= 5 periods)
    truth = []
    with OdriveEmulator(sec["channel"], ts=ts, plant=model.plant, geometry=g,
                        limits=model.limits, firmware="0.6", lockstep=True,
                        faults=_device_faults(fault),
                        watchdog_timeout=sec["watchdog_timeout"]) as emu:
        def record():  # the TRUE chair, and whether an axis still drives (else IDLE)
            v, w = emu.chair.true_velocity
            truth.append((emu._t, v, w, float(any(a.state == CLOSED_LOOP for a in emu.axes))))
        emu._record_truth = record
        emu.encoder_faults.glitch = (glitch_ticks(model) * _rad_per_tick(model), 0.0)
        clock = _clock(design, fault)
        chair = OdriveChair(OdriveSettings.from_section(sec, source="chair.toml"), ts=ts,
                            ticks_per_rev=g.ticks_per_rev, counter_bits=g.counter_bits,
                            read_timeout_s=ts, clock=emu.device_time(clock))
        if fault == "overrun":
            _held(chair, emu, lambda: emu._t)
        cfg = make_loop_config(design, path_for(design, fault), controller="pid", geometry=g,
                               **_control_engine(fault, design, clock))
        with warnings.catch_warnings(), contextlib.closing(chair):
            warnings.simplefilter("ignore", OdriveNotice)
            ev = run_loop(chair, cfg, clock=clock, keep_records=False).events
        emu.settle()  # what the host sent as it let go, handled before the device stops
        if fault == "disconnect":  # the chair goes on with nobody on the bus
            emu.run_alone(100)
    # the fault the client saw on the bus: first when it came first (as a device run names a
    # disconnect), else after the loop's
    seen = [] if chair.fault is None else [chair.fault]
    first = bool(seen) and ev.fault_detected_s is not None and (
        chair.fault_t <= ev.fault_detected_s + 1e-9)
    reasons = seen + list(ev.reasons) if first else list(ev.reasons) + seen
    return _device_trace(truth, {"reasons": reasons, "warnings": list(ev.warnings),
                                 "completed": bool(ev.completed),
                                 "fault_detected_s": ev.fault_detected_s}, fault)


def run_trace(backend: str, chair: str, fault: str, folder: str) -> Trace:
    """Run ``fault`` on ``chair`` over ``backend`` (see the module docstring)."""
    model, design = chair_design(chair, folder)
    if backend in ("sim", "physics"):
        return _sim_trace(backend, model, design, fault)
    return {"serial": _serial_trace, "whill": _whill_trace,
            "odrive": _odrive_trace}[backend](model, design, fault)


# ------------------------------------------------------------------------------ the checker

@dataclass
class Stop:
    """The figures of one run from the fault's onset (for swapped counters: the turn): the
    speed then [m/s], the detection, the time to rest (None: never) and its budget [s], the
    top and the lowest speed after the onset and the speed at the brakes or IDLE (None:
    none seen) [m/s], the first reason (the overrun's: its warning)."""

    onset: float
    v0: float
    detected: float | None
    stopped: float | None
    budget: float
    top: float
    lowest: float
    brake_v: float | None
    reason: str


def figures(trace: Trace, backend: str, design, fault: str) -> Stop:
    """The figures of a run (no judgement: :func:`check` judges them)."""
    lim = design.limits
    t, v, w = trace.t, trace.v, trace.w
    t0 = onset = fault_time(fault)
    if fault == "swapped_encoders":  # latent until the chair turns
        turning = np.nonzero((t >= t0) & (np.abs(w) > 0.3))[0]
        onset = float(t[turning[0]]) if turning.size else math.inf
    k0 = min(int(np.searchsorted(t, onset - 1e-9)), len(t) - 1)
    v0 = float(abs(v[max(k0 - 1, 0)]))
    moving = np.nonzero((np.abs(v[k0:]) >= REST_V) | (np.abs(w[k0:]) >= REST_W))[0]
    stopped = (None if moving.size and k0 + moving[-1] + 1 >= len(t)
               else float(t[k0 + (moving[-1] + 1 if moving.size else 0)] - onset))
    off = np.nonzero(trace.enable[k0:] == 0)[0]
    brake_v = float(abs(v[k0 + off[0]])) if off.size else None
    if backend == "odrive" and brake_v is None:  # its lock-step clock stops at IDLE: the
        brake_v = float(abs(v[-1]))              # last period is the speed IDLE came at
    detected = None if trace.detected is None else trace.detected + t0 - onset
    reason = (trace.warnings[0] if fault == "overrun" and trace.warnings
              else (trace.reasons or ["-"])[0])
    return Stop(onset, v0, detected, stopped,
                v0 / lim.a_max + 0.5 + SEEN[backend] * design.ts,
                float(np.max(np.abs(v[k0:]))), float(np.min(v[k0:])), brake_v, reason)


def check(trace: Trace, backend: str, design, fault: str) -> Stop:
    """The matrix's one checker (see the module docstring); returns the run's figures."""
    lim = design.limits
    f = figures(trace, backend, design, fault)
    assert np.max(np.abs(trace.v)) <= 1.05 * lim.v_max, ("overspeed", np.max(np.abs(trace.v)))
    assert math.isfinite(f.onset), "the chair never turned"
    # (the turn comes at the corner's speed: the reference slows into it)
    at_speed = 0.15 if fault == "swapped_encoders" else 0.85
    assert f.v0 >= at_speed * lim.v_max, ("the fault must come at speed", f.v0)
    if fault == "overrun":
        return _check_fallback(trace, design, f)
    assert f.stopped is not None, "the chair never came to rest"
    assert f.stopped <= f.budget, (f.stopped, f.budget)
    assert f.lowest >= -0.005, ("a stop never reverses", f.lowest)
    # the device's watchdog brakes a disconnected chair (the host cannot command it), and the
    # WHILL's neutral stick is no brake the chair stays in (it follows the next command)
    if fault != "disconnect" and backend != "whill":
        assert f.brake_v is not None and f.brake_v <= 0.15, ("the brakes only at rest",
                                                             f.brake_v)
    assert not trace.completed and trace.reasons, trace.reasons
    assert "stop requested" not in f.reason and "end of the path" not in f.reason, f.reason
    words = BACKEND_WORDS.get((backend, fault), WORDS[fault])
    assert words in f.reason, (words, trace.reasons)
    return f


def _check_fallback(trace: Trace, design, f: Stop) -> Stop:
    """S5: the fallback halves the speed and the run goes on to its end (a warning)."""
    lim = design.limits
    later = trace.t > f.onset + 6.0  # (a sluggish chair's loops settle onto it slowly:
    # quantum_6000 at 0.80 m/s 4 s after the onset, 0.79 after 5.4 s; its limit 0.75 m/s)
    assert np.any(later & (np.abs(trace.v) > REST_V)), "the chair goes on"
    top = float(np.max(np.abs(trace.v[later])))
    assert top <= 0.5 * lim.v_max + 0.05, top
    assert trace.completed, trace.reasons
    assert trace.warnings and "reduced-speed fallback" in trace.warnings[0], trace.warnings
    assert f.lowest >= -0.005, ("never reversing", f.lowest)
    return f


# --------------------------------------------------------------------------- the test cases

#: (backend, chair) pairs the backend cannot host, and why (tested: what it can). None now: the
#: physics chair did not host fast_10ms and heavy_slow (a fault-free straight tripped "tracking
#: error growing", "bad controller output") while its physics ran off the loop's clock on their
#: periods (not a whole number of its steps) and its wheels lagged once each
NOT_HOSTED: dict[tuple[str, str], str] = {}
#: the cases the matrix found failing and that are not fixed, with what was measured. The
#: physics chair's open-loop stops braking the strongly coupled chair at 0.167-0.168 m/s were its
#: physics off the loop's clock, and swapped counters on quantum_6000 (at rest 0.88 s after the
#: turn, budget 0.82 s) its one lag per wheel (now: braked at 0.146-0.147 m/s, as the simulated
#: chair; at rest 1.36 s after the turn, budget 1.40 s). The overrun on the ODrive (fast_10ms,
#: luci_quickie, heavy_slow) was the pacing (see :func:`_held`) and the client's frame time:
#: it stamped the estimates with its read's time, so with reads 1.8 T apart taking estimates
#: one and two periods apart in turn the wheels measured 0.55 and 1.1 times their speed, and
#: the 10 ms chair tripped "both wheel speeds jumped"; a frame now has the bus's time stamp of
#: its estimates (docs/design-notes.md, "The overrun on a lock-step device")
KNOWN: dict[tuple[str, str, str], str] = {}


def _product() -> list[tuple[str, str, str]]:
    """Every case of the matrix the backends can host."""
    return [(b, c, f) for b in BACKENDS for c in CHAIRS for f in FAULTS[b]
            if (b, c) not in NOT_HOSTED]


def covering_subset() -> list[tuple[str, str, str]]:
    """A deterministic subset of the product holding every (backend, chair), every
    (fault, backend) and every (fault, chair) pair at least once: greedily, each case the one
    that covers the most pairs not yet covered (the product's order breaks ties)."""
    cases = [x for x in _product() if x not in KNOWN]

    def pairs(case):
        b, c, f = case
        return {("bc", b, c), ("fb", f, b), ("fc", f, c)}
    todo = set().union(*(pairs(x) for x in cases))
    chosen = []
    while todo:
        best = max(cases, key=lambda x: len(pairs(x) & todo))
        chosen.append(best)
        todo -= pairs(best)
    return chosen


DEFAULT = covering_subset()


def _id(case) -> str:
    return "-".join(case)


@pytest.fixture(scope="module")
def folder(tmp_path_factory) -> str:
    return str(tmp_path_factory.mktemp("chair_designs"))


def _run_case(case, folder):
    backend, chair, fault = case
    trace = run_trace(backend, chair, fault, folder)
    stop = check(trace, backend, chair_design(chair, folder)[1], fault)
    rest = "runs on" if stop.stopped is None else f"at rest {stop.stopped:.2f} s"
    print(f"\n{backend} {chair} {fault}: v0 {stop.v0:.2f} m/s, {rest} (budget "
          f"{stop.budget:.2f} s), lowest {stop.lowest * 1000:.1f} mm/s; {stop.reason}")


@pytest.mark.parametrize("case", DEFAULT, ids=_id)
def test_the_matrix_covering_subset(case, folder):
    _run_case(case, folder)


@pytest.mark.slow
@pytest.mark.parametrize("case", [
    pytest.param(c, marks=pytest.mark.xfail(reason=KNOWN[c], strict=True)) if c in KNOWN else c
    for c in _product() if c not in DEFAULT], ids=_id)
def test_the_full_matrix(case, folder):
    _run_case(case, folder)


def test_the_covering_subset_covers_every_pair():
    cover, every = set(DEFAULT), _product()
    assert {(b, c) for b, c, _ in cover} == {(b, c) for b in BACKENDS for c in CHAIRS
                                             if (b, c) not in NOT_HOSTED}
    assert {(f, b) for b, _, f in cover} == {(f, b) for b in BACKENDS for f in FAULTS[b]}
    assert {(f, c) for _, c, f in cover} == {(f, c) for _, c, f in every}
    assert len(DEFAULT) == len({(f, c) for _, c, f in every})  # the fewest that can
    assert not cover & set(KNOWN) and set(KNOWN) <= set(every)


# --------------------------------------------------------------- what the matrix found (fixed)

def test_a_disconnect_names_the_device_error_before_the_stale_data(folder):
    """The stop of a device that went away names its error first (it said "stale encoder
    data" only: the consequence, not the cause)."""
    trace = run_trace("sim", "paper_nguyen2008", "disconnect", folder)
    assert trace.reasons[0] == ("the device's reads failed: simulated chair: device "
                                "disconnected (fault injection)"), trace.reasons
    assert "stale encoder data" in trace.reasons


def test_a_backend_counting_another_encoder_is_refused(folder):
    """A WHILL built for 4096 counts per turn and 32-bit counters, run with the odometry of a
    2048-count, 16-bit chair, is refused before it starts: it drove that chair at half the
    speed the loop measured, and the run ended "end of the path reached" half-way."""
    pytest.importorskip("serial")
    from chairpilot.hw_io.device_run import device_run
    from chairpilot.hw_io.errors import HardwareError
    from chairpilot.hw_io.whill import WhillChair

    _, design = chair_design("fast_10ms", folder)
    chair = WhillChair("/dev/chairpilot-no-such-port", ts=design.ts)
    with pytest.raises(HardwareError, match="counter_bits = 32 but the odometry geometry has "
                                            "counter_bits = 16; refusing to start"):
        device_run(design, path_for(design, "encoder_freeze"), port=chair.port,
                   backend=chair, controller="pid")


@pytest.mark.parametrize("chair", ["heavy_slow", "quantum_6000"])
def test_swapped_counters_on_a_sluggish_turn_are_caught_at_once(folder, chair):
    """On the chairs whose turn answers slowly, the drive model's turn rate was pulled towards
    the swapped (negated) measurement and passed the check's 0.3 rad/s only 0.40 s (heavy_slow)
    and 0.28 s (quantum_6000) after the chair turned at 0.3 rad/s; a measured turn against the
    predicted one no longer pulls the prediction: caught within 0.1 s."""
    from chairpilot.runtime.supervisor import FLAG_IMPLAUSIBLE_MOTION

    _, design = chair_design(chair, folder)
    import chairpilot.simulation.harness as harness

    run = harness.simulate_run(design, path_for(design, "swapped_encoders"), controller="pid",
                               faults=["swapped_encoders@2"])
    turning = run.t[np.argmax((run.t >= 2.0) & (np.abs(run.truth[:, 4]) > 0.3))]
    trip = next(r.t for r in run.result.records if r.flags & FLAG_IMPLAUSIBLE_MOTION)
    assert 0.0 <= trip - turning <= 0.15, (trip, turning)
    assert "turn against the commanded one" in run.metrics["reasons"][0]


@pytest.mark.parametrize("chair", ["heavy_slow", "quantum_6000"])
def test_an_open_loop_stop_brakes_a_sluggish_chair_on_to_its_predicted_rest(folder, chair):
    """An open-loop stop's braking input stays within the one that holds the starting speed
    reversed; from the speed of a corner (0.6-0.7 m/s) a sluggish chair (speed lags of
    1.4-1.5 s) then lags its ramp, and at the ramp's end the inputs were zero while the drive
    model still said 0.25 m/s: the chair coasted 0.7 s to the brakes and stood still 1.74 s
    (quantum_6000, budget 1.40 s) and 1.77 s (heavy_slow, budget 1.63 s) after it turned. The
    model still rolling is braked on to rest within the same bound."""
    trace = run_trace("sim", chair, "swapped_encoders", folder)
    f = check(trace, "sim", chair_design(chair, folder)[1], "swapped_encoders")
    assert f.stopped <= f.budget and f.brake_v <= 0.15 and f.lowest >= 0.0


def test_the_reference_slows_with_the_chair_in_the_overrun_fallback(folder):
    """S5/S17 on the chair of 1.67 m/s: the fallback's reference slows at the supervisor's
    speed as the chair does, and is fed to the tracker at the speed it moves. Its time rate
    dropped to the fallback's factor at once, and the tracker was fed the path's full speed:
    the chair, slowing from 1.54 m/s at a_dec, ran 1.0 m ahead of its reference, the tracking
    check tripped 3.3 s after the overrun began, and that stop reversed to -54 mm/s."""
    import chairpilot.simulation.harness as harness

    _, design = chair_design("whill_cr", folder)
    run = harness.simulate_run(design, path_for(design, "overrun"), controller="pid",
                               faults=[f"overrun@{T_FAULT:g}"])
    recs = run.result.records
    gap = np.array([r.x_r - q for r, q in zip(recs, run.truth[:, 0])
                    if r.t > T_FAULT and r.mode == "running"])
    print(f"\nalong-track gap in the fallback {gap.min():+.3f} .. {gap.max():+.3f} m")
    assert gap.size and np.max(np.abs(gap)) < 0.3
    assert run.metrics["loop_completed"] is True, run.metrics["reasons"]
    assert np.min(run.truth[:, 3]) >= -0.005
