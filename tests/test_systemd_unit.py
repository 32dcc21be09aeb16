"""systemd/gripperd.service: `systemd-analyze verify` says nothing about it, and it keeps the
settings real time needs (a wrong value there only warns, or silently breaks SCHED_FIFO)."""

import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
UNIT = ROOT / "systemd" / "gripperd.service"
INSTALLED_EXEC = "/opt/gripperd/venv/bin/gripperd"
MAX_EXPOSURE = 2.5  # `systemd-analyze security`: 1.7 when written (docs/bench-setup.md)


def systemd_analyze() -> str:
    exe = shutil.which("systemd-analyze")
    if exe is None:
        reason = "systemd-analyze not installed (apt-get install systemd)"
        if os.environ.get("CI", "").lower() in ("1", "true", "yes"):
            pytest.fail(f"{reason}: CI must install it (.ci/run)")
        pytest.skip(reason)
    return exe


def unit_settings(text: str) -> dict[str, list[str]]:
    out: dict[str, list[str]] = {}
    for line in text.splitlines():
        line = line.strip()
        if line and not line.startswith(("#", ";", "[")):
            key, _, value = line.partition("=")
            out.setdefault(key.strip(), []).append(value.strip())
    return out


@pytest.fixture
def checkable_unit(tmp_path) -> Path:
    """The unit with ExecStart pointing at this checkout's entry point (verify wants the
    executable to exist; /opt/gripperd is only there once installed)."""
    text = UNIT.read_text()
    assert f"ExecStart={INSTALLED_EXEC} " in text
    exe = Path(sys.executable).parent / "gripperd"
    assert exe.is_file() and os.access(exe, os.X_OK), f"{exe}: run `make test` (pip install -e)"
    path = tmp_path / "gripperd.service"
    path.write_text(text.replace(f"ExecStart={INSTALLED_EXEC} ", f"ExecStart={exe} "))
    return path


def run(cmd: list[str]) -> subprocess.CompletedProcess:
    env = {**os.environ, "SYSTEMD_LOG_COLOR": "0", "SYSTEMD_PAGER": "", "LC_ALL": "C"}
    return subprocess.run(cmd, capture_output=True, text=True, timeout=60, env=env)


def test_systemd_analyze_verify_is_silent_about_the_unit(checkable_unit):
    p = run([systemd_analyze(), "verify", "--man=no", str(checkable_unit)])
    output = p.stdout + p.stderr
    about_unit = [line for line in output.splitlines() if "gripperd" in line]
    assert about_unit == [], "systemd-analyze verify:\n" + output
    assert p.returncode == 0, output


def test_verify_catches_a_bad_value(checkable_unit):
    """The check above would see a mistake: a bad value is a warning line, exit status 0."""
    checkable_unit.write_text(checkable_unit.read_text().replace("LimitRTPRIO=90",
                                                                 "LimitRTPRIO=ninety"))
    p = run([systemd_analyze(), "verify", "--man=no", str(checkable_unit)])
    assert "gripperd.service" in p.stdout + p.stderr


def test_security_exposure(checkable_unit):
    p = run([systemd_analyze(), "security", "--offline=yes", "--no-pager", str(checkable_unit)])
    if "--offline" in p.stderr and p.returncode != 0:
        pytest.skip(f"systemd-analyze too old for --offline: {p.stderr.strip()}")
    m = re.search(r"Overall exposure level for gripperd\.service: (\d+\.\d+)", p.stdout)
    assert m, p.stdout + p.stderr
    assert float(m.group(1)) <= MAX_EXPOSURE, p.stdout


def test_real_time_and_least_privilege_settings():
    s = unit_settings(UNIT.read_text())
    one = {k: v[-1] for k, v in s.items()}
    assert one["Type"] == "notify" and one["NotifyAccess"] == "main"
    assert one["WatchdogSec"] == "2" and one["Restart"] == "on-failure"
    assert one["KillSignal"] == "SIGTERM" and one["TimeoutStopSec"] == "5"
    assert one["ExecStart"] == f"{INSTALLED_EXEC} run --config /etc/gripperd/rig.toml"
    assert (one["User"], one["Group"], one["SupplementaryGroups"]) == (
        "gripperd", "gripperd", "dialout")
    assert one["RuntimeDirectory"] == "gripperd" and one["RuntimeDirectoryMode"] == "0750"
    assert one["ConfigurationDirectory"] == "gripperd"
    # SCHED_FIFO and mlockall come from the rlimits: no capability at all
    assert one["LimitMEMLOCK"] == "infinity"
    assert one["CapabilityBoundingSet"] == "" and one.get("AmbientCapabilities", "") == ""
    # what would break real time or the hardware must not be there
    for key in ("RestrictRealtime", "PrivateDevices", "CPUSchedulingPolicy", "DynamicUser"):
        assert key not in s, key
    assert one["DevicePolicy"] == "closed"
    assert {"char-ttyUSB rw", "char-ttyACM rw", "/dev/cpu_dma_latency rw"} <= set(s["DeviceAllow"])
    assert "@system-service" in s["SystemCallFilter"]  # keeps @resources and @memlock
    for key in ("NoNewPrivileges", "ProtectHome", "PrivateTmp", "ProtectKernelTunables",
                "ProtectKernelModules", "ProtectKernelLogs", "ProtectControlGroups",
                "RestrictNamespaces", "LockPersonality", "MemoryDenyWriteExecute"):
        assert one[key] == "yes", key
    assert one["ProtectSystem"] == "strict" and one["SystemCallArchitectures"] == "native"
    assert one["RestrictAddressFamilies"] == "AF_UNIX AF_INET AF_INET6"


def test_rtprio_limit_covers_the_configured_priority():
    """LimitRTPRIO bounds the SCHED_FIFO priority an unprivileged service may take."""
    from gripperd.config import load_config

    limit = int(unit_settings(UNIT.read_text())["LimitRTPRIO"][-1])
    assert limit == 90
    for name in ("sim.toml", "paper.toml", "rig.toml"):
        path = ROOT / "config" / name
        if path.exists():
            rt = getattr(load_config(path), "rt", None)
            if rt is not None:
                assert rt.priority <= limit, f"{name}: rt.priority {rt.priority} > LimitRTPRIO"
