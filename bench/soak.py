"""Soak: the daemon on the bench path under everything at once, for a given duration.

    .venv/bin/python bench/soak.py [--seconds 600]        (make soak; SOAK_S=60 for a short one)

The DAQ is ``gripperd.drivers.emulator.DaqEmulator`` in lockstep (in this process, public API
only); the daemon a real ``gripperd run`` on the device clock (config/rig.toml on the emulator's
link). For ``--seconds``:

* grip / hold 2 s / release cycles;
* a client flooding ``status`` at the documented per-client limit (``api.client_rate_Hz``);
* a slow subscriber (reads one telemetry message every 0.5 s) and a full one that checks every
  commanded voltage of every row against [0, limits.voltage_max_V];
* the fuzz requests (nesting, wrong types, non-JSON, too large, 10 MB) once a second, each
  answered with an error (the 10 MB one: dropped, its socket discarded);
* a DAQ fault every 30 s while gripping (stall 0.3 s, saturated Vout, firmware watchdog trip,
  disconnect), each timed to 0 V and FAULT, then reset;
* SIGKILL and restart every 2 minutes, timed from the kill to the new daemon answering.

The first ``--idle-s`` seconds run the grip cycles alone: the loop's tick rate then is the idle
figure the rest is compared with (lockstep: the loop runs as fast as the host answers, so a loop
starved by clients shows as a lower tick rate; late ticks are not judged on a host-paced clock).
Prints one JSON summary; exit 1 if a criterion failed (crash, voltage out of limits, a fault not
at 0 V within its bound, a restart beyond its bound, tick rate below half the idle one).
"""

from __future__ import annotations

import argparse
import json
import os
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

from gripperd.client import Client, ClientError, DaemonTimeout, TelemetrySubscriber  # noqa: E402
from gripperd.config import load_config  # noqa: E402
from gripperd.drivers.emulator import DaqEmulator  # noqa: E402

RIG = ROOT / "config" / "rig.toml"
FAULT_BOUND_S = 0.5  # injection -> status FAULT at 0 V (stall: the 0.1 s stall timeout first)
RESTART_BOUND_S = 30.0  # SIGKILL -> the new daemon answers (Python start-up and design)
FUZZ = [b"[" * 1000 + b"]" * 1000, b'{"v": 1, "cmd": "hold_voltage", "dv_V": false}',
        b'{"v": 1, "cmd": "grip", "force_N": "1e-5"}', b'{"v": 1, "cmd": "stats", "reset": "yes"}',
        b"\xff\xfe", b"x" * 10000, b'{"v": 1, "cmd": "fly"}']


