"""The bounds every drive-level controller is designed to and accepted against (one place).

The neural pair (:mod:`chairpilot.design.control.training`), the PID synthesis (:mod:`chairpilot.design.control.pid`) and the S9
acceptance gate (:mod:`chairpilot.design.control.acceptance`, through :mod:`chairpilot.design.control.evaluation`) all read these
constants, so that the NN and the PID baseline are designed under the SAME bounds and compared
like for like.

Robustness
----------
:data:`MS_MAX` = 1.8: the sensitivity peak ``max |1 / (1 + L(e^{jwT}))|`` of each loop on every
plant of the uncertainty family. It implies a phase margin >= 2 asin(1 / (2 Ms)) = 32.3 deg and
a gain margin >= Ms / (Ms - 1) = 7.0 dB, inside the gate's 30 deg / 6 dB. The PID synthesis
bounds it on the family; the neural pair is trained with it at the zero-error linearisation AND
at the linearisations at constant errors up to :data:`NN_ERROR_RANGE` of each loop's range
(the network's local gains change with the error: tanh' < 1); the gate checks the local
linearisation at every operating point the network met in the nonlinear simulations
(:func:`chairpilot.design.control.evaluation.nn_operating_margins`).

Passenger comfort
-----------------
:data:`OVERSHOOT_MAX_PCT` = 10 %: the chair's speed v (and its turn rate omega) must not pass
a requested new speed by more than 10 % of the step, at every step size of
:data:`chairpilot.design.control.comfort.COMFORT_AMPLITUDES`. Checked on the nominal chair, with the runtime's structure
(reference feed-forward included), on two kinds of step: the evaluation's raw step of the
target (the loop's own step response) and the commanded step -- the same request passed
through the runtime's motion limiter (:func:`chairpilot.runtime.limits.limit_velocity`), which is what the
drive loops actually receive on the chair. The family's largest overshoot is reported next to
it (not bounded: with the static feed-forward ``1 / p(0)``, a chair whose gain is 20 % above
nominal gets 20 % too much feed-forward, and no loop within :data:`MS_MAX` takes all of it back
before the peak).

The turn-rate loop (omega) is bounded like the v loop (:data:`OVERSHOOT_BOUNDED`): a passenger
feels a turn-rate overshoot as a jerk of the turn, whatever the loop it comes from. With the
static feed-forward, the heading lost at each corner while omega lags its target (the chair's
lag, about 0.7 s on the paper's chair) has to be caught up, and an unbounded omega loop catches
it up by overshooting (measured on the paper's chair: 39.5 % for the network, 42.6 % for the
PID at the small steps); bounded, the omega loops are softer and the corner is caught up by the
tracker instead, whose gains and tasks' speed are chosen for these loops on the closed loop
(:mod:`chairpilot.design.control.tracker`; docs/design-notes.md).

Jerk: the chair's realised jerk ``|d^2 v / dt^2|`` (and ``|d^2 omega / dt^2|``) on the commanded
steps, nominal chair, must stay within the chair's own jerk limits of the model file
(``[limits] jerk_max``, ``angular_jerk_max``; 4 m/s^3 and 10 rad/s^3 for the paper's chair),
times :data:`JERK_FACTOR` = 1: the loop must not make the chair jerk harder than the limits its
motion limiter imposes on every target and on every controlled stop. Where that number comes
from, honestly:

* ISO 2631-1 (whole-body vibration) gives no jerk limit: it rates frequency-weighted
  acceleration (its comfort table starts at "not uncomfortable" below 0.315 m/s^2 r.m.s.);
  it cannot justify a jerk value.
* Reviews of passenger response to longitudinal acceleration transients (Hoberock 1977,
  public transport) conclude that the studies do not allow a conclusive acceptable
  acceleration-jerk profile; a motion-base study of car occupants (de Winkel et al. 2023,
  jerks 0.5-15 m/s^3) found discomfort driven mainly by the acceleration amplitude, with
  shorter (higher-jerk) pulses rated no worse.
* Driver-assistance standards bound jerk for road vehicles (ISO 15622, adaptive cruise
  control, limits the average rate of change of automatic deceleration to a few m/s^3 over
  1 s); they are not wheelchair limits.
* No wheelchair standard we know of (ISO 7176) sets a comfort jerk limit.

So no published value fixes a comfort jerk for a seated wheelchair rider, and we do not invent
one (2 m/s^3 is a value often quoted for ride comfort, but we found no source that establishes
it for a wheelchair): the bound is the chair's declared jerk limit, which a user sets in the
model file, and the measured jerks are reported so that a stricter value can be judged.
The jerk is computed exactly from the continuous-time chair between samples (module
:mod:`chairpilot.design.control.evaluation`), not from a finite difference of sampled speeds.

Integral action
---------------
:data:`INTEGRAL_TIME_MAX_S` = 8 s: every loop keeps integral action with an integral time
``Ti = kp / ki <= 8 s`` (for the network: of its zero-error linearisation). With the static
feed-forward the nominal chair needs no integral action, so a loop optimised for the step
responses alone drops it (ki driven towards zero: a marginally stable loop,
docs/design-notes.md); but a slope, a load or a chair whose gain is off nominal leaves a steady error that only
the integral removes, with a time constant of about Ti. The comfort bounds push the other way
(the integral's recovery after a step is what overshoots), so both designs get the same floor.

Acceleration is bounded by the motion limiter on the targets (``a_max``, 0.8 m/s^2 for the
paper's chair) and reported, not re-bounded here.
"""

from __future__ import annotations

__all__ = ["MS_MAX", "MS_TOLERANCE", "OVERSHOOT_MAX_PCT", "OVERSHOOT_BOUNDED", "JERK_FACTOR",
           "NN_ERROR_RANGE",
           "COMFORT_STEP", "INTEGRAL_TIME_MAX_S", "SQUARE_MAX_CROSS_TRACK_M",
           "DOOR_MIN_CLEARANCE_M", "TASKS", "METRIC_NAMES"]

MS_MAX = 1.8  # sensitivity-peak bound of every loop on every family plant (NN and PID)
MS_TOLERANCE = 0.03  # the gate's allowance: the bound is designed on coarser frequency grids
OVERSHOOT_MAX_PCT = 10.0  # largest overshoot of a velocity step, nominal chair [%]
OVERSHOOT_BOUNDED = (True, True)  # which loops (v, omega) the overshoot bound applies to
JERK_FACTOR = 1.0  # realised jerk <= JERK_FACTOR x the model's jerk_max / angular_jerk_max
NN_ERROR_RANGE = 0.4  # the NN is trained with Ms <= MS_MAX at constant errors up to this
#                        fraction of its loop's range (v_max, w_max)
COMFORT_STEP = 0.5  # size of the comfort steps, as a fraction of the loop's range
INTEGRAL_TIME_MAX_S = 8.0  # integral time kp / ki of every loop at most this [s]

# the reference tasks' acceptance bounds (every plant: the nominal chair and the family)
SQUARE_MAX_CROSS_TRACK_M = 0.03  # [m] the square's max cross-track error
DOOR_MIN_CLEARANCE_M = 0.08  # [m] footprint-to-frame clearance at the door
#: task -> (bounded metric, bound [m], the bound is an upper bound)
TASKS = {"square": ("max_cross_track_m", SQUARE_MAX_CROSS_TRACK_M, True),
         "door": ("min_door_clearance_m", DOOR_MIN_CLEARANCE_M, False)}
#: a bounded metric's name in the acceptance's reasons
METRIC_NAMES = {"max_cross_track_m": "max cross-track", "min_door_clearance_m": "door clearance"}
