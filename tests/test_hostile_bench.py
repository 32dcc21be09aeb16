"""The daemon on the bench path under abuse: SIGKILL and restart, a stalled DAQ.

The DAQ is ``gripperd.drivers.emulator.DaqEmulator`` in lockstep (run in this test process, used
only through its public API); the daemon is a real ``gripperd run`` process on the device clock
(config/rig.toml with the emulator's link as its port, as in tests/test_bench_rig.py).
Wall-clock figures are printed, never asserted (bench/soak.py measures them); the time-outs are
generous.
"""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from gripperd.client import Client, DaemonTimeout
from gripperd.config import load_config
from gripperd.drivers.emulator import DaqEmulator
from tests.conftest import ROOT
from tests.test_daemon import _wait_state

RIG = ROOT / "config" / "rig.toml"


@pytest.fixture()
def emulator(tmp_path: Path) -> Iterator[DaqEmulator]:
    emu = DaqEmulator(load_config(RIG), lockstep=True, link=tmp_path / "daq", seed=1)
    emu.start()
    yield emu
    emu.stop()


def bench_config(tmp: Path, emu: DaqEmulator, daq_extra: str = "") -> Path:
    cfg = tmp / "bench.toml"
    cfg.write_text(f'extends = "{RIG}"\n[hardware.daq]\nport = "{emu.port}"\n{daq_extra}[rt]\n'
                   f'enabled = false\n[api]\ncommand_endpoint = "ipc://{tmp}/cmd.sock"\n'
                   f'telemetry_endpoint = "ipc://{tmp}/tlm.sock"\n')
    return cfg


def start_daemon(cfg: Path, env: dict[str, str] | None = None) -> tuple[subprocess.Popen, float]:
    """Start ``gripperd run`` and wait until it answers; returns it and the seconds it took."""
    t0 = time.monotonic()
    proc = subprocess.Popen([sys.executable, "-m", "gripperd.cli", "run", "--config", str(cfg)],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
                            env=env)
    endpoint = f"ipc://{cfg.parent}/cmd.sock"
    client = Client(endpoint, timeout_s=0.5)
    try:
        while time.monotonic() - t0 < 60:
            if proc.poll() is not None:
                raise AssertionError(f"daemon exited {proc.returncode}: {proc.stderr.read()}")
            try:
                if client.request("status")["loop"]["clock"] == "device":
                    return proc, time.monotonic() - t0
            except DaemonTimeout:
                time.sleep(0.02)
    finally:
        client.close()
    proc.kill()
    raise AssertionError("the daemon never answered")


def test_sigkill_while_gripping_then_restart_five_times(tmp_path: Path,
                                                        emulator: DaqEmulator) -> None:
    """Row 3: after a SIGKILL the DAQ is left streaming (maybe armed); the next start sent
    CONFIGURE without STOP first and died 'DAQ refused CONFIGURE: BAD_STATE' (rc 2), so
    Restart=on-failure became a restart loop.  Now connect() stops and disarms first.  (The
    emulator runs in this process: generous stall, watchdog and acknowledgement time-outs, so
    that a busy test process cannot pass for a stalled or tripped DAQ; stalls and trips have
    their own tests.  The watchdog still trips after each SIGKILL, long before the restart.)"""
    cfg = bench_config(tmp_path, emulator, daq_extra="stall_timeout_s = 1.0\nwatchdog_ms = 500\n"
                                                     "command_timeout_s = 2.0\n")
    times = []
    for i in range(5):
        proc, took = start_daemon(cfg)
        times.append(took)
        client = Client(f"ipc://{tmp_path}/cmd.sock", timeout_s=5.0)
        try:
            s = client.request("status")
            assert s["state"] == "IDLE" and s["fault"] == "NONE", (i, s)
            client.request("grip", force_N=10e-6)
            try:
                s = _wait_state(client, "GRIP")
            except AssertionError as exc:  # what the daemon said, for the reader of the failure
                proc.kill()
                raise AssertionError(f"start {i + 1}: {exc}; the daemon's log ends: "
                                     f"{proc.communicate(timeout=10)[1][-3000:]}") from None
            assert s["voltage_V"] > 10.0 and emulator.streaming and emulator.armed
        finally:
            client.close()
            proc.send_signal(signal.SIGKILL)  # no ramp, no cleanup, the port just closes
        proc.wait(timeout=10)
        assert emulator.streaming  # the state the next start has to cope with
    proc, took = start_daemon(cfg)
    times.append(took)
    client = Client(f"ipc://{tmp_path}/cmd.sock", timeout_s=5.0)
    assert client.request("status")["state"] == "IDLE"
    client.close()
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=20)
    assert proc.returncode == 0, err
    print(f"\nstart-to-serving after SIGKILL: {', '.join(f'{t:.2f}' for t in times)} s")