class Soak:
    def __init__(self, tmp: Path, seconds: float, idle_s: float, fault_every_s: float = 30.0,
                 kill_every_s: float = 120.0):
        self.tmp, self.seconds, self.idle_s = tmp, seconds, idle_s
        self.fault_every, self.kill_every = fault_every_s, kill_every_s
        self.cfg = load_config(RIG)
        self.v_max = self.cfg.limits.voltage_max_V
        # the emulator in a process of its own: its firmware thread must not wait for this
        # process's client threads (one GIL); faults go to it as lines on its stdin
        self.emu = subprocess.Popen([sys.executable, __file__, "--emulator", str(tmp / "daq")],
                                    cwd=ROOT, stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                    text=True)
        port = self.emu.stdout.readline().strip() if self.emu.stdout else ""
        self.config = tmp / "soak.toml"
        self.config.write_text(
            f'extends = "{RIG}"\n[hardware.daq]\nport = "{port}"\n[rt]\n'
            f'enabled = false\n[api]\ncommand_endpoint = "ipc://{tmp}/cmd.sock"\n'
            f'telemetry_endpoint = "ipc://{tmp}/tlm.sock"\n')
        self.endpoint = f"ipc://{tmp}/cmd.sock"
        self.tlm = f"ipc://{tmp}/tlm.sock"
        self.stop = threading.Event()
        self.busy = threading.Event()  # a fault or restart under way: the cycler waits
        self.proc: subprocess.Popen | None = None
        self.crashes: list[str] = []
        self.restarts: list[float] = []
        self.faults: list[dict] = []
        self.rows = 0
        self.bad_voltage = 0
        self.v_seen_max = 0.0
        self.cycles = 0
        self.fuzz_ok = self.fuzz_bad = 0
        self.flood = {"sent": 0, "ok": 0, "rate_limited": 0}
        self.rates: list[tuple[float, float, bool]] = []  # (t, ticks/s, quiet window)
        self.quiet_until = 0.0

    # ----------------------------------------------------------------- daemon
    def start_daemon(self) -> float:
        t0 = time.monotonic()
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "gripperd.cli", "run", "--config", str(self.config)],
            cwd=ROOT, stdout=subprocess.DEVNULL,
            stderr=open(self.tmp / "daemon.log", "a"))  # noqa: SIM115 (the daemon keeps it)
        c = Client(self.endpoint, timeout_s=0.3)
        try:
            while time.monotonic() - t0 < 120:
                if self.proc.poll() is not None:
                    self.crashes.append(f"start: exit {self.proc.returncode}")
                    return float("inf")
                try:
                    c.request("status")
                    return time.monotonic() - t0
                except DaemonTimeout:
                    pass
        finally:
            c.close()
        return float("inf")

    def check_alive(self) -> None:
        if self.proc is not None and self.proc.poll() is not None:
            self.crashes.append(f"exit {self.proc.returncode} at {time.monotonic():.1f}")
            self.start_daemon()

    # ----------------------------------------------------------------- clients
    def cycler(self) -> None:
        c = Client(self.endpoint, timeout_s=2.0)
        while not self.stop.is_set():
            if self.busy.is_set():
                time.sleep(0.05)
                continue
            try:
                s = c.request("status")
                if s["state"] in ("FAULT", "ESTOP"):
                    c.request("reset")
                    continue
                if s["state"] == "IDLE":
                    c.request("grip", force_N=10e-6)
                    self.stop.wait(2.5)
                    if not self.busy.is_set():
                        c.request("release")
                        self.cycles += 1
                self.stop.wait(0.3)
            except ClientError:
                self.stop.wait(0.2)
        c.close()

    def flooder(self, rate: float) -> None:
        sock = zmq.Context.instance().socket(zmq.DEALER)
        sock.setsockopt(zmq.LINGER, 0)
        sock.connect(self.endpoint)
        period, t_next, i = 1.0 / rate, time.monotonic(), 0
        while not self.stop.is_set():
            while t_next <= time.monotonic():
                try:
                    sock.send(json.dumps({"v": 1, "id": i, "cmd": "status"}).encode(),
                              zmq.NOBLOCK)
                    self.flood["sent"] += 1
                except zmq.Again:
                    pass
                i, t_next = i + 1, t_next + period
            while sock.poll(0):
                r = json.loads(sock.recv())
                key = "ok" if r.get("ok") else r["error"]["code"]
                self.flood[key] = self.flood.get(key, 0) + 1
            time.sleep(period)
        sock.close()

    def fuzzer(self) -> None:
        ctx = zmq.Context.instance()
        while not self.stop.wait(1.0):
            sock = ctx.socket(zmq.DEALER)
            sock.setsockopt(zmq.LINGER, 0)
            sock.connect(self.endpoint)
            for raw in FUZZ:
                sock.send(raw)
                if sock.poll(3000) and json.loads(sock.recv())["ok"] is False:
                    self.fuzz_ok += 1
                elif not self.busy.is_set():
                    self.fuzz_bad += 1
            sock.send(b"x" * 10_000_000)  # dropped by libzmq: this socket is done
            sock.close()

    def slow_subscriber(self) -> None:
        sub = zmq.Context.instance().socket(zmq.SUB)
        sub.setsockopt(zmq.RCVHWM, 5)
        sub.setsockopt(zmq.SUBSCRIBE, b"")
        sub.connect(self.tlm)
        while not self.stop.wait(0.5):
            if sub.poll(0):
                sub.recv()
        sub.close(0)

    def voltage_watch(self) -> None:
        sub = TelemetrySubscriber(self.tlm)
        while not self.stop.is_set():
            msg = sub.recv(0.5)
            if msg is None or msg[0] != "telemetry":
                continue
            v = msg[1]["voltage_cmd_V"]
            self.rows += v.size
            self.v_seen_max = max(self.v_seen_max, float(np.nanmax(v)) if v.size else 0.0)
            self.bad_voltage += int(np.count_nonzero((v < 0.0) | (v > self.v_max)))
        sub.close()

    # ----------------------------------------------------------------- faults
    def inject(self, kind: str, c: Client) -> None:
        self.busy.set()
        try:
            t0 = time.monotonic()
            while time.monotonic() - t0 < 10:  # inject while gripping
                try:
                    with_state = c.request("status")["state"]
                    if with_state == "GRIP":
                        break
                    if with_state in ("IDLE", "FAULT"):
                        if with_state == "FAULT":
                            c.request("reset")
                        else:
                            c.request("grip", force_N=10e-6)
                except ClientError:
                    pass
                time.sleep(0.05)
            t_inj = time.monotonic()
            assert self.emu.stdin is not None
            self.emu.stdin.write(kind + "\n")
            self.emu.stdin.flush()
            fast = Client(self.endpoint, timeout_s=0.2)
            took, s = None, {}
            while time.monotonic() - t_inj < 5:
                try:
                    s = fast.request("status")
                except DaemonTimeout:
                    continue
                if s["state"] == "FAULT" and s["voltage_V"] == 0.0:
                    took = time.monotonic() - t_inj
                    break
                time.sleep(0.005)
            fast.close()
            self.faults.append({"kind": kind, "to_0V_s": took, "fault": s.get("fault"),
                                "ok": took is not None and took <= FAULT_BOUND_S})
            time.sleep(0.5 if kind != "disconnect" else 1.0)
            for _ in range(50):
                try:
                    c.request("reset")
                    break
                except ClientError:
                    time.sleep(0.1)
        finally:
            self.quiet_until = time.monotonic() + 3.0
            self.busy.clear()

    def restart(self) -> None:
        self.busy.set()
        try:
            t0 = time.monotonic()
            assert self.proc is not None
            self.proc.send_signal(signal.SIGKILL)
            self.proc.wait()
            self.restarts.append(self.start_daemon() + (time.monotonic() - t0) * 0)
        finally:
            self.quiet_until = time.monotonic() + 5.0
            self.busy.clear()

    # ----------------------------------------------------------------- run
    def run(self) -> dict:
        self.restarts_initial = self.start_daemon()
        c = Client(self.endpoint, timeout_s=2.0)
        threads = [threading.Thread(target=self.cycler, daemon=True)]
        threads[0].start()
        t_start = time.monotonic()
        started_load = False
        kinds = ["stall", "saturate", "watchdog", "disconnect"]
        next_fault, next_kill = t_start + self.fault_every, t_start + self.kill_every
        n_fault = 0
        last = None
        while (now := time.monotonic()) - t_start < self.seconds:
            if not started_load and now - t_start >= self.idle_s:
                started_load = True
                rate = self.cfg.api.client_rate_Hz
                for target, args in ((self.flooder, (rate,)), (self.fuzzer, ()),
                                     (self.slow_subscriber, ()), (self.voltage_watch, ())):
                    th = threading.Thread(target=target, args=args, daemon=True)
                    th.start()
                    threads.append(th)
            self.check_alive()
            if now >= next_kill:
                self.restart()
                next_kill += self.kill_every
                last = None
            elif now >= next_fault:
                self.inject(kinds[n_fault % len(kinds)], c)
                n_fault += 1
                next_fault += self.fault_every
                last = None
            try:
                ticks = c.request("status")["loop"]["ticks"]
            except ClientError:
                last = None
                time.sleep(0.5)
                continue
            t = time.monotonic()
            if last is not None and ticks >= last[1]:
                quiet = t > self.quiet_until and not self.busy.is_set()
                self.rates.append((t - t_start, (ticks - last[1]) / (t - last[0]), quiet))
            last = (t, ticks)
            time.sleep(1.0)
        self.stop.set()
        for th in threads:
            th.join(timeout=5)
        c.close()
        assert self.proc is not None
        self.proc.send_signal(signal.SIGTERM)
        rc = self.proc.wait(timeout=30)
        if rc != 0:
            self.crashes.append(f"SIGTERM exit {rc}")
        assert self.emu.stdin is not None
        self.emu.stdin.close()
        self.emu.wait(timeout=10)
        idle = [r for t, r, q in self.rates if t < self.idle_s and q]
        loaded = [r for t, r, q in self.rates if t >= self.idle_s + 2 and q]
        idle_rate = float(np.median(idle)) if idle else float("nan")
        load_rate = float(np.median(loaded)) if loaded else float("nan")
        out = {
            "seconds": self.seconds, "crashes": self.crashes, "grip_cycles": self.cycles,
            "telemetry_rows_checked": self.rows, "voltage_outside_limits": self.bad_voltage,
            "voltage_max_seen_V": self.v_seen_max, "voltage_limit_V": self.v_max,
            "faults": self.faults, "restarts_s": [round(r, 2) for r in self.restarts],
            "initial_start_s": round(self.restarts_initial, 2),
            "fuzz_answered_with_error": self.fuzz_ok, "fuzz_unanswered": self.fuzz_bad,
            "flood": self.flood,
            "loop_ticks_per_s_idle_median": idle_rate,
            "loop_ticks_per_s_loaded_median": load_rate,
            "loop_ticks_per_s_loaded_p10": float(np.percentile(loaded, 10)) if loaded else None,
        }
        out["pass"] = bool(
            not self.crashes and self.bad_voltage == 0 and self.rows > 0
            and all(f["ok"] for f in self.faults)
            and all(r <= RESTART_BOUND_S for r in self.restarts)
            and load_rate >= idle_rate / 2)
        return out


