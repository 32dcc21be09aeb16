"""`make demo`: what a new user sees first, end to end on the embedded simulated rig.

Starts the daemon (host clock, 20 kHz real time), tares, records 0.5 s of telemetry while it
grips the ball at 10 µN, releases, stops the daemon with SIGTERM, then prints the closed-loop
figures measured from the recording, the loop's health, and the path of the plot.  Every
process it starts is stopped before it returns, whatever happens.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from gripperd.client import Client, DaemonError, DaemonTimeout
from gripperd.config import CONFIG_DIR

OUT = Path("out")
RECORD_S = 0.5


def _wait_for(pred, limit_s: float, what: str) -> None:
    t0 = time.monotonic()
    while not pred():
        if time.monotonic() - t0 > limit_s:
            raise RuntimeError(f"demo: {what} not reached within {limit_s:g} s")
        time.sleep(0.01)


def _gripperctl(*args: str) -> list[str]:
    return [sys.executable, "-m", "gripperd.ctl", *args]


def main() -> int:
    OUT.mkdir(exist_ok=True)
    h5, png = OUT / "demo.h5", OUT / "demo.png"
    h5.unlink(missing_ok=True)
    run_dir = Path(tempfile.mkdtemp(prefix="gripperd-demo-"))
    cmd_ep, tlm_ep = f"ipc://{run_dir}/command.sock", f"ipc://{run_dir}/telemetry.sock"
    cfg_file = run_dir / "demo.toml"
    cfg_file.write_text(f'extends = "{CONFIG_DIR / "sim.toml"}"\n[api]\n'
                        f'command_endpoint = "{cmd_ep}"\ntelemetry_endpoint = "{tlm_ep}"\n')
    env = dict(os.environ, GRIPPERD_ENDPOINT=cmd_ep, GRIPPERD_TELEMETRY=tlm_ep)
    log_path = OUT / "demo-daemon.log"
    procs: list[subprocess.Popen] = []
    print("gripperd demo: the daemon on the simulated rig, 20 kHz on the host clock")
    try:
        with open(log_path, "w") as log:
            daemon = subprocess.Popen([sys.executable, "-m", "gripperd.cli", "run", "--config",
                                       str(cfg_file)], stdout=log, stderr=log, env=env)
        procs.append(daemon)
        sock = run_dir / "command.sock"
        _wait_for(lambda: sock.exists() or daemon.poll() is not None, 30.0, "daemon start")
        if daemon.poll() is not None:
            raise RuntimeError(f"demo: the daemon exited at start; see {log_path}")
        client = Client(cmd_ep, timeout_s=2.0)
        client.request("tare")
        _wait_for(lambda: client.request("status")["tared"], 5.0, "tare")
        print("  tared; recording 0.5 s of telemetry while gripping at 10 uN ...")
        rec = subprocess.Popen(_gripperctl("record", "--seconds", str(RECORD_S), "--out",
                                           str(h5)),
                               env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                               text=True)
        procs.append(rec)
        # the recorder creates its file on the first telemetry block: then the step is inside
        _wait_for(lambda: h5.exists() or rec.poll() is not None, 30.0, "recording start")
        time.sleep(0.03)
        client.request("grip", force_N=10e-6)
        _, rec_err = rec.communicate(timeout=30)
        if rec.returncode != 0:
            raise RuntimeError(f"demo: recording failed: {rec_err.strip()}")
        stats = client.request("stats")
        client.request("release")
        _wait_for(lambda: client.request("status")["state"] == "IDLE", 5.0, "release")
        client.close()
        daemon.send_signal(signal.SIGTERM)
        daemon.wait(timeout=10)
        print(f"  released; daemon stopped (exit {daemon.returncode})")
        plot = subprocess.run(_gripperctl("plot", str(h5), "--out", str(png), "--json"),
                              env=env, capture_output=True, text=True, timeout=120)
        if plot.returncode != 0:
            raise RuntimeError(f"demo: plot failed: {plot.stderr.strip()}")
        figures = json.loads(plot.stdout)["closed_loop"]
        _report(figures, stats, h5, png, log_path)
        return 0 if daemon.returncode == 0 else 1
    except (RuntimeError, DaemonError, DaemonTimeout, subprocess.TimeoutExpired) as exc:
        print(f"gripperd demo: error: {exc}", file=sys.stderr)
        return 1
    finally:
        for p in procs:
            if p.poll() is None:
                p.send_signal(signal.SIGTERM)
                try:
                    p.wait(timeout=10)
                except subprocess.TimeoutExpired:
                    p.kill()
                    p.wait()


def _report(f: dict, stats: dict, h5: Path, png: Path, log_path: Path) -> None:
    loop, lat, comp = stats["loop"], stats["lateness"], stats["compute"]
    us = 1e6
    rows = [
        ("response time t95", f"{f['t95_ms']:.2f} ms", "<= 6 ms"),
        ("overshoot", f"{f['overshoot_pct']:.2f} %", "<= 2 %"),
        ("voltage excursion", f"{f['v_dev_peak_V']:.2f} V", "<= 10 V"),
        ("mean force error", f"{f['force_error_mean_N'] * us:+.3f} uN", "<= 0.1 uN"),
        ("max estimate error", f"{f['estimate_error_max_N'] * us:.3f} uN", "<= 0.15 uN"),
        ("noise reduction", f"{f['noise_reduction_pct']:.1f} %", ">= 90 %"),
    ]
    print("\nclosed loop, measured from the recording (true force: the interferometer)")
    for name, value, bound in rows:
        print(f"  {name:<20} {value:>12}   bound {bound}")
    print("\nloop health (20 kHz, host clock)")
    print(f"  ticks {loop['ticks']}, late {loop['late_ticks']}"
          f" ({100.0 * loop['late_ticks'] / max(1, loop['ticks']):.3f} %),"
          f" missed deadlines {loop['missed_deadlines']}")
    print(f"  lateness p50 {lat['p50_s'] * us:.1f} us, p99 {lat['p99_s'] * us:.1f} us,"
          f" max {lat['max_s'] * us:.0f} us; tick compute p50 {comp['p50_s'] * us:.1f} us,"
          f" p99 {comp['p99_s'] * us:.1f} us")
    print(f"  real-time hardening {'DEGRADED' if loop['degraded'] else 'complete'}"
          f" (see {log_path})")
    print(f"\nrecording {h5}\nplot      {png.resolve()}")


if __name__ == "__main__":
    sys.exit(main())
