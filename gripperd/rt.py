"""Real-time hardening of the loop thread, each step attempted and reported, never silent.

SCHED_FIFO, CPU affinity, mlockall, timer slack and /dev/cpu_dma_latency are applied to the
calling thread (the loop thread; call it after libzmq's context exists, so its I/O threads keep
their own policy and CPU set).  gc freeze/disable comes after warm-up (``freeze_gc``).  Without
privileges the daemon still runs; ``degraded`` says so.

libzmq's I/O threads carry every request and reply between the sockets and the loop: on a
machine where other work runs they wait for a CPU like any other thread (milliseconds behind a
nice 19 batch job that holds its time slice).  ``io_threads`` asks the context, before its
first socket, for SCHED_FIFO at ``rt.io_priority`` (below the loop's) on the CPUs other than the
loop's (``ZMQ_THREAD_SCHED_POLICY``, ``ZMQ_THREAD_PRIORITY``, ``ZMQ_THREAD_AFFINITY_CPU_ADD``);
it is asked only when this thread may use that priority (libzmq aborts on a refusal).

Memory is locked with ``MCL_CURRENT | MCL_FUTURE | MCL_ONFAULT`` (Linux >= 4.4): what is
resident when ``harden`` runs (the design is computed by then and the heap it freed handed back
with ``malloc_trim``) stays resident, and every page touched later is locked when it is first
touched; the pages of numpy, scipy and control that the loop never touches are not brought in.
Plain ``MCL_CURRENT | MCL_FUTURE`` faults in every mapped page (over 400 MiB for the design
libraries).  A kernel without MCL_ONFAULT (EINVAL) gets the plain form, reported.  Before
locking, the resident pages of the read-only file mappings (code, constants) of the libraries
only the design uses (scipy, control, matplotlib, h5py: ``DESIGN_ONLY``) are dropped
(``madvise(MADV_DONTNEED)``: read-only file pages come back from the page cache, unchanged, if
anything touches them again, and are locked then).  ``memory()`` gives VmRSS, VmLck (with
MCL_ONFAULT the size of the locked ranges, not what is resident) and VmHWM from
/proc/self/status, and ``Locked`` (resident and locked) from /proc/self/smaps_rollup.
"""

from __future__ import annotations

import contextlib
import ctypes
import ctypes.util
import gc
import os
import struct
from dataclasses import dataclass, field

PR_SET_TIMERSLACK = 29
MCL_CURRENT, MCL_FUTURE, MCL_ONFAULT = 1, 2, 4
EINVAL = 22
MADV_DONTNEED = 4
DESIGN_ONLY = ("/scipy/", "/scipy.libs/", "/scipy_openblas", "/control/", "/matplotlib/",
               "/matplotlib.libs/", "/h5py/", "/h5py.libs/", "/PIL/", "/pillow.libs/",
               "/kiwisolver/", "/contourpy/", "/fontTools/")
"""Path parts of the libraries the loop never runs (the design, plots, files)."""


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
    else:
        h.results["mlockall"] = lock_all(libc)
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


def may_use_fifo(priority: int) -> bool:
    """Whether this process may run a thread at SCHED_FIFO ``priority`` (tried on the calling
    thread, then undone)."""
    try:
        policy, param = os.sched_getscheduler(0), os.sched_getparam(0)
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except (OSError, AttributeError):
        return False
    with contextlib.suppress(OSError):
        os.sched_setscheduler(0, policy, param)
    return True


def io_threads(ctx: object, priority: int | None, loop_cpu: int | None) -> str:
    """Ask libzmq's context ``ctx`` (before its first socket) to start its I/O threads at
    SCHED_FIFO ``priority`` and off ``loop_cpu``; the outcome, as ``harden`` reports.  (libzmq
    is not imported here: ``ctx`` is a zmq.Context, the option numbers are libzmq's.)"""
    zmq_sched_policy, zmq_priority, zmq_affinity_add = 4, 3, 7  # zmq.h, libzmq >= 4.3
    parts = []
    cpus = sorted(os.sched_getaffinity(0) - ({loop_cpu} if loop_cpu is not None else set()))
    if loop_cpu is not None and cpus:
        for c in cpus:
            ctx.set(zmq_affinity_add, c)  # type: ignore[attr-defined]
        parts.append(f"cpus {','.join(map(str, cpus))}")
    if priority is None:
        parts.insert(0, "normal policy (rt.io_priority unset)")
    elif may_use_fifo(priority):
        ctx.set(zmq_sched_policy, os.SCHED_FIFO)  # type: ignore[attr-defined]
        ctx.set(zmq_priority, priority)  # type: ignore[attr-defined]
        parts.insert(0, f"SCHED_FIFO {priority}")
    else:
        return f"failed: SCHED_FIFO {priority} not permitted (LimitRTPRIO?)"
    return "ok: " + ", ".join(parts)


