"""Hostile clients and hostile inputs: the daemon must not crash, starve, deadlock or be hijacked.

Each test reproduces one defect an adversarial run found (through a real socket where the defect
was seen there).  The daemon runs unpaced on the simulated clock (``--clock sim``); no test
asserts a wall-clock figure (those are measured by bench/soak.py and bench/flood.py).
"""

from __future__ import annotations

import json
import os
import signal
import stat
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
import zmq

from gripperd import endpoints, log
from gripperd.client import Client, DaemonError
from gripperd.clocks import Histogram
from gripperd.config import ConfigError, load_config
from gripperd.messages import MAX_DEPTH, _too_deep, parse_request
from tests.conftest import SIM
from tests.test_daemon import _config, _wait_state


class Running:
    def __init__(self, proc: subprocess.Popen, tmp: Path):
        self.proc, self.tmp = proc, tmp
        self.endpoint = f"ipc://{tmp}/cmd.sock"
        self.client = Client(self.endpoint, timeout_s=5.0)

    def dealer(self) -> zmq.Socket:
        sock = zmq.Context.instance().socket(zmq.DEALER)
        sock.setsockopt(zmq.LINGER, 0)
        sock.connect(self.endpoint)
        return sock

    def stop(self) -> tuple[int, str]:
        self.client.close()
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
        _, err = self.proc.communicate(timeout=30)
        return self.proc.returncode, err


def start(tmp: Path, extra: str = "", env: dict[str, str] | None = None) -> Running:
    cfg = _config(tmp, extra)
    proc = subprocess.Popen([sys.executable, "-m", "gripperd.cli", "run", "--config", str(cfg),
                             "--clock", "sim"], stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE, text=True, env=env)
    sock = tmp / "cmd.sock"
    for _ in range(400):
        if sock.exists() or proc.poll() is not None:
            break
        time.sleep(0.05)
    assert sock.exists(), proc.stderr.read() if proc.poll() is not None else "no socket"
    return Running(proc, tmp)


@pytest.fixture()
def daemon(tmp_path: Path) -> Iterator[Running]:
    d = start(tmp_path)
    yield d
    d.stop()


def ask(sock: zmq.Socket, raw: bytes, timeout_ms: int = 5000) -> dict:
    sock.send(raw)
    assert sock.poll(timeout_ms), raw[:80]
    return json.loads(sock.recv())


# ----------------------------------------------------------------------------- row 1, 9


def test_deeply_nested_request_is_refused_and_the_daemon_lives(daemon: Running) -> None:
    """Row 1: ``[`` x 1000 + ``]`` x 1000 used to raise RecursionError out of serve()."""
    sock = daemon.dealer()
    for raw in (b"[" * 1000 + b"]" * 1000, b'{"v": 1, "cmd": "status", "x": ' + b"{\"a\":" * 600
                + b"1" + b"}" * 601, b"[" * 4000):
        reply = ask(sock, raw)
        assert reply["ok"] is False and reply["error"]["code"] in ("bad_request", "too_large")
    assert daemon.proc.poll() is None
    assert daemon.client.request("status")["state"] == "IDLE"
    sock.close()


def test_types_are_checked_not_coerced_through_the_socket(daemon: Running) -> None:
    """Row 9: false is not a voltage, "1e-5" not a force, "yes" not a flag."""
    sock = daemon.dealer()
    cases = [b'{"v": 1, "cmd": "hold_voltage", "dv_V": false}',
             b'{"v": 1, "cmd": "grip", "force_N": "1e-5"}',
             b'{"v": 1, "cmd": "stats", "reset": "yes"}',
             b'{"v": 1, "cmd": "grip", "force_N": true}',
             b'{"v": 1, "cmd": "move", "voltage_V": null}',
             b'{"v": true, "cmd": "status"}']
    for raw in cases:
        reply = ask(sock, raw)
        assert reply["ok"] is False, raw
        assert reply["error"]["code"] in ("bad_request", "bad_version"), (raw, reply)
    s = daemon.client.request("status")
    assert s["state"] == "IDLE" and s["target_N"] == 0.0 and s["voltage_V"] == 0.0
    sock.close()


