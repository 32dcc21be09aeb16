"""The Python API (gripperd.api) against the daemon on the simulated rig, and docs/python-api.md's
notebook example run as written.

One daemon for the module, unpaced on the simulated clock (``--clock sim``, as tests/test_daemon.py
does): nothing here depends on wall-clock timing beyond generous time-outs.
"""

from __future__ import annotations

import re
import signal
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

from gripperd import bounds
from gripperd.api import Gripper, Samples, StateError, StateTimeout, Status
from gripperd.client import DaemonError, DaemonTimeout
from tests.conftest import ROOT, SIM

DOC = ROOT / "docs" / "python-api.md"


class RunningDaemon:
    """``gripperd run`` in a subprocess on its own ipc sockets in ``tmp``."""

    def __init__(self, tmp: Path, clock: str = "sim", extra: str = ""):
        self.tmp = tmp
        self.command = f"ipc://{tmp}/cmd.sock"
        self.telemetry = f"ipc://{tmp}/tlm.sock"
        cfg = tmp / "test.toml"
        cfg.write_text(f'extends = "{SIM}"\n[rt]\nenabled = false\n[api]\n'
                       f'command_endpoint = "{self.command}"\n'
                       f'telemetry_endpoint = "{self.telemetry}"\n{extra}')
        self.log = open(tmp / "daemon.log", "w")  # noqa: SIM115 (closed in stop)
        self.proc = subprocess.Popen([sys.executable, "-m", "gripperd.cli", "run", "--config",
                                      str(cfg), "--clock", clock], stdout=self.log,
                                     stderr=self.log)
        self.env = {"GRIPPERD_ENDPOINT": self.command, "GRIPPERD_TELEMETRY": self.telemetry}

    def ready(self) -> Gripper:
        g = Gripper(self.command, self.telemetry, timeout_s=5.0)
        try:
            g.wait_ready(60.0)
        except DaemonTimeout:
            g.close()
            raise AssertionError((self.tmp / "daemon.log").read_text()) from None
        return g

    def stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(timeout=20)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        self.log.close()


@pytest.fixture(scope="module")
def daemon(tmp_path_factory: pytest.TempPathFactory) -> Iterator[RunningDaemon]:
    d = RunningDaemon(tmp_path_factory.mktemp("api"))
    d.ready().close()
    yield d
    d.stop()


@pytest.fixture
def g(daemon: RunningDaemon) -> Iterator[Gripper]:
    with daemon.ready() as gripper:
        if gripper.status().latched:
            gripper.reset()
        if gripper.status().state != "IDLE":
            gripper.release(wait=True, timeout_s=20)
        yield gripper


def _example() -> str:
    blocks = re.findall(r"```python\n(.*?)```", DOC.read_text(), flags=re.S)
    assert blocks, "docs/python-api.md has no python example"
    return blocks[0]


def test_the_documented_notebook_example_runs(daemon: RunningDaemon, g: Gripper,
                                              monkeypatch: pytest.MonkeyPatch,
                                              capsys: pytest.CaptureFixture[str]) -> None:
    for key, value in daemon.env.items():  # the example connects to the default endpoints
        monkeypatch.setenv(key, value)
    ns: dict[str, object] = {}
    exec(compile(_example(), str(DOC), "exec"), ns)  # noqa: S102 (our own documentation)
    out = capsys.readouterr().out
    status, samples, ds = ns["status"], ns["samples"], ns["ds"]
    assert isinstance(status, Status) and status.state == "GRIP"
    assert out.splitlines()[0].startswith("GRIP ")
    assert isinstance(samples, Samples) and samples.size + samples.lost == 20000
    assert samples.lost == 0
    assert np.all(np.diff(samples["seq"]) == 1)
    # "from now" has the granularity of a telemetry block: the first block may have begun up to
    # one block (200 rows) before the call, i.e. just before GRIP was entered
    assert np.all(samples["state"][200:] == 3) and samples["state"][-1] == 3
    # the xarray view: units on every physical variable, time in seconds
    assert ds["force_est_N"].attrs["units"] == "N" and ds["voltage_cmd_V"].attrs["units"] == "V"
    assert ds["t_s"].attrs["units"] == "s" and ds.sizes["time"] == samples.size
    assert ds["state"].attrs["flag_meanings"].split()[3] == "GRIP"
    # the hold at 10 uN: the estimate's mean error within the acceptance bound
    err = float((ds["force_est_N"] - ds["reference_N"]).mean())
    assert bounds.BY_FIGURE["force_error_mean_N"].met(err), err
    assert ns["grip"].sizes["time"] == samples.size
    assert g.status().state == "IDLE"  # the example released


