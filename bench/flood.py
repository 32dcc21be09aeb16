"""A status flood at 10x the per-client limit against the 20 kHz loop (host clock, simulated rig:
config/paper.toml, the design-model plant, which runs in real time).

    .venv/bin/python bench/flood.py [--phase-s 20] [--repeats 3] [--factor 10] [--no-rt]
                                    [--loop-cpu N] [--no-isolate]

Alternates idle and flood phases of the same daemon (so both are measured side by side on the
same machine, under the same load from elsewhere): in every phase a well-behaved client asks
``status`` 20 times a second and its round trips are kept; in a flood phase another client
(one ROUTER identity, a process of its own) sends ``status`` at ``factor`` x
``api.client_rate_Hz`` without waiting for the replies.  Per phase: the loop's missed deadlines
and late ticks per tick (from status), the well-behaved client's round-trip p50/p99/max, what
the flooder got back (ok / rate_limited).  Prints one JSON object per phase and a summary
(flood/idle ratios per pair, their spread).
Wall-clock figures belong here, never in a unit test.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import multiprocessing as mp
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np
import zmq

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from gripperd.client import Client, DaemonTimeout  # noqa: E402
from gripperd.config import load_config  # noqa: E402


def start_daemon(tmp: Path, config: Path, rt: bool,
                 loop_cpu: int | None) -> tuple[subprocess.Popen, str]:
    cfg = tmp / "flood.toml"
    cpu = "" if loop_cpu is None else f"cpu = {loop_cpu}\n"
    cfg.write_text(f'extends = "{config}"\n[rt]\nenabled = {str(rt).lower()}\n{cpu}[api]\n'
                   f'command_endpoint = "ipc://{tmp}/cmd.sock"\n'
                   f'telemetry_endpoint = "ipc://{tmp}/tlm.sock"\n')
    proc = subprocess.Popen([sys.executable, "-m", "gripperd.cli", "run", "--config", str(cfg),
                             "--clock", "host"], cwd=ROOT, stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL)
    endpoint = f"ipc://{tmp}/cmd.sock"
    c = Client(endpoint, timeout_s=0.5)
    t0 = time.monotonic()
    while time.monotonic() - t0 < 120:
        try:
            c.request("status")
            break
        except DaemonTimeout:
            if proc.poll() is not None:
                raise SystemExit(f"daemon exited {proc.returncode}") from None
    c.close()
    return proc, endpoint


class Flooder:
    """Sends status at ``rate_Hz`` from one DEALER, reading whatever replies come back: a process
    of its own (a thread would share this process's GIL with the probe, whose round trips would
    then include waiting for the flooder's Python: up to the 5 ms switch interval)."""

    def __init__(self, endpoint: str, rate_Hz: float):
        ctx = mp.get_context("spawn")
        self._stop = ctx.Event()
        self._rx, tx = ctx.Pipe(duplex=False)
        self._proc = ctx.Process(target=_flood, args=(endpoint, rate_Hz, self._stop, tx),
                                 daemon=True)
        self.sent = self.ok = self.limited = 0

    def start(self) -> None:
        self._proc.start()

    def stop_and_join(self) -> None:
        self._stop.set()
        if self._rx.poll(30.0):
            self.sent, self.ok, self.limited = self._rx.recv()
        self._proc.join(timeout=10.0)


def _flood(endpoint: str, rate: float, stop: Any, tx: Any) -> None:
    """The flooder process: keeps ``rate`` even when descheduled, sends its counts at the end.
    It runs at the normal policy whatever the probe's (``--probe-fifo``)."""
    with contextlib.suppress(OSError):
        os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    sock = zmq.Context.instance().socket(zmq.DEALER)
    sock.setsockopt(zmq.LINGER, 0)
    sock.setsockopt(zmq.SNDHWM, 100000)
    sock.connect(endpoint)
    sent = ok = limited = 0
    period = 1.0 / rate
    t_next = time.monotonic()
    i = 0
    while not stop.is_set():
        now = time.monotonic()
        while t_next <= now:
            with_id = json.dumps({"v": 1, "id": i, "cmd": "status"}).encode()
            try:
                sock.send(with_id, zmq.NOBLOCK)
                sent += 1
            except zmq.Again:
                pass
            i += 1
            t_next += period
        while sock.poll(0):
            r = json.loads(sock.recv())
            if r.get("ok"):
                ok += 1
            elif r.get("error", {}).get("code") == "rate_limited":
                limited += 1
        time.sleep(max(0.0, min(period, t_next - time.monotonic())))
    sock.close()
    tx.send((sent, ok, limited))


def loop_counts(c: Client) -> tuple[int, int, int]:
    lp = c.request("status")["loop"]
    return lp["ticks"], lp["missed_deadlines"], lp["late_ticks"]


def phase(endpoint: str, seconds: float, flood_rate: float | None) -> dict:
    probe = Client(endpoint, timeout_s=2.0)
    flooder = Flooder(endpoint, flood_rate) if flood_rate else None
    t0, m0, l0 = loop_counts(probe)
    if flooder:
        flooder.start()
    rtt = []
    timeouts = 0
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        t = time.perf_counter()
        try:
            probe.request("status")
            rtt.append(time.perf_counter() - t)
        except DaemonTimeout:
            timeouts += 1
        time.sleep(0.05)
    if flooder:
        flooder.stop_and_join()
    t1, m1, l1 = loop_counts(probe)
    probe.close()
    ticks = t1 - t0
    out = {"phase": "flood" if flood_rate else "idle", "seconds": seconds, "ticks": ticks,
           "missed_per_tick": (m1 - m0) / max(1, ticks + m1 - m0),
           "late_per_tick": (l1 - l0) / max(1, ticks),
           "rtt_p50_ms": float(np.percentile(rtt, 50) * 1e3),
           "rtt_p99_ms": float(np.percentile(rtt, 99) * 1e3),
           "rtt_max_ms": float(max(rtt) * 1e3), "probe_timeouts": timeouts}
    if flooder:
        out.update(flood_rate_Hz=flood_rate, flood_sent=flooder.sent, flood_ok=flooder.ok,
                   flood_rate_limited=flooder.limited)
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--phase-s", type=float, default=20.0)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--factor", type=float, default=10.0)
    # the design-model plant: the truth plant of sim.toml is slower than real time
    ap.add_argument("--config", type=Path, default=ROOT / "config" / "paper.toml")
    ap.add_argument("--rt", action=argparse.BooleanOptionalAction, default=True,
                    help="the daemon's real-time hardening, as the service runs it (SCHED_FIFO, "
                         "mlockall; needs the privilege); --no-rt: the loop shares the CPU with "
                         "the clients as any process would")
    ap.add_argument("--loop-cpu", type=int, default=max(os.sched_getaffinity(0)),
                    help="rt.cpu of the daemon's loop (default: the last CPU); -1: unpinned")
    ap.add_argument("--isolate", action=argparse.BooleanOptionalAction, default=True,
                    help="the clients and the daemon's other threads start on the CPUs other "
                         "than the loop's, as the documented service (an isolated CPU, "
                         "CPUAffinity= of the others: docs/bench-setup.md); --no-isolate: they "
                         "may run on the loop's CPU too")
    args = ap.parse_args()
    limit = load_config(args.config).api.client_rate_Hz
    loop_cpu = None if args.loop_cpu < 0 else args.loop_cpu
    others = os.sched_getaffinity(0) - {loop_cpu}
    if args.isolate and loop_cpu is not None and others:
        os.sched_setaffinity(0, others)  # inherited by the daemon, the flooder
    print(json.dumps({"loop_cpu": loop_cpu, "isolate": args.isolate, "rt": args.rt,
                      "load_at_start": os.getloadavg()}), flush=True)
    with tempfile.TemporaryDirectory(prefix="gflood", dir="/tmp") as d:
        proc, endpoint = start_daemon(Path(d), args.config.resolve(), args.rt, loop_cpu)
        try:
            time.sleep(3.0)  # start-up transients out of the way
            rows = []
            for _ in range(args.repeats):
                for rate in (None, args.factor * limit):
                    rows.append(phase(endpoint, args.phase_s, rate))
                    print(json.dumps(rows[-1]), flush=True)
        finally:
            proc.send_signal(signal.SIGTERM)
            proc.wait(timeout=30)
    pairs = list(zip(rows[0::2], rows[1::2], strict=True))
    ratios = [(f["missed_per_tick"] + 1e-9) / (i["missed_per_tick"] + 1e-9) for i, f in pairs]
    late = [(f["late_per_tick"] + 1e-9) / (i["late_per_tick"] + 1e-9) for i, f in pairs]
    summary = {
        "client_rate_limit_Hz": limit, "flood_rate_Hz": args.factor * limit,
        "idle_missed_per_tick": [i["missed_per_tick"] for i, _ in pairs],
        "flood_missed_per_tick": [f["missed_per_tick"] for _, f in pairs],
        "missed_ratio_flood_over_idle": ratios, "late_ratio_flood_over_idle": late,
        "flood_probe_rtt_p99_ms": [f["rtt_p99_ms"] for _, f in pairs],
        "idle_probe_rtt_p99_ms": [i["rtt_p99_ms"] for i, _ in pairs],
        # the machine's own spread: the idle phases against each other, and the medians
        "idle_max_over_min": (max(i["missed_per_tick"] for i, _ in pairs) + 1e-9)
        / (min(i["missed_per_tick"] for i, _ in pairs) + 1e-9),
        "median_flood_over_median_idle": (float(np.median([f["missed_per_tick"]
                                                           for _, f in pairs])) + 1e-9)
        / (float(np.median([i["missed_per_tick"] for i, _ in pairs])) + 1e-9),
    }
    print(json.dumps({"summary": summary}), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
