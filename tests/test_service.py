"""The daemon under systemd's eyes: sd_notify messages, the watchdog from the loop itself, and
CURVE on a tcp endpoint."""

import os
import signal
import socket
import subprocess
import sys
import threading
import time

import pytest

from gripperd.client import Client, DaemonTimeout
from gripperd.config import load_config
from gripperd.daemon import Daemon
from gripperd.drivers.hal import Rig
from gripperd.drivers.sim import SimRig
from gripperd.sdnotify import Notifier
from gripperd.security import keygen
from tests.conftest import SIM
from tests.test_daemon import _config, _wait_state


def _receiver(path):
    s = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    s.bind(str(path))
    s.settimeout(0.2)
    got: list[tuple[float, str]] = []
    stop = threading.Event()

    def run():
        while not stop.is_set():
            try:
                got.append((time.monotonic(), s.recv(4096).decode()))
            except TimeoutError:
                continue

    t = threading.Thread(target=run, daemon=True)
    t.start()

    def finish():
        stop.set()
        t.join()
        s.close()

    return got, finish


def test_notify_ready_status_watchdog_stopping(tmp_path):
    got, finish = _receiver(tmp_path / "notify.sock")
    env = dict(os.environ, NOTIFY_SOCKET=str(tmp_path / "notify.sock"), WATCHDOG_USEC="200000")
    proc = subprocess.Popen([sys.executable, "-m", "gripperd.cli", "run", "--config",
                             str(_config(tmp_path)), "--clock", "sim"], env=env,
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    try:
        for _ in range(400):
            if (tmp_path / "cmd.sock").exists():
                break
            time.sleep(0.05)
        client = Client(f"ipc://{tmp_path}/cmd.sock", timeout_s=5.0)
        client.request("grip", force_N=10e-6)
        _wait_state(client, "GRIP")
        time.sleep(1.0)
        client.close()
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=20) == 0
    finally:
        if proc.poll() is None:
            proc.kill()
        time.sleep(0.3)
        finish()
    msgs = [m for _, m in got]
    assert msgs[0].startswith("READY=1")
    assert any(m.startswith("STATUS=GRIP") for m in msgs)
    assert any(m.startswith("STOPPING=1") for m in msgs)
    pings = [t for t, m in got if m == "WATCHDOG=1"]
    assert len(pings) >= 5
    gaps = [b - a for a, b in zip(pings, pings[1:], strict=False)]
    # half of WATCHDOG_USEC = 0.1 s; generous bounds, this is not a timing benchmark
    assert 0.05 < sorted(gaps)[len(gaps) // 2] < 0.3


class StallingReadout:
    """The MS3110 channel of a sim rig that blocks once for ``stall_s`` (a stuck driver)."""

    def __init__(self, inner, stall_at: int, stall_s: float):
        self.inner, self.stall_at, self.stall_s = inner, stall_at, stall_s
        self.adc_min_V, self.adc_max_V = inner.adc_min_V, inner.adc_max_V
        self.n = 0

    def read_vout(self):
        self.n += 1
        if self.n == self.stall_at:
            time.sleep(self.stall_s)
        return self.inner.read_vout()


def test_a_stalled_loop_stops_the_watchdog(tmp_path):
    got, finish = _receiver(tmp_path / "notify.sock")
    cfg = load_config(_config(tmp_path))
    cfg = cfg.model_copy(update={"loop": cfg.loop.model_copy(update={"clock": "sim"})})
    sim = SimRig(cfg)
    slow = sim.as_rig()
    rig = Rig(slow.clock, StallingReadout(sim.readout, 40_000, 1.0), slow.amplifier,
              slow.interferometer, name="sim")
    notifier = Notifier(str(tmp_path / "notify.sock"), watchdog_usec=200_000)
    d = Daemon(cfg, rig=rig, notifier=notifier)
    t0 = time.monotonic()
    d.serve(max_seconds=3.0)
    time.sleep(0.3)
    finish()
    pings = [t - t0 for t, m in got if m == "WATCHDOG=1"]
    gaps = [b - a for a, b in zip(pings, pings[1:], strict=False)]
    assert len(pings) >= 5
    assert max(gaps) >= 0.9  # no ping while the loop was stuck in the driver
    assert sorted(gaps)[len(gaps) // 2] < 0.3  # and pings at the watchdog period otherwise


def test_curve_known_key_commands_unknown_key_gets_nothing(tmp_path):
    server_pub, server_sec = keygen(tmp_path / "server", "gripperd")
    clients = tmp_path / "clients"
    known_pub, known_sec = keygen(tmp_path / "known", "bench")
    clients.mkdir()
    (clients / known_pub.name).write_bytes(known_pub.read_bytes())
    _, stranger_sec = keygen(tmp_path / "stranger", "stranger")
    port = _free_port()
    cfg = tmp_path / "curve.toml"
    cfg.write_text(f'extends = "{SIM}"\n[rt]\nenabled = false\n[api]\n'
                   f'command_endpoint = "tcp://0.0.0.0:{port}"\n'
                   f'telemetry_endpoint = "ipc://{tmp_path}/tlm.sock"\n'
                   f'curve_secret_key_file = "{server_sec}"\n'
                   f'curve_clients_dir = "{clients}"\n')
    proc = subprocess.Popen([sys.executable, "-m", "gripperd.cli", "run", "--config", str(cfg),
                             "--clock", "sim"], stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE, text=True)
    try:
        from gripperd.security import load_public, load_secret

        server_key = load_public(server_pub)
        ok = Client(f"tcp://127.0.0.1:{port}", timeout_s=10.0,
                    curve=(server_key, *load_secret(known_sec)))
        assert ok.request("status")["state"] == "IDLE"
        bad = Client(f"tcp://127.0.0.1:{port}", timeout_s=1.0,
                     curve=(server_key, *load_secret(stranger_sec)))
        with pytest.raises(DaemonTimeout):
            bad.request("status")
        plain = Client(f"tcp://127.0.0.1:{port}", timeout_s=1.0)
        with pytest.raises(DaemonTimeout):
            plain.request("status")
        counters = ok.request("stats")["counters"]
        assert counters["curve_denied"] >= 1 and counters["curve_accepted"] >= 1
        for c in (ok, bad, plain):
            c.close()
    finally:
        proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=20)
    assert "CURVE handshake refused" in err


def _free_port() -> int:
    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return port
