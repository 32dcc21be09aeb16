"""The load `make bench` puts on the machine, and what it reads to explain a late tick.

``Load(cpus, cmd_ep, tlm_ep)``: a CPU-bound process pinned to each of ``cpus`` (every core but
the loop's), and a process of client bursts on the daemon's own endpoints: command clients that
connect, send a burst of ``status`` requests back to back, disconnect and start again, and
telemetry subscribers that connect, drain for a while and leave.

``snapshot(pid)``: what the kernel counted for the loop thread and the machine (context
switches, page faults, the thread's time on a CPU, interrupts per CPU, steal time of the
hypervisor); ``delta(a, b)``.

``python bench/load.py clients CMD TLM SECONDS``: the client process (started by ``Load``).
``python bench/load.py echo CMD TLM CPU``: the round trip's floor, a server that answers every
request at once with a status-sized reply, hardened as the daemon's loop is (SCHED_FIFO 80 on
CPU, libzmq's I/O threads at SCHED_FIFO 10 on the others) and blocking in ``poll`` between
requests; on TLM it publishes telemetry blocks of the daemon's size and rate (200 rows of the
default design's columns every 10 ms), so a client that subscribes has the same traffic.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

HOG = "import os,sys\nos.sched_setaffinity(0, {int(sys.argv[1])})\nx = 0\nwhile True:\n x += 1\n"


class Load:
    """Start with ``with Load(...)``: the hogs and the clients run until the block ends."""

    def __init__(self, cpus: list[int], cmd_ep: str | None = None, tlm_ep: str | None = None,
                 seconds: float = 60.0, clients: int = 4, subscribers: int = 2) -> None:
        self.cpus, self.cmd_ep, self.tlm_ep = cpus, cmd_ep, tlm_ep
        self.seconds, self.clients, self.subscribers = seconds, clients, subscribers
        self.procs: list[subprocess.Popen] = []
        self.client_report: dict[str, Any] = {}

    def __enter__(self) -> Load:
        for c in self.cpus:
            self.procs.append(subprocess.Popen([sys.executable, "-c", HOG, str(c)]))
        if self.cmd_ep is not None:
            self._clients = subprocess.Popen(
                [sys.executable, str(Path(__file__).resolve()), "clients", self.cmd_ep,
                 str(self.tlm_ep), str(self.seconds), str(self.clients), str(self.subscribers)],
                stdout=subprocess.PIPE, text=True)
            self.procs.append(self._clients)
        time.sleep(0.3)  # the load is on before the measurement starts
        return self

    def __exit__(self, *exc: object) -> None:
        for p in self.procs:
            if p.poll() is None:
                p.send_signal(signal.SIGTERM)
        for p in self.procs:
            try:
                out, _ = p.communicate(timeout=10)
            except subprocess.TimeoutExpired:
                p.kill()
                out = None
            if p is getattr(self, "_clients", None) and out:
                import contextlib
                import json

                with contextlib.suppress(ValueError, IndexError):
                    self.client_report = json.loads(out.strip().splitlines()[-1])


def clients_main(cmd_ep: str, tlm_ep: str, seconds: float, n_clients: int, n_subs: int) -> int:
    """Bursts of command clients and telemetry subscribers until SIGTERM or ``seconds``."""
    import json
    import threading

    import zmq

    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    ctx = zmq.Context()
    counts = {"requests": 0, "answers": 0, "connections": 0, "telemetry_messages": 0}
    lock = threading.Lock()

    def commander() -> None:
        while not stop.is_set():
            s = ctx.socket(zmq.DEALER)
            s.setsockopt(zmq.LINGER, 0)
            s.connect(cmd_ep)
            got = 0
            for i in range(20):  # a burst: 20 requests back to back, then the answers
                s.send(json.dumps({"v": 1, "id": i + 1, "cmd": "status"}).encode())
            t_end = time.monotonic() + 1.0
            while got < 20 and time.monotonic() < t_end and not stop.is_set():
                if s.poll(50):
                    s.recv()
                    got += 1
            s.close(0)
            with lock:
                counts["requests"] += 20
                counts["answers"] += got
                counts["connections"] += 1
            stop.wait(0.02)

    def subscriber() -> None:
        while not stop.is_set():
            s = ctx.socket(zmq.SUB)
            s.setsockopt(zmq.LINGER, 0)
            s.setsockopt(zmq.SUBSCRIBE, b"")
            s.connect(tlm_ep)
            t_end = time.monotonic() + 2.0
            n = 0
            while time.monotonic() < t_end and not stop.is_set():
                if s.poll(50):
                    s.recv()
                    n += 1
            s.close(0)
            with lock:
                counts["telemetry_messages"] += n
                counts["connections"] += 1

    threads = [threading.Thread(target=commander, daemon=True) for _ in range(n_clients)]
    threads += [threading.Thread(target=subscriber, daemon=True) for _ in range(n_subs)]
    for t in threads:
        t.start()
    stop.wait(seconds)
    stop.set()
    for t in threads:
        t.join(timeout=2)
    print(json.dumps(counts), flush=True)
    ctx.destroy(0)
    return 0


# ----------------------------------------------------------------------------- what the kernel saw
def _cpu_irqs() -> dict[int, int]:
    """Interrupts per CPU, all sources (/proc/interrupts)."""
    lines = Path("/proc/interrupts").read_text().splitlines()
    ncpu = len(lines[0].split())
    tot = [0] * ncpu
    for line in lines[1:]:
        parts = line.split()[1:1 + ncpu]
        for i, v in enumerate(parts):
            if v.isdigit():
                tot[i] += int(v)
    return dict(enumerate(tot))


def _steal_ticks() -> dict[str, int]:
    """Steal and irq time per CPU in USER_HZ ticks (/proc/stat)."""
    out = {}
    for line in Path("/proc/stat").read_text().splitlines():
        if line.startswith("cpu") and line[3].isdigit():
            f = line.split()
            out[f[0]] = int(f[8])  # steal
    return out


def snapshot(pid: int | None = None, tid: int | None = None) -> dict[str, Any]:
    """The counters of the loop thread (``tid``, default the main thread) of ``pid``."""
    snap: dict[str, Any] = {"t": time.monotonic(), "irqs": _cpu_irqs(), "steal": _steal_ticks()}
    if pid is not None:
        tid = tid or pid
        try:
            st = Path(f"/proc/{pid}/task/{tid}/stat").read_text()
            f = st[st.rindex(")") + 2:].split()
            snap["minflt"], snap["majflt"] = int(f[7]), int(f[9])
            # time on a CPU, ns (schedstat): against RT throttling's 95 % of each second
            snap["cpu_ns"] = int(Path(f"/proc/{pid}/task/{tid}/schedstat").read_text().split()[0])
            for line in Path(f"/proc/{pid}/task/{tid}/status").read_text().splitlines():
                if line.startswith("voluntary_ctxt_switches"):
                    snap["vcsw"] = int(line.split()[1])
                elif line.startswith("nonvoluntary_ctxt_switches"):
                    snap["nvcsw"] = int(line.split()[1])
                elif line.startswith("Cpus_allowed_list"):
                    snap["cpus"] = line.split()[1]
        except (OSError, ValueError):
            pass
    return snap


def delta(a: dict[str, Any], b: dict[str, Any]) -> dict[str, Any]:
    """What happened between two snapshots, per second where it is a rate."""
    dt = max(1e-9, b["t"] - a["t"])
    hz = os.sysconf("SC_CLK_TCK")
    out: dict[str, Any] = {"seconds": dt}
    out["irqs_per_s"] = {c: (b["irqs"][c] - a["irqs"].get(c, 0)) / dt for c in b["irqs"]}
    out["steal_pct"] = {c: 100.0 * (b["steal"][c] - a["steal"].get(c, 0)) / hz / dt
                        for c in b["steal"]}
    for k in ("minflt", "majflt", "vcsw", "nvcsw"):
        if k in a and k in b:
            out[k] = b[k] - a[k]
    if "cpu_ns" in a and "cpu_ns" in b:
        out["cpu_pct"] = 100.0 * (b["cpu_ns"] - a["cpu_ns"]) * 1e-9 / dt
    if "cpus" in b:
        out["cpus"] = b["cpus"]
    return out


def rt_throttling() -> dict[str, int]:
    """The kernel's RT bandwidth limit (sched_rt_runtime_us of sched_rt_period_us)."""
    out = {}
    for k in ("sched_rt_runtime_us", "sched_rt_period_us"):
        try:
            out[k] = int(Path(f"/proc/sys/kernel/{k}").read_text())
        except (OSError, ValueError):
            out[k] = -1
    return out


