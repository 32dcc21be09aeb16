"""scripts/install-service.sh --dry-run: the plan it prints, and that it changes nothing."""

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SCRIPT = ROOT / "scripts" / "install-service.sh"
TOUCHED = ["/opt/gripperd", "/etc/gripperd", "/etc/systemd/system/gripperd.service",
           "/etc/udev/rules.d/60-gripperd.rules", "/usr/local/bin/gripperd",
           "/usr/local/bin/gripperctl"]

pytestmark = pytest.mark.skipif(shutil.which("bash") is None, reason="needs bash")


def snapshot() -> dict[str, tuple | None]:
    out = {}
    for p in TOUCHED:
        try:
            st = os.lstat(p)
            out[p] = (st.st_mode, st.st_uid, st.st_gid, st.st_mtime_ns)
        except FileNotFoundError:
            out[p] = None
    return out


def dry_run(script: Path = SCRIPT, *args: str) -> subprocess.CompletedProcess:
    before = snapshot()
    p = subprocess.run(["bash", str(script), "--dry-run", "--python", sys.executable, *args],
                       capture_output=True, text=True, timeout=30)
    assert snapshot() == before, "a dry run changed the system"
    return p


def commands(p: subprocess.CompletedProcess) -> list[str]:
    return [line[2:] for line in p.stdout.splitlines() if line.startswith("+ ")]


def planned_or_done(p, command_part: str, *done_parts: str) -> bool:
    out = p.stdout + p.stderr
    return any(command_part in c for c in commands(p)) or any(d in out for d in done_parts)


def fake_checkout(tmp_path: Path, with_rig: bool) -> Path:
    """A copy of what the script reads: a checkout with or without config/rig.toml."""
    src = tmp_path / "checkout"
    (src / "scripts").mkdir(parents=True)
    shutil.copy2(SCRIPT, src / "scripts")
    shutil.copytree(ROOT / "systemd", src / "systemd")
    (src / "config").mkdir()
    for name in ("paper.toml", "sim.toml"):
        shutil.copy2(ROOT / "config" / name, src / "config")
    if with_rig:
        (src / "config" / "rig.toml").write_text('extends = "paper.toml"\n')
    (src / "docs").mkdir()
    (src / "docs" / "bench-setup.md").write_text("# bench\n")
    for name in ("pyproject.toml", "README.md"):
        shutil.copy2(ROOT / name, src)
    return src


def test_dry_run_prints_the_whole_plan_and_changes_nothing():
    p = dry_run()
    assert p.returncode == 0, p.stderr
    out = p.stdout + p.stderr
    assert "dry run: nothing is changed" in p.stdout and "dry run complete" in p.stdout
    cmds = commands(p)
    assert cmds, p.stdout
    # the package goes into /opt/gripperd/venv, built from a copy of this checkout
    assert any(c.startswith("/opt/gripperd/venv/bin/python -m pip install") for c in cmds)
    assert any(c.startswith("cp -r") and str(ROOT / "gripperd") in c for c in cmds)
    assert planned_or_done(p, "-m venv /opt/gripperd/venv", "venv /opt/gripperd/venv exists")
    # the user: a system account without login, in dialout
    if not any("useradd" in c for c in cmds):
        assert "user gripperd exists" in out
    else:
        (useradd,) = [c for c in cmds if c.startswith("useradd")]
        for part in ("--system", "--groups dialout", "nologin", "--no-create-home"):
            assert part in useradd
        assert useradd.endswith(" gripperd")
    # unit, udev rule, reload
    assert planned_or_done(p, "/etc/systemd/system/gripperd.service",
                           "/etc/systemd/system/gripperd.service is up to date")
    assert planned_or_done(p, "/etc/udev/rules.d/60-gripperd.rules",
                           "/etc/udev/rules.d/60-gripperd.rules is up to date")
    assert "daemon-reload" in out
    # never started by the installer
    assert not any("systemctl enable" in c or "systemctl start" in c for c in cmds)


