"""The physics check: a design driven on the physics chair and on the linear chair, task by task.

:func:`physics_check` runs each task through the code of ``chairpilot simulate`` twice -- over
the simulated (linear) chair and over the physics chair built from the same model file -- and
returns both metrics documents side by side. The tasks: the square and the door, and the two
legs of :data:`COURSE` (a 6 degree ramp, a 1.5 cm threshold, a box beside the lane and a
low-friction patch; the same course as ``tests/data/worlds/ramp_course.toml``):

* ``ramp``: from the floor up the ramp, stopping on the slope with its casters 0.25 m below the top (a ramp is a
  wedge: its high end is a drop); the chair must stop and stay there without rolling back;
* ``threshold``: from the foot of the ramp's drop over the threshold and the low-friction patch.

Every run adds ``min_speed_mps``, the smallest true speed along the heading (negative when the
chair moved backwards: a roll-back, or the tracker backing up to the end point after an
overshoot -- the linear run tells which), and every physics run ``held_mm``, how far the chair
moved in the second after the run ended, held by the backend.
"""

from __future__ import annotations

import math

import numpy as np

from chairpilot.runtime.artefact import DriveDesign
from chairpilot.runtime.model import ChairModel
import chairpilot.runtime.trajectory as rt
from chairpilot.runtime.world import parse_world

__all__ = ["COURSE", "TASKS", "physics_check", "course_trajectories"]

#: the physics check's course (floor, a 6 degree ramp, a 1.5 cm threshold, a box, a patch)
COURSE = """\
[floor]
friction = 0.8

[[ramp]]
x0 = 2.0
y0 = 0.0
x1 = 4.0
y1 = 0.0
width = 1.2
slope_deg = 6.0

[[threshold]]
x0 = 6.0
y0 = -0.6
x1 = 6.0
y1 = 0.6
height = 0.015

[[obstacle]]
polygon = [[3.0, 1.2], [4.0, 1.2], [4.0, 2.0], [3.0, 2.0]]
height = 1.0

[[friction]]
polygon = [[7.0, -1.0], [8.0, -1.0], [8.0, 1.0], [7.0, 1.0]]
friction = 0.3
"""

TASKS = ("square", "door", "ramp", "threshold")
_HOLD_S = 1.0  # [s] read on after the run: the backend holds the chair


def course_trajectories(design: DriveDesign) -> dict:
    """The two legs of the course as trajectories (the design's limits, 0.4 m/s)."""
    lim = design.limits
    return {"ramp": rt.waypoint_trajectory(np.array([[0.0, 0.0], [3.2, 0.0]]), limits=lim,
                                        speed=0.4, name="ramp"),
            "threshold": rt.waypoint_trajectory(np.array([[4.5, 0.0], [9.0, 0.0]]), limits=lim,
                                             speed=0.4, name="threshold")}


def _held_mm(chair, t: float, ts: float) -> float:
    x0, y0, _ = chair.true_pose
    for _ in range(int(round(_HOLD_S / ts))):
        t += ts
        chair.read(t, ts)
    x1, y1, _ = chair.true_pose
    return 1e3 * math.hypot(x1 - x0, y1 - y0)


def physics_check(design: DriveDesign, model: ChairModel, *,
                  controllers: tuple[str, ...] = ("nn", "pid"), tasks: tuple[str, ...] = TASKS
                  ) -> dict:
    """``{task: {controller: {"linear": metrics, "physics": metrics}}}`` (see the module
    docstring). The linear chair is the design's nominal plant; the physics chair is built from
    ``model`` (its plant's DC gain and its physical sections), in :data:`COURSE` for the course
    legs and on a flat floor otherwise. Needs the physics extra (one line naming it if not)."""
    from chairpilot.simulation.harness import simulate_run
    from chairpilot.simulation.sim_chair import SimChair

    from .chair import PhysicsChair

    world = parse_world(COURSE, source="physics check course")
    wb = design.geometry.wheelbase
    trajs = {"square": rt.square_trajectory(limits=design.limits, wheelbase=wb),
             "door": rt.door_trajectory(limits=design.limits, wheelbase=wb),
             **course_trajectories(design)}
    out: dict = {}
    for task in tasks:
        traj = trajs[task]
        start = (float(traj.x[0]), float(traj.y[0]), float(traj.theta[0]))
        out[task] = {}
        for c in controllers:
            lin = SimChair(plant=design.plant, geometry=design.geometry, ts=design.ts,
                           limits=design.limits, pose=start)
            lrun = simulate_run(design, traj, controller=c, chair=lin)
            linear = dict(lrun.metrics, min_speed_mps=float(np.min(lrun.truth[:, 3])))
            chair = PhysicsChair.from_model(model, ts=design.ts, pose=start,
                                            world=world if task in ("ramp", "threshold")
                                            else None)
            run = simulate_run(design, traj, controller=c, chair=chair)
            m = dict(run.metrics)
            m["min_speed_mps"] = float(np.min(run.truth[:, 3]))
            m["held_mm"] = _held_mm(chair, float(run.t[-1]), design.ts)
            out[task][c] = {"linear": linear, "physics": m}
    return out
