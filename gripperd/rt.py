"""Real-time hardening of the loop thread, each step attempted and reported, never silent.

SCHED_FIFO, CPU affinity, mlockall, timer slack and /dev/cpu_dma_latency are applied to the
calling thread (the loop thread; call it after libzmq's context exists, so its I/O threads keep
the normal policy and CPU set).  gc freeze/disable comes after warm-up (``freeze_gc``).  Without
privileges the daemon still runs; ``degraded`` says so.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import gc
import os
import struct
from dataclasses import dataclass, field

PR_SET_TIMERSLACK = 29
MCL_CURRENT, MCL_FUTURE = 1, 2


@dataclass
class Hardening:
    """What was attempted and how it went: "ok", "failed: ...", "skipped: ..."."""

    results: dict[str, str] = field(default_factory=dict)
    _dma_fd: int | None = None

    @property
    def degraded(self) -> bool:
        return any(not v.startswith("ok") for v in self.results.values())

    def close(self) -> None:
        if self._dma_fd is not None:
            os.close(self._dma_fd)
            self._dma_fd = None


def _libc() -> ctypes.CDLL:
    return ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)


def _errno_text() -> str:
    e = ctypes.get_errno()
    return f"{os.strerror(e)} (errno {e})"


def harden(enabled: bool, priority: int, cpu: int | None, lock_memory: bool,
           dma_latency: bool) -> Hardening:
    """Apply the hardening steps to the calling thread; returns the report."""
    h = Hardening()
    if not enabled:
        for name in ("timer_slack", "cpu_affinity", "mlockall", "sched_fifo", "cpu_dma_latency",
                     "gc_freeze"):
            h.results[name] = "skipped: rt.enabled = false"
        return h
    libc = _libc()
    if libc.prctl(PR_SET_TIMERSLACK, 1, 0, 0, 0) == 0:
        h.results["timer_slack"] = "ok: 1 ns"
    else:
        h.results["timer_slack"] = f"failed: {_errno_text()}"
    if cpu is None:
        h.results["cpu_affinity"] = "skipped: no rt.cpu configured"
    else:
        try:
            os.sched_setaffinity(0, {cpu})
            h.results["cpu_affinity"] = f"ok: cpu {cpu}"
        except OSError as exc:
            h.results["cpu_affinity"] = f"failed: {exc.strerror}"
    if not lock_memory:
        h.results["mlockall"] = "skipped: rt.lock_memory = false"
    elif libc.mlockall(MCL_CURRENT | MCL_FUTURE) == 0:
        h.results["mlockall"] = "ok"
    else:
        h.results["mlockall"] = f"failed: {_errno_text()} (LimitMEMLOCK?)"
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
        h.results["sched_fifo"] = f"ok: priority {priority}"
    except (OSError, AttributeError) as exc:
        h.results["sched_fifo"] = f"failed: {getattr(exc, 'strerror', exc)} (LimitRTPRIO?)"
    if not dma_latency:
        h.results["cpu_dma_latency"] = "skipped: rt.dma_latency = false"
    else:
        try:
            fd = os.open("/dev/cpu_dma_latency", os.O_WRONLY)
            os.write(fd, struct.pack("i", 0))
            h._dma_fd = fd  # held open: the request lasts while the fd does
            h.results["cpu_dma_latency"] = "ok: 0 us"
        except OSError as exc:
            h.results["cpu_dma_latency"] = f"failed: {exc.strerror}"
    h.results["gc_freeze"] = "pending: before the loop starts"
    return h


def freeze_gc(h: Hardening) -> None:
    """Before the loop: move every live object to the permanent generation, stop the collector.

    The loop allocates no reference cycles, so nothing accumulates while the collector is off.
    """
    if h.results.get("gc_freeze", "").startswith("skipped"):
        return
    gc.collect()
    gc.freeze()
    gc.disable()
    h.results["gc_freeze"] = f"ok: {gc.get_freeze_count()} objects frozen, collector off"
