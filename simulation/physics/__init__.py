"""The independent physics world: the chair as a rigid body in MuJoCo (the ``physics`` extra).

* :mod:`chairpilot.simulation.physics.mjcf` -- the chair (``[body]``, ``[wheels]``, ``[casters]``,
  ``[motors]`` of the model file) and its world (``--world W.toml``) as MJCF text; pure.
* :mod:`chairpilot.simulation.physics.chair` -- :class:`PhysicsChair`, a full :class:`chairpilot.hw_io.base.Backend`
  (``--backend physics``); ``mujoco`` is imported there only, when a chair is built.
"""

from .chair import PhysicsChair

__all__ = ["PhysicsChair"]