def test_depth_check_is_not_fooled_by_strings() -> None:
    assert _too_deep(b"[" * (MAX_DEPTH + 1) + b"]" * (MAX_DEPTH + 1))
    assert not _too_deep(b"[" * MAX_DEPTH + b"]" * MAX_DEPTH)
    assert not _too_deep(b'{"v": 1, "cmd": "status", "id": "[[[[[[[[[[[[[[[["}')
    assert _too_deep(rb'{"id": "a\"", "x": ' + b"[" * 20 + b"]" * 20 + b"}")
    assert not _too_deep(b"[]" * 2000)  # wide is not deep
    with pytest.raises(Exception, match="nested deeper"):
        parse_request(b"{" * 100)


# ----------------------------------------------------------------------------- row 6


def test_huge_messages_are_dropped_by_libzmq_not_copied_by_the_loop(daemon: Running) -> None:
    """Row 6: a 10 MB message was received and copied by the loop thread before the 4096-byte
    check; with ZMQ_MAXMSGSIZE libzmq drops the peer instead (no reply at all)."""
    big = daemon.dealer()
    big.send(b"x" * 10_000_000)
    assert not big.poll(1500)  # dropped inside libzmq: the loop never saw it
    big.close()
    sock = daemon.dealer()  # a merely too large request still gets its clear error
    assert ask(sock, b"x" * 10_000)["error"]["code"] == "too_large"
    assert daemon.client.request("status")["state"] == "IDLE"
    sock.close()


# ----------------------------------------------------------------------------- row 2


def test_a_flooding_client_is_rate_limited_and_the_others_served(tmp_path: Path) -> None:
    """Row 2: no per-client limit existed.  One client floods; it gets ``rate_limited`` (with
    its request id), another client is served, status shows the COMMAND_ABUSE alarm."""
    d = start(tmp_path, "client_rate_Hz = 20.0\nclient_burst = 5\n")
    try:
        flood = d.dealer()
        n = 300
        for i in range(n):
            flood.send(json.dumps({"v": 1, "id": i, "cmd": "status"}).encode())
        replies = []
        while len(replies) < n and flood.poll(5000):
            replies.append(json.loads(flood.recv()))
        assert len(replies) == n  # every request answered, in order
        assert [r["id"] for r in replies] == list(range(n))
        limited = [r for r in replies if not r["ok"]]
        assert limited and all(r["error"]["code"] == "rate_limited" for r in limited)
        assert len(limited) >= n - 5 - 20 * 15  # burst + rate x a generous 15 s
        other = Client(d.endpoint, timeout_s=5.0)
        s = other.request("status")
        assert "COMMAND_ABUSE" in s["alarms"] and s["state"] == "IDLE"
        c = other.request("stats")["counters"]
        assert c["rate_limited"] == len(limited) and c["clients"] >= 2
        other.close()
        flood.close()
    finally:
        d.stop()


def test_requests_beyond_the_budget_wait_and_are_answered_in_order(tmp_path: Path) -> None:
    """Row 2: the command work of one chunk boundary is bounded; the rest waits, in order."""
    d = start(tmp_path, "max_commands_per_poll = 1\nclient_rate_Hz = 10000.0\n"
                        "client_burst = 10000\n")
    try:
        sock = d.dealer()
        for i in range(200):
            sock.send(json.dumps({"v": 1, "id": i, "cmd": "version"}).encode())
        ids = []
        while len(ids) < 200 and sock.poll(5000):
            ids.append(json.loads(sock.recv())["id"])
        assert ids == list(range(200))
        assert d.client.request("stats")["counters"]["deferred"] > 0
        sock.close()
    finally:
        d.stop()


def test_command_abuse_latches_fault_when_configured(tmp_path: Path) -> None:
    """Row 2: the documented COMMAND_ABUSE fault was never raised.  With
    ``api.command_abuse_fault`` a client far above its rate latches FAULT at 0 V."""
    d = start(tmp_path, "client_rate_Hz = 20.0\nclient_burst = 5\ncommand_abuse_s = 0.5\n"
                        "command_abuse_fault = true\n")
    try:
        d.client.request("grip", force_N=10e-6)
        _wait_state(d.client, "GRIP")
        flood = d.dealer()
        for i in range(400):
            flood.send(json.dumps({"v": 1, "id": i, "cmd": "status"}).encode())
        s = _wait_state(Client(d.endpoint, timeout_s=5.0), "FAULT")
        assert s["fault"] == "COMMAND_ABUSE" and s["voltage_V"] == 0.0
        assert not s["amplifier_enabled"]
        flood.close()
    finally:
        d.stop()