def test_status_is_typed_and_nan_where_null(g: Gripper) -> None:
    s = g.status()
    assert s.state == "IDLE" and s.voltage_V == 0.0 and not s.amplifier_enabled
    assert np.isnan(s.force_est_N)  # null outside GRIP
    assert s.loop.clock == "sim" and s.loop.rate_Hz == 20000.0 and s.loop.ticks > 0
    assert s.raw["state"] == "IDLE" and not s.latched
    with pytest.raises(AttributeError):
        s.state = "GRIP"  # type: ignore[misc]  (frozen)


def test_recorder_catches_the_grip_and_its_figures(g: Gripper, tmp_path: Path) -> None:
    rec = g.recorder(0.4, out=tmp_path / "grip.h5").start()
    assert g.grip("10uN") in ("TARE", "APPROACH")  # tared before: APPROACH
    samples = rec.wait()
    assert samples.lost == 0 and samples.size == 8000
    assert samples.states[0] == "IDLE" and {"APPROACH", "GRIP"} <= set(samples.states)
    table = samples.step_figures()
    assert table.force_source == "interferometer" and len(table.rows) == 1
    row = table.rows[0]
    assert row["reference_N"] == 10e-6
    for figure in ("t95_ms", "overshoot_pct", "v_dev_peak_V", "force_error_mean_N"):
        assert bounds.BY_FIGURE[figure].met(row[figure]), (figure, row[figure])
    # the file holds the same samples
    again = Samples.from_file(tmp_path / "grip.h5")
    assert again.attrs["complete"] is True
    assert np.array_equal(again["seq"], samples["seq"])
    df = samples.to_pandas()
    assert list(df.index[:2]) == list(samples["t_s"][:2])
    assert df.attrs["units"]["force_est_N"] == "N"
    assert str(df["state"].iloc[-1]) == "GRIP"
    g.release(wait=True)


def test_stream_yields_contiguous_blocks(g: Gripper) -> None:
    blocks = list(g.stream(seconds=0.1))
    assert 5 <= len(blocks) <= 11
    seq = np.concatenate([b["seq"] for b in blocks])
    assert np.all(np.diff(seq) >= 1) and all(b.rate_Hz == 20000.0 for b in blocks)
    assert sum(b.lost for b in blocks) == int(seq[-1] - seq[0] + 1 - seq.size)


def test_waits_and_refusals(g: Gripper) -> None:
    with pytest.raises(StateTimeout) as e:
        g.wait_for_state("GRIP", timeout_s=0.1)
    assert e.value.status is not None and e.value.status.state == "IDLE"
    with pytest.raises(ValueError, match="unknown state"):
        g.wait_for_state("GRIPPING")
    with pytest.raises(DaemonError) as refused:
        g.setpoint(5e-6)
    assert refused.value.code == "bad_state"
    g.estop()
    with pytest.raises(StateError, match="ESTOP"):
        g.wait_for_state("GRIP", timeout_s=5)
    assert g.reset() == "IDLE"
    assert g.grip(10e-6, wait=True) == "GRIP"
    g.setpoint("5 uN")
    assert g.status().target_N == 5e-6
    assert g.release(wait=True) == "IDLE"


def test_wait_ready_times_out_without_a_daemon(tmp_path: Path) -> None:
    with Gripper(f"ipc://{tmp_path}/none.sock", f"ipc://{tmp_path}/none-t.sock",
                 timeout_s=0.2) as nobody, pytest.raises(DaemonTimeout, match="did not answer"):
        nobody.wait_ready(0.5)


def test_import_gripperd_stays_cheap() -> None:
    code = ("import sys, gripperd; assert 'zmq' not in sys.modules and 'numpy' not in "
            "sys.modules; from gripperd import Gripper; assert 'zmq' in sys.modules")
    subprocess.run([sys.executable, "-c", code], check=True, timeout=60)

