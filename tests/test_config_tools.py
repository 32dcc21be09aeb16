"""Configuration tools: gripperd config check|show, $GRIPPERD_CONFIG, the configuration as
package data, shell completion from the parsers, and config/emulated.toml with the emulator's
defaults."""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
import tomllib
from pathlib import Path

import pytest

from gripperd import cli, ctl
from gripperd.client import Client
from gripperd.config import Config, load_config
from tests.conftest import ROOT, SIM
from tests.test_daemon import _wait_state

EMULATED = ROOT / "config" / "emulated.toml"


def _gripperd(*args: str, env: dict[str, str] | None = None) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "gripperd.cli", *args], capture_output=True,
                          text=True, timeout=120, env=env)


def test_config_check(tmp_path: Path) -> None:
    r = _gripperd("config", "check", str(EMULATED))
    assert r.returncode == 0 and r.stdout.strip().endswith("valid")
    bad = tmp_path / "bad.toml"
    bad.write_text(f'extends = "{SIM}"\n[loop]\nrate_Hz = -1\n[limits]\n'
                   'voltage_max_V = "high"\nunknown_N = 1\n')
    r = _gripperd("config", "check", str(bad))
    lines = r.stderr.splitlines()
    assert r.returncode == 2 and r.stdout == "" and len(lines) >= 3
    assert all(line.startswith(f"gripperd: error: {bad}: field '") for line in lines)
    assert any("'loop.rate_Hz'" in line for line in lines)
    assert any("'limits.voltage_max_V'" in line for line in lines)
    assert any("'limits.unknown_N'" in line for line in lines)
    r = _gripperd("config", "check", str(tmp_path / "absent.toml"))
    assert r.returncode == 2 and r.stderr.count("\n") == 1


def test_config_show_is_the_merged_configuration(tmp_path: Path) -> None:
    r = _gripperd("config", "show", "--config", str(EMULATED))
    assert r.returncode == 0, r.stderr
    shown = tmp_path / "shown.toml"
    shown.write_text(r.stdout)
    # loadable again, and the very configuration (every default filled in)
    assert load_config(shown).model_dump() == load_config(EMULATED).model_dump()
    assert tomllib.loads(r.stdout)["hardware"]["daq"]["port"] == "/tmp/gripperd-daq"
    r = _gripperd("config", "show", "--config", str(EMULATED), "--json")
    assert Config.model_validate(json.loads(r.stdout)).loop.clock == "device"


def test_gripperd_config_names_the_default(tmp_path: Path) -> None:
    env = {**os.environ, "GRIPPERD_CONFIG": str(EMULATED)}
    r = _gripperd("config", "show", "--json", env=env)
    assert json.loads(r.stdout)["loop"]["clock"] == "device"
    env = {k: v for k, v in os.environ.items() if k != "GRIPPERD_CONFIG"}
    assert json.loads(_gripperd("config", "show", "--json", env=env).stdout)["loop"]["clock"] \
        == load_config(SIM).loop.clock
    r = _gripperd("design", "--json", env={**env, "GRIPPERD_CONFIG": str(tmp_path / "no.toml")})
    assert r.returncode == 2 and "no.toml" in r.stderr


