"""`gripperd latency-test`: the bare paced loop on the host clock, nothing else.

No plant, no driver, no tick work: ``HostClock.wait`` alone at the loop rate, so the lateness
measured is what the machine (kernel, CPU isolation, IRQs, C-states, Python) costs before the
controller does anything.  Run it on the bench PC before enabling the amplifier
(docs/bench-setup.md says which figures to accept).

Lateness of a tick = the time between its deadline and the moment the loop sees it (the spin's
last clock read).  A tick more than one period late is *missed*: the clock skips it rather than
running ticks back to back.  So ``deadlines = ticks + missed`` exactly, and the histogram holds
one count per tick run.
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable
from typing import Any

from gripperd.clocks import HostClock

# The acceptance figures of docs/bench-setup.md.
ACCEPT_P999_S = 20e-6
ACCEPT_MISSED = 0


def kernel_info() -> dict[str, Any]:
    """The running kernel and whether it is PREEMPT_RT (uname -v, /sys/kernel/realtime)."""
    u = os.uname()
    try:
        with open("/sys/kernel/realtime") as f:
            realtime = f.read().strip() == "1"
    except OSError:
        realtime = False
    return {"release": u.release, "version": u.version,
            "preempt_rt": realtime or "PREEMPT_RT" in u.version}


def run_latency_test(seconds: float, rate_Hz: float = 20000.0, spin_margin_s: float = 30e-6,
                     prepare: Callable[[], dict] | None = None,
                     now_ns: Callable[[], int] = time.monotonic_ns,
                     sleep: Callable[[float], None] = time.sleep) -> dict[str, Any]:
    """Pace an empty loop for ``seconds`` at ``rate_Hz``; returns the lateness figures.

    ``prepare`` (e.g. the daemon's RT hardening) runs first, in this thread; the dict it returns
    is included as ``hardening``.  ``spin_margin_s``: sleep until this long before a deadline,
    then spin (as the daemon's host clock does; the default is the config's).
    """
    if not seconds > 0 or not rate_Hz > 0:
        raise ValueError("seconds and rate_Hz must be positive")
    hardening = prepare() if prepare is not None else None
    clock = HostClock(1.0 / rate_Hz, spin_margin_s=spin_margin_s, now_ns=now_ns, sleep=sleep)
    planned = max(1, round(seconds * rate_Hz))
    last = planned - 1
    wait = clock.wait
    t_start = now_ns()
    clock.start()
    while clock.k < last:
        wait()
    elapsed_s = (now_ns() - t_start) * 1e-9
    hist = clock.lateness
    deadlines = clock.k + 1  # deadlines 0..k all passed, run or skipped
    counts = [(i * hist.bin_ns * 1e-9, c) for i, c in enumerate(hist.counts[:-1]) if c]
    result: dict[str, Any] = {
        "seconds": seconds,
        "rate_Hz": rate_Hz,
        "period_s": clock.period_s,
        "spin_margin_s": spin_margin_s,
        "elapsed_s": elapsed_s,
        "planned_ticks": planned,
        "deadlines": deadlines,
        "ticks": hist.n,
        "missed": clock.missed,
        "late_tick_rate": clock.missed / deadlines,
        # ticks that started more than a period late (the daemon's "late ticks"), by cause
        "late_ticks": clock.late_work + clock.late_carried + clock.late_sleep + clock.late_spin,
        "late_causes": clock.late_causes(),
        "lateness": hist.summary(),
        "histogram": {
            "bin_s": hist.bin_ns * 1e-9,
            "bins": counts,  # (lower edge s, count), non-empty bins only
            "overflow_above_s": hist.last * hist.bin_ns * 1e-9,
            "overflow": hist.counts[-1],
        },
        "kernel": kernel_info(),
        "pid": os.getpid(),
        "cpus": sorted(os.sched_getaffinity(0)),
    }
    if hardening is not None:
        result["hardening"] = hardening
    result["failures"] = assess(result)
    return result


def assess(result: dict[str, Any], p999_limit_s: float = ACCEPT_P999_S,
           max_missed: int = ACCEPT_MISSED) -> list[str]:
    """What fails the bench acceptance (empty list: accept)."""
    out = []
    p999 = result["lateness"]["p999_s"]
    if not p999 < p999_limit_s:
        out.append(f"p99.9 lateness {p999 * 1e6:.1f} us >= {p999_limit_s * 1e6:.0f} us")
    if result["missed"] > max_missed:
        out.append(f"{result['missed']} missed deadlines > {max_missed}")
    return out


def _rebin(bins: list[tuple[float, int]], bin_s: float, max_rows: int
           ) -> tuple[list[tuple[float, int]], float]:
    """Merge neighbouring bins (width doubling) until at most ``max_rows`` are non-empty."""
    width = bin_s
    while True:
        merged: dict[int, int] = {}
        for lo, c in bins:
            i = int(lo / width + 1e-9)
            merged[i] = merged.get(i, 0) + c
        if len(merged) <= max_rows:
            return [(i * width, c) for i, c in sorted(merged.items())], width
        width *= 2


def format_latency(result: dict[str, Any], max_rows: int = 40) -> str:
    """A cyclictest-like report: settings, the histogram in µs, the figures, the verdict."""
    us = 1e6
    lat = result["lateness"]
    h = result["histogram"]
    k = result["kernel"]
    lines = [
        f"# gripperd latency test: {result['seconds']:g} s at {result['rate_Hz']:g} Hz "
        f"(period {result['period_s'] * us:.1f} us), spin margin "
        f"{result['spin_margin_s'] * us:g} us, pid {result['pid']}, cpus {result['cpus']}",
        f"# kernel {k['release']} {k['version']} "
        f"({'PREEMPT_RT' if k['preempt_rt'] else 'not PREEMPT_RT'})",
    ]
    for name, outcome in (result.get("hardening") or {}).items():
        lines.append(f"# rt {name}: {outcome}")
    rows, width = _rebin(h["bins"], h["bin_s"], max_rows)
    total = result["ticks"]
    lines.append(f"# histogram of lateness, bins of {width * us:g} us (non-empty bins only)")
    lines.append(f"# {'from_us':>9} {'to_us':>9} {'count':>12} {'cum_pct':>9}")
    acc = 0
    for lo, c in rows:
        acc += c
        hi = min(lo + width, h["overflow_above_s"])
        lines.append(f"  {lo * us:9.1f} {hi * us:9.1f} {c:12d} {100.0 * acc / total:9.4f}")
    if h["overflow"]:
        acc += h["overflow"]
        lines.append(f"  {h['overflow_above_s'] * us:9.1f} {'inf':>9} {h['overflow']:12d} "
                     f"{100.0 * acc / total:9.4f}")
    lines += [
        f"# Total ticks:        {total:d} run + {result['missed']:d} missed = "
        f"{result['deadlines']:d} deadlines in {result['elapsed_s']:.3f} s",
        f"# Histogram overflows: {h['overflow']:d} (lateness > {h['overflow_above_s'] * us:g} us)",
        f"# Lateness p50:       {lat['p50_s'] * us:9.1f} us",
        f"# Lateness p99:       {lat['p99_s'] * us:9.1f} us",
        f"# Lateness p99.9:     {lat['p999_s'] * us:9.1f} us",
        f"# Lateness max:       {lat['max_s'] * us:9.1f} us",
        f"# Lateness mean:      {lat['mean_s'] * us:9.2f} us",
        f"# Missed deadlines:   {result['missed']:d} "
        f"(late-tick rate {result['late_tick_rate']:.3g})",
        f"# Late ticks:         {result['late_ticks']:d} (started > 1 period late; by cause: "
        + ", ".join(f"{k} {result['late_causes'][k]:d}"
                    for k in ("work", "carried", "sleep", "spin")) + ")",
    ]
    failures = result.get("failures", assess(result))
    if failures:
        lines.append("# Verdict: FAIL (" + "; ".join(failures) + ")")
    else:
        lines.append(f"# Verdict: PASS (p99.9 < {ACCEPT_P999_S * us:.0f} us, "
                     f"missed <= {ACCEPT_MISSED})")
    return "\n".join(lines)
