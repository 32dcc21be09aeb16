"""gripperctl and its client library against an in-test fake daemon (ROUTER and PUB threads)."""

from __future__ import annotations

import json
import shutil
import sys
import tempfile
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import zmq

from gripperd import ctl, telemetry
from gripperd.client import (
    Client,
    DaemonError,
    DaemonTimeout,
    SequenceTracker,
    TelemetrySubscriber,
    decode_telemetry_frame,
)
from gripperd.messages import (
    ProtocolError,
    encode_status,
    encode_telemetry,
    parse_request,
    reply_error,
    reply_ok,
)
from tests.zmq_fakes import ServedSocket

STATUS: dict[str, Any] = {
    "state": "GRIP", "fault": "NONE", "tared": True, "tare_noise_N": 3.98e-7,
    "estimator_noise_factor": 1.0, "tick": 123456, "t_s": 6.1728,
    "reference_N": 1e-5, "target_N": 1e-5, "force_meas_N": 1.002e-5, "force_est_N": 1e-5,
    "voltage_V": 45.123, "amplifier_enabled": True,
    "loop": {"rate_Hz": 20000.0, "clock": "host", "ticks": 123456, "late_ticks": 3,
             "consecutive_late": 0, "lateness_p99_s": 1.23e-5, "lateness_max_s": 4.01e-5,
             "compute_p50_s": 8.1e-6, "compute_p99_s": 1.52e-5, "compute_max_s": 3e-5,
             "degraded": False},
    "hardening": {"mlockall": "ok", "sched_fifo": "failed: EPERM"},
    "version": "0.1.0",
}
F_MAX_N = 1e-4


@pytest.fixture
def ipc_dir(tmp_path: Path) -> Iterator[Path]:
    """tmp_path, or a shorter directory if its path would overflow an ipc socket name."""
    if len(str(tmp_path)) < 80:
        yield tmp_path
        return
    short = Path(tempfile.mkdtemp(prefix="gctl", dir="/tmp"))
    yield short
    shutil.rmtree(short, ignore_errors=True)


def default_handler(req: Any) -> bytes:
    if req.cmd == "status":
        return reply_ok(req.id, **STATUS)
    if req.cmd == "stats":
        return reply_ok(req.id, loop=STATUS["loop"], blocks_sent=42)
    if req.cmd in ("grip", "setpoint") and not 0 < req.force_N <= F_MAX_N:
        return reply_error(req.id, "out_of_range",
                           f"force {req.force_N:.3g} N outside (0, {F_MAX_N:.3g}] N")
    if req.cmd == "reset":
        return reply_error(req.id, "bad_state", "nothing to reset (not in ESTOP or FAULT)")
    return reply_ok(req.id, state="APPROACH")


class FakeDaemon(ServedSocket):
    """A ROUTER served by a thread: validates with parse_request, answers like gripperd."""

    socket_type = zmq.ROUTER

    def __init__(self, endpoint: str, handler: Callable[[Any], bytes | list[bytes]]):
        self.handler = handler
        self.requests: list[Any] = []
        self.raw: list[list[bytes]] = []
        super().__init__(endpoint)

    def serve(self, sock: zmq.Socket) -> None:
        while not self._stop.is_set():
            if not sock.poll(20):
                continue
            frames = sock.recv_multipart()
            self.raw.append(frames)
            ident, raw = frames[0], frames[-1]
            try:
                req = parse_request(raw)
            except ProtocolError as exc:
                replies: bytes | list[bytes] = reply_error(exc.request_id, exc.code, str(exc))
            else:
                self.requests.append(req)
                replies = self.handler(req)
            for reply in [replies] if isinstance(replies, bytes) else replies:
                sock.send_multipart([ident, reply])


@pytest.fixture
def daemon(ipc_dir: Path) -> Iterator[FakeDaemon]:
    fake = FakeDaemon(f"ipc://{ipc_dir / 'cmd.sock'}", default_handler)
    yield fake
    fake.stop()


def run(argv: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, str, str]:
    code = ctl.main(argv)
    out, err = capsys.readouterr()
    return code, out, err


# ----------------------------------------------------------------------------- commands


