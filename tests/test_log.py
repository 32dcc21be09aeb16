"""Log lines under systemd carry their journal priority: <3> error, <4> warning, <6> info."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import structlog

from gripperd import log
from gripperd.client import Client
from tests.test_daemon import _config


@pytest.fixture(autouse=True)
def _restore_structlog():
    yield
    structlog.reset_defaults()


def _stream_id(path: Path) -> str:
    st = os.stat(path)
    return f"{st.st_dev}:{st.st_ino}"


def _lines(path: Path) -> list[str]:
    return path.read_text().splitlines()


def test_priorities_on_the_journal_stream(tmp_path: Path, monkeypatch: pytest.MonkeyPatch):
    out = tmp_path / "journal"
    with open(out, "w") as stream:
        monkeypatch.setenv("JOURNAL_STREAM", _stream_id(out))
        log.configure("debug", stream=stream)
        lg = log.get()
        lg.error("state", state="FAULT")
        lg.warning("command refused")
        lg.info("start")
        lg.debug("detail")
    lines = _lines(out)
    assert [line[:3] for line in lines] == ["<3>", "<4>", "<6>", "<7>"]
    assert json.loads(lines[0][3:])["state"] == "FAULT"  # the rest is the usual JSON line


def test_no_prefix_when_stderr_is_not_the_journal(tmp_path: Path,
                                                  monkeypatch: pytest.MonkeyPatch):
    other, out = tmp_path / "other", tmp_path / "plain"
    other.write_text("")
    with open(out, "w") as stream:
        monkeypatch.setenv("JOURNAL_STREAM", _stream_id(other))  # inherited, then redirected
        log.configure("info", stream=stream)
        log.get().error("state", state="ESTOP")
    (line,) = _lines(out)
    assert json.loads(line)["level"] == "error"
    monkeypatch.setenv("JOURNAL_STREAM", "garbage")
    assert not log.journal_stream(sys.stderr)


def test_the_daemon_files_an_estop_as_an_error(tmp_path: Path):
    cfg = _config(tmp_path)
    err = tmp_path / "stderr"
    err.write_text("")
    env = {**os.environ, "JOURNAL_STREAM": _stream_id(err)}
    with open(err, "a") as stream:
        proc = subprocess.Popen([sys.executable, "-m", "gripperd.cli", "run", "--config",
                                 str(cfg), "--clock", "sim"], stdout=subprocess.DEVNULL,
                                stderr=stream, env=env)
    try:
        for _ in range(300):
            if (tmp_path / "cmd.sock").exists() or proc.poll() is not None:
                break
            time.sleep(0.05)
        with Client(f"ipc://{tmp_path}/cmd.sock", timeout_s=5.0) as client:
            client.request("estop")
    finally:
        proc.send_signal(signal.SIGTERM)
        proc.wait(timeout=20)
    lines = _lines(err)
    estop = [ln for ln in lines if '"ESTOP"' in ln and '"state"' in ln and "<3>" in ln[:3]]
    assert estop, lines
    assert any(ln.startswith("<6>") and '"start"' in ln for ln in lines)
    assert all(ln[:1] == "<" and ln[2:3] == ">" for ln in lines), lines
