"""The bench path in real time without hardware: `gripperd emulate` (20 kHz of wall time, the C
firmware core behind the simulated rig, over a pty) and `gripperd run` on a configuration for
that link (config/emulated.toml), a 10 uN grip held for ``--hold-s`` seconds.

    .venv/bin/python bench/emulated_grip.py [--hold-s 60] [--config config/emulated.toml]
                                            [--rt] [--daemon-cpu N] [--emulator-cpu M]

Prints one JSON object: the transport delay measured at start, the loop's ticks and late ticks,
the outputs the firmware flagged late, the states seen, the FAULT if any (with the daemon's log
line), and the force estimate over the hold (GRIP rows of the telemetry, after the first
second).  Wall-clock figures belong here, never in a unit test.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from gripperd.client import Client, DaemonError, TelemetrySubscriber  # noqa: E402
from gripperd.supervisor import State  # noqa: E402

DAQ_KEYS = ("delay_samples", "delay_min_samples", "delay_max_samples", "output_frames",
            "late_output_frames", "lost_samples", "skipped_samples", "max_backlog_samples",
            "decoder_crc_errors")


def _wait_for(path: Path, proc: subprocess.Popen, what: str, log: Path) -> None:
    t0 = time.monotonic()
    while not path.exists():
        if proc.poll() is not None or time.monotonic() - t0 > 60.0:
            raise SystemExit(f"{what} did not start: {log.read_text()[-2000:]}")
        time.sleep(0.05)


def _pin(pid: int, cpu: int | None) -> None:
    if cpu is None:
        return
    for tid in os.listdir(f"/proc/{pid}/task"):
        with contextlib.suppress(OSError):
            os.sched_setaffinity(int(tid), {cpu})


def run(args: argparse.Namespace, tmp: Path) -> dict:
    link = tmp / "daq"
    emu_log, d_log = tmp / "emulator.log", tmp / "daemon.log"
    out: dict = {"hold_s": args.hold_s, "config": str(args.config),
                 "load_at_start": os.getloadavg()}
    with contextlib.ExitStack() as stack:
        elog = stack.enter_context(open(emu_log, "w"))
        emu = subprocess.Popen([sys.executable, "-m", "gripperd.cli", "emulate", "--config",
                                str(ROOT / "config" / "rig.toml"), "--link", str(link)],
                               cwd=ROOT, stdout=elog, stderr=subprocess.STDOUT)
        stack.callback(_stop, emu)
        _wait_for(link, emu, "the emulator", emu_log)
        _pin(emu.pid, args.emulator_cpu)
        cmd, tlm = f"ipc://{tmp}/cmd.sock", f"ipc://{tmp}/tlm.sock"
        cfg = tmp / "run.toml"
        rt = "[rt]\n" + (f"enabled = {str(args.rt).lower()}\n" if args.rt is not None else "")
        rt += f"cpu = {args.daemon_cpu}\n" if args.daemon_cpu is not None else ""
        cfg.write_text(f'extends = "{args.config.resolve()}"\n[hardware.daq]\nport = "{link}"\n'
                       '[hardware.interferometer]\nlibrary_path = "absent.so"\n' + rt +
                       f'[api]\ncommand_endpoint = "{cmd}"\ntelemetry_endpoint = "{tlm}"\n')
        dlog = stack.enter_context(open(d_log, "w"))
        daemon = subprocess.Popen([sys.executable, "-m", "gripperd.cli", "run", "--config",
                                   str(cfg)], cwd=ROOT, stdout=dlog, stderr=subprocess.STDOUT)
        stack.callback(_stop, daemon)
        _wait_for(tmp / "cmd.sock", daemon, "the daemon", d_log)
        client = Client(cmd, timeout_s=5.0)
        stack.callback(client.close)
        sub = TelemetrySubscriber(tlm, rcvhwm=100_000)
        stack.callback(sub.close)
        client.request("grip", force_N=args.force_uN * 1e-6)
        t0 = time.monotonic()
        est: list[np.ndarray] = []
        states: set[str] = set()
        held = 0.0
        while time.monotonic() - t0 < args.hold_s + 1.0:
            got = sub.recv(0.05)
            if got is None or got[0] != "telemetry":
                continue
            block = got[1]
            states.update(State(int(s)).name for s in np.unique(block["state"]))
            grip = block["state"] == State.GRIP
            if time.monotonic() - t0 > 1.0 and grip.any():
                est.append(block["force_est_N"][grip])
            if grip.all():
                held = time.monotonic() - t0
        status = client.request("stats")
        st = client.request("status")
        loop, daq = st["loop"], status.get("daq") or {}
        e = np.concatenate(est) if est else np.array([np.nan])
        out.update({
            "state_at_end": st["state"], "fault": st["fault"], "states_seen": sorted(states),
            "held_in_grip_s": round(held - 1.0, 2) if held else 0.0,
            "ticks": loop["ticks"], "late_ticks": loop["late_ticks"],
            "late_fraction": loop["late_ticks"] / max(1, loop["ticks"]),
            "daq": {k: daq.get(k) for k in DAQ_KEYS},
            "force_est_uN": {"mean": float(e.mean() * 1e6), "min": float(e.min() * 1e6),
                             "max": float(e.max() * 1e6), "rows": int(e.size)},
            "reference_uN": args.force_uN,
        })
        with contextlib.suppress(DaemonError):
            client.request("release")
    faults = [line for line in d_log.read_text().splitlines() if '"FAULT"' in line]
    out["fault_log"] = faults[:2]
    return out


def _stop(proc: subprocess.Popen) -> None:
    if proc.poll() is None:
        proc.terminate()
        try:
            proc.wait(10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--hold-s", type=float, default=60.0, help="how long to hold (default 60)")
    ap.add_argument("--force-uN", type=float, default=10.0, help="the grip force (default 10)")
    ap.add_argument("--config", type=Path, default=ROOT / "config" / "emulated.toml",
                    help="the daemon's configuration (its DAQ port is set to the emulator's)")
    ap.add_argument("--rt", action=argparse.BooleanOptionalAction, default=None,
                    help="rt.enabled of the daemon (default: the configuration's)")
    ap.add_argument("--daemon-cpu", type=int, default=None, help="rt.cpu of the daemon")
    ap.add_argument("--emulator-cpu", type=int, default=None, help="pin the emulator here")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory(prefix="gripperd-emu-") as d:
        print(json.dumps(run(args, Path(d)), indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
