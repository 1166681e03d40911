"""The drive level in closed loop with the sampled chair: the one simulation of the velocity loops.

Every simulation of the drive loops -- the design-stage evaluation, the training episodes, the
Monte Carlo and tracking experiments -- runs this module: the runtime's drive step
(:func:`chairpilot.runtime.drive.drive_step`: neural or PID loops, anti-windup, feed-forward, compensator
K = D V, saturation) on the exact sampled chair (:func:`chairpilot.simulation.plant.plant_step`). Nothing here
re-implements a piece of either.

One period k (:func:`drive_loop_step`):

1. the drive step acts on the targets and on the measurement of sample k and gives the chair's
   two inputs u(k) (saturated at ``u_max``);
2. the sampled chair holds u(k) over the period: ``x(k+1) = A x(k) + B sat(u(k))``;
3. the measurement of sample k+1 is formed from the chair's output ``y(k+1) = C x(k+1)``:
   ``y(k+1)`` itself (``period_mean=False``, the sampled output: the design stage's model of
   the loops), or the mean over the period ending at sample k+1, ``(y(k) + y(k+1)) / 2``
   (``period_mean=True``, trapezoidal: what wheel encoders report, the change of the wheel
   angles over Ts).

The step broadcasts like the drive step: one chair (an unstacked plant, any ``batch_shape`` of
chairs that share it) or a stack of N plants (:meth:`chairpilot.simulation.plant.SampledPlant.stack`, batch
shape ``(N,)``), so a whole plant family runs in one vectorised call. numpy only.

Example
-------
A PI pair on the paper's chair (identity compensator), a 0.5 m/s step for 10 s:

>>> import numpy as np
>>> from chairpilot.runtime.model import load_model
>>> from chairpilot.simulation.plant import SampledPlant
>>> m = load_model()
>>> sp = SampledPlant.from_plant(m.plant, m.ts, u_max=m.limits.u_max)
>>> z = np.zeros
>>> coeffs = DriveCoeffs(controller="pid", adapt=False, ts=m.ts, u_max=m.limits.u_max,
...                      kp=[0.5, 0.3], ki=[2.0, 1.5], kd=z(2), jacobian=z(2),
...                      hidden=(z((0, 3)),) * 2, output=(z(0),) * 2,
...                      input_scale=(np.ones(3),) * 2, learning_rate=0.0, weight_bound=1.0,
...                      comp_A=z((0, 0)), comp_B=z((0, 2)), comp_C=z((2, 0)),
...                      comp_D=np.eye(2), comp_sign=np.ones(2))
>>> run = simulate_drive(DriveLoop(coeffs, sp), np.tile([0.5, 0.0], (500, 1)))
>>> run.measured.shape, run.command.shape
((500, 2), (500, 2))
>>> bool(np.all(np.abs(run.measured[-1] - [0.5, 0.0]) < 1e-3))  # (v, omega) settled at 10 s
True
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from chairpilot.runtime.drive import DriveCoeffs, DriveState, drive_init, drive_step

from .plant import SampledPlant, plant_init, plant_output, plant_step

__all__ = ["DriveLoop", "DriveLoopState", "DriveRun", "drive_loop_init", "drive_loop_step",
           "simulate_drive"]


@dataclass(frozen=True)
class DriveLoop:
    """The closed drive loop: drive coefficients, the sampled chair(s), the measurement model.

    Attributes
    ----------
    coeffs : DriveCoeffs
        the drive level (:func:`chairpilot.runtime.drive.drive_coeffs`, or training coefficients).
    plant : SampledPlant
        one sampled chair, or a stack of N (then every state has batch shape ``(N,)``).
    period_mean : bool
        measure the mean output over the period ending at each sample (trapezoidal,
        ``(y(k-1) + y(k)) / 2``, as the wheel encoders do) instead of the sampled output y(k).
    """

    coeffs: DriveCoeffs
    plant: SampledPlant
    period_mean: bool = False


class DriveLoopState(NamedTuple):
    """State of the closed drive loop at sample k; every array has the batch shape in front.

    Attributes
    ----------
    drive : DriveState
        the drive level's state (:mod:`chairpilot.runtime.drive`).
    plant : ndarray, (..., n)
        the sampled chair's state x(k).
    output : ndarray, (..., 2)
        the chair's output at sample k, ``y(k) = C x(k)``: (v [m/s], omega [rad/s]).
    measured : ndarray, (..., 2)
        what the drive loops measure at sample k [m/s, rad/s] (``output``, or the period mean).
    """

    drive: DriveState
    plant: np.ndarray
    output: np.ndarray
    measured: np.ndarray

    @property
    def batch_shape(self) -> tuple[int, ...]:
        """The leading batch shape (``()`` for one chair, ``(N,)`` for a stack of N plants)."""
        return self.drive.batch_shape


class DriveRun(NamedTuple):
    """A recorded run of :func:`simulate_drive` (n periods).

    Attributes
    ----------
    measured : ndarray, (n, ..., 2)
        the measurement the drive loops acted on in period k [m/s, rad/s].
    command : ndarray, (n, ..., 2)
        the chair inputs u(k) the drive level output in period k (saturated) [input units].
    state : DriveLoopState
        the state after the last period.
    """

    measured: np.ndarray
    command: np.ndarray
    state: DriveLoopState


def _batch_shape(plant: SampledPlant, batch_shape: tuple[int, ...]) -> tuple[int, ...]:
    """The batch shape of a loop over ``plant``: ``(N,)`` for a stack, else ``batch_shape``."""
    n = plant.n_plants
    if n is None:
        return tuple(batch_shape)
    if tuple(batch_shape) not in ((), (n,)):
        raise ValueError(f"a stack of {n} plants has batch shape ({n},), not "
                         f"{tuple(batch_shape)}")
    return (n,)


def drive_loop_init(loop: DriveLoop, batch_shape: tuple[int, ...] = ()) -> DriveLoopState:
    """The loop at rest: drive state of :func:`chairpilot.runtime.drive.drive_init`, the chair at rest.

    Parameters
    ----------
    loop : DriveLoop
    batch_shape : tuple of int
        chairs driven in parallel by an unstacked plant (ignored for a stack, whose batch shape
        is ``(N,)``).

    Raises
    ------
    ValueError
        if ``batch_shape`` contradicts the stack's size.
    """
    b = _batch_shape(loop.plant, batch_shape)
    x = plant_init(loop.plant, () if loop.plant.n_plants else b)
    y = plant_output(loop.plant, x)
    return DriveLoopState(drive_init(loop.coeffs, b), x, y, y)


def drive_loop_step(loop: DriveLoop, state: DriveLoopState, target, *, learn: bool = True
                    ) -> tuple[np.ndarray, DriveLoopState]:
    """One period of the closed drive loop (module docstring).

    Parameters
    ----------
    loop : DriveLoop
    state : DriveLoopState
        the loop at sample k (not modified).
    target : array_like, (..., 2)
        velocity targets (v [m/s], omega [rad/s]) of period k, broadcast to the batch.
    learn : bool
        online learning of the neural weights (as :func:`chairpilot.runtime.drive.drive_step`).

    Returns
    -------
    u_chair : ndarray, (..., 2)
        the chair inputs applied over period k [input units].
    state : DriveLoopState
        the loop at sample k+1.
    """
    u, drive = drive_step(loop.coeffs, state.drive, target, state.measured, learn=learn)
    _, x = plant_step(loop.plant, state.plant, u)
    y = plant_output(loop.plant, x)
    measured = 0.5 * (state.output + y) if loop.period_mean else y
    return u, DriveLoopState(drive, x, y, measured)


def simulate_drive(loop: DriveLoop, targets, *, state: DriveLoopState | None = None,
                   learn: bool = True) -> DriveRun:
    """Run a target sequence through the closed drive loop.

    Parameters
    ----------
    loop : DriveLoop
    targets : array_like, (n, 2) or (n, ..., 2)
        the targets of each period [m/s, rad/s]; (n, 2) drives every chair of the batch alike.
    state : DriveLoopState, optional
        the start (default: :func:`drive_loop_init`, with the targets' batch shape for an
        unstacked plant).
    learn : bool
        online learning of the neural weights.

    Returns
    -------
    DriveRun
        measurements and commands of every period, and the final state.

    Raises
    ------
    ValueError
        if the targets' batch shape contradicts the state's.
    """
    targets = np.asarray(targets, dtype=float)
    if targets.ndim < 2 or targets.shape[-1] != 2:
        raise ValueError(f"targets must be (n, ..., 2), got shape {targets.shape}")
    if state is None:
        state = drive_loop_init(loop, targets.shape[1:-1])
    b = state.batch_shape
    if targets.ndim == 2:  # the same targets for every chair of the batch
        targets = targets.reshape((len(targets),) + (1,) * len(b) + (2,))
    try:
        targets = np.broadcast_to(targets, (len(targets),) + b + (2,))
    except ValueError:
        raise ValueError(f"targets of shape {targets.shape} do not fit the loop's batch shape "
                         f"{b}") from None
    measured = np.empty(targets.shape)
    command = np.empty(targets.shape)
    for k, tg in enumerate(targets):
        measured[k] = state.measured
        command[k], state = drive_loop_step(loop, state, tg, learn=learn)
    return DriveRun(measured, command, state)