def test_grip_sends_force_in_newtons(daemon: FakeDaemon, capsys: pytest.CaptureFixture[str]
                                     ) -> None:
    code, out, err = run(["--endpoint", daemon.endpoint, "grip", "10uN"], capsys)
    assert (code, err) == (0, "")
    assert "grip 10.00 \u00b5N: ok (state APPROACH)" in out
    [req] = daemon.requests
    assert req.cmd == "grip"
    assert req.force_N == 1e-5
    # exactly one frame from the DEALER: the JSON request, envelope as the protocol says
    [frames] = daemon.raw
    assert len(frames) == 2  # [identity added by the ROUTER, payload]
    sent = json.loads(frames[1])
    assert sent["v"] == 1 and isinstance(sent["id"], int)
    assert sent == {"v": 1, "id": sent["id"], "cmd": "grip", "force_N": 1e-5}


@pytest.mark.parametrize(("argv", "cmd", "field", "value"), [
    (["setpoint", "0.012mN"], "setpoint", "force_N", 1.2e-5),
    (["grip", "\u03bc".join(["7", "N"])], "grip", "force_N", 7e-6),
    (["move", "500mV"], "move", "voltage_V", 0.5),
    (["move", "30 V"], "move", "voltage_V", 30.0),
    (["release"], "release", None, None),
    (["tare"], "tare", None, None),
    (["estop"], "estop", None, None),
])
def test_commands_send_si_values(daemon: FakeDaemon, capsys: pytest.CaptureFixture[str],
                                 argv: list[str], cmd: str, field: str | None, value: float
                                 ) -> None:
    # connection options are accepted after the subcommand too
    code, out, err = run(argv + ["--endpoint", daemon.endpoint], capsys)
    assert (code, err) == (0, "")
    assert out.startswith(f"{cmd}")
    [req] = daemon.requests
    assert req.cmd == cmd
    if field is not None:
        assert getattr(req, field) == value


def test_refused_command_exits_3_with_daemon_message(
        daemon: FakeDaemon, capsys: pytest.CaptureFixture[str]) -> None:
    code, out, err = run(["--endpoint", daemon.endpoint, "grip", "1mN"], capsys)
    assert code == 3
    assert out == ""
    assert err.count("\n") == 1
    assert err.startswith("gripperctl: error: gripperd refused 'grip': out_of_range: ")
    assert "force 0.001 N outside (0, 0.0001] N" in err

    code, _, err = run(["--endpoint", daemon.endpoint, "reset"], capsys)
    assert code == 3
    assert "bad_state: nothing to reset" in err


@pytest.mark.parametrize("argv", [
    ["grip", "10 kg"], ["grip", "nan"], ["setpoint", ""], ["move", "30 N"], ["grip"],
    ["frobnicate"], ["--timeout", "0", "status"], ["monitor", "--count", "0"],
])
def test_usage_errors_exit_2_without_sending(daemon: FakeDaemon,
                                            capsys: pytest.CaptureFixture[str],
                                            argv: list[str]) -> None:
    code, out, err = run(["--endpoint", daemon.endpoint, *argv], capsys)
    assert code == 2
    assert out == ""
    assert err.startswith("gripperctl: error: ") and err.count("\n") == 1
    assert daemon.requests == []


def test_force_parse_error_message(capsys: pytest.CaptureFixture[str]) -> None:
    code, _, err = run(["grip", "10 kg"], capsys)
    assert code == 2
    assert "cannot read '10 kg' as a force: use e.g. 10uN or 10e-6" in err


def test_no_daemon_exits_4_within_timeout(ipc_dir: Path,
                                          capsys: pytest.CaptureFixture[str]) -> None:
    endpoint = f"ipc://{ipc_dir / 'nobody.sock'}"
    t0 = time.monotonic()
    code, out, err = run(["--endpoint", endpoint, "--timeout", "0.2", "status"], capsys)
    elapsed = time.monotonic() - t0
    assert code == 4
    assert 0.2 <= elapsed < 1.0
    assert out == ""
    assert err == (f"gripperctl: error: no answer from gripperd at {endpoint} within 0.2 s: "
                   "is it running?\n")


def test_status_json_is_one_object(daemon: FakeDaemon, capsys: pytest.CaptureFixture[str]
                                   ) -> None:
    code, out, err = run(["--endpoint", daemon.endpoint, "status", "--json"], capsys)
    assert (code, err) == (0, "")
    assert out.endswith("\n") and out.count("\n") == 1
    obj = json.loads(out)
    assert obj == STATUS  # the reply minus v/id/ok


