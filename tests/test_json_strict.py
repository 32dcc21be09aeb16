"""Every ``--json`` output of both command lines is strict JSON: no NaN or Infinity (a figure
that is not a finite number is null), one object (monitor: one object per line).

gripperctl runs against one daemon on the simulated rig (unpaced, ``--clock sim``); gripperd's
own commands run as subprocesses.
"""

from __future__ import annotations

import json
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import matplotlib
import pytest

from gripperd import ctl
from tests.conftest import SIM
from tests.test_api import RunningDaemon

NO_JSON = {
    "completion": "prints a shell script",
    "send": "prints the daemon's reply as JSON always",
    "export": "writes files; its lines name them",
}
"""gripperctl subcommands without --json, and why."""


def strict(text: str) -> Any:
    def refuse(name: str) -> Any:
        raise ValueError(f"not strict JSON: {name}")

    return json.loads(text, parse_constant=refuse)


@pytest.fixture(scope="module")
def daemon(tmp_path_factory: pytest.TempPathFactory) -> Iterator[RunningDaemon]:
    d = RunningDaemon(tmp_path_factory.mktemp("json"))
    d.ready().close()
    yield d
    d.stop()


def test_every_gripperctl_command_has_json() -> None:
    parser = ctl.build_parser()
    sub = next(a for a in parser._actions if a.__class__.__name__ == "_SubParsersAction")
    missing = [name for name, p in sub.choices.items()
               if name not in NO_JSON and "--json" not in p._option_string_actions]
    assert missing == []


def test_gripperctl_json_is_strict(daemon: RunningDaemon, tmp_path: Path,
                                   capsys: pytest.CaptureFixture[str]) -> None:
    matplotlib.use("Agg")
    ep = ["--endpoint", daemon.command, "--telemetry", daemon.telemetry]

    def run(*argv: str, codes: tuple[int, ...] = (0,)) -> Any:
        code = ctl.main([*ep, *argv, "--json"])
        out, err = capsys.readouterr()
        assert code in codes, (argv, err)
        lines = out.splitlines()
        assert lines, (argv, err)
        objs = [strict(line) for line in lines]
        assert all(isinstance(o, dict) for o in objs), argv
        if argv[0] != "monitor":
            assert len(objs) == 1, (argv, out)
        return objs[0]

    # in IDLE before any tare: force_est_N and tare_noise_N are NaN inside the daemon
    s = run("status")
    assert s["state"] == "IDLE" and s["force_est_N"] is None
    for cmd in ("stats", "describe", "limits", "version"):
        run(cmd)
    assert run("wait", "ready")["state"] == "IDLE"
    run("monitor", "--count", "2")
    h5 = tmp_path / "grip.h5"
    rec = subprocess.Popen([sys.executable, "-m", "gripperd.ctl", *ep, "record", "--seconds",
                            "0.3", "--trigger", "GRIP", "--out", str(h5), "--json"],
                           stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    run("wait", "recording", str(h5))
    assert run("grip", "10", "uN")["state"] in ("TARE", "APPROACH")
    assert run("wait", "GRIP")["state"] == "GRIP"
    out, err = rec.communicate(timeout=120)
    assert rec.returncode == 0, err
    assert strict(out)["samples"] == 6000
    # a window with the step: figures; a window inside the hold: no change, nulls, a warning
    plot = run("plot", str(h5), "--out", str(tmp_path / "g.png"))
    assert len(plot["steps"]) == 1 and plot["closed_loop"]["t95_ms"] is not None
    hold = run("plot", str(h5), "--out", str(tmp_path / "h.png"), "--window", "0.25", "0.3")
    assert hold["steps"] == [] and hold["closed_loop"] is None
    run("setpoint", "8uN")
    run("record", "--seconds", "0.05", "--out", str(tmp_path / "hold.h5"))
    run("scope", "--seconds", "0.2", "--save", str(tmp_path / "s.png"))
    # releases at the end; on the truth plant the fit fails its checks: refused (1), the
    # figures still one strict JSON object. An experiment that could not run (a telemetry sample
    # this loaded client did not receive, say) is one line on stderr and no JSON, as every
    # failure: tried once more, and the second try must give the figures.
    code = ctl.main([*ep, "identify", "--repeats", "2", "--json"])
    out, err = capsys.readouterr()
    if code == 1 and not out:
        assert err.count("\n") == 1 and err.startswith("gripperctl: "), err
        run("identify", "--repeats", "2", codes=(0, 1))
    else:
        assert code in (0, 1), err
        assert isinstance(strict(out), dict) and len(out.splitlines()) == 1, out
    run("wait", "IDLE")
    for argv in (("tare",), ("wait", "IDLE"), ("move", "1V"), ("estop",), ("reset",),
                 ("release",)):
        run(*argv)


@pytest.mark.parametrize("argv", [
    ["design", "--json"],
    ["simulate", "step", "--json"],
    ["latency-test", "--seconds", "0.2", "--json"],
])
def test_gripperd_json_is_strict(argv: list[str], tmp_path: Path) -> None:
    r = subprocess.run([sys.executable, "-m", "gripperd.cli", *argv, "--config", str(SIM)],
                       capture_output=True, text=True, timeout=300, cwd=tmp_path)
    assert r.returncode in (0, 1), r.stderr  # latency-test: 1 when the host misses its bound
    obj = strict(r.stdout)
    assert isinstance(obj, dict) and obj
