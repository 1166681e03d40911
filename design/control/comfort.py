"""Passenger comfort: the ONE definition of a speed step's overshoot, and the amplitudes swept.

Every figure of overshoot the toolbox prints -- the ``train`` table, the design report, the
benchmarks, the sweeps -- is :func:`overshoot_pct` of a response to a step, so the same
controller never shows two different overshoots. A check at one amplitude says little: at
half of v_max the chair's inputs saturate and hide the loop's overshoot, while the small steps
a chair makes all day show it whole (docs/design-notes.md). So the comfort bounds are met on steps of every amplitude of
:data:`COMFORT_AMPLITUDES` (fractions of v_max, and of w_max), raw and through the motion
limiter (:func:`chairpilot.design.control.evaluation.comfort_figures`).

numpy only.

Example
-------
>>> import numpy as np
>>> float(overshoot_pct(np.array([0.0, 0.6, 1.1, 1.0]), 1.0))
10.000000000000009
"""

from __future__ import annotations

import numpy as np

__all__ = ["overshoot_pct", "COMFORT_AMPLITUDES"]

#: step sizes of the comfort sweep, as fractions of the loop's range (v_max, w_max)
COMFORT_AMPLITUDES = (0.02, 0.1, 0.5, 1.0)


def overshoot_pct(response: np.ndarray, final: float | np.ndarray, *, axis: int = 0
                  ) -> np.ndarray:
    """Overshoot [%] of a step response past its final target: ``100 max(0, max(sign(final)
    y) - |final|) / |final|`` along ``axis`` (time); 0 when the response stays below it.

    Parameters
    ----------
    response : ndarray
        the measured output, time along ``axis`` [m/s or rad/s].
    final : float or ndarray
        the step's final target (non-zero), broadcast against the reduced shape.
    """
    y = np.asarray(response, dtype=float)
    f = np.asarray(final, dtype=float)
    peak = np.max(np.sign(f) * y if f.ndim == 0 else
                  np.sign(np.expand_dims(f, axis)) * y, axis=axis)
    return np.maximum(peak - np.abs(f), 0.0) / np.abs(f) * 100.0