def test_status_endpoint_from_environment(daemon: FakeDaemon, monkeypatch: pytest.MonkeyPatch,
                                          capsys: pytest.CaptureFixture[str]) -> None:
    monkeypatch.setenv("GRIPPERD_ENDPOINT", daemon.endpoint)
    code, out, _ = run(["status"], capsys)
    assert code == 0
    lines = out.splitlines()
    assert lines[0] == f"gripperd 0.1.0 at {daemon.endpoint}"
    assert "GRIP" in lines[1] and "fault NONE" in lines[1] and "amplifier on" in lines[1]
    assert "measured 10.02 \u00b5N" in out and "reference 10.00 \u00b5N" in out
    assert "45.123 V" in out
    assert "at tare 0.40 \u00b5N rms" in out and "for 1x the configured" in out
    assert "lateness p99 12.3 \u00b5s" in out and "p99 15.2 \u00b5s" in out
    assert "sched_fifo: failed: EPERM" in out


def test_status_tolerates_missing_keys(ipc_dir: Path, capsys: pytest.CaptureFixture[str]
                                       ) -> None:
    fake = FakeDaemon(f"ipc://{ipc_dir / 'c.sock'}",
                      lambda req: reply_ok(req.id, state="IDLE", force_est_N=None))
    try:
        code, out, err = run(["--endpoint", fake.endpoint, "status"], capsys)
    finally:
        fake.stop()
    assert (code, err) == (0, "")
    assert "IDLE" in out
    assert "estimated -" in out and "voltage     -" in out and "hardening   -" in out


def test_stats(daemon: FakeDaemon, capsys: pytest.CaptureFixture[str]) -> None:
    code, out, _ = run(["--endpoint", daemon.endpoint, "stats", "--json"], capsys)
    assert code == 0
    assert json.loads(out) == {"loop": STATUS["loop"], "blocks_sent": 42}
    code, out, _ = run(["--endpoint", daemon.endpoint, "stats"], capsys)
    assert code == 0
    assert "loop.compute_p99_s" in out and "15.2 \u00b5s" in out and "blocks_sent" in out


def test_help_for_every_subcommand(capsys: pytest.CaptureFixture[str]) -> None:
    commands = ["status", "stats", "grip", "setpoint", "release", "tare", "estop", "reset",
                "move", "monitor", "record", "plot"]
    code, out, _ = run(["--help"], capsys)
    assert code == 0
    for name in commands:
        assert name in out
        code, out_sub, _ = run([name, "--help"], capsys)
        assert code == 0
        assert out_sub.startswith(f"usage: gripperctl {name}")
        assert len(out_sub.splitlines()) > 4


# ----------------------------------------------------------------------------- Client


def test_client_ignores_stale_replies(ipc_dir: Path) -> None:
    def stale_first(req: Any) -> list[bytes]:
        return [reply_ok(req.id - 1, state="STALE"), reply_ok("other", state="STALE"),
                reply_ok(req.id, state="FRESH")]

    fake = FakeDaemon(f"ipc://{ipc_dir / 'c.sock'}", stale_first)
    try:
        with Client(fake.endpoint, timeout_s=1.0) as client:
            assert client.request("status")["state"] == "FRESH"
            assert client.request("tare")["state"] == "FRESH"
    finally:
        fake.stop()
    ids = [r.id for r in fake.requests]
    assert len(set(ids)) == 2


def test_client_raises_daemon_error_and_timeout(daemon: FakeDaemon, ipc_dir: Path) -> None:
    with Client(daemon.endpoint) as client:
        with pytest.raises(DaemonError) as info:
            client.request("grip", force_N=1.0)
        assert info.value.code == "out_of_range"
        with pytest.raises(DaemonError) as info:
            client.request("bogus")
        assert info.value.code == "unknown_command"
        with pytest.raises(ValueError):
            client.request("grip", force_N=float("nan"))  # never sent: JSON has no NaN
        with pytest.raises(ValueError):
            client.request("grip", id=3)
    with (Client(f"ipc://{ipc_dir / 'none.sock'}", timeout_s=0.1) as client,
          pytest.raises(DaemonTimeout, match="within 0.1 s")):
        client.request("status")