def test_the_configuration_is_installed_with_the_package(tmp_path: Path) -> None:
    """setuptools' build of the packages (what a wheel holds) carries config/*.toml as
    gripperd/configs, and an installed copy (no config/ beside it) finds them there."""
    site = tmp_path / "site"
    r = subprocess.run([sys.executable, "-c", "from setuptools import setup; setup()", "-q",
                        "build_py", "--build-lib", str(site)], cwd=ROOT, capture_output=True,
                       text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    for f in sorted((ROOT / "config").glob("*.toml")):
        assert (site / "gripperd" / "configs" / f.name).read_text() == f.read_text()
    code = ("from gripperd.config import CONFIG_DIR, load_config; "
            "print(CONFIG_DIR.relative_to(CONFIG_DIR.parent.parent)); "
            "print(load_config().loop.rate_Hz)")
    env = {**{k: v for k, v in os.environ.items() if k != "GRIPPERD_CONFIG"},
           "PYTHONPATH": str(site)}
    r = subprocess.run([sys.executable, "-I", "-c", f"import sys; sys.path.insert(0, "
                        f"{str(site)!r}); {code}"], capture_output=True, text=True, cwd=site,
                       env=env, timeout=60)
    assert r.returncode == 0, r.stderr
    assert r.stdout.split() == ["gripperd/configs", "20000.0"]


@pytest.mark.parametrize(("prog", "parser", "words", "expected"), [
    ("gripperctl", ctl.build_parser, ["gri"], {"grip"}),
    ("gripperctl", ctl.build_parser, ["export", "--n"], {"--netcdf"}),
    ("gripperctl", ctl.build_parser, ["record", "--"], {"--seconds", "--out", "--allow-gaps"}),
    ("gripperd", cli.build_parser, ["config", ""], {"check", "show"}),
    ("gripperd", cli.build_parser, ["simulate", "st"], {"step", "static"}),
    ("gripperd", cli.build_parser, ["run", "--clock", ""], {"host", "sim"}),
    ("gripperd", cli.build_parser, ["run", "--log-level", "warning", "--cl"], {"--clock"}),
])
def test_bash_completion_from_the_parsers(prog, parser, words, expected) -> None:
    bash = shutil.which("bash")
    if bash is None:
        pytest.skip("no bash")
    script = subprocess.run([sys.executable, "-m", {"gripperd": "gripperd.cli",
                                                    "gripperctl": "gripperd.ctl"}[prog],
                             "completion", "bash"], capture_output=True, text=True,
                            timeout=60).stdout
    assert script.startswith(f"# bash completion for {prog}")
    line = " ".join([prog, *words])
    probe = (f"{script}\nCOMP_WORDS=({line}{' ' + chr(39) * 2 if words[-1] == '' else ''}); "
             f"COMP_CWORD={len(words)}; _{prog}_complete; printf '%s\\n' \"${{COMPREPLY[@]}}\"")
    r = subprocess.run([bash, "-c", probe], capture_output=True, text=True, timeout=30)
    assert r.returncode == 0, r.stderr
    assert set(r.stdout.split()) >= expected
    assert parser().prog == prog


def test_emulated_toml_with_the_emulators_defaults_grips_10uN() -> None:
    """The README's two lines: the emulator with its defaults, the daemon on emulated.toml."""
    link = Path(tomllib.loads(EMULATED.read_text())["hardware"]["daq"]["port"])
    if link.is_symlink() and link.exists():
        pytest.skip(f"{link} is in use (an emulator is running)")
    runtime = Path(tempfile.mkdtemp(prefix="gemu", dir="/tmp"))
    env = {k: v for k, v in os.environ.items() if k not in ("RUNTIME_DIRECTORY",
                                                            "GRIPPERD_CONFIG")}
    env["XDG_RUNTIME_DIR"] = str(runtime)  # the daemon's default ipc sockets go there
    emu = subprocess.Popen([sys.executable, "-m", "gripperd.cli", "emulate", "--lockstep",
                            "--link", str(link)], stdout=subprocess.PIPE,
                           stderr=subprocess.PIPE, text=True, env=env)
    daemon = None
    try:
        for _ in range(200):
            if link.exists() or emu.poll() is not None:
                break
            time.sleep(0.05)
        assert link.exists(), emu.stderr.read() if emu.poll() is not None else "no link"
        daemon = subprocess.Popen([sys.executable, "-m", "gripperd.cli", "run", "--config",
                                   str(EMULATED)], stdout=subprocess.DEVNULL,
                                  stderr=subprocess.PIPE, text=True, env=env)
        sock = runtime / "gripperd" / "command.sock"
        for _ in range(400):
            if sock.exists() or daemon.poll() is not None:
                break
            time.sleep(0.05)
        assert sock.exists(), daemon.stderr.read() if daemon.poll() is not None else "no socket"
        with Client(f"ipc://{sock}", timeout_s=5.0) as client:
            assert client.request("status")["loop"]["clock"] == "device"
            client.request("grip", force_N=10e-6)
            _wait_state(client, "GRIP")
            time.sleep(0.5)
            assert client.request("status")["force_est_N"] == pytest.approx(10e-6, abs=0.3e-6)
            assert client.request("stats")["daq"]["lost_samples"] == 0
    finally:
        if daemon is not None:
            daemon.send_signal(signal.SIGTERM)
            _, err = daemon.communicate(timeout=20)
            assert daemon.returncode == 0, err
        emu.send_signal(signal.SIGTERM)
        emu.wait(timeout=10)
        shutil.rmtree(runtime, ignore_errors=True)
