"""Loop clocks and the allocation-free histograms that measure them.

``HostClock``: absolute deadlines t0 + k P on CLOCK_MONOTONIC; ``wait`` sleeps until a margin
before the deadline, then spins.  A tick that starts more than one period late is counted as
missed and skipped: the clock jumps to the latest deadline already due instead of running the
missed ticks back to back (no burst).  An optional ``on_tick(n)`` advances whatever must follow
real time (the simulated plant, ``n`` samples per wait, n > 1 after a skip).  ``next_deadline_ns``
is the slack the daemon fits its work between ticks into.
"""

from __future__ import annotations

import time
from bisect import bisect_left
from collections.abc import Callable
from itertools import accumulate
from typing import Any

QUANTILES = (0.5, 0.99, 0.999)
"""The quantiles ``Histogram.refresh`` keeps (``cached_s``): what status and stats report."""


class Histogram:
    """Fixed-bin counts of a duration in nanoseconds: no allocation when adding.

    ``quantile_s`` scans the bins (O(bins): for tests, reports and the end of a run).  The
    daemon never calls it between ticks: ``refresh(max_bins)`` advances an incremental scan by
    at most ``max_bins`` bins and, when a pass over all bins is complete, stores the quantiles of
    ``QUANTILES`` in ``cached`` (read in O(1) by ``cached_s``/``cached_summary``).  The counts
    move while a pass runs, so a cached figure is that of the counts during the last pass
    (within one bin and the few samples added meanwhile).
    """

    def __init__(self, bin_ns: int = 500, bins: int = 4000):
        self.bin_ns = bin_ns
        self.counts = [0] * (bins + 1)  # last bin: overflow
        self.last = bins
        self.n = 0
        self.max_ns = 0
        self.total_ns = 0
        self.cached: list[float] = [float("nan")] * len(QUANTILES)
        self.passes = 0  # completed refresh passes
        self._scan_i = 0
        self._scan_acc = 0
        self._scan_q = 0
        self._scan_need: list[float] = [0.0] * len(QUANTILES)
        self._scan_found: list[float] = [float("nan")] * len(QUANTILES)

    def add(self, ns: int) -> None:
        i = ns // self.bin_ns
        self.counts[i if i < self.last else self.last] += 1
        self.n += 1
        self.total_ns += ns
        if ns > self.max_ns:
            self.max_ns = ns

    def _edge_s(self, i: int) -> float:
        if i == self.last:  # overflow bin: the only figure known is the maximum
            return self.max_ns * 1e-9
        return min((i + 1) * self.bin_ns, self.max_ns) * 1e-9

    def quantile_s(self, q: float) -> float:
        """Upper edge of the bin holding quantile q, in seconds (nan when empty)."""
        if self.n == 0:
            return float("nan")
        need = q * self.n
        acc = 0
        for i, c in enumerate(self.counts):
            acc += c
            if acc >= need:
                return self._edge_s(i)
        return self.max_ns * 1e-9

    def refresh(self, max_bins: int) -> bool:
        """Advance the incremental quantile scan by at most ``max_bins`` bins; True when a pass
        completed and ``cached`` was updated (bounded work: the daemon calls it between
        ticks)."""
        i = self._scan_i
        if i == 0:  # a new pass: the targets of this pass
            n = self.n
            if n == 0:
                self.cached = [float("nan")] * len(QUANTILES)
                return True
            self._scan_need = [q * n for q in QUANTILES]
            self._scan_acc = 0
            self._scan_q = 0
        counts, need, found = self.counts, self._scan_need, self._scan_found
        acc, qi, nq = self._scan_acc, self._scan_q, len(QUANTILES)
        end = min(len(counts), i + max_bins)
        seg = list(accumulate(counts[i:end], initial=acc))  # C speed; seg[j + 1]: to bin i + j
        while qi < nq:
            j = bisect_left(seg, need[qi], 1)
            if j == len(seg):
                break
            found[qi] = self._edge_s(i + j - 1)
            qi += 1
        acc, i = seg[-1], end
        if qi == nq or i >= len(counts):
            for j in range(qi, nq):  # counts moved under the scan: the maximum is all we know
                found[j] = self.max_ns * 1e-9
            self.cached = list(found)
            self.passes += 1
            self._scan_i = 0
            return True
        self._scan_i, self._scan_acc, self._scan_q = i, acc, qi
        return False

    def cached_s(self, q: float) -> float:
        """The quantile ``q`` (one of ``QUANTILES``) of the last completed ``refresh`` pass."""
        return self.cached[QUANTILES.index(q)]

    def summary(self) -> dict[str, float | int]:
        """Exact quantiles (scans the bins)."""
        return self._summary(self.quantile_s(0.5), self.quantile_s(0.99),
                             self.quantile_s(0.999))

    def cached_summary(self) -> dict[str, float | int]:
        """As ``summary`` with the quantiles of the last ``refresh`` pass: O(1)."""
        return self._summary(*self.cached)

    def _summary(self, p50: float, p99: float, p999: float) -> dict[str, float | int]:
        return {
            "n": self.n,
            "p50_s": p50,
            "p99_s": p99,
            "p999_s": p999,
            "max_s": self.max_ns * 1e-9,
            "mean_s": self.total_ns / self.n * 1e-9 if self.n else float("nan"),
        }

    def reset(self) -> None:
        for i in range(len(self.counts)):
            self.counts[i] = 0
        self.n = self.max_ns = self.total_ns = 0
        self._scan_i = 0
        self.cached = [float("nan")] * len(QUANTILES)


