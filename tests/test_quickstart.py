"""The README's quick start ("Try it without the rig"), every command in the order written, run
by bash as a user would type it: it grips, records the step, and plot's figures of the step meet
the acceptance bounds (gripperd/bounds.py).

The commands run in a scratch directory holding a link to the repository's .venv, with their own
runtime directory (so their ipc sockets are their own) and the real-time daemon of the default
configuration (host clock).
"""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import pytest

from gripperd import bounds
from tests.conftest import ROOT

README = ROOT / "README.md"


def quickstart_commands() -> list[str]:
    """The indented code block after 'Try it without the rig.', one command per line."""
    text = README.read_text()
    start = text.index("**Try it without the rig.**")
    block = re.search(r"\n\n((?: {4}.*\n)+)", text[start:])
    assert block, "no code block in the quick start"
    return [line[4:] for line in block.group(1).splitlines() if line.strip()]


def test_the_commands_are_the_documented_ones() -> None:
    cmds = [c.split("#")[0].strip() for c in quickstart_commands()]
    assert cmds[1].startswith(".venv/bin/gripperd run >") and cmds[1].endswith("& daemon=$!")
    assert cmds[-1] == "kill $daemon"
    rec = next(i for i, c in enumerate(cmds) if " record " in c)
    grip = next(i for i, c in enumerate(cmds) if " grip " in c)
    plot = next(i for i, c in enumerate(cmds) if " plot " in c)
    assert rec < grip < plot  # the recorder starts before the grip


@pytest.fixture
def scratch() -> Path:
    d = Path(tempfile.mkdtemp(prefix="gqs", dir="/tmp"))  # short: ipc paths have a limit
    (d / ".venv").symlink_to(Path(sys.prefix))
    (d / "run").mkdir(mode=0o700)
    yield d
    shutil.rmtree(d, ignore_errors=True)


def test_the_readme_quick_start_runs_as_typed(scratch: Path) -> None:
    script = "set -e\n" + "\n".join(quickstart_commands()) + "\nwait\n"
    env = {k: v for k, v in os.environ.items()
           if not k.startswith(("GRIPPERD_", "RUNTIME_DIRECTORY"))}
    env["XDG_RUNTIME_DIR"] = str(scratch / "run")
    env["MPLBACKEND"] = "Agg"
    r = subprocess.run(["bash", "-c", script], cwd=scratch, env=env, capture_output=True,
                       text=True, timeout=300)
    log = (scratch / "out" / "gripperd.log")
    assert r.returncode == 0, (r.stdout, r.stderr, log.read_text()[-3000:] if log.exists()
                               else "no log")
    out = r.stdout
    assert "ready: gripperd" in out and "GRIP: reached" in out
    assert "recorded 1 s: 20000 samples at 20000 Hz, lost 0" in out
    assert "t95" in out and "nan" not in out
    # the daemon's log went to its file, not to the terminal
    assert '"event": "start"' in log.read_text() and '"event"' not in out + r.stderr
    assert (scratch / "out" / "grip.png").stat().st_size > 10_000
    # the figures plot printed, as JSON: one reference change (the grip), within the bounds
    p = subprocess.run([str(scratch / ".venv" / "bin" / "gripperctl"), "plot", "out/grip.h5",
                        "--out", "out/again.png", "--json"], cwd=scratch, env=env,
                       capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, p.stderr
    obj = json.loads(p.stdout)
    assert obj["force_source"] == "interferometer" and len(obj["steps"]) == 1
    step = obj["steps"][0]
    assert step["reference_N"] == 10e-6
    # the step's figures meet the acceptance table; the estimate's figures over the hold are
    # reported (the real-time run is not reproducible tick for tick: the grip lands on another
    # tick each time, so the largest estimate error over 0.8 s is a tail of the noise that
    # the lockstep tests judge with fixed seeds)
    for figure in ("t95_ms", "overshoot_pct", "v_dev_peak_V", "force_error_mean_N"):
        b = bounds.BY_FIGURE[figure]
        assert b.met(step[figure]), (figure, step[figure], b.text())
    assert step["estimate_error_max_N"] < 2 * bounds.BY_FIGURE["estimate_error_max_N"].limit
    assert step["noise_reduction_pct"] is not None