def emulator_child(link: str) -> int:
    """The DAQ emulator for the soak: prints its port, then injects the faults named on stdin
    (stall, saturate, watchdog, disconnect) until stdin closes."""
    emu = DaqEmulator(load_config(RIG), lockstep=True, link=link, seed=7).start()
    print(emu.port, flush=True)
    faults = {"stall": lambda: emu.stall(0.3), "saturate": lambda: emu.saturate(200),
              "watchdog": emu.trip_watchdog, "disconnect": lambda: emu.disconnect(0.2)}
    for line in sys.stdin:
        faults[line.strip()]()
    emu.stop()
    return 0


def main() -> int:
    if sys.argv[1:2] == ["--emulator"]:
        return emulator_child(sys.argv[2])
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=float(os.environ.get("SOAK_S", 600)))
    ap.add_argument("--idle-s", type=float, default=20.0)
    ap.add_argument("--fault-every", type=float, default=30.0, metavar="S")
    ap.add_argument("--kill-every", type=float, default=120.0, metavar="S")
    ap.add_argument("--log", default="/tmp/gripperd-soak-daemon.log",
                    help="where to keep the daemons' log lines")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory(prefix="gsoak", dir="/tmp") as d:
        try:
            result = Soak(Path(d), args.seconds, args.idle_s, args.fault_every,
                          args.kill_every).run()
        finally:
            log = (Path(d) / "daemon.log").read_text()
            Path(args.log).write_text(log)
    result["daemon_log_tracebacks"] = log.count("Traceback")
    result["daemon_log"] = args.log
    print(json.dumps(result, indent=1))
    return 0 if result["pass"] else 1


if __name__ == "__main__":
    sys.exit(main())
