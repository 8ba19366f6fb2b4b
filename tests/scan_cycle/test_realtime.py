"""The fixed-period loop on a simulated clock: deadlines, lateness, overruns, no drift."""

import pytest

from scan_cycle.realtime import run_fixed_period


class FakeClock:
    """A monotonic clock that advances by sleeps and by the work each scan does."""

    def __init__(self, work):
        self.t = 100.0
        self.work = work
        self.starts = []

    def clock(self):
        return self.t

    def sleep(self, dt):
        assert dt > 0
        self.t += dt + 0.0001  # the OS wakes 0.1 ms late

    def step(self, k):
        self.starts.append(self.t)
        self.t += self.work(k)


def test_absolute_deadlines_do_not_drift():
    c = FakeClock(lambda k: 0.003)
    t = run_fixed_period(c.step, 0.01, 1000, clock=c.clock, sleep=c.sleep)
    assert t.scans == 1000 and t.overruns == t.skipped == 0
    # scan 999 starts 998 periods after scan 1 (both woke 0.1 ms late): no drift
    assert c.starts[999] - c.starts[1] == pytest.approx(9.98, abs=1e-9)
    assert c.starts[0] == 100.0  # the first scan is due at once
    assert t.lateness_p50 == pytest.approx(0.0001, abs=1e-9)
    assert t.lateness_max == pytest.approx(0.0001, abs=1e-9)


def test_overruns_are_counted_and_the_loop_resynchronises():
    c = FakeClock(lambda k: 0.025 if k == 10 else 0.002)  # one scan takes 2.5 periods
    t = run_fixed_period(c.step, 0.01, 50, clock=c.clock, sleep=c.sleep)
    assert t.overruns == 1 and t.skipped == 2  # the deadlines of scans 11 and 12
    # after the overrun the next scan waits for the next deadline still ahead (no burst)
    gap = c.starts[11] - c.starts[10]
    assert gap == pytest.approx(0.03, abs=2e-4)
    assert all(b - a >= 0.0099 for a, b in zip(c.starts[11:], c.starts[12:], strict=False))


def test_stop_ends_the_loop():
    c = FakeClock(lambda k: 0.001)
    t = run_fixed_period(c.step, 0.01, 100, clock=c.clock, sleep=c.sleep,
                         stop=lambda: len(c.starts) >= 7)
    assert t.scans == 7
