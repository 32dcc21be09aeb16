"""A client in a second language: clients/c (libzmq), built with gcc -Wall -Wextra -Werror and
run against the daemon on the documented tcp-loopback configuration: status, grip, one
telemetry block."""

from __future__ import annotations

import json
import os
import re
import shutil
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from gripperd.schemas import REPLIES
from tests.conftest import ROOT, SIM

SOURCE = ROOT / "clients" / "c" / "gripper_client.c"
ZMQ_H = Path("/usr/include/zmq.h")


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture(scope="module")
def binary(tmp_path_factory: pytest.TempPathFactory) -> Path:
    if shutil.which("gcc") is None or not ZMQ_H.exists():
        if os.environ.get("CI"):
            pytest.fail("gcc or libzmq3-dev missing: .ci/run installs them")
        pytest.skip("gcc or libzmq3-dev missing (make -C clients/c installs libzmq3-dev)")
    out = tmp_path_factory.mktemp("cclient") / "gripper_client"
    r = subprocess.run(["gcc", "-std=c11", "-O2", "-Wall", "-Wextra", "-Werror", "-o", str(out),
                        str(SOURCE), "-lzmq"], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    return out


def test_c_client_status_grip_and_telemetry(binary: Path, tmp_path: Path) -> None:
    cmd, tlm = f"tcp://127.0.0.1:{_free_port()}", f"tcp://127.0.0.1:{_free_port()}"
    cfg = tmp_path / "tcp.toml"  # the tcp-loopback configuration of docs/protocol.md
    cfg.write_text(f'extends = "{SIM}"\n[api]\ncommand_endpoint = "{cmd}"\n'
                   f'telemetry_endpoint = "{tlm}"\n[rt]\nenabled = false\n')
    daemon = subprocess.Popen([sys.executable, "-m", "gripperd.cli", "run", "--config", str(cfg),
                               "--clock", "sim"], stdout=subprocess.DEVNULL,
                              stderr=subprocess.PIPE, text=True)
    try:
        for _ in range(100):  # the daemon answers once it is up: the client's own time-out
            r = subprocess.run([str(binary), cmd, tlm, "1e-05"], capture_output=True, text=True,
                               timeout=30)
            if r.returncode != 4 or daemon.poll() is not None:
                break
            time.sleep(0.1)
        assert r.returncode == 0, (r.stdout, r.stderr)
    finally:
        daemon.send_signal(signal.SIGTERM)
        _, err = daemon.communicate(timeout=20)
    assert daemon.returncode == 0, err
    lines = dict(line.split(": ", 1) for line in r.stdout.splitlines())
    status = REPLIES["status"].model_validate_json(lines["status"])
    assert status.state == "IDLE" and status.loop.clock == "sim"
    grip = REPLIES["grip"].model_validate_json(lines["grip"])
    assert grip.id == 2 and grip.state in ("TARE", "APPROACH")
    m = re.match(r"version 1, (\d+) rows of (\d+) columns, first seq (\d+), seq (\d+), t_s (\S+), "
                 r"state (\d), force_meas_N (\S+), voltage_cmd_V (\S+)$", lines["telemetry"])
    assert m, lines["telemetry"]
    rows, cols, first, seq, t_s = int(m[1]), int(m[2]), int(m[3]), int(m[4]), float(m[5])
    assert rows == 200 and cols >= 9 and seq == first and t_s == pytest.approx(seq / 20000.0)
    assert json.loads(lines["status"])["v"] == 1
