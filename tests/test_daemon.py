"""The daemon as a process: commands and telemetry over ZeroMQ, abuse, e-stop, SIGTERM.

The daemon runs unpaced on the simulated clock (``--clock sim``): nothing here depends on
wall-clock timing beyond generous time-outs.
"""

import json
import os
import signal
import stat
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import zmq

from gripperd.client import Client, DaemonError, TelemetrySubscriber
from tests.conftest import SIM_PAPER as SIM


def _config(tmp: Path, extra: str = "") -> Path:
    p = tmp / "test.toml"
    p.write_text(f'extends = "{SIM}"\n[rt]\nenabled = false\n[api]\n'
                 f'command_endpoint = "ipc://{tmp}/cmd.sock"\n'
                 f'telemetry_endpoint = "ipc://{tmp}/tlm.sock"\n{extra}')
    return p


@pytest.fixture()
def daemon(tmp_path):
    cfg = _config(tmp_path)
    proc = subprocess.Popen([sys.executable, "-m", "gripperd.cli", "run", "--config", str(cfg),
                             "--clock", "sim"], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)
    sock = tmp_path / "cmd.sock"
    for _ in range(300):
        if sock.exists() or proc.poll() is not None:
            break
        time.sleep(0.05)
    assert sock.exists(), proc.stderr.read() if proc.poll() is not None else "no socket"
    client = Client(f"ipc://{sock}", timeout_s=5.0)
    yield proc, client, tmp_path
    client.close()
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
        proc.wait(timeout=20)


def _wait_state(client, state, limit_s=20.0):
    t0 = time.monotonic()
    while time.monotonic() - t0 < limit_s:
        s = client.request("status")
        if s["state"] == state:
            return s
        time.sleep(0.02)
    raise AssertionError(f"state {state} not reached: {s['state']} (fault {s.get('fault')}, "
                         f"alarms {s.get('alarms')})")


def test_grip_through_the_socket(daemon):
    proc, client, tmp = daemon
    s = client.request("status")
    assert s["state"] == "IDLE" and s["amplifier_enabled"] is False and s["voltage_V"] == 0.0
    assert s["loop"]["clock"] == "sim"
    assert client.request("grip", force_N=10e-6)["ok"]
    _wait_state(client, "GRIP")
    time.sleep(0.5)
    s = client.request("status")
    assert s["force_est_N"] == pytest.approx(10e-6, abs=0.3e-6)
    assert 60.0 < s["voltage_V"] < 70.0 and s["amplifier_enabled"]
    # the grip tared first: the readout noise it measured is the simulated rig's 0.398 uN rms
    assert s["tare_noise_N"] == pytest.approx(0.398e-6, rel=0.08)
    assert s["estimator_noise_factor"] == 1.0
    client.request("setpoint", force_N=5e-6)
    time.sleep(0.3)
    assert client.request("status")["force_est_N"] == pytest.approx(5e-6, abs=0.3e-6)
    d = client.request("describe")
    assert d["n_states"] == 4 and d["columns"][0] == "seq" and "finger_count" in d["config_toml"]
    assert d["design"]["Kc"][2] == pytest.approx(-0.8921, abs=5e-4)
    client.request("release")
    _wait_state(client, "IDLE")


def test_abuse_gets_clear_errors_and_changes_nothing(daemon):
    proc, client, tmp = daemon
    sock = zmq.Context.instance().socket(zmq.DEALER)
    sock.setsockopt(zmq.LINGER, 0)
    sock.connect(f"ipc://{tmp}/cmd.sock")
    cases = [
        (b"\xff\xfe not json", "bad_json"),
        (b"[1, 2, 3]", "bad_request"),
        (b'{"cmd": "status"}', "bad_version"),
        (b'{"v": 1, "cmd": "fly"}', "unknown_command"),
        (b'{"v": 1, "cmd": "grip", "force_N": NaN}', "bad_request"),
        (b'{"v": 1, "cmd": "grip", "force_N": "lots"}', "bad_request"),
        (b'{"v": 1, "cmd": "grip", "force_N": 1e-5, "extra": 1}', "bad_request"),
        (b'{"v": 1, "cmd": "grip", "force_N": -1e-6}', "out_of_range"),
        (b'{"v": 1, "cmd": "grip", "force_N": 5e-4}', "out_of_range"),
        (b'{"v": 1, "cmd": "move", "voltage_V": 1000}', "out_of_range"),
        (b'{"v": 1, "cmd": "setpoint", "force_N": 1e-5}', "bad_state"),
        (b"x" * 10000, "too_large"),
    ]
    for raw, code in cases:
        sock.send(raw)
        assert sock.poll(5000), raw
        reply = json.loads(sock.recv())
        assert reply["ok"] is False and reply["error"]["code"] == code, (raw, reply)
        assert reply["error"]["message"]
    s = client.request("status")
    assert s["state"] == "IDLE" and s["voltage_V"] == 0.0 and s["target_N"] == 0.0
    assert client.request("stats")["counters"]["bad_requests"] >= 7
    sock.close()


