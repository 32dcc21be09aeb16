"""HostClock pacing and skipping, on a simulated time source; the histogram's quantiles."""

import pytest

from gripperd.clocks import Histogram, HostClock


class FakeTime:
    """A monotonic clock that moves only when slept on, spun on (1 us per read) or told to."""

    def __init__(self, overshoot_ns: int = 2000):
        self.t = 1_000_000_000
        self.overshoot = overshoot_ns
        self.sleeps = 0

    def now(self) -> int:
        self.t += 1000
        return self.t

    def sleep(self, s: float) -> None:
        self.sleeps += 1
        self.t += int(s * 1e9) + self.overshoot


def test_paces_on_absolute_deadlines():
    ft = FakeTime()
    steps = []
    c = HostClock(50e-6, spin_margin_s=15e-6, on_tick=steps.append, now_ns=ft.now,
                  sleep=ft.sleep)
    c.start()
    t_start = c.t0_ns
    for k in range(1000):
        assert c.wait() == k
        assert ft.t >= t_start + k * 50_000  # never early
        ft.t += 10_000  # the tick's work
    assert c.missed == 0 and steps == [1] * 1000
    assert c.lateness.n == 1000 and c.lateness.max_ns <= 2000
    assert ft.sleeps == 1000  # slept every tick, spun only the margin
    # no drift: tick 999 started within 2 us of its absolute deadline
    assert ft.t - 10_000 - (t_start + 999 * 50_000) <= 2000


def test_a_stall_is_counted_and_skipped_not_caught_up():
    ft = FakeTime()
    steps = []
    c = HostClock(50e-6, spin_margin_s=15e-6, on_tick=steps.append, now_ns=ft.now,
                  sleep=ft.sleep)
    c.start()
    c.wait()
    ft.t += 180_000  # stall: 3.6 periods after tick 0's deadline
    k = c.wait()
    # the deadlines of ticks 1, 2 and 3 have passed: 3 is served (the latest due), 1, 2 skipped
    assert k == 3 and c.missed == 2 and steps[-1] == 3
    assert c.lateness_s() > 50e-6
    # the next tick waits for its own deadline: no burst of back-to-back ticks
    assert c.wait() == 4
    assert ft.t >= c.t0_ns + 4 * 50_000


def test_histogram_quantiles():
    h = Histogram(bin_ns=1000, bins=100)
    for ns in range(1000, 101_000, 1000):  # 1..100 us, one each
        h.add(ns)
    assert h.n == 100
    assert h.quantile_s(0.5) == pytest.approx(51e-6)  # upper edge of the 50 us bin
    assert h.quantile_s(0.99) == pytest.approx(100e-6)  # capped at the maximum seen
    h.add(10_000_000)  # overflow bin
    assert h.max_ns == 10_000_000 and h.quantile_s(1.0) == pytest.approx(10e-3)
    h.reset()
    assert h.n == 0 and h.summary()["n"] == 0
