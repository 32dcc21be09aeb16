"""`gripperctl record` / `plot` and gripperd.recording, against a fake daemon publishing the
telemetry of a real simulated grip (the step scenario)."""

from __future__ import annotations

import datetime as dt
import json
import shutil
import subprocess
import sys
import tempfile
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import h5py
import numpy as np
import pytest
import zmq

from gripperd import __version__, ctl, recording, telemetry
from gripperd.actuation import InputMap
from gripperd.client import decode_telemetry_frame
from gripperd.config import Config, load_config
from gripperd.design import design
from gripperd.grip_summary import step_summary
from gripperd.messages import encode_telemetry, reply_ok
from gripperd.report import design_report
from gripperd.scenarios import run_scenario
from tests.test_ctl import FakeDaemon, default_handler
from tests.zmq_fakes import ServedSocket

ROOT = Path(__file__).resolve().parents[1]
BLOCK = 200
SECONDS = 0.67  # 13400 samples: the first 67 whole blocks of the step scenario's 13425
N = 13400


@pytest.fixture(scope="module")
def sim() -> tuple[Config, np.ndarray, dict[str, Any]]:
    """The step scenario once: configuration, telemetry and its summary."""
    cfg = load_config(ROOT / "config" / "sim.toml")
    result = run_scenario("step", cfg, seed=0)
    return cfg, result.samples, result.summary


@pytest.fixture(scope="module")
def describe(sim: tuple[Config, np.ndarray, dict[str, Any]]) -> dict[str, Any]:
    cfg, samples, _ = sim
    n_states = len(samples.dtype.names) - len(telemetry.BASE_FIELDS)
    return {
        "config_toml": cfg.source_text,
        "config_json": cfg.model_dump(mode="json"),
        "version": __version__,
        "rate_Hz": cfg.loop.rate_Hz,
        "n_states": n_states,
        "columns": list(telemetry.field_names(n_states)),
        "design": design_report(cfg, design(cfg)),
        "started_at": "2024-05-01T12:00:00+00:00",
        "rig": "sim",
    }


@pytest.fixture
def ipc_dir(tmp_path: Path) -> Iterator[Path]:
    """A directory short enough for ipc socket names."""
    short = Path(tempfile.mkdtemp(prefix="grec", dir="/tmp"))
    yield short
    shutil.rmtree(short, ignore_errors=True)


def blocks_of(samples: np.ndarray) -> list[np.ndarray]:
    return [samples[i:i + BLOCK] for i in range(0, samples.size, BLOCK)]


class BlockPublisher(ServedSocket):
    """An XPUB served by a thread: once a subscriber has joined, publishes the blocks once,
    leaving out the indices in ``drop`` (a PUB would drop them at its high-water mark)."""

    socket_type = zmq.XPUB

    def __init__(self, endpoint: str, blocks: list[np.ndarray], drop: tuple[int, ...] = ()):
        self.frames = [encode_telemetry(b) for i, b in enumerate(blocks) if i not in drop]
        super().__init__(endpoint)

    def configure(self, sock: zmq.Socket) -> None:
        sock.setsockopt(zmq.SNDHWM, 0)

    def serve(self, sock: zmq.Socket) -> None:
        while not self._stop.is_set():  # wait for the subscription
            if sock.poll(20) and sock.recv()[:1] == b"\x01":
                break
        for frame in self.frames:
            if self._stop.is_set():
                break
            sock.send(frame)
        self._stop.wait()


@pytest.fixture
def rig(ipc_dir: Path, describe: dict[str, Any]
        ) -> Iterator[Callable[..., tuple[FakeDaemon, BlockPublisher]]]:
    """Start a fake daemon (describe) and a publisher of the given blocks."""
    started: list[Any] = []

    def handler(req: Any) -> bytes:
        return reply_ok(req.id, **describe) if req.cmd == "describe" else default_handler(req)

    def start(blocks: list[np.ndarray], drop: tuple[int, ...] = ()
              ) -> tuple[FakeDaemon, BlockPublisher]:
        i = len(started)
        fake = FakeDaemon(f"ipc://{ipc_dir / f'cmd{i}.sock'}", handler)
        pub = BlockPublisher(f"ipc://{ipc_dir / f'tlm{i}.sock'}", blocks, drop)
        started.extend([fake, pub])
        return fake, pub

    yield start
    for thing in started:
        thing.stop()


