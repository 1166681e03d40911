"""Shared control: who drives (the user, the path, or the user watched by the monitor), once per
period, between the tracker and the supervisor (S14, S15).

Modes (``--mode``, :class:`DriveMode`):

* ``manual``: the joystick through the chair's limits: full deflection is v_max forward and
  w_max to the left (x, y of :class:`chairpilot.runtime.userinput.UserInput`); the supervisor's S4 limits
  shape it as every command. No collision monitor: the chair with no range sensor, or driving
  up to a table or a bed, closer than the monitor's stop zone allows.
* ``assist``: the joystick as in ``manual``, through the collision monitor
  (:mod:`chairpilot.runtime.collision`): the command is only ever scaled down along its own arc, never
  increased.
* ``auto`` (the default): path following (the tracker's command), through the collision
  monitor when there is a scan. A joystick deflection beyond the deadzone **pauses** the path
  with a controlled stop (the supervisor's ``"stop"``; the path's time stands still); once the
  chair stopped and the joystick has been neutral for ``resume_s`` (1 s) in all, the path
  resumes through the supervisor's re-arm (whose ``rearm_s`` of neutral input is the last part
  of that second). The path's time runs at the monitor's scale, so a slowed chair is not left
  behind by its reference.

In every mode an input device that disappears stops the chair (a controlled stop that does not
resume, its cause named), and the supervisor's "neutral input" of the re-arm (S6) is the
device's: a deflected joystick never arms the chair.

In ``auto`` a chair the monitor has held at a standstill for ``blocked_s`` is stopped for good:
the obstacle blocks the path.

Pure: :func:`shared_step` takes the state and returns the next one.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import StrEnum
from typing import Any, NamedTuple

from .collision import (Action, MonitorConfig, MonitorOutput, MonitorState, Scan,
                        monitor_config, monitor_init, monitor_observe, monitor_step)
from .errors import ChairpilotError
from .model import Limits
from .supervisor import RUNNING, STOPPED, Mode, Request
from .userinput import UserInput

__all__ = ["DriveMode", "SharedConfig", "SharedState", "SharedStep", "shared_config",
           "shared_init", "shared_step", "DRIVE_MODES"]


class DriveMode(StrEnum):
    """``--mode``: who drives."""

    MANUAL = "manual"
    ASSIST = "assist"
    AUTO = "auto"


DRIVE_MODES = tuple(m.value for m in DriveMode)
_NO_MONITOR = MonitorOutput(Action.NONE, 1.0, math.inf, math.inf)
_PAUSED = "paused: the user's joystick was deflected"
_NOT_NEUTRAL = "not armed: the user's joystick is not neutral (S6)"
_BLOCKED = "an obstacle blocks the path: the collision monitor held the chair for {:g} s"


@dataclass(frozen=True, kw_only=True)
class SharedConfig:
    """mode; the monitor (None: none); full deflection v_max [m/s], w_max [rad/s]; a_max
    [m/s^2] the fastest the path's speed may rise (after a pause); resume_s [s]
    of neutral that resumes a paused path; the supervisor's rearm_s [s]; blocked_s [s]."""

    mode: DriveMode = DriveMode.AUTO
    monitor: MonitorConfig | None = None
    v_max: float = 1.2
    w_max: float = 1.5
    a_max: float = 0.8
    resume_s: float = 1.0
    rearm_s: float = 0.5
    blocked_s: float = 8.0


class SharedState(NamedTuple):
    """monitor: its scan; paused: the path is paused by the user; neutral_since: start of the
    current neutral input [s]; scale: the monitor's last factor; rate: how fast the path's time
    runs in the next period (the monitor's factor; during a pause, the chair's own progress
    along the path: its stop carries the reference with it, so it resumes where it stands);
    t: the time of the last period [s]; held_since: since when the
    monitor holds the chair at a standstill [s]; reason: why shared control stopped the chair
    ("" none); ended: the stop is for good (device gone, path blocked)."""

    monitor: MonitorState = monitor_init()
    paused: bool = False
    neutral_since: float | None = None
    scale: float = 1.0
    rate: float = 1.0
    t: float | None = None
    held_since: float | None = None
    reason: str = ""
    ended: bool = False


class SharedStep(NamedTuple):
    """What the loop uses of one :func:`shared_step`: the command (v, w) for the supervisor,
    the request (None: the sequencer's), the user's command (v_user, w_user) before the
    monitor, the monitor's output, and whether the tracking error counts (S10; not when the
    user drives)."""

    v: float
    w: float
    request: str | None
    v_user: float
    w_user: float
    monitor: MonitorOutput
    tracking: bool


