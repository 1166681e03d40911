"""The safety supervisor: lifecycle, controlled stops, boundary checks, deadlines, motion
plausibility (SAFETY S1-S6, S10, S13, S17, S18).

Two pure functions run every period, around the drive loops:

* :func:`supervisor_step` (before the drive loops) decides the lifecycle state, the mode, the
  **limited** targets for the drive loops (S4: :mod:`chairpilot.runtime.limits` acts here), how the drive
  loops run (:class:`Drive`: not at all, closed-loop, or open-loop on a stop ramp) and whether
  their states are reset.
* :func:`supervisor_gate` (after the drive loops) checks the chair inputs the controller
  produced (S3) and returns the command to write: zero and ``enable=False`` unless moving in
  ACTIVE.

State machine
-------------
Lifecycle (:class:`Lifecycle`, S1: motion only in ACTIVE)::

    UNCONFIGURED --configure--> INACTIVE --activate--> ACTIVE (mode ARMING)
    ACTIVE --deactivate--> INACTIVE           (after a controlled stop when moving)
    ACTIVE --S2 latch--> FAULT --reset, with a valid frame--> INACTIVE

Modes inside ACTIVE (:class:`Mode`)::

    ARMING  --"arm" held with neutral input for rearm_s (S6)--> RUNNING
    RUNNING --"stop" / "finish" / "deactivate" / S2 stale / S3 bad value (one held period)
            / S10 implausible motion--> STOPPING
    STOPPING --ramp at zero and (at rest, open-loop, or stop_settle_s over)--> STOPPED
                                                       (INACTIVE when "deactivate" is pending)
    STOPPING after S10 --ramp at zero, or motion_latch_periods T after the trip--> FAULT
    STOPPED --"arm" held with neutral input for rearm_s (S6)--> RUNNING
    ARMING, STOPPED --"deactivate"--> INACTIVE

* ARMING / STOPPED: zero output, brakes on. Leaving STOPPED needs a new re-arm: no restart into
  motion after any stop or fault (S6).
* RUNNING: tracking; the first command of a run is zero (S1).
* STOPPING: the controlled stop (below).

Entering ACTIVE, entering RUNNING, completing a stop and leaving ACTIVE reset the drive loops'
integrators, NN increments and filter states (``Decision.reset_drive``, S1; the loop calls
:func:`chairpilot.runtime.drive.drive_reset`). A closed-loop stop keeps them (the stop is bumpless).

One period of :func:`supervisor_step`, in order (each step is one function):

============================  ========================================================  =====
function                      what it does                                              SAFETY
============================  ========================================================  =====
:func:`_check_inputs`         measured velocities: missing, non-finite, or from         S2, S3
                              untrusted encoders; staleness; targets and reference
                              implausible -> the last good value is held
:func:`_lifecycle`            the explicit requests configure / activate / reset /      S1
                              deactivate
:func:`_deadline_monitor`     cycles longer than ``overrun_factor`` T counted; more     S5
                              than ``overrun_max`` in ``overrun_window_s`` -> fallback
:func:`_latch`                ``stale_latch_periods`` T without data -> FAULT           S2
:func:`_idle`                 UNCONFIGURED, INACTIVE, FAULT: no motion                  S1
:func:`_await_rearm`          ARMING, STOPPED: the re-arm timer                         S6, S1
:func:`_running`              RUNNING: why to stop, the S3 hold, the S4 limits          S2-S4
:func:`_implausible_accel`    a trusted frame whose rim speeds changed beyond what the  S17
                              chair can do is a bad frame (S3's rules follow)
:func:`_check_motion`         RUNNING: the measured motion follows the command          S10,
                              (:func:`_outside`, :func:`_wrong_way`,                    S17
                              :func:`_overspeed`, :func:`_tracking_growth`) and the
                              drive model's prediction (:func:`_stalled`,
                              :func:`_turn_against`)
:func:`_open_running`         RUNNING in the open-loop mode (``open_loop``: the chair   S10,
                              inputs are the command): the S10/S17 checks against the  S17,
                              drive model's prediction, every stop the S18 one          S18
:func:`_open_loop_bound`      the open-loop mode: a measured speed beyond its limit,    S10
                              the geofence (distance + the stop's way vs ``radius_m``)
:func:`_path_target`          the tracker's target never against the path's direction   S13,
                              of travel (clamped to zero; held -> a fault)              S17
:func:`_stopping`             STOPPING: one period of the stop ramp; an S10 stop        S2, S3,
                              ends in FAULT                                             S10
:func:`supervisor_gate`       the chair inputs: held when bad, clamped to u_max         S3, S4
:func:`_govern`               the governor on the measured and predicted speed; no      S17,
                              push against the direction of travel near rest            S13
:func:`_stop_inputs`          the open-loop stop as a feed-forward through the drive    S18
                              model; :func:`_rolling`: brakes only at standstill
:func:`_predict`              the drive model fed with the inputs written               S17
============================  ========================================================  =====

The drive model (S17, S18; :func:`drive_model_of`, from the design's plant): the steady-state
gain G(0) of the 2x2 drive model and the two largest time constants of each diagonal entry,
two first-order lags per channel fed with the chair inputs actually written and pulled slowly
(``observer_s``) towards the measured velocities. It predicts what the chair does whatever the
measurements say: a wheel that measures far less than predicted while commanded (frozen
counts, a stuck wheel; within ``stall_s``, sooner at speed) or turns against it, a turn rate
against the predicted one (swapped counters) trip; the governor keeps the steady-state speed
of the inputs within ``v_max + governor_gain (v_max - |v|)`` (its cut alone is no fault: a
healthy loop accelerates at its limit towards v_max), and an output that drives the chair away
from its commanded speed for ``runaway_s`` (:func:`_runaway`) is a bad output; the open-loop
stop writes the inputs that make the model follow a ramp at ``open_loop_decel`` a_dec (lead
r + tau r', fading out near rest; after an output that ran away, the model's states are also
pulled onto the ramp within ``open_loop_track_s``: that chair is still accelerating, and while
the model and a trusted measurement both say it rolls forward it may brake with the full input
range, not only down to the input that holds the starting speed reversed: a sluggish drive
cannot follow the ramp otherwise), and its
brakes -- as the S2 and S10 latches -- wait for the predicted standstill (``brake_speed``).
Without a drive model (a configuration without ``drive_gain``) those checks are off and the
open-loop stop scales the last inputs.

Controlled stop. The targets (v0, w0) at the start of the stop (the commanded ones, so the target
stays continuous within the S4 deceleration limit; or the measured ones when they are smaller,
of the same sign, by more than one period of deceleration ``a_dec T`` -- a chair that really lags
its target is never asked to speed up, while the encoder's quantisation noise does not turn
into a step of the target) are scaled by a factor s that falls from 1 to 0: at the rate giving
|dv/dt| = a_dec (or |dw/dt| = alpha_dec, whichever takes longer; curvature is kept), never
increasing, and in the last part with a rate that falls linearly to zero (constant jerk within
jerk_max: a jerk-limited arrival at standstill). The deceleration *onset* is immediate: a stop
must never first speed up (ramping a positive acceleration down at the jerk limit would) and
must meet S2's time budget. With valid measurements and a healthy controller the stop is
**closed-loop** (the drive loops track the ramp); when the measurements are stale or implausible
or the controller output is bad, it is **open-loop**: the chair inputs are the last good ones
scaled by s (:class:`StopRamp`).

Faults and their reactions:

* S2 stale: no valid frame for more than ``stale_stop_periods`` T -> open-loop stop; for
  ``stale_latch_periods`` T -> FAULT (latched, drive inhibited) until ``"reset"``.
* S3 bad values (NaN, +-Inf, encoder increments beyond the physical maximum, implausible
  references, non-finite targets or chair inputs): the last good value is held for this period
  (flag ``HOLD``), and the controlled stop starts the next period (:class:`PendingStop`).
  An implausible encoder frame in ACTIVE also makes the encoders **untrusted** until
  ``"reset"`` (or the next activation): later frames, even plausible-looking ones, are not
  used (flag ``BAD_FRAME``), so the stop runs open-loop and, with no trusted data, the S2
  latch engages at ``stale_latch_periods`` T after the last trusted frame (drive inhibited,
  brakes on). A counter that jumped once may be offset or may jump again; and an allowance
  that grows with the time since the last good frame would otherwise let a persistent jump
  pass as "plausible" after a few periods (the loop re-references the odometry at a jump, so
  the pose is not corrupted either). The frame that comes with a reset or an activation is
  judged alone.
* S5 overrun: a cycle longer than ``overrun_factor`` T is counted; more than ``overrun_max`` in
  ``overrun_window_s`` -> fallback mode (speed limits x ``fallback_scale``, learning frozen) until
  the next activation. The supervisor advances every ramp by one period per cycle, never by the
  elapsed time, so a late cycle never produces a jump ("no burst").
* S10 implausible motion (checked every RUNNING period after the first command, on trusted
  frames; :class:`Plausibility`). Each wheel's commanded rim speed c = v_c +- (b/2) w_c and its
  rate c' (the limited targets the drive loops tracked last period and their rates, from the
  S4 limiter) give the band the measured rim speed m (from the measured v, w) must lie in:
  between c and c - tau c' (the command followed at once, or with a first-order lag of
  tau = ``motion_lag_s``: the chair's usual response), widened by ``wheel_band +
  wheel_band_rel * (|c| + tau |c'|)`` (with the faster wheel's |c|, |c'|: one band for both,
  :func:`_half_band`). Outside that band for ``wheel_periods`` consecutive
  periods: a stuck or slipping wheel; outside it and against both c and c - tau c', all three
  beyond ``reverse_speed``, for ``reverse_periods``: a wheel turning the wrong way. |v| or |w|
  beyond ``overspeed_factor`` times its limit for ``overspeed_periods``: overspeed. A tracking
  error (the loop's cross-track and heading error to the reference) beyond ``cross_track_max``
  or ``heading_error_max`` that has not shrunk (normalised by the bounds) after
  ``track_window_s``: a tracking error that keeps growing. Any of them -> an open-loop stop
  (the measured motion does not follow the command, so feedback on it is not trusted) from the
  chair inputs of the last period in which the wheel and speed checks were clear (the
  controller's reaction to the implausible measurements never reaches the stop ramp), flag
  ``IMPLAUSIBLE_MOTION``, the reason naming the check, and a **latched** FAULT when the ramp
  reaches zero or ``motion_latch_periods`` T after the trip, whichever comes first (drive
  inhibited, brakes on, until ``"reset"``). Switching controllers is not enough: S7 keeps
  covering what it covers, S10 stops the chair. The defaults were chosen on the simulated
  family (every corner direction and random members, NN and PID, square, door, stop-and-turn
  square and waypoint paths): none of the checks trips there, with a factor of more than two to
  spare on the wheel band; a stuck wheel is detected above a rim speed of about
  ``wheel_band / (1 - wheel_band_rel)`` (0.2 m/s), a slower one by the tracking check. In the
  usual period every check is clear and the monitor stays the same object (no allocation).
* S7 (the drive's own NN-to-PID fallback) is only reported (flag ``DRIVE_FALLBACK``).

Typed data: the lifecycle state, the mode, the drive mode and the requests are
:class:`~enum.StrEnum` s (their members compare equal to, and print as, the strings that logs,
metrics and callers use: ``"fault"``, ``"stopped"``, ``"arm"``); the state and the decision are
keyword-only named tuples (:func:`chairpilot.runtime.records.keyword_only`) with nested records for the
stop ramp, the re-arm, a scheduled stop and the deadline monitor, built by name and updated
with ``_replace``, never filled positionally; the configuration is a keyword-only frozen
dataclass. An activation starts a fresh run: the previous run's reason and any stop it had
scheduled are forgotten.

Example
-------
>>> from chairpilot.runtime.model import load_model
>>> m = load_model()
>>> cfg = supervisor_config(m.limits, m.geometry, m.ts)
>>> st = supervisor_init(cfg)
>>> d, st = supervisor_step(cfg, st, SupervisorInputs(t=0.0, request="configure"))
>>> d.state == "inactive", d.state is Lifecycle.INACTIVE
(True, True)
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from enum import StrEnum
from typing import Any, NamedTuple

from .limits import (LimiterState, MotionLimits, limit_chair_inputs, limit_velocity, limiter_init,
                     limiter_track, motion_limits)
from .model import Geometry, Limits
from .records import keyword_only

__all__ = [
    "Lifecycle", "Mode", "Drive", "Request",
    "UNCONFIGURED", "INACTIVE", "ACTIVE", "FAULT", "STATES",
    "ARMING", "RUNNING", "STOPPING", "STOPPED", "MODES",
    "REQUESTS",
    "FRAME_OK", "FRAME_MISSING", "FRAME_BAD",
    "FLAG_STALE", "FLAG_BAD_FRAME", "FLAG_BAD_REFERENCE", "FLAG_BAD_TARGET", "FLAG_BAD_OUTPUT",
    "FLAG_HOLD", "FLAG_OVERRUN", "FLAG_FALLBACK", "FLAG_LATCHED", "FLAG_DRIVE_FALLBACK",
    "FLAG_FIRST_ZERO", "FLAG_OPEN_LOOP", "FLAG_IMPLAUSIBLE_MOTION", "flag_names",
    "SupervisorConfig", "SupervisorState", "SupervisorInputs", "Decision",
    "StopRamp", "Arming", "PendingStop", "Deadline", "Plausibility",
    "supervisor_config", "supervisor_init", "supervisor_step", "supervisor_gate", "check_frame",
    "reference_plausible",
]


class Lifecycle(StrEnum):
    """Lifecycle state (S1). The values are what logs and metrics show."""

    UNCONFIGURED = "unconfigured"
    INACTIVE = "inactive"
    ACTIVE = "active"
    FAULT = "fault"


class Mode(StrEnum):
    """Mode inside ACTIVE (None outside). The values are what logs and metrics show."""

    ARMING = "arming"
    RUNNING = "running"
    STOPPING = "stopping"
    STOPPED = "stopped"


class Drive(StrEnum):
    """How the drive loops run this period."""

    OFF = "off"  # no drive step, zero output
    CLOSED = "closed"  # the drive loops track (v_target, w_target)
    OPEN = "open"  # the gate writes the last good chair inputs scaled by the stop ramp


class Request(StrEnum):
    """Explicit lifecycle requests (plain strings with these values are accepted too)."""

    CONFIGURE = "configure"
    ACTIVATE = "activate"
    ARM = "arm"
    STOP = "stop"
    DEACTIVATE = "deactivate"
    RESET = "reset"
    FINISH = "finish"  # the end of the path: a stop like "stop", recorded as the path's end


UNCONFIGURED, INACTIVE, ACTIVE, FAULT = Lifecycle
STATES = tuple(Lifecycle)
ARMING, RUNNING, STOPPING, STOPPED = Mode
MODES = tuple(Mode)
REQUESTS = (None, *Request)
# module-level names of the members (a global is faster than an Enum attribute in the hot path)
_OFF, _CLOSED, _OPEN = Drive
_CONFIGURE, _ACTIVATE, _ARM, _STOP, _DEACTIVATE, _RESET, _FINISH = Request

FRAME_OK, FRAME_MISSING, FRAME_BAD = 0, 1, 2

FLAG_STALE = 1 << 0  # no valid frame for more than stale_stop_periods T
FLAG_BAD_FRAME = 1 << 1  # S3: encoder frame non-finite or implausible
FLAG_BAD_REFERENCE = 1 << 2  # S3: reference non-finite or implausible
FLAG_BAD_TARGET = 1 << 3  # S3: tracker output non-finite or implausible
FLAG_BAD_OUTPUT = 1 << 4  # S3: chair inputs from the controller non-finite or implausible
FLAG_HOLD = 1 << 5  # the last good value was held this period
FLAG_OVERRUN = 1 << 6  # this cycle was an overrun
FLAG_FALLBACK = 1 << 7  # S5 reduced-speed fallback active
FLAG_LATCHED = 1 << 8  # a latched fault (FAULT state)
FLAG_DRIVE_FALLBACK = 1 << 9  # S7: the drive switched to its PID fallback (reported)
FLAG_FIRST_ZERO = 1 << 10  # first command of a run, forced to zero
FLAG_OPEN_LOOP = 1 << 11  # open-loop stop ramp on the chair inputs
FLAG_IMPLAUSIBLE_MOTION = 1 << 12  # S10: the measured motion does not follow the command
_FLAG_NAMES = ("stale", "bad_frame", "bad_reference", "bad_target", "bad_output", "hold",
               "overrun", "fallback", "latched", "drive_fallback", "first_zero", "open_loop",
               "implausible_motion")

# the reasons a stop or fault is recorded under (SupervisorState.reason, the run's "reasons")
_STOP_REQUESTED = "stop requested"  # only a requested stop (a signal, the user)
_END_OF_PATH = "end of the path reached"
_STALE = "stale encoder data"
_NO_DATA = "no encoder data"
_BAD_FRAME = "implausible encoder frame"
_BAD_REFERENCE = "implausible reference"
_BAD_TARGET = "non-finite or implausible target"
_BAD_OUTPUT = "bad controller output"
# S10, each naming its check (the wheel ones per wheel: (right, left))
_WHEEL_STUCK = ("implausible motion: right wheel stuck or slipping",
                "implausible motion: left wheel stuck or slipping")
_WHEEL_REVERSED = ("implausible motion: right wheel turning the wrong way",
                   "implausible motion: left wheel turning the wrong way")
_OVERSPEED = "implausible motion: measured speed above its limit"
_TRACKING = "implausible motion: tracking error growing beyond its bound"
_STALLED = ("implausible motion: commanded motion, measured none or far less (frozen encoders "
            "or both wheels stuck)")
_TURN_AGAINST = ("implausible motion: measured turn against the commanded one (swapped or "
                 "reversed encoders)")
_AGAINST = "the tracker's target runs against the path's direction of travel"
_ACCEL = ("implausible motion: right wheel speed jumped beyond what the chair can do (a stuck "
          "wheel or an encoder fault)",
          "implausible motion: left wheel speed jumped beyond what the chair can do (a stuck "
          "wheel or an encoder fault)",
          "implausible motion: both wheel speeds jumped beyond what the chair can do (frozen "
          "encoders or an encoder fault)")
_RUNAWAY = ("bad controller output: it drives the chair away from its commanded speed (an "
            "output pinned or running away)")


def flag_names(flags: int) -> tuple[str, ...]:
    """The names of the bits set in ``flags``."""
    return tuple(n for i, n in enumerate(_FLAG_NAMES) if flags >> i & 1)


# --------------------------------------------------------------------------- configuration

@dataclass(frozen=True, kw_only=True)
class SupervisorConfig:
    """Parameters of the supervisor (build with :func:`supervisor_config`).

    Attributes
    ----------
    ts : period T [s]
    limits : MotionLimits (S4)
    a_dec [m/s^2], alpha_dec [rad/s^2] : deceleration of a controlled stop
    stale_stop_periods, stale_latch_periods : S2 thresholds [periods]
    overrun_factor, overrun_max, overrun_window_s : S5 (overrun_window_s [s])
    fallback_scale : speed-limit factor in the S5 fallback
    rearm_s : neutral-input time needed to re-arm [s] (S6)
    neutral_v [m/s], neutral_w [rad/s] : "at rest" thresholds for arming and the end of a stop
    stop_settle_s : after the closed-loop ramp ends, how long to wait for the measured speed to
        settle below the neutral thresholds before declaring the stop complete anyway [s]
    max_ticks_per_s : (right, left) largest plausible encoder rate [ticks/s] (S3)
    counter_bits : encoder counter width
    ref_v_max [m/s], ref_w_max [rad/s], ref_pos_max [m] : plausibility bounds of a reference
    output_factor : chair inputs beyond output_factor * u_max are implausible (the drive
        saturates at u_max); between u_max and that they are clamped
    target_factor : tracker targets beyond target_factor * (v_max, w_max) are implausible (a
        tracking error of many metres); below that the S4 limiter saturates them
    wheelbase : distance between the wheels [m] (rim speeds v +- (b/2) w, S10)
    motion_lag_s : time constant of the first-order lag the band of each wheel allows for the
        chair's response to its commanded rim speed [s] (S10)
    wheel_band [m/s], wheel_band_rel : allowance around the band between the commanded and the
        lagged rim speed (S10)
    wheel_periods : consecutive periods outside the band that make a stuck or slipping wheel
    reverse_speed [m/s], reverse_periods : a wheel turning against its command: all of the
        measured, commanded and lagged rim speeds beyond reverse_speed, for reverse_periods
    overspeed_factor, overspeed_periods : measured abs(v) or abs(w) beyond overspeed_factor
        times v_max or w_max for overspeed_periods consecutive periods (S10)
    cross_track_max [m], heading_error_max [rad], track_window_s [s] : bounds of the tracking
        error, and the window over which an error beyond them must shrink (S10)
    track_clear_s [s] : the tracking watch ends once the error stayed within its bounds this
        long (S17: an oscillating error cannot reset it)
    motion_latch_periods : the S10 stop ends in FAULT at the latest this many periods after
        the trip [periods] (S18: not before the predicted or measured standstill)
    accel_max [m/s^2], accel_band [m/s] : S17: a trusted frame whose rim speeds changed by
        more than ``accel_max`` times the time since the last trusted frame plus
        ``accel_band`` (quantisation) from that frame's is implausible (a bad frame)
    drive_gain : the drive model's steady-state gain G(0), (g11, g12, g21, g22) from (u1, u2)
        to (v, w) (None: no drive model; :func:`drive_model_of`)
    drive_lags : (tau1_v, tau2_v, tau1_w, tau2_w) [s]: the drive model's two first-order lags
        per channel (S17's predicted velocities, the feed-forward of the open-loop stop)
    stall_speed [m/s], stall_ratio, stall_s [s], stall_distance [m] : S17: a wheel whose
        predicted rim speed is beyond ``stall_speed`` while the measured one is below
        ``stall_ratio`` times it (or of the other sign) is stalled; stalled for ``stall_s``, or
        for three periods with a deficit beyond ``stall_distance``, trips
    turn_reverse [rad/s], turn_reverse_s [s] : S17: a measured turn rate against the predicted
        one (both beyond ``turn_reverse``, the measured one beyond half of it) for
        ``turn_reverse_s`` trips (swapped or reversed encoders)
    along_track_max [m] : bound of the along-track error in the S10 tracking check
    against_s [s] : S17: a tracker target against the path's direction of travel (the
        target is clamped to zero) for this long trips
    governor_gain : S17 governor: the steady-state speed G(0) u of the chair inputs is kept
        within ``v_max + governor_gain (v_max - |v|)`` (|v| the larger of the measured and
        the predicted speed)
    brake_speed [m/s] : S18: an open-loop stop or a latched fault engages the brakes only
        once the predicted or measured speed is below this (or ``latch_extra_s`` after the
        ramp's end)
    stop_rest_v [m/s], stop_rest_w [rad/s] : S13: a stop from slower than ``stop_rest_v``
        has no direction of travel for the governor; a closed-loop stop is complete turning
        slower than ``stop_rest_w`` (and slower than ``stop_brake_v``)
    latch_extra_s [s] : the longest an open-loop stop waits for the predicted standstill
        after its ramp's end
    open_loop_decel : the open-loop stop's ramp (with a drive model) decelerates at this
        factor times a_dec / alpha_dec: the chair's own lag makes its mean deceleration
        about a_dec (S18: within 30 %)
    open_loop_fade [m/s] : the open-loop stop's lead (the feed-forward's braking part) fades
        out over the last this much of the speed, so that the drive model's inner states are
        near zero when the brakes or a device's zero set-points take over (no roll-back on a
        drive that coasts)
    open_loop_track_s [s] : the open-loop stop of an output that ran away (its chair still
        accelerating) pulls the drive model's states onto its ramp with this time constant
        (0: the lead r + tau r' alone, as every other open-loop stop: on or behind its ramp
        the model's inner states reach zero with it, no roll-back on a drive that coasts)
    stop_feedforward : S13: a closed-loop stop (with a drive model) adds this times the
        change of the open-loop stop's feed-forward since the stop began to the drive loops'
        chair inputs (:func:`_stop_feedforward`: the loops follow the ramp instead of lagging
        it; 0: none). Below 1: the full lead leaves a two-lag chair a_dec tau1 tau2 ahead of
        the ramp (the lead's uncancelled second-order term), which the loops' integrators then
        brake on top (the nominal chair decelerated at 1.08 m/s^2 for a_dec 0.8; 0.99 at 0.8)
    loop_feedforward : the drive loops feed their target forward themselves (a design's
        static reference feed-forward; set by :func:`chairpilot.runtime.loop.make_loop_config`):
        the closed-loop stop then adds only the lead of its ramp
    stop_brake_v [m/s] : S13: a closed-loop stop is complete -- the drive off, the brakes
        on -- once the chair is measured slower than this (and turning slower than
        ``stop_rest_w``), at the ramp's end or before it: from there the brakes bring it to
        rest at once, where the drive loops, braking no harder than ``reverse_brake`` times
        the speed, would creep and a plant's own transient could roll it back
    stop_end_v [m/s] : S13, S18: ... and a closed-loop stop other than the end of the path is
        complete once its ramp has ended and the chair is measured slower than this at both
        rims (a standstill the brakes take over from, as ``brake_speed``): the backend's hold
        (zero speed, then the brakes) stops a chair its loops would let creep -- a chair the
        design does not know (a voltage drive on a 10 degree downhill crept at 0.05 m/s for
        1.4 s after the ramp's end). The end of the path's stop waits for ``stop_brake_v``:
        its loops bring the chair to the goal
    observer_s [s] : time constant with which the drive model's prediction is pulled towards
        the measured velocities while the loops run closed (its error stays bounded)
    runaway_speed [m/s], runaway_push, runaway_speed_push [m/s], runaway_s [s] : S17: the measured speed beyond the commanded one by
        more than ``runaway_speed`` while the controller's inputs (their steady-state speed
        G(0) u) push it further away, beyond the measured and the predicted speed by more
        than ``runaway_push`` times that speed plus ``runaway_speed + runaway_speed_push``
        (the drive model's gain is uncertain), for ``runaway_s``: a bad output (pinned at
        the limit or running away) -- an open-loop stop
    reverse_brake, reverse_speed_slow [m/s] : S13: commanded to rest and slower than
        ``reverse_speed_slow``, the steady-state speed of the chair inputs is never below
        ``-reverse_brake`` times the measured speed in the direction of travel (well damped
        on the drive model: no reversal)
    slope_gain, slope_band [m/s] : S13: ... unless the chair rolls faster in the direction of
        travel than the drive model predicts (a slope the model does not know keeps it
        rolling) by more than ``slope_band``: then braking up to ``slope_gain`` times that
        excess more is allowed (braking against the slope, not reversing: only in a stop,
        while the chair still moves in the direction of travel by more than ``slope_band``)
    reverse_speed_path [m/s] : S13 while RUNNING (the path's direction of travel: its end, a
        stop-and-turn corner): the ``reverse_brake`` bound applies from this speed on, without
        the slope allowance -- a chair of the family slower than the drive model would
        otherwise read as one on a slope, be braked hard near rest, and its own transient
        roll it back with its inputs at zero
    turn_slope_w [rad/s] : ... except while the tracker turns the chair faster than this (a
        stop-and-turn corner's turn on the spot): there the slope allowance applies as in a
        stop, so the turn's coupling does not creep the chair backwards (measured on the
        trained chair, pid: 3.4 mm per turn without it, 0.6 mm with it; at the end of a path the
        target's turn rate is about zero and the path rule holds)
    open_loop : the open-loop mode (an identification experiment, :func:`_open_running`):
        the chair inputs the caller gives the gate are the command -- no velocity targets, no
        drive loops; the S10/S17 wheel checks compare the measured motion with the drive
        model's prediction; every stop is the S18 feed-forward stop; a measured speed beyond
        its limit and the geofence stop the chair (:func:`_open_loop_bound`)
    radius_m [m], geofence_lag_s [s] : the open-loop mode's geofence: the chair stops before
        its distance from where RUNNING began (``SupervisorInputs.x, y``) plus the way a stop
        from now takes -- v^2 / (2 a_dec) plus ``geofence_lag_s`` of travel, at the larger of
        the measured speed and the steady-state speed of the inputs written, G(0) u --
        reaches ``radius_m`` (inf: no geofence)
    """

    ts: float
    limits: MotionLimits
    a_dec: float
    alpha_dec: float
    stale_stop_periods: float = 3.0
    stale_latch_periods: float = 25.0
    overrun_factor: float = 1.5
    overrun_max: int = 5
    overrun_window_s: float = 1.0
    fallback_scale: float = 0.5
    rearm_s: float = 0.5
    neutral_v: float = 0.02
    neutral_w: float = 0.05
    stop_settle_s: float = 3.0
    max_ticks_per_s: tuple[float, float] = (1e9, 1e9)
    counter_bits: int = 32
    ref_v_max: float = math.inf
    ref_w_max: float = math.inf
    ref_pos_max: float = 1e4
    output_factor: float = 1.5
    target_factor: float = 10.0
    wheelbase: float
    motion_lag_s: float = 0.3
    wheel_band: float = 0.15
    wheel_band_rel: float = 0.25
    wheel_periods: int = 10
    reverse_speed: float = 0.1
    reverse_periods: int = 5
    overspeed_factor: float = 1.2
    overspeed_periods: int = 2
    cross_track_max: float = 0.5
    heading_error_max: float = math.pi / 4.0
    track_window_s: float = 0.5
    track_clear_s: float = 1.5
    motion_latch_periods: float = 25.0
    accel_max: float = 25.0
    accel_band: float = 0.06
    drive_gain: tuple[float, float, float, float] | None = None
    drive_lags: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)
    stall_speed: float = 0.1
    stall_ratio: float = 0.25
    stall_s: float = 0.2
    stall_distance: float = 0.03
    turn_reverse: float = 0.3
    turn_reverse_s: float = 0.1
    along_track_max: float = 1.0
    against_s: float = 0.2
    governor_gain: float = 4.0
    brake_speed: float = 0.12
    stop_rest_v: float = 0.01
    stop_rest_w: float = 0.02
    latch_extra_s: float = 1.0
    open_loop_decel: float = 1.15
    open_loop_fade: float = 0.24
    open_loop_track_s: float = 0.2
    stop_feedforward: float = 0.8
    loop_feedforward: bool = False
    stop_brake_v: float = 0.03
    stop_end_v: float = 0.12
    observer_s: float = 3.0
    runaway_speed: float = 0.03
    runaway_push: float = 0.3
    runaway_speed_push: float = 0.1
    runaway_s: float = 0.06
    reverse_brake: float = 0.5
    reverse_speed_slow: float = 0.05
    slope_gain: float = 10.0
    slope_band: float = 0.008
    reverse_speed_path: float = 0.07
    turn_slope_w: float = 0.1
    open_loop: bool = False
    radius_m: float = math.inf
    geofence_lag_s: float = 1.0
    # derived (__post_init__): the S10 hot path's constants, (b/2, tau/2, wheel_band) and
    # overspeed_factor * (v_max, w_max)
    _wheel: tuple[float, float, float] = dataclasses.field(init=False, repr=False,
                                                           compare=False)
    _speed: tuple[float, float] = dataclasses.field(init=False, repr=False, compare=False)
    # the per-period checks' bounds (:func:`_check_bounds`)
    _bounds: _CheckBounds = dataclasses.field(init=False, repr=False, compare=False)
    # the S17 drive model (:func:`_drive_model`): None without ``drive_gain``
    _model: tuple[float, ...] | None = dataclasses.field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        # the frozen dataclass's idiom for derived fields (recomputed by dataclasses.replace)
        object.__setattr__(self, "_wheel", (0.5 * self.wheelbase, 0.5 * self.motion_lag_s,
                                            self.wheel_band))
        k = self.overspeed_factor
        object.__setattr__(self, "_speed", (k * self.limits.v_max, k * self.limits.w_max))
        object.__setattr__(self, "_bounds", _check_bounds(self))
        object.__setattr__(self, "_model", _drive_model(self.drive_gain, self.drive_lags,
                                                        self.ts, self.observer_s))


class _CheckBounds(NamedTuple):
    """The bounds the checks compare with every period (:func:`_check_bounds`)."""

    stale_after: float  # [s] the last trusted frame's age beyond which the data are stale
    latch_at: float  # [s] the age at which S2 latches
    overrun_after: float  # [s] the cycle time beyond which a period overran
    target_v: float  # [m/s] the largest plausible speed target
    target_w: float  # [rad/s] the largest plausible turn-rate target
    output_1: float  # the largest plausible chair inputs
    output_2: float


def _check_bounds(c: SupervisorConfig) -> _CheckBounds:
    """The per-period checks' bounds, computed once with the configuration."""
    umax = c.limits.u_max
    return _CheckBounds(c.stale_stop_periods * c.ts * (1.0 + 1e-6),
                        c.stale_latch_periods * c.ts * (1.0 - 1e-6), c.overrun_factor * c.ts,
                        c.target_factor * c.limits.v_max, c.target_factor * c.limits.w_max,
                        c.output_factor * umax[0], c.output_factor * umax[1])


def _drive_model(gain: tuple[float, float, float, float] | None,
                 lags: tuple[float, float, float, float], ts: float, observer_s: float
                 ) -> tuple[float, ...] | None:
    """The S17 drive model's constants: the steady-state gain G(0) (row-major: v, w from
    u1, u2), its inverse, the per-period factors of the two first-order lags of each channel
    (1 - exp(-T / tau), 1 when tau is 0), each channel's total lag tau1 + tau2 [s] and the
    observer's per-period gain, then the four lags [s]; None without a gain or with a singular one."""
    if gain is None:
        return None
    g11, g12, g21, g22 = (float(x) for x in gain)
    det = g11 * g22 - g12 * g21
    if not (math.isfinite(det) and abs(det) > 1e-9):
        return None
    inv = (g22 / det, -g12 / det, -g21 / det, g11 / det)
    k = tuple(1.0 - math.exp(-ts / tau) if tau > 0.0 else 1.0 for tau in lags)
    return (g11, g12, g21, g22, *inv, *k, lags[0] + lags[1], lags[2] + lags[3],
            1.0 - math.exp(-ts / observer_s), *(float(tau) for tau in lags))


def drive_model_of(plant: Any) -> tuple[tuple[float, float, float, float],
                                        tuple[float, float, float, float]]:
    """``(drive_gain, drive_lags)`` of :class:`SupervisorConfig` from a
    :class:`chairpilot.runtime.model.Plant`: the steady-state gains of the four entries and the two
    largest time constants of the diagonal entries g11 (v) and g22 (w) (from the real poles;
    0 for a missing one)."""
    gain = tuple(float(g.dcgain()) for g in (plant.g11, plant.g12, plant.g21, plant.g22))
    lags: list[float] = []
    for g in (plant.g11, plant.g22):
        taus = sorted((-1.0 / float(p.real) for p in g.poles() if p.real < 0.0), reverse=True)
        taus = (taus + [0.0, 0.0])[:2]
        lags.extend(taus)
    return gain, (lags[0], lags[1], lags[2], lags[3])  # type: ignore[return-value]


def supervisor_config(limits: Limits, geometry: Geometry, ts: float, *,
                      plausibility_margin: float = 2.0, plant: Any = None,
                      **overrides: Any) -> SupervisorConfig:
    """The supervisor's parameters from the model's limits and geometry.

    The largest plausible encoder rate is ``plausibility_margin`` times the rate of a wheel whose
    rim runs at ``wheel_speed_max``: ``wheel_speed_max / (pi D) * ticks_per_rev`` [ticks/s], plus
    two ticks of quantisation per frame (added in :func:`check_frame`). References are
    implausible beyond ``plausibility_margin`` times v_max / w_max. The wheelbase of the S10
    rim speeds is the geometry's. ``overrides`` set any other field of
    :class:`SupervisorConfig` (e.g. ``cross_track_max``: the S10 bounds are supervisor
    parameters, not model-file keys). ``plant`` (a :class:`chairpilot.runtime.model.Plant`, the design's):
    the drive model of the S17 checks, the governor and the open-loop stop
    (:func:`drive_model_of`); without it those fall back to the S10 band and a scaled copy
    of the last inputs. The S17 acceleration check allows three encoder ticks per period of
    quantisation on top of ``accel_max``; a wheel is judged stalled from a predicted rim speed
    of two ticks per period (at least 0.02 m/s), where a wheel turning 30 % slower still
    shows a tick every period.
    """
    lim = motion_limits(limits, geometry)
    tpr = geometry.ticks_per_rev
    ticks = (plausibility_margin * lim.wheel_speed_max / (math.pi * geometry.d_right) * tpr,
             plausibility_margin * lim.wheel_speed_max / (math.pi * geometry.d_left) * tpr)
    base = SupervisorConfig(ts=float(ts), limits=lim, a_dec=lim.a_max, alpha_dec=lim.alpha_max,
                            max_ticks_per_s=ticks, counter_bits=geometry.counter_bits,
                            ref_v_max=plausibility_margin * lim.v_max,
                            ref_w_max=plausibility_margin * lim.w_max,
                            wheelbase=float(geometry.wheelbase))
    tick = math.pi * max(geometry.d_right, geometry.d_left) / tpr  # [m] per tick
    extra: dict[str, Any] = {"accel_band": 3.0 * tick / float(ts) + 0.02,
                             "stall_speed": max(0.02, 2.0 * tick / float(ts))}
    if plant is not None:
        extra["drive_gain"], extra["drive_lags"] = drive_model_of(plant)
    return dataclasses.replace(base, **{**extra, **overrides})


# --------------------------------------------------------------------------- records

@keyword_only
class SupervisorInputs(NamedTuple):
    """What the supervisor sees in one period.

    Attributes
    ----------
    t : loop time [s]
    request : one of :data:`REQUESTS` (None: keep going; unknown requests are ignored)
    frame : FRAME_OK, FRAME_MISSING (no fresh frame) or FRAME_BAD (see :func:`check_frame`)
    v_meas [m/s], w_meas [rad/s] : measured velocities (used only when ``frame == FRAME_OK``)
    reference_ok : the reference passed :func:`reference_plausible`
    v_target [m/s], w_target [rad/s] : the tracker's targets (may be non-finite: S3)
    cycle_time : time since the previous cycle started [s] (None: not measured)
    neutral : the user's input is neutral (no joystick deflection / no motion request)
    drive_fallback : the drive reports its S7 fallback (reported, not acted upon)
    cross_track [m], heading_error [rad] : the tracking error of the pose estimate to the
        reference (lateral offset in the reference's frame; heading difference wrapped to
        (-pi, pi]) (S10)
    along_track [m] : the along-track error (the pose ahead of the reference, in its frame)
    v_ref [m/s] : the reference's speed (its sign is the path's direction of travel; S17)
    x, y [m] : the odometry position (the open-loop mode's geofence)
    """

    t: float
    request: str | None = None
    frame: int = FRAME_OK
    v_meas: float = 0.0
    w_meas: float = 0.0
    reference_ok: bool = True
    v_target: float = 0.0
    w_target: float = 0.0
    cycle_time: float | None = None
    neutral: bool = True
    drive_fallback: bool = False
    cross_track: float = 0.0
    heading_error: float = 0.0
    along_track: float = 0.0
    v_ref: float = 0.0
    x: float = 0.0
    y: float = 0.0


@keyword_only
class Decision(NamedTuple):
    """What the loop does this period.

    Attributes
    ----------
    t : loop time [s]
    state : lifecycle state after this period
    mode : mode after this period (None outside ACTIVE)
    drive : :class:`Drive`: OFF (no drive step, zero output), CLOSED (the drive loops track
        ``(v_target, w_target)``) or OPEN (the gate writes the scaled stop inputs)
    v_target [m/s], w_target [rad/s] : the limited targets (or the stop ramp)
    v_meas [m/s], w_meas [rad/s] : the measured velocities (the last good ones when not valid)
    reset_drive : reset the drive loops' states before stepping them
    learn : online NN adaptation allowed this period
    flags : bits of ``FLAG_*``
    reason : the first stop or fault reason of this run ("" none)
    """

    t: float
    state: Lifecycle
    mode: Mode | None
    drive: Drive
    v_target: float
    w_target: float
    v_meas: float
    w_meas: float
    reset_drive: bool
    learn: bool
    flags: int
    reason: str


@keyword_only
class StopRamp(NamedTuple):
    """A controlled stop (meaningful in mode STOPPING; the last stop's values otherwise).

    Attributes
    ----------
    open_loop : the chair inputs are ``u0 * s / s0`` (else the drive loops track ``(v0, w0) s``)
    s : stop factor, falling from 1 to 0, never increasing
    tau : time the factor takes at full rate (1/tau per second) [s]
    sr : below this factor the rate falls as sqrt(s / sr) (constant jerk)
    v0 [m/s], w0 [rad/s] : targets at the start of the stop
    u0 : chair inputs the open-loop ramp scales (the last good ones)
    s0 : the factor when the ramp went open-loop
    end_t : when the factor reached zero [s] (None before)
    track : the open-loop feed-forward also pulls the drive model's states onto the ramp
        (``open_loop_track_s``): the stop of an output that ran away, whose chair is still
        accelerating when the stop begins
    goal : the stop at the end of the path (its loops bring the chair to rest at the goal:
        no brake at ``stop_end_v``)
    """

    open_loop: bool = False
    s: float = 0.0
    tau: float = 1.0
    sr: float = 1.0
    v0: float = 0.0
    w0: float = 0.0
    u0: tuple[float, float] = (0.0, 0.0)
    s0: float = 1.0
    end_t: float | None = None
    track: bool = False
    goal: bool = False


@keyword_only
class Arming(NamedTuple):
    """The re-arm (S6) and the zero first command it leads to (S1).

    Attributes
    ----------
    since : start of the current uninterrupted neutral "arm" request [s] (None: none)
    first_zero : the next command is the first of a run (written as zero; cleared by the gate)
    """

    since: float | None = None
    first_zero: bool = False


@keyword_only
class PendingStop(NamedTuple):
    """A controlled stop scheduled for the next period by an S3 hold.

    Attributes
    ----------
    reason : why (recorded as the stop's reason)
    open_loop : run it open-loop (the measurements or the controller output are not usable)
    """

    reason: str
    open_loop: bool


@keyword_only
class Deadline(NamedTuple):
    """The deadline monitor (S5).

    Attributes
    ----------
    times : loop times of the recent overruns (at most ``overrun_max + 1``) [s]
    overruns : overruns counted since start-up
    fallback : reduced-speed fallback, latched until the next activation
    """

    times: tuple[float, ...] = ()
    overruns: int = 0
    fallback: bool = False


@keyword_only
class Plausibility(NamedTuple):
    """The motion-plausibility monitor (S10; :data:`_CLEAR` whenever nothing is suspect).

    Attributes
    ----------
    deviating : consecutive checked periods with a wheel outside its band
    reversing : consecutive checked periods with a wheel turning against its command
    overspeed : consecutive checked periods with abs(v) or abs(w) beyond its margin
    track_t : start of the window in which a tracking error beyond its bound must shrink [s]
        (None: within the bound)
    track_e : the normalised tracking error at ``track_t``
    u_ok : chair inputs written in the last period the wheel and speed checks were clear
    latch_at : after a trip: the stop ends in FAULT at this time at the latest [s]
    track_peak : the largest normalised tracking error in the current window
    track_peaks : the peaks of the (at most three) windows before it
    track_in : when the error was last beyond its bound [s]
    stalled : consecutive checked periods with a wheel stalled against the drive model (S17)
    stall_d : the rim-speed deficit of those periods [m]
    turning : consecutive checked periods with the turn rate against the predicted one (S17)
    against : consecutive periods with the tracker's target against the path (S17)
    """

    deviating: int = 0
    reversing: int = 0
    overspeed: int = 0
    track_t: float | None = None
    track_e: float = 0.0
    u_ok: tuple[float, float] = (0.0, 0.0)
    latch_at: float | None = None
    track_peak: float = 0.0
    track_peaks: tuple[float, ...] = ()
    track_in: float = 0.0
    stalled: int = 0
    stall_d: float = 0.0
    turning: int = 0
    against: int = 0


_CLEAR = Plausibility()  # the monitor with nothing suspect (compared by identity)


@keyword_only
class SupervisorState(NamedTuple):
    """Explicit state of the supervisor (see :func:`supervisor_init`).

    Attributes
    ----------
    state : lifecycle state
    mode : mode (None outside ACTIVE)
    limiter : the S4 limiter's state
    last_valid_t : time of the last trusted frame [s] (None before the first)
    v_good [m/s], w_good [rad/s] : last good measured velocities (S3 hold)
    vt_good [m/s], wt_good [rad/s] : last good tracker targets (S3 hold)
    u_good : last chair inputs written (S3 hold; the open-loop stop scales them)
    encoder_untrusted : an implausible frame was seen in ACTIVE (until reset or activation, S3)
    pending : a stop scheduled for the next period (None: none)
    stop : the controlled stop
    arming : the re-arm timer and the first-command flag
    deactivate_pending : deactivate once the chair is stopped
    deadline : the deadline monitor
    reason : the first stop or fault reason of this activation ("" none)
    fault_t : first detection of a fault or bad value in this activation [s]
    stopped_t : when the last stop completed [s]
    motion : the S10 monitor (after a trip: when the fault latches)
    pred : the drive model's states (v stage 1, v, w stage 1, w): the velocities the chair
        inputs written produce on the model (S17, S18)
    path_dir : the path's direction of travel (+1, -1; 0 before the path moved)
    governed : consecutive periods in which the controller's inputs ran away from the
        commanded speed (S17, :func:`_runaway`)
    cutting : consecutive periods in which the governor cut them with the chair at its command
    origin : the open-loop mode: where the chair stood when RUNNING began [m] (the geofence's
        centre; None before)
    """

    state: Lifecycle = UNCONFIGURED
    mode: Mode | None = None
    limiter: LimiterState = LimiterState()
    last_valid_t: float | None = None
    v_good: float = 0.0
    w_good: float = 0.0
    vt_good: float = 0.0
    wt_good: float = 0.0
    u_good: tuple[float, float] = (0.0, 0.0)
    encoder_untrusted: bool = False
    pending: PendingStop | None = None
    stop: StopRamp = StopRamp()
    arming: Arming = Arming()
    deactivate_pending: bool = False
    deadline: Deadline = Deadline()
    reason: str = ""
    fault_t: float | None = None
    stopped_t: float | None = None
    motion: Plausibility = _CLEAR
    pred: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)
    path_dir: float = 0.0
    governed: int = 0
    cutting: int = 0
    origin: tuple[float, float] | None = None


def supervisor_init(config: SupervisorConfig) -> SupervisorState:
    """The supervisor before configuration (UNCONFIGURED, no motion)."""
    return SupervisorState()


# --------------------------------------------------------------------------- boundary checks

def check_frame(config: SupervisorConfig, valid: bool, ticks_right: Any, ticks_left: Any,
                prev_right: int | None, prev_left: int | None, elapsed: float) -> int:
    """Classify one encoder frame (S2, S3).

    Parameters
    ----------
    valid : the backend's ``Measurement.valid``
    ticks_right, ticks_left : raw counters of this frame
    prev_right, prev_left : counters the odometry holds: the last good frame, or the last
        implausible one it was re-referenced to (None before the first)
    elapsed : time since that frame [s]

    Returns
    -------
    FRAME_MISSING when not valid; FRAME_BAD for non-integral, non-finite or out-of-range
    counters, or an increment beyond ``max_ticks_per_s * elapsed + 2`` ticks; else FRAME_OK.
    """
    if not valid:
        return FRAME_MISSING
    span = 1 << config.counter_bits
    if type(ticks_right) is int and type(ticks_left) is int:  # the usual frame: exact ints
        if abs(ticks_right) >= span or abs(ticks_left) >= span:
            return FRAME_BAD
        right, left = ticks_right, ticks_left
    else:
        right_or_none = _counter(ticks_right, span)
        left_or_none = _counter(ticks_left, span)
        if right_or_none is None or left_or_none is None:
            return FRAME_BAD
        right, left = right_or_none, left_or_none
    if prev_right is None or prev_left is None:
        return FRAME_OK
    half = span >> 1
    rate_r, rate_l = config.max_ticks_per_s
    dt = elapsed if elapsed > 0.0 else 0.0
    d = (right - prev_right) % span
    if abs(d - span if d >= half else d) > rate_r * dt + 2.0:
        return FRAME_BAD
    d = (left - prev_left) % span
    if abs(d - span if d >= half else d) > rate_l * dt + 2.0:
        return FRAME_BAD
    return FRAME_OK


def _counter(x: Any, span: int) -> int | None:
    """A counter given as anything but an exact int: its integral value, or None (S3)."""
    if isinstance(x, bool):
        return None
    try:
        f = float(x)
    except (TypeError, ValueError, OverflowError):
        return None
    if not math.isfinite(f) or f != math.floor(f) or abs(f) >= span:
        return None
    return int(f)


def reference_plausible(config: SupervisorConfig, ref: Any) -> bool:
    """True when the reference (x_r, y_r, theta_r, v_r, w_r) is finite and within bounds."""
    try:
        x, y, th, v, w = map(float, ref[:5])
    except (TypeError, ValueError, IndexError):
        return False
    # one test for all five: a NaN or an infinity makes the sum non-finite (a finite sum that
    # overflows would need values far beyond the bounds below)
    if not math.isfinite(x + y + th + v + w):
        return False
    return (abs(x) <= config.ref_pos_max and abs(y) <= config.ref_pos_max
            and abs(th) <= 1e6 and abs(v) <= config.ref_v_max and abs(w) <= config.ref_w_max)


def _plausible_targets(config: SupervisorConfig, v: Any, w: Any) -> tuple[float, float] | None:
    """The tracker's targets as floats, or None when non-finite or implausible (S3)."""
    try:
        vt, wt = float(v), float(w)
    except (TypeError, ValueError):
        return None
    b = config._bounds
    if math.isfinite(vt) and math.isfinite(wt) and abs(vt) <= b.target_v and abs(wt) <= b.target_w:
        return vt, wt
    return None


def _check_inputs(c: SupervisorConfig, st: SupervisorState, x: SupervisorInputs, t: float
                  ) -> tuple[SupervisorState, int, bool]:
    """S2/S3 at the boundary, whatever the state: the measurement and the targets.

    Returns
    -------
    (state, flags, latch): the state holding this period's values -- ``v_good, w_good`` the
    measured velocities when the frame is trusted and finite, else the last good ones;
    ``vt_good, wt_good`` the tracker's targets when plausible, else the last good ones;
    ``last_valid_t``, ``encoder_untrusted``; the flags STALE, BAD_FRAME, BAD_REFERENCE,
    BAD_TARGET; and whether the S2 latch is due.
    """
    flags = 0
    frame_ok = x.frame == FRAME_OK
    # S3: after an implausible frame the encoders are not trusted until a reset (from FAULT) or
    # a new activation (from INACTIVE); the frame that comes with that request is judged alone
    if frame_ok and st.encoder_untrusted and not (
            (x.request == _RESET and st.state == FAULT)
            or (x.request == _ACTIVATE and st.state == INACTIVE)):
        frame_ok = False
        flags = FLAG_BAD_FRAME
    v_m, w_m, last_valid = st.v_good, st.w_good, st.last_valid_t
    if frame_ok:
        vm, wm = float(x.v_meas), float(x.w_meas)
        if not (math.isfinite(vm) and math.isfinite(wm)):
            frame_ok = False
            flags = FLAG_BAD_FRAME
        elif st.state == ACTIVE and _implausible_accel(c, st, vm, wm, t):
            frame_ok = False  # S17: a counter jump the increment bound lets through
            flags = FLAG_BAD_FRAME
            hb = 0.5 * c.wheelbase
            right = abs(vm + hb * wm - st.v_good - hb * st.w_good)
            left = abs(vm - hb * wm - st.v_good + hb * st.w_good)
            both = min(right, left) > 0.5 * max(right, left)
            st = _note(st, _ACCEL[2 if both else 0 if right >= left else 1], t)
        else:
            v_m, w_m, last_valid = vm, wm, t
    elif x.frame == FRAME_BAD:
        flags = FLAG_BAD_FRAME
    untrusted = st.encoder_untrusted or (flags != 0 and st.state == ACTIVE)
    age = 0.0 if last_valid is None else t - last_valid
    stale = age > c._bounds.stale_after
    latch = age >= c._bounds.latch_at
    if stale:
        flags |= FLAG_STALE

    if not x.reference_ok:
        flags |= FLAG_BAD_REFERENCE
    targets = _plausible_targets(c, x.v_target, x.w_target)
    if targets is None:
        flags |= FLAG_BAD_TARGET
    if targets is None or not x.reference_ok:
        vt, wt = st.vt_good, st.wt_good
    else:
        vt, wt = targets
    st = st._replace(v_good=v_m, w_good=w_m, last_valid_t=last_valid, vt_good=vt, wt_good=wt,
                     encoder_untrusted=untrusted)
    return st, flags, latch


def _implausible_accel(c: SupervisorConfig, st: SupervisorState, vm: float, wm: float,
                       t: float) -> bool:
    """S17: the rim speeds of this frame differ from the last trusted frame's by more than
    the chair can accelerate in the time between them (``accel_max``, plus ``accel_band`` of
    quantisation); not judged across a gap of more than five periods."""
    last = st.last_valid_t
    if last is None:
        return False
    dt = t - last
    if not 0.0 < dt <= 5.0 * c.ts:
        return False
    return (abs(vm - st.v_good) + 0.5 * c.wheelbase * abs(wm - st.w_good)
            > c.accel_max * dt + c.accel_band)


def _frame_ok(x: SupervisorInputs, flags: int) -> bool:
    """This period's frame is trusted and finite (its velocities are in ``v_good, w_good``)."""
    return x.frame == FRAME_OK and not flags & FLAG_BAD_FRAME


def _bad_input(flags: int) -> str:
    """Why this period's reference or target was not used (S3), "" when it was."""
    if flags & FLAG_BAD_REFERENCE:
        return _BAD_REFERENCE
    return _BAD_TARGET if flags & FLAG_BAD_TARGET else ""


# --------------------------------------------------------------------------- lifecycle (S1)

def _lifecycle(st: SupervisorState, x: SupervisorInputs, t: float, flags: int
               ) -> tuple[SupervisorState, bool]:
    """Apply an explicit request; returns (state, reset_drive). Requests that do not apply
    in the current state are ignored; a reset needs a valid frame."""
    request = x.request
    if request is None:
        return st, False
    if request == _CONFIGURE and st.state == UNCONFIGURED:
        return st._replace(state=INACTIVE), False
    if request == _ACTIVATE and st.state == INACTIVE:
        return _activate(st, t), True
    if request == _RESET and st.state == FAULT and _frame_ok(x, flags):
        return st._replace(state=INACTIVE, mode=None, encoder_untrusted=False), True
    if request == _DEACTIVATE and st.state == ACTIVE:
        return st._replace(deactivate_pending=True), False
    return st, False


def _activate(st: SupervisorState, t: float) -> SupervisorState:
    """INACTIVE -> ACTIVE in mode ARMING: a fresh run. The limiter at rest, no re-arm under
    way, the S5 fallback and its window cleared (the overrun count is kept), no pending stop or
    deactivation, no reason or fault time, the encoders trusted, the last command zero."""
    return st._replace(
        state=ACTIVE, mode=ARMING, limiter=limiter_init(), arming=Arming(),
        deadline=st.deadline._replace(times=(), fallback=False), deactivate_pending=False,
        pending=None, reason="", fault_t=None, stopped_t=None, u_good=(0.0, 0.0),
        encoder_untrusted=False, motion=_CLEAR,
        # staleness counts from the activation at the latest
        last_valid_t=t if st.last_valid_t is None else st.last_valid_t)


def _note(st: SupervisorState, why: str, t: float, *, fault: bool = True) -> SupervisorState:
    """Record ``why`` as the reason unless one is recorded; a fault also records its time [s]
    unless one is recorded (the first of this activation)."""
    if st.reason and (st.fault_t is not None or not fault):
        return st  # nothing new to record
    return st._replace(reason=st.reason or why,
                       fault_t=t if fault and st.fault_t is None else st.fault_t)


# --------------------------------------------------------------------------- deadlines (S5)

def _deadline_monitor(c: SupervisorConfig, st: SupervisorState, x: SupervisorInputs, t: float,
                      flags: int) -> tuple[SupervisorState, int]:
    """Count an overrun; more than ``overrun_max`` in ``overrun_window_s`` in ACTIVE ->
    reduced-speed fallback. Returns (state, flags with OVERRUN, FALLBACK, DRIVE_FALLBACK)."""
    dl = st.deadline
    if x.cycle_time is not None and x.cycle_time > c._bounds.overrun_after:
        flags |= FLAG_OVERRUN
        times = tuple(q for q in dl.times if q > t - c.overrun_window_s) + (t,)
        times = times[-(c.overrun_max + 1):]
        fallback = dl.fallback or (st.state == ACTIVE and len(times) > c.overrun_max)
        dl = Deadline(times=times, overruns=dl.overruns + 1, fallback=fallback)
        st = st._replace(deadline=dl)
    if dl.fallback:
        flags |= FLAG_FALLBACK
    if x.drive_fallback:
        flags |= FLAG_DRIVE_FALLBACK
    return st, flags


# --------------------------------------------------------------------------- the step

def _latch(st: SupervisorState, t: float) -> SupervisorState:
    """FAULT, drive inhibited: S2 (``stale_latch_periods`` T without a trusted frame) or the
    end of an S10 stop (the first reason of the activation is kept)."""
    st = _note(st, _NO_DATA, t)
    return st._replace(state=FAULT, mode=None, limiter=limiter_init(),
                       arming=st.arming._replace(since=None), motion=_CLEAR)


def supervisor_step(config: SupervisorConfig, state: SupervisorState, inputs: SupervisorInputs
                    ) -> tuple[Decision, SupervisorState]:
    """One period of the supervisor, before the drive loops (see the module docstring).

    Parameters
    ----------
    config : SupervisorConfig
    state : the previous state (:func:`supervisor_init` at start-up)
    inputs : this period's :class:`SupervisorInputs`

    Returns
    -------
    (Decision, SupervisorState)
    """
    t = float(inputs.t)
    st, flags, latch = _check_inputs(config, state, inputs, t)
    st, reset = _lifecycle(st, inputs, t, flags)
    st, flags = _deadline_monitor(config, st, inputs, t, flags)
    if latch and st.state == ACTIVE and not _rolling(config, st, t):
        st, reset = _latch(st, t), True
    if st.state != ACTIVE:
        return _idle(st, t, flags, reset)
    if st.mode == RUNNING:
        return _running(config, st, inputs, t, flags, reset)
    if st.mode == STOPPING:
        return _stopping(config, st, inputs, t, flags, reset)
    return _await_rearm(config, st, inputs, t, flags, reset)


# Every mode function below takes (config, state, inputs, t, flags, reset): the state after the
# boundary checks (it holds this period's measured or held values in v_good, w_good and targets
# in vt_good, wt_good), the inputs, the loop time t [s], the flags so far and whether the drive
# is reset this period; it returns the period's Decision and the new state.

def _decision(st: SupervisorState, t: float, flags: int, reset: bool, *,
              drive: Drive = _OFF, v: float = 0.0, w: float = 0.0, learn: bool = False
              ) -> Decision:
    """The period's decision from the new state (zero and OFF unless told otherwise)."""
    if st.state == FAULT:
        flags |= FLAG_LATCHED
    return Decision(t=t, state=st.state, mode=st.mode, drive=drive, v_target=v, w_target=w,
                    v_meas=st.v_good, w_meas=st.w_good, reset_drive=reset, learn=learn,
                    flags=flags, reason=st.reason)


def _idle(st: SupervisorState, t: float, flags: int, reset: bool
          ) -> tuple[Decision, SupervisorState]:
    """UNCONFIGURED, INACTIVE, FAULT: no motion; the limiter at rest (S1)."""
    st = st._replace(mode=None, limiter=limiter_init())
    return _decision(st, t, flags, reset), st


def _at_rest(c: SupervisorConfig, st: SupervisorState, x: SupervisorInputs, flags: int) -> bool:
    """A trusted frame this period, and the chair below the neutral thresholds."""
    return (_frame_ok(x, flags) and abs(st.v_good) < c.neutral_v
            and abs(st.w_good) < c.neutral_w)


def _await_rearm(c: SupervisorConfig, st: SupervisorState, x: SupervisorInputs, t: float,
                 flags: int, reset: bool) -> tuple[Decision, SupervisorState]:
    """ARMING, STOPPED: zero output, brakes on, until a neutral re-arm of ``rearm_s`` (S6).

    The re-arm needs the "arm" request held with valid, fresh frames, the chair at rest and the
    user's input neutral, without interruption; it enters RUNNING with the drive reset and a
    zero first command (S1). A pending deactivation ends the run instead.
    """
    if st.deactivate_pending:
        st = st._replace(state=INACTIVE, mode=None, deactivate_pending=False,
                         arming=st.arming._replace(since=None), limiter=limiter_init())
        return _decision(st, t, flags, True), st
    neutral = (x.request == _ARM and x.neutral and not flags & FLAG_STALE
               and _at_rest(c, st, x, flags))
    if not neutral:
        st = st._replace(arming=st.arming._replace(since=None))
        return _decision(st, t, flags, reset), st
    since = st.arming.since if st.arming.since is not None else t
    if t - since < c.rearm_s - 1e-9 * c.ts:
        st = st._replace(arming=st.arming._replace(since=since))
        return _decision(st, t, flags, reset), st
    st = st._replace(mode=RUNNING, arming=Arming(since=None, first_zero=True),
                     limiter=limiter_init(), pending=None, reason="", fault_t=None,
                     motion=_CLEAR, origin=(float(x.x), float(x.y)) if c.open_loop else None)
    return _running(c, st, x, t, flags, True)


def _running(c: SupervisorConfig, st: SupervisorState, x: SupervisorInputs, t: float,
             flags: int, reset: bool) -> tuple[Decision, SupervisorState]:
    """RUNNING: track the limited targets (S4), or start a controlled stop.

    A stop starts at once when the data are stale (S2, open-loop), when a stop was scheduled by
    last period's hold (S3), or on request; a bad frame or an implausible reference or target
    this period is held (flag HOLD: the last good value is used) and schedules the stop for the
    next period (S3). Implausible motion (S10, :func:`_check_motion`) starts an open-loop stop
    that ends in a latched FAULT. The first command of a run is zero (S1). In the open-loop
    mode: :func:`_open_running`.
    """
    if c.open_loop:
        return _open_running(c, st, x, t, flags, reset)
    why, open_loop = _stop_cause(st, x, flags)
    first_zero = st.arming.first_zero
    mon, fault = (st.motion, "") if first_zero else _check_motion(c, st, x, t, flags)
    st, vt, against = _path_target(c, st, x)
    if fault or against:
        flags |= FLAG_IMPLAUSIBLE_MOTION
        latch_at = t + c.motion_latch_periods * c.ts * (1.0 - 1e-6)  # (float time)
        if fault:  # the measurements do not follow the command: open-loop
            st = _note(st, fault, t)._replace(motion=mon._replace(latch_at=latch_at))
            st = _start_stop(c, st, x, flags, open_loop=True, u0=mon.u_ok, measured=False)
        else:  # a bad target, trusted measurements: a closed-loop stop
            st = _note(st, _AGAINST, t)
            st = st._replace(motion=st.motion._replace(latch_at=latch_at))
            st = _start_stop(c, st, x, flags, open_loop=False)
        return _stopping(c, st, x, t, flags, reset)
    if why:
        is_fault = why not in (_STOP_REQUESTED, _END_OF_PATH)
        st = _note(st, why, t, fault=is_fault)
        st = _start_stop(c, st, x, flags, open_loop=open_loop, fault=is_fault,
                         goal=why == _END_OF_PATH)
        return _stopping(c, st, x, t, flags, reset)
    if flags & (FLAG_BAD_FRAME | FLAG_BAD_REFERENCE | FLAG_BAD_TARGET):
        st = _hold(st, t, flags)
        flags |= FLAG_HOLD
    fallback = st.deadline.fallback
    if first_zero:
        st = st._replace(limiter=limiter_init())
        return _decision(st, t, flags | FLAG_FIRST_ZERO, reset, drive=_CLOSED,
                         learn=not fallback), st
    v, w, limiter = limit_velocity(c.limits, st.limiter, vt, st.wt_good, c.ts,
                                   scale=c.fallback_scale if fallback else 1.0)
    if mon is not st.motion:
        mon = mon if mon.against == st.motion.against else mon._replace(
            against=st.motion.against)
        st = st._replace(motion=mon)
    st = st._replace(limiter=limiter)
    return _decision(st, t, flags, reset, drive=_CLOSED, v=float(v), w=float(w),
                     learn=not fallback), st


# --------------------------------------------------------------------------- open loop

def _open_running(c: SupervisorConfig, st: SupervisorState, x: SupervisorInputs, t: float,
                  flags: int, reset: bool) -> tuple[Decision, SupervisorState]:
    """RUNNING in the open-loop mode (``open_loop``): the chair inputs the caller gives the
    gate are the command (an identification signal), or a controlled stop starts.

    The "command" the S10/S17 wheel checks (:func:`_check_motion`) compare the measured
    motion with is the drive model's prediction of the inputs written (the limiter follows
    it; without a drive model the measured velocities, so those checks see nothing). Every
    stop is open-loop, the S18 feed-forward through the drive model (:func:`_start_stop`):
    S2 stale data, an S3 stop held from last period, a request, implausible motion (S10/S17:
    a latched FAULT at its end), a measured speed beyond its limit or the geofence
    (:func:`_open_loop_bound`: a stop, no fault). A bad frame is held and schedules the stop
    for the next period (S3); the first command of a run is zero (S1).
    """
    why, _ = _stop_cause(st, x, flags)
    first_zero = st.arming.first_zero
    m = c._model
    pv, pw = (st.pred[1], st.pred[3]) if m is not None else (st.v_good, st.w_good)
    st = st._replace(limiter=limiter_init() if first_zero
                     else limiter_track(st.limiter, pv, pw, c.ts))
    mon, fault = (st.motion, "") if first_zero else _check_motion(c, st, x, t, flags)
    if fault:
        flags |= FLAG_IMPLAUSIBLE_MOTION
        latch_at = t + c.motion_latch_periods * c.ts * (1.0 - 1e-6)
        st = _note(st, fault, t)._replace(motion=mon._replace(latch_at=latch_at))
        st = _start_stop(c, st, x, flags, open_loop=True, u0=mon.u_ok, measured=False)
        return _stopping(c, st, x, t, flags, reset)
    is_fault = why not in ("", _STOP_REQUESTED, _END_OF_PATH)
    if not why and not first_zero:
        why = _open_loop_bound(c, st, x, flags)
    if why:
        st = _note(st, why, t, fault=is_fault)
        st = _start_stop(c, st, x, flags, open_loop=True, fault=is_fault)
        return _stopping(c, st, x, t, flags, reset)
    if flags & FLAG_BAD_FRAME:
        st = _hold(st, t, flags)
        flags |= FLAG_HOLD
    if mon is not st.motion:
        st = st._replace(motion=mon)
    if first_zero:
        return _decision(st, t, flags | FLAG_FIRST_ZERO, reset, drive=_CLOSED), st
    return _decision(st, t, flags, reset, drive=_CLOSED, v=float(pv), w=float(pw)), st


def _open_loop_bound(c: SupervisorConfig, st: SupervisorState, x: SupervisorInputs,
                     flags: int) -> str:
    """The open-loop mode's bounds on a trusted frame ("" within them): a measured |v|, |w|
    or wheel rim speed beyond its limit (the limit itself: the inputs are no controller's,
    nothing holds the chair below it), or the geofence -- the distance from ``origin`` plus
    the way a stop from now takes (v^2 / (2 a_dec) plus ``geofence_lag_s`` of travel, at the
    larger of the measured speed and the steady-state speed G(0) u of the inputs written)
    reaching ``radius_m``."""
    if not _frame_ok(x, flags):
        return ""
    lim = c.limits
    v, w = st.v_good, st.w_good
    rim = abs(v) + 0.5 * c.wheelbase * abs(w)
    if abs(v) > lim.v_max:
        return f"measured |v| {abs(v):.2f} m/s beyond v_max {lim.v_max:g} m/s"
    if abs(w) > lim.w_max:
        return f"measured |w| {abs(w):.2f} rad/s beyond w_max {lim.w_max:g} rad/s"
    if rim > lim.wheel_speed_max:
        return (f"measured wheel rim speed {rim:.2f} m/s beyond wheel_speed_max "
                f"{lim.wheel_speed_max:g} m/s")
    o = st.origin
    if o is None or not math.isfinite(c.radius_m):
        return ""
    r = math.hypot(x.x - o[0], x.y - o[1])
    m = c._model
    u = st.u_good
    ve = max(abs(v), abs(m[0] * u[0] + m[1] * u[1]) if m is not None else 0.0)
    ahead = ve * ve / (2.0 * c.a_dec) + ve * c.geofence_lag_s
    if r + ahead >= c.radius_m:
        return (f"the chair would leave the {c.radius_m:g} m radius around its start "
                f"(odometry: {r:.2f} m away at {abs(v):.2f} m/s)")
    return ""


# --------------------------------------------------------------------------- S10

def _check_motion(c: SupervisorConfig, st: SupervisorState, x: SupervisorInputs, t: float,
                  flags: int) -> tuple[Plausibility, str]:
    """S10/S17: one period of the motion-plausibility monitor (see the module docstring).

    The commanded rim speeds and their rates are those of the targets the drive loops tracked
    last period (the limiter's state); the predicted ones come from the drive model fed with
    the chair inputs written (``SupervisorState.pred``); the measured ones from this period's
    trusted frame (without one there is nothing to check: S2/S3 handle the frame). Returns
    the monitor (the same object when nothing is suspect) and the reason of a trip ("" none).
    """
    mon = st.motion
    if x.frame != FRAME_OK or flags & FLAG_BAD_FRAME:  # (_frame_ok, inlined: hot path)
        return mon, ""
    v, w = st.v_good, st.w_good
    out = _outside(c, st.limiter, v, w)
    over = _overspeed(c, v, w)
    stall, deficit = _stalled(c, st.pred, st.limiter, v, w)
    turn = _turn_against(c, st.pred, w)
    if mon is _CLEAR and not (out or over or stall or turn or _tracking_error(c, x) > 1.0):
        return mon, ""  # the usual period: nothing suspect, nothing to record
    return _motion_suspect(c, st, x, t, (bool(out & 1), bool(out & 2)), over,
                           (stall, deficit, turn))


def _outside(c: SupervisorConfig, lim: LimiterState, v: float, w: float) -> int:
    """The wheels outside their band (bits: 1 right, 2 left).

    A wheel's measured rim speed ``m = v +- (b/2) w`` must lie between its commanded rim speed
    ``cmd = v_c +- (b/2) w_c`` and ``cmd - tau rate`` (the command followed with the lag
    ``tau = motion_lag_s``; ``rate = a_c +- (b/2) alpha_c`` from the limiter), with an
    allowance: within :func:`_half_band` of the middle of that interval, ``cmd - tau rate / 2``.
    The two wheels' offsets from their middles are ``e_v +- (b/2) e_w`` (e_v, e_w the body
    terms), so the larger of them is ``|e_v| + (b/2) |e_w|``: the usual period (well inside)
    costs one comparison.
    """
    hb, h, band = c._wheel
    ev, ew = v - lim.v + h * lim.a, w - lim.w + h * lim.alpha
    if abs(ev) + hb * abs(ew) <= band:
        return 0  # the band is at least wheel_band wide on either side
    half = _half_band(c, lim)
    return (abs(ev + hb * ew) > half) + 2 * (abs(ev - hb * ew) > half)


def _half_band(c: SupervisorConfig, lim: LimiterState) -> float:
    """Half-width of the band either wheel's rim speed must lie in [m/s]: half the lag
    ``tau |rate|`` plus ``wheel_band + wheel_band_rel * (|cmd| + tau |rate|)``, with the rim
    speed and rate of the faster wheel bounded by ``|v_c| + (b/2) |w_c|`` and
    ``|a_c| + (b/2) |alpha_c|`` (one band for both wheels: never narrower than either's)."""
    hb, tau, rel = 0.5 * c.wheelbase, c.motion_lag_s, c.wheel_band_rel
    return (c.wheel_band + rel * (abs(lim.v) + hb * abs(lim.w))
            + (0.5 + rel) * tau * (abs(lim.a) + hb * abs(lim.alpha)))


def _overspeed(c: SupervisorConfig, v: float, w: float) -> bool:
    """Measured abs(v) or abs(w) beyond ``overspeed_factor`` times its limit."""
    v_max, w_max = c._speed
    return abs(v) > v_max or abs(w) > w_max


def _stalled(c: SupervisorConfig, pred: tuple[float, float, float, float], lim: LimiterState,
             v: float, w: float) -> tuple[int, float]:
    """S17: the wheels (bits: 1 right, 2 left) whose predicted rim speed is beyond
    ``stall_speed`` and commanded one beyond twice that, in the same direction (the command
    leads the chair: slowing down, it falls first), while the measured one is below
    ``stall_ratio`` times the predicted one or of the other
    sign -- commanded motion, measured none or far less (a frozen encoder whose frames stay
    valid, a stuck wheel, an encoder counting the wrong way: bits 4 right, 8 left when the
    measured speed has the other sign, beyond half of ``stall_speed``); and the larger
    rim-speed deficit [m/s]. Nothing without a drive model."""
    if c._model is None:
        return 0, 0.0
    hb = 0.5 * c.wheelbase
    bits, deficit = 0, 0.0
    for bit, sign in ((1, 1.0), (2, -1.0)):
        p = pred[1] + sign * hb * pred[3]
        m = v + sign * hb * w
        cmd = lim.v + sign * hb * lim.w
        if (abs(p) > c.stall_speed and abs(cmd) > 2.0 * c.stall_speed and p * cmd > 0.0
                and (m * p <= 0.0 or abs(m) < c.stall_ratio * abs(p))):
            bits |= bit if m * p >= 0.0 or abs(m) <= 0.5 * c.stall_speed else 5 * bit
            deficit = max(deficit, abs(p) - math.copysign(m, p))
    return bits, deficit


def _turn_against(c: SupervisorConfig, pred: tuple[float, float, float, float], w: float
                  ) -> bool:
    """S17: the measured turn rate has the other sign than the predicted one, the predicted
    beyond ``turn_reverse`` and the measured beyond half of it (swapped counters, a reversed
    encoder on a turn)."""
    pw = pred[3]
    return (c._model is not None and w * pw < 0.0 and abs(pw) > c.turn_reverse
            and abs(w) > 0.5 * c.turn_reverse)


def _tracking_error(c: SupervisorConfig, x: SupervisorInputs) -> float:
    """The normalised tracking error: the largest of the cross-track, along-track (while the
    reference moves: past the end of a path a chair that overshot stops without reversing)
    and heading errors over their bounds."""
    along = abs(x.along_track) if abs(x.v_ref) > 1e-3 else 0.0
    return max(abs(x.cross_track) / c.cross_track_max, along / c.along_track_max,
               abs(x.heading_error) / c.heading_error_max)


def _periods(c: SupervisorConfig, seconds: float) -> int:
    """A duration [s] as a number of periods (at least two)."""
    return max(2, int(round(seconds / c.ts)))


def _motion_suspect(c: SupervisorConfig, st: SupervisorState, x: SupervisorInputs, t: float,
                    out: tuple[bool, bool], over: bool, model: tuple[int, float, bool]
                    ) -> tuple[Plausibility, str]:
    """S10/S17 when a check is not clear: the counters, the tracking window, the trip."""
    mon = st.motion
    stall, deficit, turn = model
    side = _wrong_way(c, st, out)
    deviating = mon.deviating + 1 if out[0] or out[1] else 0
    reversing = mon.reversing + 1 if side >= 0 else 0
    overspeed = mon.overspeed + 1 if over else 0
    stalled = mon.stalled + 1 if stall else 0
    stall_d = mon.stall_d + deficit * c.ts if stall else 0.0
    turning = mon.turning + 1 if turn else 0
    track = _tracking_growth(c, mon, x, t)
    if not (deviating or reversing or overspeed or stalled or turning or track[3]
            or mon.against) and track[0] is None:
        return _CLEAR, ""
    was_clear = not (mon.deviating or mon.reversing or mon.overspeed or mon.stalled
                     or mon.turning)
    mon = mon._replace(deviating=deviating, reversing=reversing, overspeed=overspeed,
                       track_t=track[0], track_e=track[1], track_peak=track[2],
                       track_peaks=track[4], track_in=track[5],
                       stalled=stalled, stall_d=stall_d, turning=turning,
                       u_ok=st.u_good if was_clear else mon.u_ok)
    if side < 0:
        side = 0 if out[0] or stall & 1 else 1
    return mon, _motion_fault(c, mon, side, track[3], stall)


def _wrong_way(c: SupervisorConfig, st: SupervisorState, out: tuple[bool, bool]) -> int:
    """The wheel outside its band that turns against its command (0 right, 1 left; -1 none)."""
    lim = st.limiter
    hb = 0.5 * c.wheelbase
    v, w = st.v_good, st.w_good
    for side, sign in ((0, 1.0), (1, -1.0)):
        if out[side] and _against(c, lim.v + sign * hb * lim.w, lim.a + sign * hb * lim.alpha,
                                  v + sign * hb * w):
            return side
    return -1


def _against(c: SupervisorConfig, cmd: float, rate: float, meas: float) -> bool:
    """The measured rim speed has the other sign than both the command and the lagged command
    ``cmd - motion_lag_s * rate``, all three beyond ``reverse_speed`` [m/s]."""
    lagged = cmd - c.motion_lag_s * rate
    s = c.reverse_speed
    return (meas * cmd < 0.0 and meas * lagged < 0.0 and abs(meas) > s and abs(cmd) > s
            and abs(lagged) > s)


def _motion_fault(c: SupervisorConfig, mon: Plausibility, side: int, grown: bool,
                  stall: int) -> str:
    """The reason of an S10/S17 trip, naming the check ("" when no counter is due yet)."""
    if mon.reversing >= c.reverse_periods:
        return _WHEEL_REVERSED[side]
    if mon.stalled >= _periods(c, c.stall_s) or (mon.stalled >= 3
                                                  and mon.stall_d >= c.stall_distance):
        if stall & 12:  # a wheel measured against its prediction
            return _WHEEL_REVERSED[0 if stall & 4 else 1]
        return _STALLED if stall & 3 == 3 else _WHEEL_STUCK[side]
    if mon.turning >= _periods(c, c.turn_reverse_s):
        return _TURN_AGAINST
    if mon.deviating >= c.wheel_periods:
        return _WHEEL_STUCK[side]
    if mon.overspeed >= c.overspeed_periods:
        return _OVERSPEED
    return _TRACKING if grown else ""


def _tracking_growth(c: SupervisorConfig, mon: Plausibility, x: SupervisorInputs, t: float
                     ) -> tuple[float | None, float, float, bool, tuple[float, ...], float]:
    """S10/S17: a tracking error beyond its bound that keeps growing.

    The error e is :func:`_tracking_error` (cross-track, along-track and heading over their
    bounds). Beyond 1 a window of ``track_window_s`` starts (again each time e crosses the
    bound from within). A window ends grown when e at its end is beyond the bound and not
    smaller than at its start, or when its peak is at least 0.995 times the largest peak of
    the (at most three) windows before it (a steady, growing or oscillating envelope). The
    watch ends only once e stayed within the bound for ``track_clear_s``: an error that dips
    below the bound in each swing does not reset it. Returns (window start [s] or None, e at
    the window's start, the window's peak, grown, the earlier windows' peaks, when e was last
    beyond the bound [s]).
    """
    e = _tracking_error(c, x)
    t0 = mon.track_t
    beyond = e > 1.0
    if t0 is None:
        return (t, e, e, False, (), t) if beyond else (None, 0.0, 0.0, False, (), 0.0)
    peaks = mon.track_peaks
    if beyond and mon.track_in < t - 1.5 * c.ts:  # crossed the bound again: a new window
        return t, e, e, False, (peaks + (mon.track_peak,))[-3:], t
    peak = max(mon.track_peak, e)
    last_in = t if beyond else mon.track_in
    if t - t0 < c.track_window_s - 1e-9 * c.ts:
        return t0, mon.track_e, peak, False, peaks, last_in
    grown = (beyond and e >= mon.track_e) or (
        bool(peaks) and peak > 1.0 and peak >= 0.995 * max(peaks))
    if grown:
        return t0, mon.track_e, peak, True, peaks, last_in
    if t - last_in >= c.track_clear_s - 1e-9 * c.ts:
        return None, 0.0, 0.0, False, (), 0.0
    return t, e, e, False, (peaks + (peak,))[-3:], last_in


def _path_target(c: SupervisorConfig, st: SupervisorState, x: SupervisorInputs
                 ) -> tuple[SupervisorState, float, bool]:
    """S17/S13: the tracker's speed target never runs against the path's direction of
    travel (the sign of the last non-zero reference speed): such a target is clamped to
    zero (the chair does not reverse at the end of a path it overshot), and one held for
    ``against_s`` while the path moves is a fault. Returns (state, the target [m/s],
    tripped)."""
    vr, vt = x.v_ref, st.vt_good
    d = st.path_dir
    if vr > 1e-3 or vr < -1e-3:
        nd = 1.0 if vr > 0.0 else -1.0
        if nd != d:
            st, d = st._replace(path_dir=nd), nd
    if not vt * d < 0.0:
        if st.motion.against:
            st = st._replace(motion=st.motion._replace(against=0))
        return st, vt, False
    moving = abs(vr) > c.reverse_speed and abs(vt) > c.reverse_speed
    n = st.motion.against + 1 if moving else 0
    if n != st.motion.against:
        st = st._replace(motion=st.motion._replace(against=n))
    return st, 0.0, n >= _periods(c, c.against_s)


def _hold(st: SupervisorState, t: float, flags: int) -> SupervisorState:
    """S3: a bad frame, reference or target this period: the last good value is used now
    (the state holds it) and a controlled stop is scheduled for the next period -- open-loop
    after a bad frame (the measurements are not usable), closed-loop otherwise."""
    if flags & FLAG_BAD_FRAME:
        why, open_loop = _BAD_FRAME, True
    else:
        why, open_loop = _bad_input(flags), False
    return _note(st, why, t)._replace(pending=PendingStop(reason=why, open_loop=open_loop))


def _stop_cause(st: SupervisorState, x: SupervisorInputs, flags: int) -> tuple[str, bool]:
    """Why RUNNING must stop now, and whether open-loop: ("", False) when it need not."""
    if flags & FLAG_STALE:
        return _STALE, True  # S2
    if st.pending is not None:
        return st.pending.reason, st.pending.open_loop  # S3, held last period
    if x.request == _STOP or st.deactivate_pending:
        return _STOP_REQUESTED, False
    if x.request == _FINISH:
        return _END_OF_PATH, False
    return "", False


def _start_stop(c: SupervisorConfig, st: SupervisorState, x: SupervisorInputs, flags: int, *,
                open_loop: bool, u0: tuple[float, float] | None = None,
                measured: bool = True, fault: bool = True,
                goal: bool = False) -> SupervisorState:
    """RUNNING -> STOPPING: the stop ramp from the commanded (or the lagging measured) targets.
    The drive loops keep their state: a bumpless stop. ``u0``: the chair inputs an open-loop
    ramp scales (default: the last written); ``measured=False``: the measured velocities are
    not plausible (S10), the ramp starts from the commanded targets. With a drive model, the
    stop of a fault (``fault``) ramps at ``open_loop_decel`` a_dec (the chair's lag keeps its
    mean deceleration about a_dec); a requested stop at a_dec. ``goal``: the stop at the end
    of the path (:attr:`StopRamp.goal`)."""
    valid = measured and _frame_ok(x, flags)
    k = c.open_loop_decel if fault and c._model is not None else 1.0
    if open_loop and c._model is not None:  # S18: from what the drive model predicts
        v0, w0 = st.pred[1], st.pred[3]
    else:
        v0 = _start_v(float(st.limiter.v), st.v_good, valid, c.a_dec * c.ts)
        w0 = _start_v(float(st.limiter.w), st.w_good, valid, c.alpha_dec * c.ts)
    lim = c.limits
    tau = max(abs(v0) / (k * c.a_dec), abs(w0) / (k * c.alpha_dec), c.ts)
    sr = max(abs(v0) / (2.0 * tau * tau * lim.jerk_max),
             abs(w0) / (2.0 * tau * tau * lim.angular_jerk_max))
    u = st.u_good if u0 is None else u0
    track = st.pending is not None and st.pending.reason == _RUNAWAY
    ramp = StopRamp(open_loop=open_loop, s=1.0, tau=tau, sr=min(1.0, max(sr, 1e-9)), v0=v0,
                    w0=w0, u0=(float(u[0]), float(u[1])), s0=1.0, end_t=None, track=track,
                    goal=goal)
    return st._replace(mode=STOPPING, stop=ramp, pending=None)


def _start_v(cmd: float, meas: float, valid: bool, band: float) -> float:
    """Stop from the commanded value, or from the measured one if it is smaller with the same
    sign by more than ``band`` (one period of deceleration: noise is not a lag)."""
    if valid and cmd * meas > 0.0 and abs(meas) < abs(cmd) - band:
        return meas
    return cmd


def _ramp(s: float, tau: float, sr: float, dt: float) -> float:
    """One period of the stop factor: rate 1/tau, falling as sqrt(s/sr) below sr (constant
    jerk); never increasing, exactly 0 at the end."""
    rate = 1.0 / tau if s >= sr else math.sqrt(s / sr) / tau
    s = s - dt * rate
    return s if s > 1e-12 else 0.0


def _stopping(c: SupervisorConfig, st: SupervisorState, x: SupervisorInputs, t: float,
              flags: int, reset: bool) -> tuple[Decision, SupervisorState]:
    """STOPPING: one period of the controlled stop (one period per cycle: no catch-up, S5).

    A closed-loop stop turns open-loop from the last good chair inputs when the measurements
    go stale or bad or the controller output is bad (S2, S3). When the factor is zero the stop
    is complete once open-loop, at rest, or after ``stop_settle_s``: STOPPED (S6: a new re-arm
    is needed), the drive reset, and INACTIVE if a deactivation was pending. A stop after an
    S10 trip ends in FAULT instead: when complete, or at its ``latch_at`` at the latest.
    """
    latch_at = st.motion.latch_at
    if latch_at is not None and t >= latch_at and not _rolling(c, st, t):
        return _idle(_latch(st, t), t, flags, True)  # S10: the fault latches now at the latest
    ramp = st.stop
    pending = st.pending
    if not ramp.open_loop and (flags & (FLAG_STALE | FLAG_BAD_FRAME)
                               or (pending is not None and pending.open_loop)):
        ramp = _go_open_loop(c, st, ramp)
        pending = None
    s = _ramp(ramp.s, ramp.tau, ramp.sr, c.ts)
    v, w = ramp.v0 * s, ramp.w0 * s
    ramp = ramp._replace(s=s, end_t=t if s == 0.0 and ramp.end_t is None else ramp.end_t)
    if not _stop_complete(c, st, x, t, flags, ramp):
        st = st._replace(stop=ramp, pending=pending,
                         limiter=limiter_track(st.limiter, v, w, c.ts))
        if ramp.open_loop:
            return _decision(st, t, flags | FLAG_OPEN_LOOP, reset, drive=_OPEN, v=v, w=w), st
        return _decision(st, t, flags, reset, drive=_CLOSED, v=v, w=w), st
    st = st._replace(stop=ramp, mode=STOPPED, stopped_t=t, limiter=limiter_init(),
                     arming=st.arming._replace(since=None), pending=None)
    if st.motion.latch_at is not None:  # S10: the stop ends in a latched fault
        st = _latch(st, t)
    elif st.deactivate_pending:
        st = st._replace(state=INACTIVE, mode=None, deactivate_pending=False)
    return _decision(st, t, flags, True), st


def _stop_complete(c: SupervisorConfig, st: SupervisorState, x: SupervisorInputs, t: float,
                   flags: int, ramp: StopRamp) -> bool:
    """Open-loop: the factor is zero and the predicted standstill reached. Closed-loop: the
    chair measured slower than ``stop_brake_v`` (turning slower than ``stop_rest_w``) -- also
    before the factor is zero: a chair that stands ahead of its ramp is braked there, before
    its drive's own transient can roll it back --, after the ramp (except at the end of the
    path) measured slower than ``stop_end_v`` at both rims, or the settle time over after the
    ramp."""
    if not ramp.open_loop and (_frame_ok(x, flags) and abs(st.v_good) < c.stop_brake_v
                               and abs(st.w_good) < c.stop_rest_w):
        return True
    if ramp.end_t is None:  # the factor is not zero yet
        return False
    if ramp.open_loop:
        return not _rolling(c, st._replace(stop=ramp), t)
    if (not ramp.goal and _frame_ok(x, flags)
            and abs(st.v_good) + c._wheel[0] * abs(st.w_good) < c.stop_end_v):
        return True
    return t - ramp.end_t >= c.stop_settle_s


def _go_open_loop(c: SupervisorConfig, st: SupervisorState, ramp: StopRamp) -> StopRamp:
    """A closed-loop stop turns open-loop (S2, S3): from the last good chair inputs, or,
    with a drive model, a new ramp from the predicted velocities at the same deceleration."""
    if c._model is None:
        return ramp._replace(open_loop=True, u0=st.u_good, s0=max(ramp.s, 1e-9))
    v0, w0 = st.pred[1], st.pred[3]
    k = c.open_loop_decel
    tau = max(abs(v0) / (k * c.a_dec), abs(w0) / (k * c.alpha_dec), c.ts)
    lim = c.limits
    sr = max(abs(v0) / (2.0 * tau * tau * lim.jerk_max),
             abs(w0) / (2.0 * tau * tau * lim.angular_jerk_max))
    return StopRamp(open_loop=True, s=1.0, tau=tau, sr=min(1.0, max(sr, 1e-9)), v0=v0, w0=w0,
                    u0=st.u_good, s0=1.0, end_t=None)


def _rolling(c: SupervisorConfig, st: SupervisorState, t: float) -> bool:
    """S18: a stop whose chair is still faster than ``brake_speed`` -- predicted by the drive
    model in an open-loop stop, measured in a closed-loop one: the brake (the end of the
    stop, a latched fault) waits, at most ``latch_extra_s`` after the ramp's end. False
    without a drive model."""
    if c._model is None or st.mode != STOPPING:
        return False
    end = st.stop.end_t
    if end is not None and t - end >= c.latch_extra_s:
        return False
    return abs(st.pred[1] if st.stop.open_loop else st.v_good) > c.brake_speed


# --------------------------------------------------------------------------- the gate

def supervisor_gate(config: SupervisorConfig, state: SupervisorState, decision: Decision,
                    u: Any) -> tuple[float, float, bool, int, SupervisorState]:
    """The last check before ``write``: the command that reaches the motors.

    Parameters
    ----------
    config, state : as for :func:`supervisor_step` (the state it returned)
    decision : this period's :class:`Decision`
    u : the chair inputs (u1, u2) from the drive loops (ignored unless ``decision.drive`` is
        CLOSED)

    Returns
    -------
    (u1, u2, enable, flags, state): zero and ``enable=False`` unless ACTIVE and running or
    stopping. A non-finite or implausible ``u`` (beyond ``output_factor * u_max``) is replaced by
    the last good inputs for this period (flags ``BAD_OUTPUT | HOLD``) and an open-loop stop
    starts the next period (S3); the first command of a run is zero (S1); every command is
    clamped to +-u_max (S4).
    """
    st, d = state, decision
    flags = d.flags
    if d.state != ACTIVE or d.drive == _OFF:
        rest = (st.v_good, st.v_good, st.w_good, st.w_good)  # braked: the model follows
        if st.u_good != (0.0, 0.0) or st.pred != rest:
            st = st._replace(u_good=(0.0, 0.0), pred=rest)
        return 0.0, 0.0, False, flags, st
    umax = config.limits.u_max
    m = config._model
    if d.drive == _OPEN:
        ramp = st.stop
        if m is not None:  # S18: the inputs that decelerate the drive model at a_dec
            track_s = config.open_loop_track_s if ramp.track else 0.0
            fresh = _fresh(config, st, d.t)
            u1, u2 = limit_chair_inputs(_stop_inputs(m, ramp, config.open_loop_fade, st.pred,
                                                     track_s, umax, st.v_good if fresh else 0.0),
                                      umax)
            if fresh and ramp.track:  # S13: a runaway's stop, measured slow: no harder
                # than reverse_brake times the speed (the measurement is trusted there; a
                # stall's frozen counts are not, though their frames are valid)
                u1, u2 = _open_loop_no_reverse(config, st, u1, u2)
        else:
            r = ramp.s / ramp.s0 if ramp.s0 > 0 else 0.0
            u1, u2 = limit_chair_inputs((ramp.u0[0] * r, ramp.u0[1] * r), umax)
        return u1, u2, True, flags, st._replace(u_good=(u1, u2),
                                                pred=_predict(m, st.pred, u1, u2))
    if flags & FLAG_FIRST_ZERO:
        return 0.0, 0.0, True, flags, st._replace(arming=st.arming._replace(first_zero=False),
                                                  u_good=(0.0, 0.0),
                                                  pred=_predict(m, st.pred, 0.0, 0.0))
    good = _plausible_output(config, u)
    if good is None:
        pending = PendingStop(reason=_BAD_OUTPUT if st.pending is None else st.pending.reason,
                              open_loop=True)
        st = _note(st, _BAD_OUTPUT, d.t)._replace(pending=pending)
        u1, u2 = st.u_good
        return u1, u2, True, flags | FLAG_BAD_OUTPUT | FLAG_HOLD, st._replace(
            pred=_predict(m, st.pred, u1, u2))
    u1, u2 = limit_chair_inputs(good, umax)
    if m is not None and d.mode == STOPPING and config.stop_feedforward > 0.0:
        f1, f2 = _stop_feedforward(m, st.stop, config.stop_feedforward,  # S13
                                   config.loop_feedforward, config.open_loop_fade)
        u1, u2 = limit_chair_inputs((u1 + f1, u2 + f2), umax)
    if m is not None:
        zv = m[0] * u1 + m[1] * u2  # the steady-state speed of the inputs (S17)
        g1, g2, cut = _govern(config, st, d.mode == STOPPING, u1, u2, zv)
        away = d.mode == RUNNING and not config.open_loop and _runaway(config, st, zv, cut)
        held = (cut and d.mode == RUNNING and not config.open_loop and _at_command(config, st)
                and (abs(good[0]) >= umax[0] or abs(good[1]) >= umax[1]))
        if away or held or st.governed or st.cutting:
            st = _governed(config, st, d.t, away, held)
        u1, u2 = g1, g2
        if st.pending is not None and st.pending.reason == _RUNAWAY:
            flags |= FLAG_BAD_OUTPUT
    return u1, u2, True, flags, st._replace(u_good=(u1, u2), pred=_predict(
        m, st.pred, u1, u2, (st.v_good, st.w_good)))


def _fresh(c: SupervisorConfig, st: SupervisorState, t: float) -> bool:
    """Whether this period's frame is trusted (S18: the open-loop stop's full braking range
    needs the measurement to say forward; S13: its bound near rest needs it at all)."""
    last = st.last_valid_t
    return not (st.encoder_untrusted or last is None or t - last > 0.5 * c.ts)


def _open_loop_no_reverse(c: SupervisorConfig, st: SupervisorState, u1: float, u2: float
                          ) -> tuple[float, float]:
    """S13 in the open-loop stop of an output that ran away (its measurements trusted):
    the bound of :func:`_no_reverse` on the stop's chair inputs. The stop follows the drive
    model, and a chair that decelerates faster than its model is measured at rest while the
    model still says it rolls: braked on until the predicted standstill, it reversed (the
    physics chair with the small test design, an output pinned at 0.5 m/s: -0.031 m/s)."""
    lo, hi = _no_reverse(c, st, True, -math.inf, math.inf)
    m = c._model
    assert m is not None
    return _speed_within(c, u1, u2, lo, hi, m[0] * u1 + m[1] * u2)


def _speed_within(c: SupervisorConfig, u1: float, u2: float, lo: float, hi: float, zv: float
                  ) -> tuple[float, float]:
    """The chair inputs with their steady-state speed G(0) u (``zv``) kept within [lo, hi]
    (its turn rate kept; unchanged when within)."""
    m = c._model
    assert m is not None
    if lo <= zv <= hi:
        return u1, u2
    out = _from_speeds(m, min(max(zv, lo), hi), m[2] * u1 + m[3] * u2)
    return limit_chair_inputs(out, c.limits.u_max)


def _runaway(c: SupervisorConfig, st: SupervisorState, zv: float, cut: bool) -> bool:
    """S17: the controller's inputs (before the governor) drive the chair away from its
    commanded speed -- the measured speed beyond the command (the drive loops' target, the
    limiter's) by more than ``runaway_speed`` while the inputs' steady-state speed G(0) u
    (``zv``) lies beyond the measured and the predicted speed by a margin for the model's
    uncertain gain (``runaway_push``, ``runaway_speed_push``), on the same side (they keep
    accelerating the chair away from it), or the governor ``cut`` them. A healthy loop's
    saturated acceleration towards its target (the chair below the command: governed, not a
    fault) or its overshoot (inputs already braking towards the command) is not."""
    vc, v, p = st.limiter.v, st.v_good, st.pred[1]
    d = 1.0 if (vc if vc != 0.0 else v) >= 0.0 else -1.0
    ahead = d * (v - vc)  # the chair faster than its command (in the command's direction)
    band = c.runaway_speed
    push = c.runaway_push * max(d * v, d * p, 0.0) + band + c.runaway_speed_push
    return ahead > band and (cut or (d * zv > d * v + push and d * zv > d * p + push))


def _at_command(c: SupervisorConfig, st: SupervisorState) -> bool:
    """The measured speed is not below the commanded one by more than ``runaway_speed``."""
    vc, v = st.limiter.v, st.v_good
    d = 1.0 if (vc if vc != 0.0 else v) >= 0.0 else -1.0
    return d * (v - vc) >= -c.runaway_speed


def _governed(c: SupervisorConfig, st: SupervisorState, t: float, away: bool, held: bool
              ) -> SupervisorState:
    """S17: the controller's inputs ran away from the commanded speed for ``runaway_s``
    (:func:`_runaway`), or the governor kept cutting them as long while one was
    pinned at its limit u_max with the chair at (not below) its command (``held``): a bad
    output -- an open-loop stop starts the next
    period (as after a non-finite output, S3). A cut while the chair is below its command is
    not: the governor keeps the speed within its limit while a healthy loop accelerates at
    its limit towards v_max."""
    n = st.governed + 1 if away else 0
    k = st.cutting + 1 if held else 0
    st = st._replace(governed=n, cutting=k)
    if (max(n, k) >= _periods(c, c.runaway_s)
            and st.pending is None and st.mode == RUNNING):
        st = _note(st, _RUNAWAY, t)._replace(pending=PendingStop(reason=_RUNAWAY,
                                                                  open_loop=True))
    return st


def _predict(m: tuple[float, ...] | None, pred: tuple[float, float, float, float], u1: float,
             u2: float, meas: tuple[float, float] | None = None
             ) -> tuple[float, float, float, float]:
    """One period of the drive model (S17): the steady-state velocities G(0) u through two
    first-order lags per channel, both stages pulled towards the measured velocities
    ``meas`` with the slow observer gain (so the model's error stays bounded over a long run,
    while a measurement that froze cannot pull it along within the checks' windows);
    ``pred`` unchanged without a model."""
    if m is None:
        return pred
    zv, zw = m[0] * u1 + m[1] * u2, m[2] * u1 + m[3] * u2
    v1, v, w1, w = pred
    if meas is not None:
        k = m[14]
        # a measured turn against the predicted one is not pulled in: the S17 turn check
        # compares them (swapped counters dragged the prediction towards the negated turn)
        ev, ew = (meas[0] - v) * k, (meas[1] - w) * k if meas[1] * w >= 0.0 else 0.0
        v1, v, w1, w = v1 + ev, v + ev, w1 + ew, w + ew
    v1 += (zv - v1) * m[8]
    w1 += (zw - w1) * m[10]
    return v1, v + (v1 - v) * m[9], w1, w + (w1 - w) * m[11]


def _from_speeds(m: tuple[float, ...], zv: float, zw: float) -> tuple[float, float]:
    """The chair inputs whose steady-state velocities are (zv, zw): G(0)^-1 (zv, zw)."""
    return m[4] * zv + m[5] * zw, m[6] * zv + m[7] * zw


#: [s] after an open-loop stop's ramp the drive model still rolling is pulled to rest with
#: this time constant (within the ramp's input bounds; its state in the ramp's direction)
_TAIL_S = 0.2


def _stop_inputs(m: tuple[float, ...], ramp: StopRamp, fade: float,
                 pred: tuple[float, float, float, float], track_s: float,
                 umax: tuple[float, float] = (math.inf, math.inf), v_meas: float = 0.0
                 ) -> tuple[float, float]:
    """S18: the open-loop stop as a feed-forward through the drive model: the chair inputs
    whose steady-state velocities make each channel of the model follow the ramp's (v0, w0) s
    (:func:`_follow`: from the model's states, so a chair still accelerating when the stop
    begins -- an output that ran away -- is braked at once), never more than the ramp ahead;
    a braking input never beyond the one that would hold the starting velocities reversed,
    except in the stop of an output that ran away (``track_s`` > 0) while the drive model and
    the measured speed ``v_meas`` both say the chair still rolls in the stop's direction: then
    the speed channel may brake with the full input range (+-``umax``; a sluggish drive
    cannot follow the ramp otherwise); zero at the ramp's end (the brakes come at the
    predicted standstill, :func:`_rolling`) -- unless the model still rolls then (a braking
    input held at its bound lets a sluggish drive lag the ramp): it is pulled to rest within
    those same bounds (:data:`_TAIL_S`), never beyond it."""
    s = ramp.s
    if s <= 0.0:
        zw = _follow(ramp.w0, 0.0, 0.0, pred[2], pred[3], m[17], m[18], _TAIL_S, floor=-1.0)
        zv = _follow(ramp.v0, 0.0, 0.0, pred[0], pred[1], m[15], m[16], _TAIL_S, floor=-1.0)
        return _from_speeds(m, zv, zw)
    rate = 1.0 / ramp.tau if s >= ramp.sr else math.sqrt(s / ramp.sr) / ramp.tau
    # the lead fades out over the last ``fade`` m/s: the model's inner states are near zero
    # when the brakes (or a device's zero set-point) take over -- no roll-back
    rate *= min(1.0, s * abs(ramp.v0) / fade) if fade > 0.0 else 1.0
    free = track_s > 0.0 and ramp.v0 * pred[1] > 0.0 and ramp.v0 * v_meas > 0.0
    zw = _follow(ramp.w0, s, rate, pred[2], pred[3], m[17], m[18], track_s)
    zv = _follow(ramp.v0, s, rate, pred[0], pred[1], m[15], m[16], track_s,
                 floor=-math.inf if free else -1.0)
    if free:
        lo, hi = _speed_range(m, zw, umax)
        zv = min(max(zv, lo), hi)
    return _from_speeds(m, zv, zw)


def _stop_feedforward(m: tuple[float, ...], ramp: StopRamp, gain: float, static: bool,
                      fade: float) -> tuple[float, float]:
    """S13: what a closed-loop stop adds to the drive loops' chair inputs: ``gain`` times the
    change of the open-loop stop's feed-forward since the stop began, G(0)^-1 of
    ``(r - r0) + (tau1 + tau2) r'`` per channel (the ramp r = r0 s and its rate r', the drive
    model's lags); ``static``: the loops feed their target forward themselves (a design's
    static reference feed-forward follows r - r0), only the lead ``(tau1 + tau2) r'`` is added.
    The loops' outputs held the chair at r0 when the stop began; with this added they only
    correct what the model does not know (a slope, a chair faster or slower than the model)
    instead of lagging the ramp by its rate times their own lag, and their integrators see
    that correction only (no wind-up). Nothing added at the start but the lead, which fades
    out over the last ``fade`` m/s of the ramp as the open-loop stop's does (the model's lags
    are the plant's slowest: a plant that answers faster than them, led all the way, would
    overshoot the ramp and reverse)."""
    if ramp.v0 == 0.0 and ramp.w0 == 0.0:
        return 0.0, 0.0
    s = ramp.s
    rate = 1.0 / ramp.tau if s >= ramp.sr else math.sqrt(s / ramp.sr) / ramp.tau
    rate *= min(1.0, s * abs(ramp.v0) / fade) if fade > 0.0 else 1.0
    drop = 0.0 if static else s - 1.0
    zv = gain * ramp.v0 * (drop - m[12] * rate)
    zw = gain * ramp.w0 * (drop - m[13] * rate)
    return _from_speeds(m, zv, zw)


def _speed_range(m: tuple[float, ...], zw: float, umax: tuple[float, float]
                 ) -> tuple[float, float]:
    """The steady-state speeds zv whose chair inputs G(0)^-1 (zv, zw) lie within +-umax
    (an empty range when zw alone needs more: then the inputs are clamped as they are)."""
    lo, hi = -math.inf, math.inf
    for a, b, top in ((m[4], m[5], umax[0]), (m[6], m[7], umax[1])):
        if a == 0.0:
            continue
        e1, e2 = (-top - b * zw) / a, (top - b * zw) / a
        lo, hi = max(lo, min(e1, e2)), min(hi, max(e1, e2))
    return (lo, hi) if lo <= hi else (0.0, 0.0)


def _follow(r0: float, s: float, rate: float, x1: float, x: float, tau1: float, tau2: float,
            track_s: float, floor: float = -1.0) -> float:
    """The steady-state speed that makes one channel of the drive model (two first-order
    lags, tau1 then tau2, states x1 and x) follow the ramp r = r0 s (r' = -r0 rate): the
    lead ``r + (tau1 + tau2) r'`` when ``track_s`` is 0 (every stop but a runaway's: the
    inner states reach zero with the ramp, no roll-back on a drive that coasts); otherwise
    a cascade on the model's states that pulls x onto the ramp with the time constant
    ``track_s`` (x' = r' + (r - x) / track_s; the first stage likewise onto the value giving
    that: a chair still accelerating when the stop began is braked at once); clamped to
    [floor |r0|, |r0| s] in r0's direction (``floor`` -1: never beyond the starting speed
    reversed; 0 when r0 is 0)."""
    if r0 == 0.0:
        return 0.0
    r, dr = r0 * s, -r0 * rate
    if track_s <= 0.0:
        z = r + (tau1 + tau2) * dr  # the lead: a two-lag channel on the ramp follows it
    else:
        if tau2 > 0.0:  # the first stage's value that moves x as wanted
            x1d = x + tau2 * (dr + (r - x) / track_s)
        else:
            x1, x1d = x, r
        z = x1 + tau1 * (dr + (x1d - x1) / track_s) if tau1 > 0.0 else x1d
    lead = z / r0
    return r0 * min(max(lead, floor), s)


def _govern(c: SupervisorConfig, st: SupervisorState, stopping: bool, u1: float, u2: float,
            zv: float) -> tuple[float, float, bool]:
    """S17 governor on the measured (and predicted) speed: the steady-state speed of the chair
    inputs, G(0) u, is kept within ``v_max + governor_gain (v_max - |v|)`` (at v_max: v_max;
    beyond it less), whatever the controller outputs; slower than ``reverse_speed_slow`` in
    a closed-loop stop, or ``reverse_speed_path`` while RUNNING (the end of the path, a
    stop-and-turn corner), it brakes no harder than ``reverse_brake`` times the measured
    speed against the direction of travel (the stop's, or the path's): the chair comes to
    rest without reversing (S13) -- in a stop plus ``slope_gain`` times the speed by which
    the chair, still rolling in that direction, outruns the drive model's prediction (a
    slope keeps it rolling: braking against it is allowed). Returns
    (u1, u2, whether the speed limit cut them); ``zv``: their steady-state speed G(0) u."""
    v_max = c.limits.v_max
    speed = max(abs(st.v_good), abs(st.pred[1]))
    top = max(0.0, v_max + c.governor_gain * (v_max - speed))
    lo, hi = _no_reverse(c, st, stopping, -top, top)
    u1, u2 = _speed_within(c, u1, u2, lo, hi, zv)
    return u1, u2, abs(zv) > top  # ([lo, hi] is within [-top, top])


def _no_reverse(c: SupervisorConfig, st: SupervisorState, stopping: bool, lo: float,
                hi: float) -> tuple[float, float]:
    """S13: the range [lo, hi] of the chair inputs' steady-state speed, narrowed so that a
    chair measured slower than ``reverse_speed_slow`` in a stop (``reverse_speed_path``
    while RUNNING, in the path's direction) is braked no harder than ``reverse_brake`` times
    that speed -- never against the direction of travel once at rest -- plus, in a stop, the
    slope allowance (see :func:`_govern`). Needs a trusted measured speed."""
    v0 = st.stop.v0
    d = (0.0 if abs(v0) <= c.stop_rest_v else math.copysign(1.0, v0)) if stopping \
        else st.path_dir
    if d and d * st.v_good < (c.reverse_speed_slow if stopping else c.reverse_speed_path):
        # S13: slow: brake no harder than reverse_brake times the speed (never against the
        # direction of travel once at rest)
        floor = -c.reverse_brake * max(d * st.v_good, 0.0)
        # ... unless, in a stop, something the drive model does not know (a slope) keeps the
        # chair rolling faster than it predicts: braking against that is allowed, reversing is
        # not (not while RUNNING: a chair slower than its model there is no slope)
        ahead = d * st.v_good - max(d * st.pred[1], 0.0) - c.slope_band
        if (stopping or abs(st.wt_good) > c.turn_slope_w) and ahead > 0.0 \
                and d * st.v_good > c.slope_band:
            floor -= c.slope_gain * ahead
        if d > 0.0:
            lo = max(lo, floor)
        else:
            hi = min(hi, -floor)
    return lo, hi


def _plausible_output(config: SupervisorConfig, u: Any) -> tuple[float, float] | None:
    """The controller's chair inputs as floats, or None when non-finite or beyond
    ``output_factor * u_max`` (S3)."""
    try:
        u1, u2 = float(u[0]), float(u[1])
    except (TypeError, ValueError, IndexError):
        return None
    b = config._bounds
    if math.isfinite(u1) and math.isfinite(u2) and abs(u1) <= b.output_1 and abs(u2) <= b.output_2:
        return u1, u2
    return None