def echo_main(cmd_ep: str, tlm_ep: str, cpu: int) -> int:
    """The round trip without the daemon's work (see the module docstring), until SIGTERM."""
    import contextlib
    import json

    import numpy as np
    import zmq

    from gripperd.messages import encode_telemetry
    from gripperd.telemetry import block_dtype

    stop = []
    signal.signal(signal.SIGTERM, lambda *_: stop.append(1))
    ctx = zmq.Context()
    others = sorted(os.sched_getaffinity(0) - {cpu})
    ctx.set(zmq.THREAD_SCHED_POLICY, os.SCHED_FIFO)
    ctx.set(zmq.THREAD_PRIORITY, 10)
    for c in others:
        ctx.set(zmq.THREAD_AFFINITY_CPU_ADD, c)
    router, pub = ctx.socket(zmq.ROUTER), ctx.socket(zmq.PUB)
    for sock, ep in ((router, cmd_ep), (pub, tlm_ep)):
        sock.setsockopt(zmq.LINGER, 0)
        sock.bind(ep)
    os.sched_setaffinity(0, {cpu})
    os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(80))
    body = json.dumps({"state": "GRIP", "pad": "x" * 1100}).encode()[1:]
    rows = 200
    block = np.zeros(rows, dtype=block_dtype(10))
    seq, next_block = 0, time.monotonic()
    while not stop:
        now = time.monotonic()
        if now >= next_block:
            block["seq"] = np.arange(seq, seq + rows)
            seq += rows
            next_block += 0.01
            with contextlib.suppress(zmq.Again):
                pub.send(encode_telemetry(block), zmq.NOBLOCK)
        if not router.poll(max(0, int((next_block - time.monotonic()) * 1e3))):
            continue
        while True:
            try:
                frames = router.recv_multipart(zmq.NOBLOCK)
            except zmq.Again:
                break
            rid = json.loads(frames[-1]).get("id")
            router.send_multipart([*frames[:-1], b'{"v": 1, "id": %d, "ok": true, ' % rid + body])
    ctx.destroy(0)
    return 0


if __name__ == "__main__":
    if sys.argv[1:2] == ["clients"]:
        a = sys.argv[2:]
        sys.exit(clients_main(a[0], a[1], float(a[2]), int(a[3]), int(a[4])))
    if sys.argv[1:2] == ["echo"]:
        a = sys.argv[2:]
        sys.exit(echo_main(a[0], a[1], int(a[2])))
    sys.exit("usage: load.py clients CMD_EP TLM_EP SECONDS N_CLIENTS N_SUBSCRIBERS | "
             "echo CMD_EP TLM_EP CPU")