def shared_config(limits: Limits, *, mode: str = "auto", monitor: bool = False,
                  rearm_s: float = 0.5, **monitor_overrides: Any) -> SharedConfig:
    """Shared control for a chair: full deflection = its v_max, w_max; the collision monitor
    (with the chair's deceleration) when ``monitor`` (a range scan is there)."""
    if mode not in DRIVE_MODES:
        raise ChairpilotError(f"--mode {mode!r} is unknown (expected one of "
                              f"{', '.join(DRIVE_MODES)})")
    return SharedConfig(mode=DriveMode(mode),
                        monitor=monitor_config(limits, **monitor_overrides) if monitor else None,
                        v_max=float(limits.v_max), w_max=float(limits.w_max),
                        a_max=float(limits.a_max),
                        rearm_s=float(rearm_s))


def shared_init() -> SharedState:
    """Nothing seen, nothing paused."""
    return SharedState()


def shared_step(c: SharedConfig, st: SharedState, *, t: float, user: UserInput,
                scan: Scan | None, pose: tuple[float, float, float], v_t: float, w_t: float,
                sup_mode: Mode | None, request: str | None, v_meas: float = 0.0,
                v_ref: float = 0.0, v_now: float = 0.0, w_now: float = 0.0,
                a_now: float = 0.0, alpha_now: float = 0.0
                ) -> tuple[SharedStep, SharedState]:
    """One period: the command for the supervisor from the tracker's (v_t, w_t) or the user's.

    ``sup_mode``: the supervisor's mode after the previous period (None outside ACTIVE);
    ``request``: what the sequencer asks this period (kept unless shared control stops or
    resumes the chair); ``v_meas`` the measured speed, ``v_ref`` the reference's [m/s];
    ``v_now`` [m/s], ``w_now`` [rad/s] the current (limited) command the chair brakes from,
    ``a_now`` [m/s^2], ``alpha_now`` [rad/s^2] its rates (the limiter's state: the monitor
    judges the limiter's way from there).
    """
    neutral_since = (st.neutral_since if st.neutral_since is not None else t) \
        if user.neutral else None
    st = st._replace(neutral_since=neutral_since)
    if c.mode == DriveMode.AUTO:
        v_u, w_u, tracking = v_t, w_t, True
    else:
        v_u, w_u, tracking = user.x * c.v_max, user.y * c.w_max, False
    if not user.present and not st.ended:
        st = st._replace(reason=user.gone, ended=True, paused=False)
    if request == Request.ARM and not st.ended and not st.paused:  # why the re-arm waits
        if not user.neutral:
            st = st._replace(reason=_NOT_NEUTRAL)
        elif st.reason == _NOT_NEUTRAL:
            st = st._replace(reason="")
    elif st.reason == _NOT_NEUTRAL:
        st = st._replace(reason="")
    st, request = _pause(c, st, user, t, sup_mode, request)
    out = _NO_MONITOR
    v, w = v_u, w_u
    if (c.monitor is not None and c.mode != DriveMode.MANUAL
            and math.isfinite(v_u) and math.isfinite(w_u)):  # (S3 judges a non-finite one)
        mon = monitor_observe(c.monitor, st.monitor, scan, pose)
        v, w, out = monitor_step(c.monitor, mon, pose, v_u, w_u, t=t, v_now=v_now,
                                 w_now=w_now, a_now=a_now, alpha_now=alpha_now)
        held = out.scale == 0.0 and (v_u != 0.0 or w_u != 0.0) and sup_mode == RUNNING
        since = (st.held_since if st.held_since is not None else t) if held else None
        st = st._replace(monitor=mon, scale=out.scale, held_since=since)
        if (c.mode == DriveMode.AUTO and since is not None and t - since >= c.blocked_s
                and not st.ended):
            st = st._replace(reason=_BLOCKED.format(c.blocked_s), ended=True)
    if st.ended and request in (None, Request.ARM):
        request = Request.STOP
    if st.paused:
        rate = min(max(v_meas / v_ref, 0.0), 1.0) if v_ref > 1e-3 and math.isfinite(v_meas) \
            else 0.0
    else:  # the path speeds up no faster than the chair can (after a pause, a monitor stop)
        dt = t - st.t if st.t is not None else 0.0
        rate = min(st.scale, st.rate + c.a_max * dt / v_ref if v_ref > 1e-3 else 1.0)
    st = st._replace(rate=rate, t=t)
    return SharedStep(v, w, request, v_u, w_u, out, tracking), st


def _pause(c: SharedConfig, st: SharedState, user: UserInput, t: float, sup_mode: Mode | None,
           request: str | None) -> tuple[SharedState, str | None]:
    """``auto``: a deflection pauses the path, neutral for resume_s resumes it."""
    if c.mode != DriveMode.AUTO or st.ended or request not in (None, Request.ARM):
        return st, request
    if not st.paused:
        if not user.neutral and sup_mode == RUNNING and request is None:
            return st._replace(paused=True, reason=_PAUSED), Request.STOP
        return st, request
    if sup_mode == RUNNING and user.neutral:  # the re-arm completed: the path goes on
        return st._replace(paused=False, reason=""), request
    if sup_mode != STOPPED:
        return st, Request.STOP
    since = st.neutral_since
    ready = since is not None and t - since >= max(c.resume_s - c.rearm_s, 0.0) - 1e-9
    return st, (Request.ARM if ready else None)
