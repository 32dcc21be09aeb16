"""`gripperctl scope` headless (the Agg backend) against the daemon on the simulated rig: the saved
frame has the traces, the axes carry units, state changes are marked."""

from __future__ import annotations

import json
from collections.abc import Iterator
from pathlib import Path

import matplotlib
import numpy as np
import pytest
from matplotlib.colors import to_rgb

from gripperd import ctl, scope
from tests.test_api import RunningDaemon


@pytest.fixture(scope="module")
def daemon(tmp_path_factory: pytest.TempPathFactory) -> Iterator[RunningDaemon]:
    d = RunningDaemon(tmp_path_factory.mktemp("scope"))
    d.ready().close()
    yield d
    d.stop()


def _pixels_near(img: np.ndarray, colour: str, tol: float = 0.08) -> int:
    rgb = np.asarray(to_rgb(colour))
    return int(np.count_nonzero(np.all(np.abs(img[..., :3] - rgb) < tol, axis=-1)))


def test_headless_scope_saves_a_frame_with_the_traces(daemon: RunningDaemon, tmp_path: Path,
                                                      capsys: pytest.CaptureFixture[str]
                                                      ) -> None:
    matplotlib.use("Agg")
    assert scope.headless()
    ep = ["--endpoint", daemon.command, "--telemetry", daemon.telemetry]
    with daemon.ready() as g:
        rec = g.recorder(0.02).start()  # the scope below starts while the grip is under way
        g.grip(10e-6)
        rec.wait()
        png = tmp_path / "frame.png"
        code = ctl.main([*ep, "scope", "--seconds", "2", "--window", "1", "--save", str(png),
                         "--json"])
        out, err = capsys.readouterr()
        assert code == 0, err
        result = json.loads(out)
        assert result["saved"] == [str(png)] and result["samples"] >= 0.9 * 40000
        assert result["loop_seconds"] >= 1.99
        img = matplotlib.image.imread(png)
        assert img.shape[0] > 400 and img.shape[1] > 800
        # every trace is drawn: estimate (blue), reference (black, dashed), measured (grey),
        # voltage (red); the simulated rig's interferometer (green)
        for colour in ("tab:blue", "tab:red", "tab:green"):
            assert _pixels_near(img, colour) > 300, colour
        assert _pixels_near(img, "0.6", tol=0.03) > 1000  # the measured force's noise band
        assert g.release(wait=True) == "IDLE"


def test_scope_axes_carry_units_and_state_changes(daemon: RunningDaemon, tmp_path: Path
                                                  ) -> None:
    matplotlib.use("Agg")
    with daemon.ready() as g:
        rec = g.recorder(0.05).start()
        g.grip(10e-6)
        rec.wait()
        sc, result = scope.run(daemon.telemetry, seconds=0.5, save=tmp_path / "f.png",
                               window_s=1.0)
        g.release(wait=True)
    assert sc.ax_f.get_ylabel() == "force [\u00b5N]" and sc.ax_v.get_ylabel() == "voltage [V]"
    assert sc.ax_v.get_xlabel() == "loop time [s]"
    labels = [t.get_text() for t in sc.ax_f.get_legend().get_texts()]
    assert labels == ["measured (sensor)", "interferometer", "estimated (Kalman)", "reference"]
    est = sc.lines["force_est_N"].get_ydata()
    assert len(est) <= 2000 and np.nanmax(est) == pytest.approx(10.0, abs=1.5)  # in uN
    assert sc.ring.n == result.samples and result.lost == sc.tracker.lost


def test_decimation_keeps_the_envelope() -> None:
    t = np.arange(40000) / 20000.0
    y = np.sin(2 * np.pi * 50 * t) + np.where(np.arange(40000) == 12345, 5.0, 0.0)
    td, yd = scope.decimate(t, y, 2000)
    assert td.size == yd.size == 2000
    assert yd.max() == y.max() and yd.min() == y.min()  # a one-sample spike survives


def test_scope_without_display_needs_seconds_and_save(daemon: RunningDaemon,
                                                      capsys: pytest.CaptureFixture[str]
                                                      ) -> None:
    matplotlib.use("Agg")
    code = ctl.main(["--endpoint", daemon.command, "--telemetry", daemon.telemetry, "scope"])
    _, err = capsys.readouterr()
    assert code == 2 and "--seconds S and --save FILE.png" in err and err.count("\n") == 1
