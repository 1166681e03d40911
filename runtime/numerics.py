"""One formula, two number systems: the numerics shared by the runtime kernels.

The runtime's kernels -- the tracking law (:mod:`chairpilot.runtime.tracker`), the motion limits
(:mod:`chairpilot.runtime.limits`) and the pose update (:mod:`chairpilot.runtime.odometry`) -- exist once. Each is
written against a tiny *ops namespace* passed as ``ops=``, which supplies the few functions
whose implementation differs between number systems (:data:`OPS_FUNCTIONS`: ``where``,
``clip``, ``abs``, ``sqrt``, ``floor``, ``sin``, ``cos``, ``copysign``, ``remainder``, the
conversions and the guards ``any``/``all``); plain arithmetic and comparisons are written as
they are, because Python floats and numpy arrays both support them.

* :data:`SCALAR` (the default) -- one chair, Python floats: ``math`` and builtins. This is the
  chair's hot path (every 20 ms), so a select is a conditional expression
  (``where(c, a, b) = a if c else b``), never a numpy call on a float (``np.where`` or
  ``np.clip`` on Python floats cost microseconds).
* :data:`BATCH` -- a leading batch axis, numpy arrays: a select is ``np.where``. The Monte Carlo
  engine (:mod:`chairpilot.simulation.batch`) steps a thousand simulated chairs with the very functions
  the chair runs: ``tracker_step(gains, (x, y, theta), ref, ops=BATCH)`` with three (N,)
  arrays, ``limit_velocity(lim, state, v, w, dt, scale=s, ops=BATCH)`` with an array state
  (``limiter_init(batch_shape=(N,))``), ``pose_update(pose, ds, dth, ops=BATCH)``.
* CasADi (symbolic, for gradients) lives in the design stage (``design/calibration/square.py``): the
  runtime never imports casadi. :func:`ops_namespace` builds that namespace too, with
  ``casadi.if_else`` as ``where``; its guards answer "undecided", so a kernel keeps its general
  branch for a symbol.

A namespace is a module object, not a dataclass instance: CPython 3.11 specialises
``namespace.function(...)`` calls on modules only, so ``ops.sin(x)`` costs what ``math.sin(x)``
costs (measured: on an instance each call was ~15 ns slower, which made the 20 ms loop step
measurably slower).

A kernel written this way gives the SAME BITS for a chair alone and for that chair inside a
batch (tested along a whole square in ``tests/simulation/test_batch.py``), because it keeps to
these rules:

1. Only operations that are exact or correctly rounded in both systems: ``+ - * /``,
   comparisons, ``abs``, ``copysign``, ``sqrt``, ``floor`` (of values >= 0: ``math.floor``
   gives an int), and ``sin``/``cos`` (numpy's float64 sin and cos give libm's bits on the
   supported platforms; a test checks it). Not ``hypot``, ``exp`` or ``tanh`` (numpy's SIMD
   versions differ from ``math`` in the last bit), and no ``np.minimum``/``np.maximum``/
   ``np.clip`` (their treatment of NaN and signed zeros is not the conditional expression's):
   minima, maxima and clips are written as selects.
2. Branches are selects: ``ops.where(cond, a, b)`` evaluates both sides, so both must be safe
   (a division gets a denominator that cannot be 0 where its result is discarded, which also
   keeps Python floats from raising ZeroDivisionError). Control flow is allowed only on
   data-independent arguments (a method name) or on an ``ops.any(...)`` / ``ops.all(...)``
   guard that skips work whose result every element would discard anyway: the limiter's
   bisection, a clip where nothing is out of range, a branch of :func:`sinc` that no angle
   takes. For one chair such a guard is one C call (``bool``) instead of a Python call per
   select and it skips the branch not taken, which keeps the hot path as fast as the
   hand-written branches it replaces (measured with ``benchmarks/bench_runtime_step.py``).
3. No reductions along the batch axis: every element is computed alone.
4. Constants are named once (here and in the kernels' modules), never repeated as literals.

The functions of this module are the ONE :func:`wrap_angle` (convention (-pi, pi]) and the ONE
:func:`sinc` (one cut-off, :data:`SINC_CUTOFF`) of the project.

Example
-------
>>> import numpy as np
>>> wrap_angle(-math.pi), wrap_angle(3 * math.pi)
(3.141592653589793, 3.141592653589793)
>>> wrap_angle(np.array([-math.pi, 4.0]), BATCH).tolist() == [math.pi, 4.0 - TWO_PI]
True
>>> sinc(0.0), sinc(np.zeros(2), BATCH).tolist()
(1.0, [1.0, 1.0])
"""

