"""H6: ONE conformance suite, parametrised over every backend of the registry
(:data:`chairpilot.hw_io.backends.BACKENDS`: a backend added there is tested here).

Each backend is built the way its entry says:

* a simulated chair (``sim``; ``physics``, the rigid-body chair in MuJoCo) in-process, its class
  ``from_model`` (simulated time, no sleeping; a physics chair settles onto its wheels when
  configured, so "no motion" means within 1 mm and "at rest" within 1 mm/s);
* a device with a pty emulator (``serial``; ``whill``, the chair off until the backend powers
  it): the emulator ``from_model`` on a real pseudo-terminal, the backend opened by the
  registry's opener (:func:`chairpilot.hw_io.backend_sections.open_backend`);
* a device with a CAN emulator (``odrive``): the emulator on python-can's virtual bus, the
  backend opened from a ``[backend.odrive]`` section naming that bus.

The devices run in lock-step (the emulator advances one period per set-point, the backend
keeps its time on the emulator's clock: nothing depends on the machine's load). Time that passes
without the host (:meth:`Rig.settle`) passes on the device's own clock: the simulated chair is
advanced to it, and a device behind a transport first handles every byte or frame the host
sent, then holds the command it was left with for that long, period by period.

The ground truth ("probe") is the simulated chair itself, behind whichever transport.
"""

from __future__ import annotations

import math
import os
import time
from dataclasses import dataclass
from typing import Callable

import pytest

from chairpilot.hw_io.backends import BACKENDS
from chairpilot.hw_io.base import Backend, BackendContext, Command
from chairpilot.hw_io.errors import HardwareError
from chairpilot.runtime.odometry import odometry_init, odometry_step

TS = 0.02



@dataclass
class Rig:
    backend: Backend
    probe: object  # the SimChair holding the true state
    lose: Callable[[], None] | None = None  # make the device disappear
    clock: object = None  # a lock-step device's clock (one period per cycle on it)
    #: ``pass_time(seconds)``: the device alone on its own clock (None: the in-process chair)
    pass_time: Callable[[float], None] | None = None
    t: float = 0.0

    def cycle(self, command: Command, n: int) -> list:
        """n periods of read -> write, as the loop does."""
        out = []
        for _ in range(n):
            start = None if self.clock is None else self.clock.now()
            out.append(self.backend.read(self.t, TS))
            self.backend.write(self.t, TS, command)
            self.t += TS
            if start is not None:
                self.clock.sleep(start + TS - self.clock.now())
        return out

    def settle(self, seconds: float) -> None:
        """Let time pass without commands from the host (the chair keeps its last state)."""
        if self.pass_time is not None:
            self.pass_time(seconds)
        else:
            self.t += seconds
            self.probe.read(self.t, TS)  # the simulated chair advances to the new time


#: [s of wall time] the longest a device may take to handle what the host sent (a condition
#: waited for, not a time: a loaded machine only makes the wait longer)
HANDLED_WITHIN_S = 30.0


def _pty_pass_time(emu) -> Callable[[float], None]:
    """Time without the host for a lock-step device on a pty: its serving thread is stopped
    (so nothing else touches the device), the bytes the host wrote that the thread had not
    read yet are handled as the thread handles them, and the device then holds its command
    period by period (a lock-step device has no timer: its time moves only when told)."""

    def pass_time(seconds: float) -> None:
        emu._stop.set()
        emu._thread.join(timeout=HANDLED_WITHIN_S)
        assert not emu._thread.is_alive(), "the emulator's thread did not stop"
        dev = emu.device
        while True:
            try:
                data = os.read(emu._master, 4096)
            except BlockingIOError:
                break
            if not data:
                break
            dev.receive(data, now=dev.chair.t)
        end = dev.chair.t + seconds
        while dev.chair.t < end - 1e-9:
            dev.advance()

    return pass_time


def _can_pass_time(holder) -> Callable[[float], None]:
    """Time without the host for a lock-step CAN device: once the emulator has handled every
    frame the host sent (the virtual bus delivers at once), its chair is advanced under the
    emulator's lock with the command the emulator last applied (after the host's IDLE a
    lock-step ODrive emulator does not move its chair on its own)."""

    def pass_time(seconds: float) -> None:
        emu = holder.emu
        end = time.monotonic() + HANDLED_WITHIN_S
        while emu._bus.queue.unfinished_tasks and time.monotonic() < end:
            time.sleep(0.002)
        assert not emu._bus.queue.unfinished_tasks, "the emulator did not handle the frames"
        with emu._lock:
            emu.chair.read(emu.chair.t + seconds, TS)

    return pass_time


