"""A chair that is the supervisor's own drive model, for tests of the supervisor's step alone.

supervisor_step -> supervisor_gate around a chair whose motion is the drive model itself (its
steady state through its two lags per channel, braking when the gate disables it), driving
straight ahead (its position x integrates v); a test may replace the measurement: ``meas(v, w)``.
"""

from __future__ import annotations

import numpy as np

from chairpilot.runtime.supervisor import (SupervisorInputs, supervisor_gate, supervisor_init,
                                           supervisor_step)


class DriveModelChair:
    def __init__(self, cfg):
        self.cfg = cfg
        self.st = supervisor_init(cfg)
        self.t = 0.0
        self.v = self.w = self.x = 0.0
        self.inner = np.zeros(2)
        self.g = np.array(cfg.drive_gain).reshape(2, 2)
        self.k = 1.0 - np.exp(-cfg.ts / np.array(cfg.drive_lags).reshape(2, 2))

    def step(self, *, request=None, target=(0.0, 0.0), meas=None, u=None, **kw):
        """One period; ``u`` None: a controller that inverts the steady state,
        u = G(0)^-1 target. ``kw``: more :class:`SupervisorInputs` fields."""
        mv, mw = (self.v, self.w) if meas is None else meas(self.v, self.w)
        d, self.st = supervisor_step(self.cfg, self.st, SupervisorInputs(
            t=self.t, request=request, v_meas=mv, w_meas=mw, v_target=target[0],
            w_target=target[1], cycle_time=self.cfg.ts, **kw))
        if u is None:
            u = np.linalg.solve(self.g, [d.v_target, d.w_target])
        u1, u2, en, flags, self.st = supervisor_gate(self.cfg, self.st, d, u)
        z = self.g @ [u1, u2] if en else np.zeros(2)
        self.inner += (z - self.inner) * self.k[:, 0]
        self.v += (self.inner[0] - self.v) * self.k[0, 1]
        self.w += (self.inner[1] - self.w) * self.k[1, 1]
        if not en:  # the brakes
            self.inner[:] = 0.0
            self.v, self.w = self.v * 0.9, self.w * 0.9
        self.x += self.v * self.cfg.ts
        self.t = round(self.t + self.cfg.ts, 9)
        return d, (u1, u2, en), flags

    def start(self):
        """configure, activate, and arm through the re-arm's neutral time; the last decision."""
        self.step(request="configure")
        self.step(request="activate")
        for _ in range(27):
            d, *_ = self.step(request="arm")
        return d
