"""runtime/clock.py: fixed-period pacing that skips (never bursts) missed periods."""

from __future__ import annotations

import pytest

from chairpilot.runtime.clock import RealClock, SimClock

T = 0.02


def test_simclock_on_time_ticks_are_one_period_apart():
    c = SimClock(T)
    ticks = [c.start()] + [c.wait_next() for _ in range(10)]
    assert [round(k.t, 9) for k in ticks] == [round(i * T, 9) for i in range(11)]
    assert all(k.missed == 0 and k.late == 0.0 for k in ticks)
    assert [k.k for k in ticks] == list(range(11))
    assert ticks[3].cycle == pytest.approx(T)


@pytest.mark.parametrize("delay, missed", [(0.5 * T, 0), (T, 0), (1.25 * T, 0), (2.5 * T, 1),
                                           (4.0 * T, 3)])
def test_simclock_late_cycle_starts_at_once_and_skips_missed_periods(delay, missed):
    c = SimClock(T)
    c.start()
    c.inject_delay(delay)
    tick = c.wait_next()
    assert tick.t == pytest.approx(max(delay, T))
    assert tick.cycle == pytest.approx(max(delay, T))
    assert tick.missed == missed and c.missed_total == missed
    nxt = c.wait_next()  # re-anchored: the next cycle is one full period later, no burst
    assert nxt.t - tick.t == pytest.approx(T)
    assert nxt.missed == 0


def test_no_burst_under_random_delays():
    import random

    rnd = random.Random(3)
    c = SimClock(T, delay_fn=lambda k, t: rnd.choice([0.0, 0.0, 0.3 * T, 1.7 * T, 3.2 * T]))
    ticks = [c.start()] + [c.wait_next() for _ in range(2000)]
    gaps = [b.t - a.t for a, b in zip(ticks, ticks[1:])]
    assert min(gaps) >= T - 1e-12  # two cycles never closer than one period
    assert c.missed_total == sum(k.missed for k in ticks) > 0
    assert c.now() == pytest.approx(ticks[-1].t)


def test_inject_delay_rejects_bad_values():
    c = SimClock(T)
    c.start()
    for bad in (-1.0, float("nan"), float("inf")):
        with pytest.raises(ValueError):
            c.inject_delay(bad)
    with pytest.raises(ValueError):
        SimClock(0.0)
    with pytest.raises(RuntimeError):
        SimClock(T).wait_next()  # not started


class FakeTime:
    def __init__(self):
        self.now = 100.0
        self.sleeps = []

    def time(self):
        return self.now

    def sleep(self, s):
        self.sleeps.append(s)
        self.now += s


def test_realclock_sleeps_until_due_and_never_catches_up():
    f = FakeTime()
    c = RealClock(T, time_fn=f.time, sleep_fn=f.sleep)
    c.start()
    f.now += 0.005  # 5 ms of work
    tick = c.wait_next()
    assert tick.t == pytest.approx(T) and f.sleeps[-1] == pytest.approx(0.015)
    n = len(f.sleeps)
    f.now += 0.05  # a 50 ms stall: next cycle at once, 1 full period skipped
    tick2 = c.wait_next()
    assert len(f.sleeps) == n and tick2.missed == 2 - 1 and tick2.cycle == pytest.approx(0.05)
    tick3 = c.wait_next()
    assert tick3.t - tick2.t == pytest.approx(T)  # one period later, not a burst


def test_realclock_paces_real_time():
    c = RealClock(0.005)
    c.start()
    ticks = [c.wait_next() for _ in range(10)]
    assert c.now() >= 10 * 0.005 - 1e-4
    assert all(b.t - a.t >= 0.005 - 1e-9 for a, b in zip(ticks, ticks[1:]))


class OversleepingTime(FakeTime):
    """A process that is not scheduled in time: one sleep returns ``extra`` seconds late."""

    def __init__(self, extra):
        super().__init__()
        self.extra = extra

    def sleep(self, s):
        super().sleep(s)
        self.now += self.extra
        self.extra = 0.0


def test_realclock_reports_the_actual_start_after_an_oversleep():
    """A 65 ms stall inside sleep: the tick carries the real start, not the scheduled one
    (otherwise stale-data timing would see a frame that arrived 2 ms ago as 67 ms old)."""
    f = OversleepingTime(0.065)
    c = RealClock(T, time_fn=f.time, sleep_fn=f.sleep)
    c.start()
    tick = c.wait_next()
    assert tick.t == pytest.approx(T + 0.065)
    assert tick.late == pytest.approx(0.065) and tick.missed == 3
    assert c.missed_total == 3 and c.late_cycles == 1
    nxt = c.wait_next()
    assert nxt.t - tick.t == pytest.approx(T)  # re-anchored at the actual start, no burst


def test_realclock_ordinary_sleep_jitter_keeps_the_schedule():
    f = OversleepingTime(0.0002)  # 0.2 ms late: ordinary jitter
    c = RealClock(T, time_fn=f.time, sleep_fn=f.sleep)
    c.start()
    assert c.wait_next().t == pytest.approx(T)
    assert c.wait_next().t == pytest.approx(2 * T)
    assert c.late_cycles == 0