def _simulated(spec, model):
    """A simulated chair of the registry, in-process."""
    from chairpilot.hw_io.backends import resolve

    if spec.extra is not None:
        pytest.importorskip({"physics": "mujoco"}.get(spec.extra, spec.extra))
    chair = resolve(spec.chair).from_model(model)
    return Rig(chair, chair), None


def _pty(spec, model):
    """A device backend <-> its emulator on a pseudo-terminal."""
    pytest.importorskip("serial")
    from chairpilot.hw_io.backend_sections import open_backend
    from chairpilot.runtime.clock import SimClock
    from chairpilot.simulation.emulators import emulator_class

    emu = emulator_class(spec.name).from_model(model, lockstep=True).start()
    clock = emu.device_time(SimClock(TS))
    chair = open_backend(spec.name, model=model, ts=TS, geometry=model.geometry, port=emu.path,
                         clock=clock)
    return Rig(chair, emu.device.chair, lose=emu.stop, clock=clock,
               pass_time=_pty_pass_time(emu)), emu


class _OdriveRig:
    """A CAN emulator, stopped once (``lose`` and the teardown both stop it)."""

    def __init__(self, emu):
        self.emu, self.error = emu, None

    def stop(self) -> None:
        if self.emu is not None:
            self.emu.stop()
            self.emu = None


def _can(spec, model):
    """A device backend <-> its emulator on python-can's virtual bus (the ODrive's section)."""
    pytest.importorskip("can")
    import dataclasses
    import uuid

    from chairpilot.hw_io.backend_sections import open_backend
    from chairpilot.hw_io.errors import HardwareError
    from chairpilot.runtime.clock import SimClock
    from chairpilot.simulation.emulators import emulator_class

    try:
        emulator = emulator_class(spec.name)
    except HardwareError as exc:
        pytest.skip(f"the {spec.name} backend or its emulator is missing: {exc}")
    channel = "conformance-" + uuid.uuid4().hex
    # the emulator's own watchdog is set long: a loaded machine stalls tests for > 0.1 s
    emu = emulator(channel, ts=TS, plant=model.plant, geometry=model.geometry,
                   limits=model.limits, watchdog_timeout=1.0, lockstep=True)
    emu.start()
    clock = emu.device_time(SimClock(TS))
    section = {"interface": "virtual", "channel": channel, "right_node": 0, "left_node": 1,
               "right_direction": 1, "left_direction": -1, "firmware": "0.6",
               "vel_per_u": 1.0, "watchdog_timeout": 0.1}
    chair = open_backend(spec.name, model=dataclasses.replace(model, backends={
        spec.name: section}), ts=TS, geometry=model.geometry, clock=clock)
    holder = _OdriveRig(emu)
    return Rig(chair, _LiveChair(emu), lose=holder.stop, clock=clock,
               pass_time=_can_pass_time(holder)), holder


class _LiveChair:
    """A CAN emulator's simulated chair (created when the emulator starts)."""

    def __init__(self, emu):
        self._emu = emu

    def __getattr__(self, name):
        return getattr(self._emu.chair, name)


#: how a backend is built for the suite, by its emulator's transport (None: simulated)
RIGS = {None: _simulated, "pty": _pty, "can": _can}


def _rig(name, paper_model):
    spec = BACKENDS[name]
    build = RIGS.get(spec.transport)
    assert build is not None, f"no conformance rig for backend {spec.name} ({spec.transport})"
    r, emu = build(spec, paper_model)
    yield r
    close = getattr(r.backend, "close", None)
    if close is not None:
        close()
    if emu is not None:
        emu.stop()
        assert emu.error is None


@pytest.fixture(params=list(BACKENDS))
def rig(request, paper_model):
    yield from _rig(request.param, paper_model)


@pytest.fixture(params=[n for n, spec in BACKENDS.items() if spec.transport is not None])
def device_rig(request, paper_model):
    """A backend whose device can disappear (every one but the in-process simulations)."""
    yield from _rig(request.param, paper_model)