def assert_same(actual: np.ndarray, expected: np.ndarray) -> None:
    """Equal structured arrays, NaN equal to NaN (estimates are NaN outside GRIP)."""
    assert actual.dtype == expected.dtype and actual.shape == expected.shape
    for name in expected.dtype.names:
        np.testing.assert_array_equal(actual[name], expected[name], err_msg=name)


def run(argv: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, str, str]:
    code = ctl.main(argv)
    out, err = capsys.readouterr()
    return code, out, err


def record(fake: FakeDaemon, pub: BlockPublisher, out: Path, *extra: str) -> list[str]:
    return ["--endpoint", fake.endpoint, "--telemetry", pub.endpoint, "record",
            "--seconds", str(SECONDS), "--out", str(out), *extra]


# ----------------------------------------------------------------------------- round trip


def test_record_then_plot_round_trip(sim: tuple[Config, np.ndarray, dict[str, Any]],
                                     describe: dict[str, Any], rig: Callable[..., Any],
                                     tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    cfg, samples, scenario_summary = sim
    fake, pub = rig(blocks_of(samples))
    h5 = tmp_path / "grip.h5"
    before = dt.datetime.now(dt.UTC)
    code, out, err = run(record(fake, pub, h5), capsys)
    assert (code, err) == (0, "")
    assert [r.cmd for r in fake.requests] == ["describe"]
    assert f"recorded {SECONDS:g} s: {N} samples at 20000 Hz, lost 0, to {h5}" in out

    # plain h5py: every field of every sample, SI units, and the attributes
    with h5py.File(h5, "r") as f:
        for name in samples.dtype.names:  # one dataset per column, on the t_s scale
            np.testing.assert_array_equal(f[name][...], samples[name][:N].astype(f[name].dtype))
            assert f[name].chunks is not None and f[name].maxshape == (None,)
        assert f["gaps/count"].shape == (0,)
        a = dict(f.attrs)
    assert bool(a["complete"]) is True
    assert int(a["lost_samples"]) == 0
    assert float(a["sample_rate_Hz"]) == 20000.0
    assert a["config_toml"] == cfg.source_text and "# ---- sim.toml" in a["config_toml"]
    assert a["software_version"] == __version__
    assert a["daemon_started_at"] == describe["started_at"]
    started = dt.datetime.fromisoformat(a["record_started_at"])
    assert started.utcoffset() == dt.timedelta(0) and started >= before - dt.timedelta(seconds=1)
    gains = json.loads(a["gains_json"])
    for key in recording.DESIGN_KEYS:
        assert gains[key] == describe["design"][key]
    columns = json.loads(a["columns_json"])
    assert list(columns) == list(samples.dtype.names)
    assert columns["force_meas_N"].endswith("[N]") and columns["t_s"].endswith("[s]")
    # the attributes parse back into the very configuration the daemon ran with
    rebuilt = Config.model_validate({**json.loads(a["config_json"]),
                                     "source_text": a["config_toml"]})
    assert rebuilt == cfg
    assert recording.load_config(h5) == cfg
    samples_read, attrs = recording.read(h5)
    assert_same(samples_read, samples[:N])
    assert attrs["complete"] is True and attrs["samples_written"] == N

    # plot: a real PNG and the closed-loop figures of step_summary on the same samples
    png = tmp_path / "grip.png"
    code, out, err = run(["plot", str(h5), "--out", str(png)], capsys)
    assert (code, err) == (0, "")
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 10_000
    expected = step_summary(cfg, design(cfg), InputMap(cfg), samples[:N])
    assert f"t95            {expected['t95_ms']:.2f} ms" in out
    assert f"overshoot      {expected['overshoot_pct']:.2f} %" in out
    assert f"noise reduct.  {expected['noise_reduction_pct']:.1f} %" in out
    code, out, _ = run(["plot", str(h5), "--out", str(png), "--json"], capsys)
    assert code == 0
    obj = json.loads(out)
    assert obj["samples"] == N and obj["complete"] is True
    assert obj["operating_voltage_V"] == cfg.design.operating_voltage_V
    for key, value in expected.items():
        assert obj["closed_loop"][key] == pytest.approx(value, rel=1e-12), key
        # the grip lies wholly inside the recording: the scenario's own figures
        assert obj["closed_loop"][key] == pytest.approx(scenario_summary[key], rel=1e-12), key


def test_forced_gap_exits_5_unless_allowed(sim: tuple[Config, np.ndarray, dict[str, Any]],
                                           rig: Callable[..., Any], tmp_path: Path,
                                           capsys: pytest.CaptureFixture[str]) -> None:
    _, samples, _ = sim
    h5 = tmp_path / "gap.h5"
    fake, pub = rig(blocks_of(samples), drop=(10, 30))
    code, out, err = run(record(fake, pub, h5), capsys)
    assert code == 5
    assert err.count("\n") == 1
    assert err.startswith("gripperctl: error: lost 400 samples in 2 gaps")
    assert "lost 400" in out
    np.testing.assert_array_equal(recording.read_gaps(h5), [[2000, 200], [6000, 200]])
    with h5py.File(h5, "r") as f:
        np.testing.assert_array_equal(f["gaps/first_missing_seq"][...], [2000, 6000])
        assert f["seq"].shape == (N - 400,)
        assert int(f.attrs["lost_samples"]) == 400
        assert bool(f.attrs["complete"]) is True  # the whole span was covered
        seq = f["seq"][...]
    assert not np.any((seq >= 2000) & (seq < 2200)) and seq[-1] == N - 1

    fake, pub = rig(blocks_of(samples), drop=(10, 30))
    code, _, err = run(record(fake, pub, h5, "--allow-gaps"), capsys)
    assert code == 0
    assert err == ("gripperctl: warning: lost 400 samples in 2 gaps (recorded in the file's "
                   "'gaps')\n")


class InterruptedSubscriber:
    """Stands in for TelemetrySubscriber: ``blocks`` blocks, then Ctrl-C."""

    frames: list[bytes] = []

    def __init__(self, endpoint: str, topics: tuple[bytes, ...] = ()):
        self.sent = 0

    def recv(self, timeout_s: float | None) -> Any:
        if self.sent == len(self.frames):
            raise KeyboardInterrupt
        self.sent += 1
        return "telemetry", decode_telemetry_frame(self.frames[self.sent - 1])

    def __enter__(self) -> InterruptedSubscriber:
        return self

    def __exit__(self, *exc: object) -> None:
        pass


def test_ctrl_c_leaves_a_valid_incomplete_file(
        sim: tuple[Config, np.ndarray, dict[str, Any]], rig: Callable[..., Any],
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
        capsys: pytest.CaptureFixture[str]) -> None:
    cfg, samples, _ = sim
    fake, pub = rig([])
    monkeypatch.setattr(InterruptedSubscriber, "frames",
                        [encode_telemetry(b) for b in blocks_of(samples)[:25]])
    monkeypatch.setattr(ctl, "TelemetrySubscriber", InterruptedSubscriber)
    h5 = tmp_path / "ctrl-c.h5"
    code, _, err = run(record(fake, pub, h5), capsys)
    assert code == 130
    assert err == (f"gripperctl: interrupted: kept 0.250 of {SECONDS:g} s (5000 samples, "
                   f"lost 0) in {h5}, marked incomplete\n")
    data, attrs = recording.read(h5)
    assert_same(data, samples[:5000])  # the partial chunk too
    assert attrs["complete"] is False and attrs["lost_samples"] == 0
    assert recording.load_config(h5) == cfg


def test_crash_loses_at_most_one_chunk(sim: tuple[Config, np.ndarray, dict[str, Any]],
                                       describe: dict[str, Any], tmp_path: Path) -> None:
    """A writer killed without closing (os._exit) leaves a readable file: the whole chunks."""
    _, samples, _ = sim
    np.save(tmp_path / "samples.npy", samples[:5000])
    (tmp_path / "describe.json").write_text(json.dumps(describe))
    h5 = tmp_path / "crash.h5"
    script = f"""
import json, os, numpy as np
from gripperd import recording
header = recording.header_from_describe(json.load(open({str(tmp_path / 'describe.json')!r})),
                                        1.0)
w = recording.RecordingWriter({str(h5)!r}, header.dtype, header.attrs, chunk_rows=2000)
cap = recording.Capture(w, header.attrs["samples_expected"])
data = np.load({str(tmp_path / 'samples.npy')!r})
for i in range(0, data.size, 200):
    cap.add(data[i:i + 200])
os._exit(1)
"""
    proc = subprocess.run([sys.executable, "-c", script], cwd=ROOT, capture_output=True,
                          text=True, timeout=60)
    assert proc.returncode == 1, proc.stderr
    data, attrs = recording.read(h5)
    assert_same(data, samples[:4000])
    assert attrs["complete"] is False and attrs["samples_written"] == 4000
    assert attrs["config_toml"] == describe["config_toml"]


# ----------------------------------------------------------------------------- failures


def test_no_daemon_exits_4(ipc_dir: Path, tmp_path: Path,
                           capsys: pytest.CaptureFixture[str]) -> None:
    endpoint = f"ipc://{ipc_dir / 'nobody.sock'}"
    h5 = tmp_path / "none.h5"
    code, out, err = run(["--endpoint", endpoint, "--timeout", "0.2", "record",
                          "--seconds", "1", "--out", str(h5)], capsys)
    assert (code, out) == (4, "")
    assert err == (f"gripperctl: error: no answer from gripperd at {endpoint} within 0.2 s: "
                   "is it running?\n")
    assert not h5.exists()


def test_no_telemetry_exits_4(rig: Callable[..., Any], ipc_dir: Path, tmp_path: Path,
                              capsys: pytest.CaptureFixture[str]) -> None:
    fake, _ = rig([])
    silent = f"ipc://{ipc_dir / 'silent.sock'}"
    h5 = tmp_path / "none.h5"
    code, _, err = run(["--endpoint", fake.endpoint, "--telemetry", silent, "record",
                        "--seconds", "1", "--out", str(h5), "--telemetry-timeout", "0.3"],
                       capsys)
    assert code == 4
    assert err.startswith(f"gripperctl: error: no telemetry from gripperd at {silent} within "
                          "0.3 s") and err.count("\n") == 1
    assert not h5.exists()


def test_usage_errors(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    for argv in (["record", "--out", str(tmp_path / "x.h5")],
                 ["record", "--seconds", "0", "--out", str(tmp_path / "x.h5")],
                 ["record", "--seconds", "1", "--out", str(tmp_path / "no" / "x.h5")],
                 ["plot", str(tmp_path / "x.h5")]):
        code, _, err = run(argv, capsys)
        assert code == 2, argv
        assert err.startswith("gripperctl: error: ") and err.count("\n") == 1
    code, _, err = run(["plot", str(tmp_path / "missing.h5"), "--out", str(tmp_path / "x.png")],
                       capsys)
    assert code == 1 and "no such file" in err


# ----------------------------------------------------------------------------- plot


@pytest.fixture(scope="module")
def recorded(sim: tuple[Config, np.ndarray, dict[str, Any]], describe: dict[str, Any],
             tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A complete recording written by the writer directly (no sockets)."""
    _, samples, _ = sim
    h5 = tmp_path_factory.mktemp("rec") / "grip.h5"
    header = recording.header_from_describe(describe, SECONDS)
    with recording.RecordingWriter(h5, header.dtype, header.attrs, 2000) as w:
        cap = recording.Capture(w, header.attrs["samples_expected"])
        for block in blocks_of(samples):
            if cap.add(block):
                break
        w.close(complete=True)
    return h5


def test_plot_window_is_relative_to_the_start(recorded: Path, tmp_path: Path,
                                              capsys: pytest.CaptureFixture[str]) -> None:
    code, out, _ = run(["plot", "--help"], capsys)
    assert code == 0 and "seconds from the recording's first sample" in " ".join(out.split())
    png = tmp_path / "w.png"
    code, out, err = run(["plot", str(recorded), "--out", str(png), "--window", "0.001", "0.01",
                          "--json"], capsys)
    assert code == 0
    obj = json.loads(out)
    assert 0.001 <= obj["start_s"] < 0.00106 and 0.00994 < obj["end_s"] <= 0.01
    assert obj["samples"] == 181
    assert obj["closed_loop"] is None and "no GRIP phase" in obj["note"]
    assert png.stat().st_size > 10_000
    for window in (["5", "6"], ["0.3", "0.2"]):
        code, _, err = run(["plot", str(recorded), "--out", str(png), "--window", *window],
                           capsys)
        assert code == 2 and err.count("\n") == 1


def test_plot_falls_back_to_60_V_without_configuration(recorded: Path, tmp_path: Path,
                                                        capsys: pytest.CaptureFixture[str]
                                                        ) -> None:
    broken = tmp_path / "broken.h5"
    shutil.copy(recorded, broken)
    with h5py.File(broken, "r+") as f:
        f.attrs["config_toml"] = "[design\noperating_voltage_V = "
        f.attrs["config_json"] = "null"
    code, out, err = run(["plot", str(broken), "--out", str(tmp_path / "b.png"), "--json"],
                         capsys)
    assert code == 0
    assert "assuming 60 V" in err
    obj = json.loads(out)
    assert obj["operating_voltage_V"] == 60.0
    assert obj["closed_loop"] is None and "no configuration" in obj["note"]


# ----------------------------------------------------------------------------- pieces


def test_operating_voltage_from_concatenated_toml(sim: tuple[Config, np.ndarray, Any]) -> None:
    cfg = sim[0]
    assert cfg.source_text.count("\n# ---- ") == 1
    merged = recording.merged_toml(cfg.source_text)
    assert merged["loop"]["clock"] == cfg.loop.clock == "host"  # sim.toml over paper.toml
    assert recording.operating_voltage_V({"config_toml": cfg.source_text}) == \
        cfg.design.operating_voltage_V
    assert recording.operating_voltage_V({"config_toml": "x = [", "config_json": ""}) is None


def _block(seq: list[int], n_states: int = 4) -> np.ndarray:
    b = np.zeros(len(seq), dtype=telemetry.block_dtype(n_states))
    b["seq"] = seq
    return b


def test_capture_trims_the_span_and_records_every_gap(tmp_path: Path) -> None:
    with recording.RecordingWriter(tmp_path / "c.h5", telemetry.block_dtype(4), {}, 4) as w:
        cap = recording.Capture(w, 10)  # ticks 100..109
        assert not cap.add(_block([100, 101, 103]))  # 102 lost inside the block
        assert not cap.add(_block([106]))  # 104, 105 lost between blocks
        assert cap.add(_block([107, 111, 112]))  # 108, 109 lost at the end; 111+ outside
        assert (cap.received, cap.lost, cap.covered) == (5, 5, 10)
        assert cap.tracker.lost == 3  # the two gaps seen in received sequence numbers
        assert cap.add(_block([120])) is True and cap.received == 5  # after the span: ignored
        w.close(complete=cap.done)
    data, attrs = recording.read(tmp_path / "c.h5")
    assert data["seq"].tolist() == [100, 101, 103, 106, 107]
    assert recording.read_gaps(tmp_path / "c.h5").tolist() == [[102, 1], [104, 2], [108, 2]]
    assert (attrs["lost_samples"], attrs["gap_count"], attrs["first_seq"]) == (5, 3, 100)
    # a whole block past the end after a gap: the tail of the span is lost
    with recording.RecordingWriter(tmp_path / "d.h5", telemetry.block_dtype(4), {}, 4) as w:
        cap = recording.Capture(w, 10)
        cap.add(_block([0, 1, 2]))
        assert cap.add(_block([15, 16]))
        assert (cap.received, cap.lost) == (3, 7)


def test_capture_rejects_restarts_and_foreign_columns(tmp_path: Path) -> None:
    with recording.RecordingWriter(tmp_path / "r.h5", telemetry.block_dtype(4), {}, 4) as w:
        cap = recording.Capture(w, 100)
        cap.add(_block([50, 51]))
        with pytest.raises(recording.SequenceError, match="went back from 51 to 0"):
            cap.add(_block([0, 1]))
        with pytest.raises(recording.SequenceError, match="went back from 53 to 53"):
            cap.add(_block([52, 53, 53]))
        with pytest.raises(recording.RecordingError, match="columns"):
            cap.add(_block([60], n_states=6))


def test_describe_header_validation(describe: dict[str, Any]) -> None:
    header = recording.header_from_describe(describe, 0.5, "ipc:///x")
    assert header.missing == ()
    assert header.attrs["samples_expected"] == 10_000
    assert header.attrs["telemetry_endpoint"] == "ipc:///x"
    bare = recording.header_from_describe({"rate_Hz": 1000.0, "n_states": 2}, 1.0)
    assert "config_json" in bare.missing and "design" in bare.missing
    assert bare.attrs["config_json"] == "null" and bare.dtype == telemetry.block_dtype(2)
    for bad in ({"rate_Hz": 0, "n_states": 4}, {"rate_Hz": 1e3, "n_states": True},
                {**describe, "columns": ["seq", "t_s"]}):
        with pytest.raises(recording.RecordingError):
            recording.header_from_describe(bad, 1.0)


def test_progress_is_one_line_in_place_on_a_terminal(
        sim: tuple[Config, np.ndarray, dict[str, Any]], rig: Callable[..., Any],
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
        capsys: pytest.CaptureFixture[str]) -> None:
    _, samples, _ = sim
    fake, pub = rig([])
    monkeypatch.setattr(InterruptedSubscriber, "frames",
                        [encode_telemetry(b) for b in blocks_of(samples)[:5]])
    monkeypatch.setattr(ctl, "TelemetrySubscriber", InterruptedSubscriber)
    monkeypatch.setattr(sys.stdout, "isatty", lambda: True)
    code, out, _ = run(record(fake, pub, tmp_path / "tty.h5"), capsys)
    assert code == 130
    assert out.startswith("\rrecording 0.0 / 0.67 s   samples 200   lost 0\x1b[K")
    assert out.endswith("\rrecording 0.1 / 0.67 s   samples 1000   lost 0\x1b[K\n")
    assert out.count("\n") == 1


def test_telemetry_stopping_mid_recording_exits_4_and_keeps_the_file(
        sim: tuple[Config, np.ndarray, dict[str, Any]], rig: Callable[..., Any],
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    _, samples, _ = sim
    fake, pub = rig(blocks_of(samples)[:5])
    h5 = tmp_path / "stall.h5"
    code, _, err = run(record(fake, pub, h5, "--telemetry-timeout", "0.3"), capsys)
    assert code == 4
    assert err.startswith("gripperctl: error: telemetry from gripperd at ") and \
        err.endswith(f"stopped for 0.3 s; kept 1000 samples (0.050 s) in {h5}, "
                     "marked incomplete\n")
    data, attrs = recording.read(h5)
    assert data.size == 1000 and attrs["complete"] is False


# ----------------------------------------------------------------------------- a full disk


def _full_after(calls: int, free_then: int = 100 * 1024) -> Callable[[Path], int]:
    """free_bytes that reports plenty for the first ``calls`` checks, then ``free_then``."""
    seen = [0]

    def free(path: Path) -> int:
        seen[0] += 1
        return 10 << 30 if seen[0] <= calls else free_then

    return free


def _check_full_disk_outcome(code: int, err: str, out: Path, rows: int) -> None:
    assert code == ctl.EXIT_FAILURE, err
    assert err.count("\n") == 1 and str(out) in err and "disk full" in err, err
    assert "free" in err and "Traceback" not in err
    data, attrs = recording.read(out)  # readable, with every chunk written before the disk filled
    assert data.size == rows and attrs["samples_written"] == rows
    assert not attrs["complete"]


def test_a_full_disk_stops_the_recording_in_one_line_and_keeps_a_readable_file(
        sim: tuple[Config, np.ndarray, dict[str, Any]], rig: Callable[..., Any], tmp_path: Path,
        capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch) -> None:
    """Row 8: on a full file system `gripperctl record` died in a cryptic HDF5 RuntimeError and
    then a segfault.  The writer now checks the free space before each chunk."""
    _, samples, _ = sim
    fake, pub = rig(blocks_of(samples[:N]))
    monkeypatch.setattr(recording, "free_bytes", _full_after(3))  # open + 2 chunks
    out = tmp_path / "full.h5"
    code, _, err = run(record(fake, pub, out), capsys)
    _check_full_disk_outcome(code, err, out, 2 * recording.chunk_rows(20000.0))
    assert "100.0 KiB free" in err


def test_a_write_failing_with_enospc_is_reported_the_same_way(
        sim: tuple[Config, np.ndarray, dict[str, Any]], rig: Callable[..., Any], tmp_path: Path,
        capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch) -> None:
    """Row 8, the fake of the brief: the writer itself raises ENOSPC (the space check passed)."""
    import errno

    _, samples, _ = sim
    fake, pub = rig(blocks_of(samples[:N]))
    rows = 3 * recording.chunk_rows(20000.0)
    real = h5py.Dataset.__setitem__

    def failing(self: h5py.Dataset, key: Any, value: Any) -> None:
        if isinstance(key, slice) and (key.start or 0) >= rows:  # the 4th chunk's rows
            raise OSError(errno.ENOSPC, "No space left on device")
        real(self, key, value)

    monkeypatch.setattr(h5py.Dataset, "__setitem__", failing)
    out = tmp_path / "enospc.h5"
    code, _, err = run(record(fake, pub, out), capsys)
    _check_full_disk_outcome(code, err, out, rows)
    assert "ENOSPC" in err


def test_no_room_at_all_writes_nothing(tmp_path: Path, describe: dict[str, Any],
                                       monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(recording, "free_bytes", lambda path: 1000)
    header = recording.header_from_describe(describe, 1.0)
    with pytest.raises(recording.DiskFull, match="1000 bytes free"):
        recording.RecordingWriter(tmp_path / "none.h5", header.dtype, header.attrs, 2000)
    assert not (tmp_path / "none.h5").exists()
