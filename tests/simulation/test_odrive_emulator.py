"""simulation/emulators/odrive.py: the emulated axes' velocity loops hold zero set-points (a moving
chair brakes to rest at the current-limited deceleration instead of coasting), lock-stepped
through the real client (S18: a stop within v0/a_dec + 0.5 s)."""

from __future__ import annotations

import uuid
import warnings

import numpy as np
import pytest

can = pytest.importorskip("can")

from chairpilot.hw_io.base import Command  # noqa: E402
from chairpilot.hw_io.errors import HardwareError  # noqa: E402
from chairpilot.hw_io.odrive import OdriveChair, OdriveNotice, OdriveSettings  # noqa: E402
from chairpilot.simulation.emulators.odrive import OdriveEmulator  # noqa: E402


def _stop_from(paper_model, v_target: float, **emu_kw):
    """Drive straight at about ``v_target`` [m/s] for 4 s, then send zero set-points for 4 s
    (lock-step: one chair period per pair of set-points). Returns (truth, t of the zeros)."""
    m = paper_model
    ts = m.ts
    ch = "odrive-" + uuid.uuid4().hex
    sec = {"interface": "virtual", "channel": ch, "right_node": 0, "left_node": 1,
           "right_direction": 1, "left_direction": -1, "firmware": "0.6", "vel_per_u": 1.0,
           "watchdog_timeout": 0.1}
    u = v_target / float(m.plant.g11.dcgain())
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", OdriveNotice)
        with OdriveEmulator(ch, ts=ts, plant=m.plant, geometry=m.geometry, limits=m.limits,
                            firmware="0.6", lockstep=True, **emu_kw) as emu:
            chair = OdriveChair(OdriveSettings.from_section(sec, source="chair.toml"), ts=ts,
                                ticks_per_rev=m.geometry.ticks_per_rev,
                                counter_bits=m.geometry.counter_bits, read_timeout_s=ts)
            try:
                chair.configure()
                chair.activate()
                t = 0.0
                t_zero = None
                for k in range(int(8.0 / ts)):
                    cmd = Command(u, 0.0, True) if k * ts < 4.0 else Command(0.0, 0.0, True)
                    if t_zero is None and k * ts >= 4.0:
                        t_zero = emu._t
                    chair.read(t, ts)
                    chair.write(t, ts, cmd)
                    t += ts
                chair.read(t, ts)
            finally:
                chair.close()
            assert emu.error is None
            return np.array(emu.truth), t_zero


def test_zero_set_points_brake_the_chair_to_rest_within_the_stop_budget(paper_model):
    """Before, the emulated pair coasted on zero set-points through the drive model's slow
    lag: from 1.0 m/s it stood still 3.9 s later (budget v0/a_dec + 0.5 s = 1.75 s); the
    velocity loops now brake at the current-limited deceleration (measured 0.8 s)."""
    q, t_zero = _stop_from(paper_model, 1.0)
    k0 = int(np.searchsorted(q[:, 0], t_zero))
    v = q[:, 4]
    v0 = float(v[k0])
    assert v0 > 0.9
    moving = np.nonzero(np.abs(v[k0:]) >= 0.01)[0]
    still = float(q[k0 + moving[-1] + 1, 0] - t_zero)
    a_dec = paper_model.limits.a_max
    assert still <= v0 / a_dec + 0.5, still
    assert np.min(v[k0:]) >= 0.0  # braking towards the set-point: never past it
    assert np.all(np.abs(v[k0 + moving[-1] + 2:]) < 1e-9)  # then held at rest


def test_the_current_limited_deceleration_is_the_emulators(paper_model):
    """A weaker current limit brakes more gently: the deceleration is the configured one."""
    q, t_zero = _stop_from(paper_model, 1.0, torque_decel=0.5)
    k0 = int(np.searchsorted(q[:, 0], t_zero))
    v = q[k0:, 4]
    k1 = int(np.argmax(v < 0.2))
    decel = (v[0] - v[k1]) / (q[k0 + k1, 0] - q[k0, 0])
    assert decel == pytest.approx(0.5, rel=0.1)
    with pytest.raises(HardwareError, match="torque_decel"):
        OdriveEmulator("x", ts=paper_model.ts, plant=paper_model.plant,
                       geometry=paper_model.geometry, limits=paper_model.limits,
                       torque_decel=0.0)