from __future__ import annotations

import math
import operator
from types import ModuleType
from typing import Any, Callable

import numpy as np

__all__ = ["Ops", "OPS_FUNCTIONS", "ops_namespace", "SCALAR", "BATCH", "Real", "TWO_PI",
           "SINC_CUTOFF", "wrap_angle", "sinc", "stop_distance"]

#: A number of the kernels: a Python float for one chair, an ndarray whose leading axes are the
#: batch for a batch. (Typed Any: a kernel's result is a float exactly when its inputs are, which
#: a static type cannot say without an overload per kernel.)
Real = Any

TWO_PI = 2.0 * math.pi  # exactly 2 * math.pi: half of it is math.pi
#: below this |a|, sin(a)/a is 1 - a^2/6 (the next term, a^4/120 < 1e-18, is below round-off;
#: the cut-off keeps CasADi's derivative of sin(a)/a away from its cancellation near 0)
SINC_CUTOFF = 1e-4
_PI, _MINUS_PI = math.pi, -math.pi


#: what every ops namespace provides, with its meaning
OPS_FUNCTIONS = {
    "real": "x as this system's real number (float, float ndarray, or the symbol itself)",
    "real_or_zero": "as real, but 0 for NaN and for what is not a number (a request from a "
                    "broken controller: stop)",
    "abs": "|x|",
    "sqrt": "square root",
    "floor": "floor; may be an integral value of another type (math.floor gives an int, exact "
             "for the magnitudes the kernels meet)",
    "sin": "sine", "cos": "cosine",
    "copysign": "copysign(x, s): |x| with the sign (bit) of s",
    "remainder": "remainder(a, b) for b > 0: a - n b for an integer n, in [-b/2, b/2], exact",
    "where": "where(cond, a, b): a where cond holds, else b (both already evaluated)",
    "clip": "clip(x, lo, hi) = where(x < lo, lo, where(x > hi, hi, x)) (NaN passes through)",
    "not_": "logical not of a condition (& and | work on both systems' conditions)",
    "any": "whether a condition holds anywhere (a guard)",
    "all": "whether a condition holds everywhere (a guard)",
}

#: An ops namespace: a module object holding the functions named in :data:`OPS_FUNCTIONS`.
#: (A module, not a dataclass instance: CPython 3.11 specialises ``namespace.function(...)`` on
#: modules only, which makes it as fast as ``math.sin(...)`` on the hot path.)
Ops = ModuleType


def ops_namespace(name: str, doc: str, **functions: Callable[..., Any]) -> Ops:
    """A new ops namespace ``name`` with exactly the functions of :data:`OPS_FUNCTIONS`.

    Raises
    ------
    TypeError
        if a function is missing or one is not an ops function.
    """
    missing = sorted(OPS_FUNCTIONS.keys() - functions.keys())
    unknown = sorted(functions.keys() - OPS_FUNCTIONS.keys())
    if missing or unknown:
        raise TypeError(f"ops namespace {name!r}: missing {missing}, unknown {unknown}")
    ns = ModuleType(name, doc)
    for key in OPS_FUNCTIONS:
        setattr(ns, key, functions[key])
    return ns


# --------------------------------------------------------------------------- one chair

def _float_or_zero(x: Any) -> float:
    try:
        x = float(x)
    except (TypeError, ValueError):
        return 0.0
    return x if x == x else 0.0


def _select(c: bool, a: Any, b: Any) -> Any:
    return a if c else b


def _clip_scalar(x: float, lo: float, hi: float) -> float:
    return lo if x < lo else (hi if x > hi else x)