class HostClock:
    """Paces ticks at ``period_s`` on the monotonic clock (HAL ``Clock``).

    A tick is *late* when it starts more than one period after its deadline (the next deadline
    has passed).  Each late tick is put down to one of four causes, counted apart:

    * ``late_work``: ``wait`` was entered after the next deadline, and the work since the
      previous tick began (or a stall in it) took more than a period itself
      (``work_before_late`` holds how long it took);
    * ``late_carried``: entered after the next deadline after less than a period of work: the
      previous tick began late (a late tick, held in its sleep say, makes the next one late too
      unless the work between them is short enough);
    * ``late_sleep``: the sleep returned after the next deadline (the kernel or the hypervisor
      woke the thread late);
    * ``late_spin``: the thread was held while it spun.
    """

    lockstep = False

    def __init__(self, period_s: float, spin_margin_s: float = 100e-6,
                 on_tick: Callable[[int], None] | None = None,
                 now_ns: Callable[[], int] = time.monotonic_ns,
                 sleep: Callable[[float], None] = time.sleep):
        self.period_s = period_s
        self.late_after_s = period_s  # late: the next deadline has passed
        self.period_ns = round(period_s * 1e9)
        self.margin_ns = round(spin_margin_s * 1e9)
        self.on_tick = on_tick
        self._now = now_ns
        self._sleep = sleep
        self.k = -1
        self.t0_ns = 0
        self.missed = 0
        self._lateness_ns = 0
        self.lateness = Histogram(bin_ns=500, bins=4000)
        self.late_work = self.late_carried = self.late_sleep = self.late_spin = 0
        self.work_before_late = Histogram(bin_ns=1000, bins=2000)
        self._began_ns = 0  # when the last wait returned: the current tick's start

    def start(self) -> None:
        """Tick 0 is due one period from now."""
        self.t0_ns = self._now() + self.period_ns
        self._began_ns = self.t0_ns - self.period_ns
        self.k = -1

    def wait(self) -> int:
        if self.k < 0 and self.t0_ns == 0:
            self.start()
        k = self.k + 1
        deadline = self.t0_ns + k * self.period_ns
        now = self._now()
        late = now - deadline
        if late > self.period_ns:  # a deadline passed unserved: skip to the latest due tick
            skip = late // self.period_ns
            self.missed += skip
            k += skip
            lateness = late  # measured from the first deadline that was due
            work = now - self._began_ns
            if work > self.period_ns:
                self.late_work += 1
                self.work_before_late.add(work)
            else:
                self.late_carried += 1
        else:
            remaining = -late
            if remaining > self.margin_ns:
                self._sleep((remaining - self.margin_ns) * 1e-9)
            woke = now = self._now()
            while now < deadline:
                now = self._now()
            lateness = now - deadline
            if lateness > self.period_ns:  # held past the next deadline, in the sleep or the spin
                if woke - deadline > self.period_ns:
                    self.late_sleep += 1
                else:
                    self.late_spin += 1
        self._began_ns = now
        self._lateness_ns = lateness
        self.lateness.add(lateness)
        steps = k - self.k
        self.k = k
        if self.on_tick is not None:
            self.on_tick(steps)
        return k

    def lateness_s(self) -> float:
        return self._lateness_ns * 1e-9

    def late_causes(self, cached: bool = False) -> dict[str, Any]:
        """The late ticks by cause (see the class docstring), and the work before the ones
        ``late_work`` counts (its summary: of the last ``refresh`` pass when ``cached``, O(1);
        else scanned now)."""
        w = self.work_before_late
        return {"work": self.late_work, "carried": self.late_carried, "sleep": self.late_sleep,
                "spin": self.late_spin,
                "work_before": w.cached_summary() if cached else w.summary()}

    def reset_late(self) -> None:
        """Skipped deadlines and the late ticks' causes counted afresh."""
        self.missed = self.late_work = self.late_carried = self.late_sleep = self.late_spin = 0
        self.work_before_late.reset()

    def next_deadline_ns(self) -> int:
        """The deadline of the next tick (monotonic ns): work between two ticks that ends before
        it delays nothing.  Before the first ``wait``, tick 0's."""
        return self.t0_ns + (self.k + 1) * self.period_ns
