"""A status flood at 10x the per-client limit against the 20 kHz loop (host clock, simulated rig:
config/paper.toml, the design-model plant, which runs in real time).

    .venv/bin/python bench/flood.py [--phase-s 20] [--repeats 3] [--factor 10] [--no-rt]

Alternates idle and flood phases of the same daemon (so both are measured side by side on the
same machine, under the same load from elsewhere): in every phase a well-behaved client asks
``status`` 20 times a second and its round trips are kept; in a flood phase another client
(one ROUTER identity) sends ``status`` at ``factor`` x ``api.client_rate_Hz`` without waiting for
the replies.  Per phase: the loop's missed deadlines and late ticks per tick (from status), the
well-behaved client's round-trip p50/p99/max, what the flooder got back (ok / rate_limited).
Prints one JSON object per phase and a summary (flood/idle ratios per pair, their spread).
Wall-clock figures belong here, never in a unit test.
"""

from __future__ import annotations

import argparse
import json
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np
import zmq

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from gripperd.client import Client, DaemonTimeout  # noqa: E402
from gripperd.config import load_config  # noqa: E402


def start_daemon(tmp: Path, config: Path, rt: bool) -> tuple[subprocess.Popen, str]:
    cfg = tmp / "flood.toml"
    cfg.write_text(f'extends = "{config}"\n[rt]\nenabled = {str(rt).lower()}\n[api]\n'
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


class Flooder(threading.Thread):
    """Sends status at ``rate_Hz`` from one DEALER, reading whatever replies come back."""

    def __init__(self, endpoint: str, rate_Hz: float):
        super().__init__(daemon=True)
        self.endpoint, self.rate = endpoint, rate_Hz
        self.stop = threading.Event()
        self.sent = self.ok = self.limited = 0

    def run(self) -> None:
        sock = zmq.Context.instance().socket(zmq.DEALER)
        sock.setsockopt(zmq.LINGER, 0)
        sock.setsockopt(zmq.SNDHWM, 100000)
        sock.connect(self.endpoint)
        period = 1.0 / self.rate
        t_next = time.monotonic()
        i = 0
        while not self.stop.is_set():
            now = time.monotonic()
            while t_next <= now:  # keep the rate even if this thread was descheduled
                with_id = json.dumps({"v": 1, "id": i, "cmd": "status"}).encode()
                try:
                    sock.send(with_id, zmq.NOBLOCK)
                    self.sent += 1
                except zmq.Again:
                    pass
                i += 1
                t_next += period
            while sock.poll(0):
                r = json.loads(sock.recv())
                if r.get("ok"):
                    self.ok += 1
                elif r.get("error", {}).get("code") == "rate_limited":
                    self.limited += 1
            time.sleep(max(0.0, min(period, t_next - time.monotonic())))
        sock.close()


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
        flooder.stop.set()
        flooder.join()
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
    args = ap.parse_args()
    limit = load_config(args.config).api.client_rate_Hz
    with tempfile.TemporaryDirectory(prefix="gflood", dir="/tmp") as d:
        proc, endpoint = start_daemon(Path(d), args.config.resolve(), args.rt)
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
    }
    print(json.dumps({"summary": summary}), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