SCALAR = ops_namespace(
    "scalar", "One chair: Python floats (math and builtins).",
    real=float, real_or_zero=_float_or_zero, abs=abs, sqrt=math.sqrt, floor=math.floor,
    sin=math.sin, cos=math.cos, copysign=math.copysign, remainder=math.remainder, where=_select,
    clip=_clip_scalar, not_=operator.not_, any=bool, all=bool)


# --------------------------------------------------------------------------- a batch

def _as_float_array(x: Any) -> np.ndarray:
    return np.asarray(x, dtype=float)


def _remainder_array(a: Any, b: float) -> np.ndarray:
    """IEEE remainder of float arrays, exactly (as ``math.remainder`` away from the ties).

    ``fmod`` is exact and lies in (-b, b); moving it by b into [-b/2, b/2] is exact too
    (Sterbenz: the operands are within a factor 2 of each other).
    """
    r = np.fmod(a, b)
    half = 0.5 * b
    return np.where(r > half, r - b, np.where(r < -half, r + b, r))


def _array_or_zero(x: Any) -> np.ndarray:
    x = np.asarray(x, dtype=float)
    return np.where(x == x, x, 0.0)


def _clip_array(x: Any, lo: Any, hi: Any) -> np.ndarray:
    return np.where(x < lo, lo, np.where(x > hi, hi, x))


def _any_array(c: Any) -> bool:
    """Whether condition ``c`` holds anywhere (``np.any``; counting is the cheaper call)."""
    return np.count_nonzero(c) != 0


def _all_array(c: Any) -> bool:
    """Whether condition ``c`` holds everywhere (``np.all``; counting is the cheaper call)."""
    return np.count_nonzero(c) == np.size(c)


BATCH = ops_namespace(
    "batch", "A batch of chairs: numpy arrays along leading axes.",
    real=_as_float_array, real_or_zero=_array_or_zero, abs=np.abs, sqrt=np.sqrt, floor=np.floor,
    sin=np.sin, cos=np.cos, copysign=np.copysign, remainder=_remainder_array, where=np.where,
    clip=_clip_array, not_=np.logical_not, any=_any_array, all=_all_array)


# --------------------------------------------------------------------------- the shared functions

def wrap_angle(a: Real, ops: Ops = SCALAR) -> Real:
    """``a`` wrapped to (-pi, pi] [rad] (exact: ``a - 2 pi n`` for an integer n).

    Parameters
    ----------
    a : float or ndarray
        Angle [rad] (finite; NaN stays NaN).
    ops : Ops
        :data:`SCALAR` for a float, :data:`BATCH` for an array.
    """
    w = ops.remainder(a, TWO_PI)  # in [-pi, pi]
    tie = w == _MINUS_PI
    return ops.where(tie, _PI, w) if ops.any(tie) else w


def sinc(a: Real, ops: Ops = SCALAR) -> Real:
    """sin(a)/a [-], 1 at a = 0, accurate near 0 (``1 - a^2/6`` below :data:`SINC_CUTOFF`).

    Not numpy's normalised ``np.sinc`` (sin(pi x)/(pi x)).
    """
    small = ops.abs(a) < SINC_CUTOFF
    if not ops.any(small):
        return ops.sin(a) / a
    if ops.all(small):  # (straight driving: every angle is exactly 0)
        return 1.0 - a * a / 6.0
    safe = a + small  # a itself where it is used (|a| >= the cut-off), near 1 (not 0) elsewhere
    return ops.where(small, 1.0 - a * a / 6.0, ops.sin(safe) / safe)


def stop_distance(a: Real, dt: float, jerk: float, *, ops: Ops = SCALAR) -> Real:
    """How far a jerk-limited channel still moves if its acceleration ``a`` is ramped to 0 at
    the jerk limit (the motion limiter's stop point; :mod:`chairpilot.runtime.limits`).

    Discrete: accelerations a - jT, a - 2jT, ... (clipped at 0) each held for one period ``dt``
    [s]. Units follow the channel (m/s for v with a in m/s^2 and jerk in m/s^3).
    """
    j = jerk * dt
    aa = ops.abs(a)
    m = ops.floor(aa / j)
    return ops.copysign(dt * (m * aa - 0.5 * j * m * (m + 1)), a)  # (a distance >= 0)
