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


def test_each_late_tick_is_put_down_to_its_cause():
    """Work that runs past the next deadline, a late tick carried into the next one, a sleep
    that wakes past it and a spin held past it are counted apart; on-time ticks are none of
    them; the four add up to the late ticks."""
    ft = FakeTime()
    c = HostClock(50e-6, spin_margin_s=15e-6, now_ns=ft.now, sleep=ft.sleep)
    c.start()
    late = 0

    def tick_was_late() -> bool:
        return c.lateness_s() > c.late_after_s

    for _ in range(100):  # on time
        c.wait()
        late += tick_was_late()
        ft.t += 5_000
    assert late == 0 and c.late_causes()["work"] == 0
    # the work: 130 us between two ticks (the next deadline 50 us after this one)
    c.wait()
    ft.t += 130_000
    c.wait()
    late += tick_was_late()
    causes = c.late_causes()
    assert (causes["work"], causes["carried"], causes["sleep"], causes["spin"]) == (1, 0, 0, 0)
    # the work before that late tick: 130 us and the clock reads between (1 us each)
    assert 130e-6 <= causes["work_before"]["max_s"] <= 133e-6

    def woken_late(by_ns: int) -> int:
        """Back on time, then a tick whose sleep returns ``by_ns`` past its deadline and the
        tick after it, 5 us of work later; the late ticks among them."""
        n = 0
        for _ in range(3):
            c.wait()
            n += tick_was_late()
        ft.overshoot = by_ns + 15_000  # the sleep ends at the deadline less the margin
        c.wait()
        n += tick_was_late()
        ft.overshoot = 2000
        ft.t += 5_000
        c.wait()
        return n + tick_was_late()

    # woken 80 us past: the next tick starts 35 us past its own deadline, on time
    late += woken_late(80_000)
    assert c.late_causes()["sleep"] == 1 and late == 2
    # woken 130 us past: the next tick begins 85 us past its deadline, late too (carried)
    late += woken_late(130_000)
    assert c.late_causes()["sleep"] == 2 and c.late_causes()["carried"] == 1 and late == 4
    for _ in range(3):  # back on time
        c.wait()
        late += tick_was_late()
    # the spin: the clock read that ends the spin comes 70 us late
    reads = 0
    base_now = ft.now

    def held_read() -> int:
        nonlocal reads
        reads += 1
        if reads == 3:  # entry, after the sleep, then inside the spin
            ft.t += 70_000
        return base_now()

    c._now = held_read
    c.wait()
    late += tick_was_late()
    c._now = base_now
    for _ in range(10):
        c.wait()
        late += tick_was_late()
    causes = c.late_causes()
    assert (causes["work"], causes["carried"], causes["sleep"], causes["spin"]) == (1, 1, 2, 1)
    assert late == 5
    assert causes["work_before"]["n"] == 1  # the work ones only
    c.reset_late()
    assert c.late_causes()["work"] == c.late_causes()["carried"] == 0
    assert c.late_causes()["work_before"]["n"] == c.missed == 0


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