def test_estop_latches_until_reset(daemon):
    proc, client, tmp = daemon
    client.request("grip", force_N=10e-6)
    _wait_state(client, "GRIP")
    client.request("estop")
    s = client.request("status")
    assert s["state"] == "ESTOP" and s["voltage_V"] == 0.0 and not s["amplifier_enabled"]
    with pytest.raises(DaemonError) as e:
        client.request("grip", force_N=5e-6)
    assert e.value.code == "latched"
    client.request("reset")
    assert client.request("status")["state"] == "IDLE"


def test_telemetry_blocks_are_contiguous(daemon):
    proc, client, tmp = daemon
    sub = TelemetrySubscriber(f"ipc://{tmp}/tlm.sock")
    blocks, statuses = [], []
    t0 = time.monotonic()
    while (len(blocks) < 20 or not statuses) and time.monotonic() - t0 < 20:
        got = sub.recv(1.0)
        if got is None:
            continue
        kind, value = got
        (blocks if kind == "telemetry" else statuses).append(value)
    sub.close()
    assert len(blocks) >= 20 and statuses and statuses[0]["state"] == "IDLE"
    seq = np.concatenate([b["seq"] for b in blocks])
    # a slow subscriber may lose whole blocks at the high-water mark; within blocks nothing
    assert all(np.all(np.diff(b["seq"]) == 1) for b in blocks)
    assert seq.size >= 20 * 200


def test_sigterm_ramps_down_and_exits_zero(daemon):
    proc, client, tmp = daemon
    client.request("grip", force_N=10e-6)
    _wait_state(client, "GRIP")
    proc.send_signal(signal.SIGTERM)
    out, err = proc.communicate(timeout=20)
    assert proc.returncode == 0, err
    events = [json.loads(line) for line in err.splitlines() if line.startswith("{")]
    states = [e.get("state") for e in events if e.get("event") == "state"]
    assert states[-2:] == ["RELEASE", "IDLE"]
    assert events[-1]["event"] == "stopped"
    assert not (tmp / "cmd.sock").exists()


def test_ipc_socket_mode(daemon):
    _, _, tmp = daemon
    assert stat.S_IMODE(os.stat(tmp / "cmd.sock").st_mode) == 0o660
    assert stat.S_IMODE(os.stat(tmp / "tlm.sock").st_mode) == 0o660


def test_non_loopback_tcp_is_refused(tmp_path):
    cfg = _config(tmp_path).read_text().replace(
        f'command_endpoint = "ipc://{tmp_path}/cmd.sock"', 'command_endpoint = "tcp://0.0.0.0:5599"')
    p = tmp_path / "tcp.toml"
    p.write_text(cfg)
    r = subprocess.run([sys.executable, "-m", "gripperd.cli", "run", "--config", str(p),
                        "--clock", "sim", "--seconds", "1"], capture_output=True, text=True,
                       timeout=60)
    assert r.returncode == 2
    assert "CURVE" in r.stderr and r.stderr.count("\n") == 1


def test_a_second_daemon_on_the_same_socket_is_refused(daemon):
    proc, client, tmp = daemon
    r = subprocess.run([sys.executable, "-m", "gripperd.cli", "run", "--config",
                        str(tmp / "test.toml"), "--clock", "sim", "--seconds", "1"],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "already serving" in r.stderr
    assert client.request("status")["state"] == "IDLE"  # the first one is untouched