def test_status_and_stats_never_scan_a_histogram(monkeypatch: pytest.MonkeyPatch,
                                                 tmp_path: Path) -> None:
    """Row 2: status grew from 38 to 719 us and stats to 2 ms with a lateness tail: the reply
    scanned 4001 bins in Python.  Now the replies read quantiles refreshed a few bins per chunk
    boundary (``Histogram.refresh``), whatever the history."""
    from gripperd.daemon import REFRESH_BINS, Daemon
    from gripperd.drivers.bench import build_rig

    cfg = load_config(_config(tmp_path, "allow_stats_reset = true\n"))
    cfg = cfg.model_copy(update={"loop": cfg.loop.model_copy(update={"clock": "host"})})
    built = build_rig(cfg)
    d = Daemon(cfg, rig=built.rig, clock=built.host_clock)
    try:
        lat = d.clock.lateness
        for i in range(20000):  # a long tail over every bin
            lat.add(i * 100)
        for h in d._hists:
            while not h.refresh(REFRESH_BINS):
                pass

        def scan(*_a: object) -> float:
            raise AssertionError("a reply scanned the histogram")

        monkeypatch.setattr(Histogram, "quantile_s", scan)
        replies = []
        for raw in (b'{"v": 1, "cmd": "status"}', b'{"v": 1, "cmd": "stats"}',
                    b'{"v": 1, "id": 1, "cmd": "describe"}',
                    b'{"v": 1, "id": 2, "cmd": "describe"}'):
            replies.append(json.loads(d._handle(raw, b"me")))
            assert replies[-1]["ok"] is True, replies[-1]
        first, second = replies[2:]  # describe: encoded once, the same payload
        assert (first.pop("id"), second.pop("id")) == (1, 2) and first == second
        assert first["n_states"] == d.engine.comp.n
        st = json.loads(d._handle(b'{"v": 1, "cmd": "stats"}', b"me"))
        assert st["lateness"]["p99_s"] == pytest.approx(lat.cached_s(0.99))
        assert st["lateness"]["p99_s"] > 1e-3
        # one refresh step is bounded: at most REFRESH_BINS bins, whatever the history
        h = Histogram(bin_ns=500, bins=4000)
        for i in range(4000):
            h.add(i * 500)
        steps = 0
        while not h.refresh(REFRESH_BINS):
            steps += 1
        assert steps >= 4000 * 0.999 // REFRESH_BINS - 1
    finally:
        d.shutdown()


def test_histogram_refresh_matches_the_exact_quantiles() -> None:
    import random
    r = random.Random(3)
    h = Histogram(bin_ns=500, bins=4000)
    for _ in range(30000):
        h.add(int(r.expovariate(1 / 5000)) if r.random() < 0.97 else r.randrange(0, 3_000_000))
    while not h.refresh(64):
        pass
    assert h.cached == [h.quantile_s(q) for q in (0.5, 0.99, 0.999)]
    assert h.cached_summary()["p99_s"] == h.summary()["p99_s"]
    h.reset()
    assert h.refresh(64) and h.cached_s(0.5) != h.cached_s(0.5)  # nan when empty


# ----------------------------------------------------------------------------- row 7


def test_sighup_ramps_down_cleans_up_and_exits_zero(daemon: Running) -> None:
    """Row 7: SIGHUP killed the daemon with no ramp and left its sockets behind."""
    daemon.client.request("grip", force_N=10e-6)
    _wait_state(daemon.client, "GRIP")
    daemon.proc.send_signal(signal.SIGHUP)
    rc, err = daemon.stop()
    assert rc == 0, err
    events = [json.loads(line) for line in err.splitlines() if line.startswith("{")]
    states = [e.get("state") for e in events if e.get("event") == "state"]
    assert states[-2:] == ["RELEASE", "IDLE"] and events[-1]["event"] == "stopped"
    assert not (daemon.tmp / "cmd.sock").exists() and not (daemon.tmp / "tlm.sock").exists()


# ----------------------------------------------------------------------------- row 10, 11


def _run_config(path: Path) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "gripperd.cli", "run", "--config", str(path),
                           "--clock", "sim", "--seconds", "1"], capture_output=True, text=True,
                          timeout=120)