def test_interpreter_hidden_by_protect_home_is_flagged(tmp_path):
    fake = tmp_path / "python3"
    fake.write_text('#!/bin/sh\ncase "$2" in *base_prefix*) echo /home/op/.pyenv/3.11;; esac\n')
    fake.chmod(0o755)
    p = subprocess.run(["bash", str(SCRIPT), "--dry-run", "--python", str(fake)],
                       capture_output=True, text=True, timeout=30)
    assert "ProtectHome=yes" in p.stderr and "a real run stops here" in p.stderr


def test_with_a_rig_config_it_installs_rig_and_paper(tmp_path):
    src = fake_checkout(tmp_path, with_rig=True)
    p = dry_run(src / "scripts" / "install-service.sh")
    assert p.returncode == 0, p.stderr
    assert "SIMULATED" not in p.stdout + p.stderr
    for name in ("rig.toml", "paper.toml"):
        assert planned_or_done(p, f"{src}/config/{name} /etc/gripperd/{name}",
                               f"/etc/gripperd/{name} is up to date",
                               f"/etc/gripperd/{name} differs"), name
    # sim.toml goes along as the command line's default, but the service runs rig.toml
    assert any("sim.toml" in c for c in commands(p))


def test_without_a_rig_config_it_falls_back_to_sim_with_a_warning(tmp_path):
    src = fake_checkout(tmp_path, with_rig=False)
    p = dry_run(src / "scripts" / "install-service.sh")
    assert p.returncode == 0, p.stderr
    assert "WARNING: no config/rig.toml" in p.stderr and "SIMULATED" in p.stderr
    assert planned_or_done(p, f"{src}/config/sim.toml /etc/gripperd/sim.toml",
                           "/etc/gripperd/sim.toml is up to date", "/etc/gripperd/sim.toml differs")
    if not os.path.exists("/etc/gripperd/rig.toml"):
        assert any(c.endswith("/rig.toml /etc/gripperd/rig.toml") for c in commands(p))


def test_usage_and_bad_arguments():
    p = subprocess.run(["bash", str(SCRIPT), "--help"], capture_output=True, text=True)
    assert p.returncode == 0 and "--dry-run" in p.stdout and "/opt/gripperd/venv" in p.stdout
    p = subprocess.run(["bash", str(SCRIPT), "--bogus"], capture_output=True, text=True)
    assert p.returncode == 2 and "unknown argument '--bogus'" in p.stderr


@pytest.mark.skipif(shutil.which("make") is None, reason="needs make")
def test_make_target_passes_arguments():
    before = snapshot()
    args = f"ARGS=--dry-run --python {sys.executable}"
    p = subprocess.run(["make", "-s", "install-service", args],
                       cwd=ROOT, capture_output=True, text=True, timeout=30)
    assert snapshot() == before
    assert p.returncode == 0, p.stderr
    assert "dry run complete" in p.stdout


def test_the_staged_copy_builds_the_package(tmp_path):
    """The copy the installer builds from (its dry run's mkdir and cp into the stage, replayed
    here into tmp_path) holds all the build needs: the configurations installed as package
    data, and the DAQ driver's C core with the firmware codec it is built from."""
    p = dry_run()
    assert p.returncode == 0, p.stderr
    staged = [c for c in commands(p) if c.startswith(("mkdir ", "cp -r ")) and "/src" in c]
    stage = next(c.split()[-1] for c in staged if c.startswith("mkdir "))
    assert stage.endswith("/src") and len(staged) >= 2
    for c in staged:
        subprocess.run(c.replace(stage, str(tmp_path / "src")).split(), check=True)
    build = subprocess.run([sys.executable, "-c", "from setuptools import setup; setup()", "-q",
                            "build", "--build-base", str(tmp_path / "build")],
                           cwd=tmp_path / "src", capture_output=True, text=True, timeout=300)
    assert build.returncode == 0, build.stderr
    lib = next((tmp_path / "build").glob("lib*"))
    assert (lib / "gripperd" / "configs" / "rig.toml").is_file()
    if shutil.which("cc") or shutil.which("gcc"):
        assert list((lib / "gripperd" / "drivers").glob("_daqcore*.so"))
        assert list((lib / "gripperd").glob("_gripcore*.so"))