def _valid(ms):
    return [m for m in ms if m.valid]


def test_implements_the_backend_protocol(rig):
    assert isinstance(rig.backend, Backend)
    assert isinstance(rig.backend, BackendContext)


def test_activate_before_configure_is_refused(rig):
    with pytest.raises(HardwareError):
        rig.backend.activate()


def test_reads_are_valid_and_ordered_once_configured(rig):
    rig.backend.configure()
    rig.backend.activate()
    ms = rig.cycle(Command(0.0, 0.0, True), 15)
    valid = _valid(ms)
    assert len(valid) >= 12
    assert all(b.seq > a.seq and b.t >= a.t for a, b in zip(valid, valid[1:]))


def test_no_motion_before_activate(rig):
    rig.backend.configure()
    ms = rig.cycle(Command(1.0, 0.5, True), 25)
    _at_start(rig.probe)
    assert len({(m.ticks_right, m.ticks_left) for m in _valid(ms)}) <= 1


def _at_start(probe) -> None:
    """The chair has not moved from the origin (within 1 mm: a physics chair settles)."""
    x, y, th = probe.true_pose
    assert math.hypot(x, y) < 1e-3 and abs(th) < 1e-3, probe.true_pose


def _at_rest(probe) -> None:
    v, w = probe.true_velocity
    assert abs(v) < 1e-3 and abs(w) < 1e-3, probe.true_velocity


def test_enable_false_means_no_motion(rig):
    rig.backend.configure()
    rig.backend.activate()
    ms = rig.cycle(Command(1.5, 1.5, False), 25)
    _at_start(rig.probe)
    assert len({(m.ticks_right, m.ticks_left) for m in _valid(ms)}) <= 1


def test_encoder_counts_are_consistent_with_motion(rig):
    """Odometry on the backend's frames (true geometry) follows the true pose: forward and turn."""
    geometry = rig.probe.geometry
    rig.backend.configure()
    rig.backend.activate()
    state = odometry_init()
    first = None
    for cmd, n in ((Command(1.0, 0.0, True), 40), (Command(0.0, 1.0, True), 30)):
        for m in _valid(rig.cycle(cmd, n)):
            if first is None:
                first = m
            state, _, _ = odometry_step(geometry, state, m.ticks_right, m.ticks_left, TS)
        if cmd.u2 == 0.0:
            x_true = rig.probe.true_pose[0]
            assert x_true > 0.2
            assert state.x == pytest.approx(x_true, rel=0.05, abs=0.02)
    x, y, th = rig.probe.true_pose
    assert th > 0.2  # u2 > 0 turns left: the right wheel ran further
    assert m.ticks_right - first.ticks_right > m.ticks_left - first.ticks_left
    # the frame read last lags the truth by at most a period or two of motion
    assert math.hypot(state.x - x, state.y - y) < 0.06
    assert state.theta == pytest.approx(th, abs=0.08)


@pytest.mark.parametrize("raise_inside", [False, True])
def test_context_exit_deactivates_brakes_on(rig, raise_inside):
    class Boom(Exception):
        pass

    try:
        with rig.backend:
            rig.cycle(Command(1.0, 0.0, True), 25)
            assert rig.probe.true_velocity[0] > 0.3
            if raise_inside:
                raise Boom
    except Boom:
        pass
    rig.settle(1.2)  # from ~1 m/s at the brake deceleration
    assert rig.probe.braking
    _at_rest(rig.probe)


def test_deactivate_is_idempotent_and_stops(rig):
    rig.backend.configure()
    rig.backend.activate()
    rig.cycle(Command(1.0, 0.0, True), 20)
    rig.backend.deactivate()
    rig.backend.deactivate()
    rig.cycle(Command(1.0, 0.0, True), 5)  # writes while INACTIVE move nothing
    rig.settle(1.2)
    _at_rest(rig.probe)


def test_reads_invalid_after_the_device_is_gone(device_rig):
    rig = device_rig
    assert rig.lose is not None
    rig.backend.configure()
    rig.backend.activate()
    rig.cycle(Command(0.5, 0.0, True), 10)
    rig.lose()
    ms = rig.cycle(Command(0.5, 0.0, True), 10)
    assert not any(m.valid for m in ms[1:])
    with pytest.raises(HardwareError):
        rig.backend.activate()