def test_config_errors_are_one_line_and_exit_2(tmp_path: Path) -> None:
    """Row 10: a non-UTF-8 file and a TOML array nested 5000 deep printed tracebacks, rc 1."""
    bad = tmp_path / "latin1.toml"
    bad.write_bytes(f'extends = "{SIM}"\n# caf\xe9\n'.encode("latin-1"))
    deep = tmp_path / "deep.toml"
    deep.write_text("a = " + "[" * 5000 + "]" * 5000 + "\n")
    for path, words in ((bad, "not UTF-8"), (deep, "nested too deeply")):
        r = _run_config(path)
        assert r.returncode == 2, r.stderr[-500:]
        assert r.stderr.count("\n") == 1 and words in r.stderr and str(path) in r.stderr


def test_world_writable_ipc_mode_is_refused(tmp_path: Path) -> None:
    """Row 11: ``ipc_mode = 0o777`` was accepted silently."""
    with pytest.raises(ConfigError, match="world-write"):
        load_config(_config(tmp_path, "ipc_mode = 0o777\n"))
    r = _run_config(_config(tmp_path, "ipc_mode = 0o666\n"))
    assert r.returncode == 2 and r.stderr.count("\n") == 1 and "ipc_mode" in r.stderr


def test_stats_reset_is_not_any_clients_to_use(tmp_path: Path) -> None:
    """Row 11: any client could wipe the loop-health record with ``stats reset=true``."""
    d = start(tmp_path)
    try:
        with pytest.raises(DaemonError) as e:
            d.client.request("stats", reset=True)
        assert e.value.code == "not_allowed"
        assert d.client.request("stats")["counters"]["commands"] >= 2  # nothing was reset
    finally:
        d.stop()
    d = start(tmp_path, "allow_stats_reset = true\n")
    try:
        assert d.client.request("stats", reset=True)["ok"]
    finally:
        d.stop()


def test_log_lines_a_client_causes_are_rate_limited(tmp_path: Path) -> None:
    """Row 11: one log line per command and per refused command, unbounded."""
    d = start(tmp_path, "client_rate_Hz = 10000.0\nclient_burst = 10000\n")
    sock = d.dealer()
    for i in range(500):
        ask(sock, json.dumps({"v": 1, "id": i, "cmd": "setpoint", "force_N": 1e-5}).encode())
    for i in range(200):
        ask(sock, json.dumps({"v": 1, "id": i, "cmd": "release"}).encode())
    time.sleep(1.5)  # the one-a-second summary line
    sock.close()
    rc, err = d.stop()
    assert rc == 0
    events = [json.loads(line) for line in err.splitlines() if line.startswith("{")]
    refused = [e for e in events if e.get("event") == "command refused"]
    commands = [e for e in events if e.get("event") == "command"]
    assert 1 <= len(refused) <= 40 and 1 <= len(commands) <= 40
    summary = [e for e in events if e.get("event", "").startswith("log lines suppressed")]
    assert sum(e.get("refused", 0) for e in summary) + len(refused) == 500


def test_throttle_counts_what_it_suppresses() -> None:
    t = log.Throttle(per_s=2.0, burst=3)
    allowed = [t.allow("x", 0.0) for _ in range(10)]
    assert allowed == [True] * 3 + [False] * 7
    assert t.allow("x", 0.5)  # one token back after 0.5 s at 2/s
    assert t.take_suppressed() == {"x": 7} and t.take_suppressed() == {}


def test_link_loss_raises_the_daq_link_alarm(tmp_path: Path) -> None:
    """Row 11: 50 % frame loss on the DAQ link raised no alarm in status."""
    from gripperd.daemon import Daemon

    d = Daemon(load_config(_config(tmp_path)))
    try:
        lost = {"lost_samples": 0}
        d.rig.link_stats = lambda: dict(lost)  # type: ignore[method-assign]
        d._check_link()
        assert "DAQ_LINK" not in d.status()["alarms"]
        t0, ticks0, lost0 = d._link_prev
        d._link_prev = (t0 - 2.0, ticks0, lost0)  # a second has passed...
        d.engine.ticks += 10_000  # ... with 10000 samples handled and as many lost
        lost["lost_samples"] = 10_000
        d._check_link()
        s = d.status()
        assert s["link_loss"] == pytest.approx(0.5) and "DAQ_LINK" in s["alarms"]
    finally:
        d.shutdown()