class NotifySocket:
    """A fake systemd notify socket: the times of WATCHDOG=1 pings."""

    def __init__(self, path: Path):
        self.path = path
        self.sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        self.sock.bind(str(path))
        self.sock.settimeout(0.1)
        self.pings: list[float] = []
        self.messages: list[str] = []
        self._stop = False
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop:
            try:
                msg = self.sock.recv(4096).decode()
            except (TimeoutError, OSError):
                continue
            self.messages.append(msg)
            if "WATCHDOG=1" in msg:
                self.pings.append(time.monotonic())

    def close(self) -> None:
        self._stop = True
        self._thread.join(timeout=2)
        self.sock.close()


def test_a_stalled_daq_never_silences_commands_or_the_watchdog(tmp_path: Path,
                                                                emulator: DaqEmulator) -> None:
    """Row 5: during a DAQ stall, command replies took 0.8-1.0 s and the watchdog ping gap
    reached 1.75 s of WatchdogSec=2 (the clock's wait blocked 0.1 s per tick, ten ticks per
    chunk).  Now the driver calls the daemon back every 5 ms while it waits."""
    notify = NotifySocket(tmp_path / "notify.sock")
    env = {**os.environ, "NOTIFY_SOCKET": str(notify.path), "WATCHDOG_USEC": "200000"}
    env.pop("WATCHDOG_PID", None)
    proc, _ = start_daemon(bench_config(tmp_path, emulator), env)
    client = Client(f"ipc://{tmp_path}/cmd.sock", timeout_s=5.0)
    quick = Client(f"ipc://{tmp_path}/cmd.sock", timeout_s=0.25)
    try:
        client.request("grip", force_N=10e-6)
        _wait_state(client, "GRIP")
        t_stall = time.monotonic()
        emulator.stall(3.0)
        seen, answered, timeouts = [], 0, 0
        while time.monotonic() - t_stall < 2.5:
            try:
                s = quick.request("status")
            except DaemonTimeout:
                timeouts += 1
                continue
            answered += 1
            seen.append((s["state"], s["voltage_V"], tuple(s.get("alarms", ()))))
            time.sleep(0.02)
        pings = [t for t in notify.pings if t_stall + 0.3 < t < t_stall + 2.5]
        gaps = [b - a for a, b in zip(pings, pings[1:], strict=False)]
        print(f"\nduring the stall: {answered} status replies, {timeouts} time-outs (0.25 s), "
              f"{len(pings)} watchdog pings, largest gap {max(gaps, default=0):.3f} s")
        assert timeouts == 0 and answered >= 20
        assert any("DAQ_STALLED" in alarms for _, _, alarms in seen)
        assert seen[-1][0] == "FAULT" and seen[-1][1] == 0.0
        assert len(pings) >= 10  # every 0.1 s asked; a blocked loop gave ~2 in this span
        time.sleep(1.0)  # the stall is over
        client.request("reset")
        s = client.request("status")
        assert s["state"] == "IDLE" and "DAQ_STALLED" not in s["alarms"]
    finally:
        client.close()
        quick.close()
        proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=20)
        notify.close()
    assert proc.returncode == 0, err