def lock_all(libc: ctypes.CDLL | None = None) -> str:
    """mlockall, pages locked as they are touched (see the module docstring); the outcome."""
    libc = libc if libc is not None else _libc()
    gc.collect()
    with contextlib.suppress(AttributeError):  # glibc: free heap pages go back to the kernel
        libc.malloc_trim(0)
    dropped = drop_design_pages(libc)
    if libc.mlockall(MCL_CURRENT | MCL_FUTURE | MCL_ONFAULT) == 0:
        m = memory()
        return (f"ok: on fault, {m['Locked_kB'] / 1024:.0f} MiB resident and locked "
                f"({dropped / 1024:.0f} MiB of design-library pages dropped first)")
    if ctypes.get_errno() == EINVAL and libc.mlockall(MCL_CURRENT | MCL_FUTURE) == 0:
        return f"ok: all mapped pages (no MCL_ONFAULT), {memory()['Locked_kB'] / 1024:.0f} MiB"
    return f"failed: {_errno_text()} (LimitMEMLOCK?)"


def drop_design_pages(libc: ctypes.CDLL | None = None, parts: tuple[str, ...] = DESIGN_ONLY
                      ) -> int:
    """Drop the resident pages of read-only file mappings whose path holds one of ``parts``
    (before mlockall: locked pages cannot be dropped).  Returns the kB dropped (resident
    before)."""
    libc = libc if libc is not None else _libc()
    madvise = libc.madvise
    madvise.argtypes = [ctypes.c_void_p, ctypes.c_size_t, ctypes.c_int]
    regions: list[tuple[int, int, int]] = []  # start, end, resident kB
    cur: dict[str, int] | None = None
    try:
        with open("/proc/self/smaps") as f:
            for line in f:
                head = line.split(maxsplit=6)
                if len(head) >= 5 and "-" in head[0] and not head[0].endswith(":"):
                    cur = None
                    path = head[5].strip() if len(head) > 5 else ""
                    if "w" not in head[1] and any(x in path for x in parts):
                        lo, hi = (int(x, 16) for x in head[0].split("-"))
                        cur = {"lo": lo, "hi": hi}
                elif cur is not None and head and head[0] in ("Rss:", "Private_Dirty:",
                                                              "Anonymous:"):
                    cur[head[0]] = int(head[1])
                    if head[0] == "Anonymous:":  # the last of the three in each entry
                        # clean file pages only: a page the loader wrote (the relocations of
                        # a RELRO segment, read-only since) would come back unrelocated
                        if not cur["Anonymous:"] and not cur.get("Private_Dirty:", 0):
                            regions.append((cur["lo"], cur["hi"], cur.get("Rss:", 0)))
                        cur = None
    except (OSError, ValueError):
        return 0
    dropped = 0
    for lo, hi, rss in regions:
        if rss and madvise(lo, hi - lo, MADV_DONTNEED) == 0:
            dropped += rss
    return dropped


def memory(pid: int | str = "self") -> dict[str, int]:
    """VmRSS, VmLck, VmHWM, VmSize (/proc/PID/status) and Locked (resident and locked,
    /proc/PID/smaps_rollup) of a process, kB (-1 when unknown)."""
    out = {f"{k}_kB": -1 for k in ("VmRSS", "VmLck", "VmHWM", "VmSize", "Locked")}
    for name in ("status", "smaps_rollup"):
        try:
            with open(f"/proc/{pid}/{name}") as f:
                for line in f:
                    key = line.split(":", 1)[0]
                    if f"{key}_kB" in out:
                        out[f"{key}_kB"] = int(line.split()[1])
        except (OSError, ValueError, IndexError):
            pass
    return out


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