def test_telemetry_counters_say_what_can_be_known(daemon: Running) -> None:
    """Row 11: ``telemetry_dropped`` could never increase (PUB drops silently).  The daemon
    reports what it can know: the blocks sent and the subscribers connected."""
    ctx = zmq.Context.instance()
    subs = []
    for _ in range(2):
        s = ctx.socket(zmq.SUB)
        s.setsockopt(zmq.LINGER, 0)
        s.setsockopt(zmq.SUBSCRIBE, b"")
        s.connect(f"ipc://{daemon.tmp}/tlm.sock")
        subs.append(s)
    deadline = time.monotonic() + 10
    c = daemon.client.request("stats")["counters"]
    while c["telemetry_subscribers"] != 2 and time.monotonic() < deadline:
        time.sleep(0.1)
        c = daemon.client.request("stats")["counters"]
    assert c["telemetry_subscribers"] == 2 and c["telemetry_blocks"] > 0
    for s in subs:
        s.close()
    while c["telemetry_subscribers"] != 0 and time.monotonic() < deadline:
        time.sleep(0.1)
        c = daemon.client.request("stats")["counters"]
    assert c["telemetry_subscribers"] == 0


# ----------------------------------------------------------------------------- row 4


@pytest.fixture()
def fallback(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    """The /tmp fallback runtime directory, moved under tmp_path (no RUNTIME_DIRECTORY and no
    XDG_RUNTIME_DIR)."""
    monkeypatch.delenv("RUNTIME_DIRECTORY", raising=False)
    monkeypatch.delenv("XDG_RUNTIME_DIR", raising=False)
    base = tmp_path / "tmp"
    base.mkdir()
    base.chmod(0o1777)
    monkeypatch.setattr(endpoints, "FALLBACK_BASE", base)
    return base / f"gripperd-{os.getuid()}"


def _daemon_on_defaults(tmp_path: Path):
    from gripperd.daemon import Daemon

    p = tmp_path / "defaults.toml"
    p.write_text(f'extends = "{SIM}"\n[rt]\nenabled = false\n')
    return Daemon(load_config(p))


@pytest.mark.parametrize("mode", [0o777, 0o755, 0o750])
def test_a_loose_fallback_runtime_dir_is_refused(fallback: Path, tmp_path: Path,
                                                  mode: int) -> None:
    """Row 4: another local user creates /tmp/gripperd-<uid> first (0777): the daemon bound
    inside it and the socket could be swapped."""
    fallback.mkdir()
    fallback.chmod(mode)
    with pytest.raises(ConfigError, match="not 0700") as e:
        _daemon_on_defaults(tmp_path)
    assert "\n" not in str(e.value)
    with pytest.raises(endpoints.UnsafePath):
        endpoints.client_command_endpoint()


def test_a_symlinked_fallback_runtime_dir_is_refused(fallback: Path, tmp_path: Path) -> None:
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir(mode=0o700)
    fallback.symlink_to(elsewhere)
    with pytest.raises(ConfigError, match="not a directory"):
        _daemon_on_defaults(tmp_path)


def test_the_fallback_runtime_dir_is_made_private(fallback: Path, tmp_path: Path) -> None:
    d = _daemon_on_defaults(tmp_path)
    try:
        assert stat.S_IMODE(os.lstat(fallback).st_mode) == 0o700
        assert (fallback / "command.sock").exists()
        assert endpoints.client_command_endpoint() == f"ipc://{fallback / 'command.sock'}"
    finally:
        d.shutdown()


def test_gripperctl_refuses_a_foreign_fallback_dir(fallback: Path,
                                                   capsys: pytest.CaptureFixture[str]) -> None:
    from gripperd import ctl

    fallback.mkdir()
    fallback.chmod(0o777)
    assert ctl.main(["estop"]) != 0
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "0700" in err


def test_a_file_that_is_not_our_socket_is_not_replaced(tmp_path: Path) -> None:
    (tmp_path / "cmd.sock").write_text("not a socket")
    r = _run_config(_config(tmp_path))
    assert r.returncode == 2 and "not a socket" in r.stderr and r.stderr.count("\n") == 1
    assert (tmp_path / "cmd.sock").read_text() == "not a socket"


def test_a_world_writable_socket_dir_is_refused(tmp_path: Path) -> None:
    shared = tmp_path / "shared"
    shared.mkdir()
    shared.chmod(0o777)
    cfg = tmp_path / "shared.toml"
    cfg.write_text(f'extends = "{SIM}"\n[rt]\nenabled = false\n[api]\n'
                   f'command_endpoint = "ipc://{shared}/cmd.sock"\n'
                   f'telemetry_endpoint = "ipc://{shared}/tlm.sock"\n')
    r = _run_config(cfg)
    assert r.returncode == 2 and "writable by every user" in r.stderr
