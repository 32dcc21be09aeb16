"""`make demo`: what a new user sees first, end to end on the embedded simulated rig.

Starts the daemon (host clock, 20 kHz real time), tares, records 0.5 s of telemetry while it
grips the ball at 10 µN, releases, stops the daemon with SIGTERM, then prints the closed-loop
figures measured from the recording, the loop's health, and the path of the plot (the whole
record and, beside it, the step's first 15 ms with t95 and overshoot).  It drives the daemon
through the Python API (gripperd.api), as a notebook would.  Every process it starts is
stopped before it returns, whatever happens.
"""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import tempfile
from pathlib import Path

from gripperd.api import Gripper, Samples
from gripperd.client import ClientError
from gripperd.config import CONFIG_DIR

OUT = Path("out")
RECORD_S = 0.5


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
    daemon: subprocess.Popen | None = None
    print("gripperd demo: the daemon on the simulated rig, 20 kHz on the host clock")
    try:
        with open(log_path, "w") as log:
            daemon = subprocess.Popen([sys.executable, "-m", "gripperd.cli", "run", "--config",
                                       str(cfg_file)], stdout=log, stderr=log, env=env)
        with Gripper(cmd_ep, tlm_ep, timeout_s=2.0) as g:
            try:
                g.wait_ready(30.0)
            except ClientError:
                if daemon.poll() is not None:
                    raise RuntimeError(f"the daemon exited at start; see {log_path}") from None
                raise
            g.tare(wait=True)
            print(f"  tared; recording {RECORD_S:g} s of telemetry while gripping at 10 uN ...")
            rec = g.recorder(RECORD_S, out=h5).start()  # the first block is in: the step too
            g.grip(10e-6)
            samples = rec.wait()
            stats = g.stats()
            g.release(wait=True)
        daemon.send_signal(signal.SIGTERM)
        daemon.wait(timeout=10)
        print(f"  released; daemon stopped (exit {daemon.returncode})")
        figures = _plot(samples, png)
        _report(figures, stats, h5, png, log_path)
        return 0 if daemon.returncode == 0 and samples.lost == 0 else 1
    except (RuntimeError, ClientError, subprocess.TimeoutExpired) as exc:
        print(f"gripperd demo: error: {exc}", file=sys.stderr)
        return 1
    finally:
        if daemon is not None and daemon.poll() is None:
            daemon.send_signal(signal.SIGTERM)
            try:
                daemon.wait(timeout=10)
            except subprocess.TimeoutExpired:
                daemon.kill()
                daemon.wait()
        shutil.rmtree(run_dir, ignore_errors=True)  # its config and sockets; the log is in out/


def _plot(samples: Samples, png: Path) -> dict:
    """The figure of the recording with the step panel; the grip's closed-loop figures."""
    from gripperd.plots import plot_grip
    from gripperd.recording import operating_voltage_V

    table = samples.step_figures()
    if len(table.rows) != 1:
        raise RuntimeError(f"the recording holds {len(table.rows)} reference changes, not the "
                           f"grip's one: {'; '.join(table.notes)}")
    data = samples.copy()
    data["t_s"] -= data["t_s"][0]
    rows = [{**table.rows[0], "start_s": table.rows[0]["start_s"] - samples["t_s"][0]}]
    plot_grip(data, png, title="make demo: a 10 \u00b5N grip on the simulated rig (20 kHz, "
              "host clock)", operating_voltage_V=operating_voltage_V(samples.attrs) or 60.0,
              steps=rows)
    return rows[0]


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