# ----------------------------------------------------------------------------- telemetry


def make_block(first: int, rows: int, n_states: int = 4, force_N: float = 1e-5) -> np.ndarray:
    block = np.zeros(rows, dtype=telemetry.block_dtype(n_states))
    block["seq"] = np.arange(first, first + rows)
    block["t_s"] = block["seq"] / 20_000.0
    block["state"] = 3.0
    block["force_meas_N"] = force_N
    block["force_est_N"] = force_N
    block["reference_N"] = force_N
    return block


def test_sequence_tracker_counts_exact_loss() -> None:
    t = SequenceTracker()
    assert t.update(make_block(100, 10)["seq"]) == 0  # before the first block: not loss
    assert t.update(make_block(110, 10)["seq"]) == 0
    assert t.update(make_block(127, 10)["seq"]) == 7  # 120..126 dropped
    seq = np.array([137, 138, 141, 142, 150], dtype=float)  # gaps inside a block: 2 + 7
    assert t.update(seq) == 9
    assert t.update(np.array([], dtype=float)) == 0
    assert (t.received, t.lost, t.blocks, t.restarts) == (35, 16, 4, 0)
    assert t.loss_fraction == pytest.approx(16 / 51)
    assert t.update(make_block(0, 5)["seq"]) == 0  # daemon restarted: not loss
    assert (t.lost, t.restarts, t.next_seq) == (16, 1, 5)


def test_telemetry_frame_dtype_from_header() -> None:
    block = make_block(7, 3, n_states=4)
    decoded = decode_telemetry_frame(encode_telemetry(block))
    assert decoded.dtype == telemetry.block_dtype(4)
    assert decoded.dtype.names[-1] == "x3"
    np.testing.assert_array_equal(decoded, block)
    with pytest.raises(ProtocolError):
        decode_telemetry_frame(encode_telemetry(block)[:-8])


class FakePublisher(ServedSocket):
    """A PUB served by a thread: a telemetry block then a status frame, every 20 ms."""

    socket_type = zmq.PUB

    def __init__(self, endpoint: str, gap_every: int = 0):
        self.gap_every = gap_every
        super().__init__(endpoint)

    def serve(self, sock: zmq.Socket) -> None:
        seq, i = 0, 0
        while not self._stop.is_set():
            i += 1
            if self.gap_every and i % self.gap_every == 0:
                seq += 3  # three samples "dropped"
            sock.send(encode_telemetry(make_block(seq, 100)))
            seq += 100
            sock.send(encode_status(STATUS))
            self._stop.wait(0.02)


def test_subscriber_receives_both_topics(ipc_dir: Path) -> None:
    pub = FakePublisher(f"ipc://{ipc_dir / 't.sock'}")
    kinds: set[str] = set()
    try:
        with TelemetrySubscriber(pub.endpoint) as sub:
            deadline = time.monotonic() + 5.0
            while kinds != {"telemetry", "status"} and time.monotonic() < deadline:
                msg = sub.recv(0.5)
                if msg is None:
                    continue
                kinds.add(msg[0])
                if msg[0] == "telemetry":
                    assert msg[1].dtype == telemetry.block_dtype(4)
                    assert msg[1].size == 100
                else:
                    assert msg[1]["state"] == "GRIP"
    finally:
        pub.stop()
    assert kinds == {"telemetry", "status"}


def test_monitor_count_shows_state(ipc_dir: Path, capsys: pytest.CaptureFixture[str]) -> None:
    pub = FakePublisher(f"ipc://{ipc_dir / 't.sock'}", gap_every=2)
    try:
        t0 = time.monotonic()
        code, out, err = run(["--telemetry", pub.endpoint, "monitor", "--count", "3"], capsys)
        elapsed = time.monotonic() - t0
    finally:
        pub.stop()
    assert (code, err) == (0, "")
    assert elapsed < 3.0
    frames = [f for f in out.split("\n\n") if f.strip()]
    assert len(frames) == 3  # not a terminal: plain frames, one per refresh
    last = frames[-1]
    assert "GRIP" in last and "fault NONE" in last
    assert "measured 10.02 \u00b5N" in last and "estimated 10.00 \u00b5N" in last
    assert "45.123 V" in last
    assert "degraded no" in last and "late ticks 3 (0 in a row)" in last
    assert "lateness p99 12.3 \u00b5s" in last and "compute p99 15.2 \u00b5s" in last
    assert "measured 10.00 \u00b1 0.00 \u00b5N" in last  # statistics of the last block
    assert "samples  100 in last block" in last
    assert "\x1b[" not in out
    # every other block has a 3-sample gap before it
    lost = int(last.split("lost ")[1].split()[0])
    assert lost % 3 == 0


