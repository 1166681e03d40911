"""The shared-control metrics streamed period by period equal the whole-run computation."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np

from chairpilot.runtime.obstacle_metrics import (_CHUNK, SharedMetricsStream, contact_count,
                                      obstacle_clearance)
from chairpilot.runtime.world import parse_world

BOX = parse_world("[[obstacle]]\npolygon = [[3.0, -0.2], [3.4, -0.2], [3.4, 0.2], [3.0, 0.2]]")


def _rec(mode="running", monitor="none", scale=1.0, v_user=0.5):
    return SimpleNamespace(mode=mode, monitor=monitor, monitor_scale=scale, v_user=v_user,
                           w_user=0.0)


def test_contacts_across_a_chunk_boundary_count_once():
    # a straight drive through the box; the contact spans the first chunk's end
    n = 2 * _CHUNK + 17
    x = np.linspace(0.0, 6.0, n)
    enter = np.argmax(obstacle_clearance(np.c_[x, 0 * x, 0 * x], BOX) <= 0.0)
    x = x + (x[_CHUNK - 3] - x[enter])  # the first touching pose three before the boundary
    poses = np.c_[x, np.zeros(n), np.zeros(n)]
    whole = obstacle_clearance(poses, BOX)
    assert whole[_CHUNK - 3] <= 0.0 and whole[_CHUNK] <= 0.0
    stream = SharedMetricsStream(BOX, mode="assist")
    for p in poses:
        stream.add(_rec(), p)
    out = stream.result()
    assert out["collisions"] == contact_count(whole) == 1
    assert out["min_obstacle_clearance_m"] == float(whole.min()) == 0.0


def test_monitor_events_and_the_user_scale():
    stream = SharedMetricsStream(None, mode="assist")
    for monitor, scale in [("none", 1.0), ("stop", 0.0), ("stop", 0.0), ("none", 1.0),
                           ("slowdown", 0.5), ("stop", 0.0)]:
        stream.add(_rec(monitor=monitor, scale=scale), (0.0, 0.0, 0.0))
    stream.add(_rec(mode="stopping", monitor="stop", scale=0.0), (0.0, 0.0, 0.0))
    out = stream.result()
    assert out["monitor_stops"] == 2 and out["monitor_slowdowns"] == 1
    assert out["user_command_scale_mean"] == np.mean([1.0, 0.0, 0.0, 1.0, 0.5, 0.0])
    assert "collisions" not in out
