"""The simulated lidar: rays cast against the world's obstacles."""

import math

import numpy as np
import pytest

from chairpilot.runtime.world import parse_world
from chairpilot.simulation.lidar import Lidar, LidarChair, cast

BOX = parse_world("[[obstacle]]\npolygon = [[2, -1], [3, -1], [3, 1], [2, 1]]")


def test_a_beam_hits_the_nearest_edge_and_misses_what_is_not_there():
    ang = np.radians([0.0, 90.0, 180.0, math.degrees(math.atan2(1.0, 2.0))])
    r = cast(BOX.segments(), (0.0, 0.0, 0.0), ang, range_max=8.0)
    assert r[0] == pytest.approx(2.0)
    assert np.isinf(r[1]) and np.isinf(r[2])
    assert r[3] == pytest.approx(math.hypot(2.0, 1.0))


def test_the_beams_turn_with_the_chair_and_the_range_is_bounded():
    ang = np.radians([0.0, -90.0])
    r = cast(BOX.segments(), (0.0, 0.0, math.pi / 2), ang, range_max=8.0)  # facing +y
    assert np.isinf(r[0]) and r[1] == pytest.approx(2.0)  # the box is to its right
    assert np.isinf(cast(BOX.segments(), (-7.0, 0.0, 0.0), ang[:1], range_max=8.0)[0])


def test_noise_is_gaussian_and_seeded():
    a = Lidar(BOX, noise_m=0.01, seed=3).measure(0.0, (0.0, 0.0, 0.0))
    b = Lidar(BOX, noise_m=0.01, seed=3).measure(0.0, (0.0, 0.0, 0.0))
    np.testing.assert_array_equal(a.ranges, b.ranges)
    hits = np.isfinite(a.ranges)
    exact = cast(BOX.segments(), (0.0, 0.0, 0.0), a.angles, range_max=8.0)
    err = a.ranges[hits] - exact[hits]
    assert a.ranges.shape == (360,) and hits.sum() > 20
    assert 0.004 < np.std(err) < 0.02 and abs(np.mean(err)) < 0.005


def test_the_scan_rate_is_bounded_and_kept():
    with pytest.raises(ValueError, match="outside"):
        Lidar(BOX, rate_hz=100.0)

    class Still:
        true_pose = (0.0, 0.0, 0.0)

        def read(self, t, dt):
            return None
    chair = LidarChair(Still(), Lidar(BOX, rate_hz=10.0))
    times = set()
    for k in range(50):  # 1 s at 50 Hz
        chair.read(0.02 * k, 0.02)
        times.add(chair.scan().t)
    assert len(times) == 10