def test_monitor_waits_visibly_then_exits_4(ipc_dir: Path, monkeypatch: pytest.MonkeyPatch,
                                            capsys: pytest.CaptureFixture[str]) -> None:
    monkeypatch.setattr(ctl, "WAIT_S", 0.2)
    endpoint = f"ipc://{ipc_dir / 'silent.sock'}"
    t0 = time.monotonic()
    code, out, err = run(["--telemetry", endpoint, "monitor", "--count", "2"], capsys)
    assert 0.35 < time.monotonic() - t0 < 2.0
    assert code == 4
    assert out.count(f"waiting for gripperd telemetry at {endpoint}") == 2
    assert err.startswith("gripperctl: error: no telemetry from gripperd") and \
        err.count("\n") == 1


def test_monitor_ctrl_c_restores_cursor(monkeypatch: pytest.MonkeyPatch,
                                        capsys: pytest.CaptureFixture[str]) -> None:
    class InterruptedSubscriber:
        def __init__(self, endpoint: str):
            self.calls = 0

        def recv(self, timeout_s: float | None) -> Any:
            self.calls += 1
            if self.calls <= 2:
                return "status", dict(STATUS, state="IDLE" if self.calls == 1 else "TARE")
            raise KeyboardInterrupt

        def __enter__(self) -> InterruptedSubscriber:
            return self

        def __exit__(self, *exc: object) -> None:
            pass

    monkeypatch.setattr(ctl, "TelemetrySubscriber", InterruptedSubscriber)
    monkeypatch.setattr(sys.stdout, "isatty", lambda: True)
    code, out, err = run(["--telemetry", "ipc:///nowhere", "monitor"], capsys)
    assert (code, err) == (0, "")
    assert out.startswith("\x1b[?25l")  # cursor hidden while drawing
    assert out.endswith("\x1b[?25h")  # and shown again on Ctrl-C
    first, second = out.split("\x1b[J")[:2]
    assert "IDLE" in first and "TARE" in second
    assert second.startswith(f"\x1b[{first.count(chr(10))}F")  # redrawn over the first frame
    assert all(len(line) < 80 for line in out.replace("\x1b[K", "").splitlines())


# ----------------------------------------------------------------------------- plot: per change


def _two_changes(tmp: Path, ifm: bool = True) -> tuple[Path, np.ndarray]:
    """A recording on the simulated rig (lockstep, seed 0): grip 10 uN, hold, setpoint 5 uN."""
    from gripperd import recording
    from gripperd.config import load_config
    from gripperd.design import design
    from gripperd.harness import LockstepHarness
    from gripperd.report import design_report
    from gripperd.supervisor import State
    from tests.conftest import SIM

    cfg = load_config(SIM)
    b = LockstepHarness.build(cfg, 0)
    sup = b.engine.sup
    sup.cmd_grip(10e-6)
    b.run_until(lambda: sup.state == State.GRIP, 1.0, "GRIP")
    b.run(b.seconds(0.1))
    sup.cmd_setpoint(5e-6)
    b.run(b.seconds(0.1))
    data = b.samples()
    if not ifm:
        data["force_ifm_N"] = np.nan
    n_states = len(data.dtype.names) - len(telemetry.BASE_FIELDS)
    describe = {"config_toml": cfg.source_text, "config_json": cfg.model_dump(mode="json"),
                "version": "0.1.0", "rate_Hz": cfg.loop.rate_Hz, "n_states": n_states,
                "columns": list(telemetry.field_names(n_states)),
                "design": design_report(cfg, design(cfg)), "started_at": "", "rig": "sim"}
    header = recording.header_from_describe(describe, data.size / cfg.loop.rate_Hz)
    h5 = tmp / ("two.h5" if ifm else "two-no-ifm.h5")
    with recording.RecordingWriter(h5, header.dtype, header.attrs, 2000) as w:
        recording.Capture(w, header.attrs["samples_expected"]).add(data)
        w.close(complete=True)
    return h5, data


