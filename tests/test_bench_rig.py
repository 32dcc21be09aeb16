"""The daemon on the bench path: `gripperd run --config rig.toml` with the device clock, through
the pty emulator of the DAQ (lockstep), commanded by the client."""

import signal
import subprocess
import sys
import time

import pytest

from gripperd.client import Client
from tests.conftest import ROOT
from tests.test_daemon import _wait_state

RIG = ROOT / "config" / "rig.toml"


@pytest.fixture()
def emulator(tmp_path):
    link = tmp_path / "daq"
    proc = subprocess.Popen([sys.executable, "-m", "gripperd.cli", "emulate", "--config",
                             str(RIG), "--link", str(link), "--lockstep"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    for _ in range(200):
        if link.exists() or proc.poll() is not None:
            break
        time.sleep(0.05)
    assert link.exists(), proc.stderr.read()
    yield link
    proc.send_signal(signal.SIGTERM)
    proc.wait(timeout=10)


def test_daemon_grips_through_the_emulated_daq(tmp_path, emulator):
    cfg = tmp_path / "bench.toml"
    cfg.write_text(f'extends = "{RIG}"\n[hardware.daq]\nport = "{emulator}"\n[rt]\n'
                   f'enabled = false\n[api]\ncommand_endpoint = "ipc://{tmp_path}/cmd.sock"\n'
                   f'telemetry_endpoint = "ipc://{tmp_path}/tlm.sock"\n')
    daemon = subprocess.Popen([sys.executable, "-m", "gripperd.cli", "run", "--config", str(cfg)],
                              stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    try:
        for _ in range(400):
            if (tmp_path / "cmd.sock").exists() or daemon.poll() is not None:
                break
            time.sleep(0.05)
        assert (tmp_path / "cmd.sock").exists(), daemon.stderr.read()
        client = Client(f"ipc://{tmp_path}/cmd.sock", timeout_s=5.0)
        assert client.request("status")["loop"]["clock"] == "device"
        client.request("grip", force_N=10e-6)
        _wait_state(client, "GRIP")
        time.sleep(0.5)
        s = client.request("status")
        assert s["force_est_N"] == pytest.approx(10e-6, abs=0.3e-6)
        daq = client.request("stats")["daq"]
        # the measured transport delay is the one designed for (rig.toml: 8 samples)
        assert daq["delay_samples"] == 8 and daq["lost_samples"] == 0
        assert daq["decoder_crc_errors"] == 0
        client.close()
    finally:
        daemon.send_signal(signal.SIGTERM)
        _, err = daemon.communicate(timeout=20)
    assert daemon.returncode == 0, err


def test_no_bench_no_simulation(tmp_path):
    """A device-clock configuration never falls back to the simulated rig."""
    cfg = tmp_path / "nodaq.toml"
    cfg.write_text(f'extends = "{RIG}"\n[hardware.daq]\nport = "{tmp_path}/absent"\n'
                   '[rt]\nenabled = false\n')
    r = subprocess.run([sys.executable, "-m", "gripperd.cli", "run", "--config", str(cfg),
                        "--seconds", "1"], capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "bench rig" in r.stderr and r.stderr.count("\n") == 1