def test_plot_gives_one_row_per_reference_change(tmp_path: Path,
                                                 capsys: pytest.CaptureFixture[str]) -> None:
    from gripperd import bounds
    from gripperd.metrics import overshoot_pct, settling_time_s

    h5, data = _two_changes(tmp_path)
    code, out, err = run(["plot", str(h5), "--out", str(tmp_path / "two.png"), "--json"], capsys)
    assert code == 0, err
    obj = json.loads(out, parse_constant=lambda c: pytest.fail(f"non-strict JSON: {c}"))
    rows = obj["steps"]
    assert obj["force_source"] == "interferometer" and len(rows) == 2
    first, second = rows
    assert (first["change"], second["change"]) == (1, 2)
    assert first["reference_N"] == 10e-6 and abs(first["from_N"]) < 0.2e-6  # from F0
    assert (second["from_N"], second["reference_N"]) == (10e-6, 5e-6)
    # each row against its own reference: the second measured on its own segment by hand
    t = data["t_s"] - data["t_s"][0]
    seg = (data["state"] == 3) & (t >= second["start_s"] - 1e-9)
    ts, f = t[seg] - t[seg][0], data["force_ifm_N"][seg]
    assert second["t95_ms"] == pytest.approx(settling_time_s(ts, f, 10e-6, 5e-6) * 1e3)
    assert second["overshoot_pct"] == pytest.approx(overshoot_pct(f, 10e-6, 5e-6))
    steady = seg & (t >= second["start_s"] + 0.03)
    assert second["force_error_mean_N"] == pytest.approx(
        float(np.mean(data["force_ifm_N"][steady] - 5e-6)))
    # the grip (the table's 10 uN step) meets its bounds; the 5 uN step down the same
    # absolute ones, and the overshoot bound below 1 kHz (the noise-excited ringing is the
    # same in uN, so twice the per cent of a step half as large)
    for figure in ("t95_ms", "overshoot_pct", "v_dev_peak_V", "force_error_mean_N"):
        assert bounds.BY_FIGURE[figure].met(first[figure]), figure
    for figure in ("t95_ms", "v_dev_peak_V", "force_error_mean_N"):
        assert bounds.BY_FIGURE[figure].met(second[figure]), figure
    assert bounds.BY_FIGURE["overshoot_pct"].met(second["overshoot_lowpass_pct"])
    # the text: a table with one line per change
    code, out, _ = run(["plot", str(h5), "--out", str(tmp_path / "two.png")], capsys)
    assert code == 0
    lines = [ln for ln in out.splitlines() if ln.strip()[:2] in ("1 ", "2 ")]
    assert len(lines) == 2 and "10.00 ->  5.00 uN" in lines[1]


def test_plot_without_interferometer_uses_the_estimate(tmp_path: Path,
                                                       capsys: pytest.CaptureFixture[str]
                                                       ) -> None:
    h5, _ = _two_changes(tmp_path, ifm=False)
    code, out, err = run(["plot", str(h5), "--out", str(tmp_path / "e.png"), "--json"], capsys)
    assert code == 0
    obj = json.loads(out)
    assert obj["force_source"] == "estimate" and len(obj["steps"]) == 2
    assert obj["steps"][0]["t95_ms"] is not None and obj["steps"][0]["noise_reduction_pct"] is None
    assert "Kalman estimate" in obj["note"]
    code, out, err = run(["plot", str(h5), "--out", str(tmp_path / "e.png")], capsys)
    assert "no interferometer: figures of the Kalman estimate" in out


def test_force_with_a_space_and_a_unit_of_the_wrong_kind(daemon: FakeDaemon,
                                                         capsys: pytest.CaptureFixture[str]
                                                         ) -> None:
    ep = ["--endpoint", daemon.endpoint]
    code, out, err = run([*ep, "grip", "10", "uN"], capsys)
    assert code == 0 and daemon.requests[-1].force_N == 10e-6
    code, out, err = run([*ep, "grip", "10", "V"], capsys)
    assert code == 2 and "'10 V' is a voltage, not a force" in err and err.count("\n") == 1
    code, out, err = run([*ep, "grip", "10", "mN"], capsys)  # a force, beyond the limit
    assert code == 3 and "out_of_range" in err
