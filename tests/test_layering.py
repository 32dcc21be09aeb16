"""The layering that import-linter checks (pyproject.toml), and the installed package's shape."""

import os
import re
import subprocess
import sys
import sysconfig
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _contract(name_start: str) -> dict:
    cfg = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["importlinter"]
    return next(c for c in cfg["contracts"] if c["name"].startswith(name_start))


def test_the_drivers_contract_forbids_every_runtime_module():
    """Every module of gripperd outside gripperd.drivers is in the drivers' forbidden list (a
    new module must be added there, or the hardware drivers could import it unseen)."""
    forbidden = set(_contract("Hardware drivers import nothing")["forbidden_modules"])
    modules = {f"gripperd.{p.stem}" for p in (ROOT / "gripperd").glob("*.py")
               if p.stem != "__init__"}
    assert modules - forbidden == set()
    assert forbidden - modules == set()  # no stale names


def test_nothing_imports_the_top_level_name_drivers():
    """One copy of each driver: tests and benchmarks import gripperd.drivers too (a second
    import as ``drivers`` would make a second DriverError class, a second SimRig...)."""
    pattern = re.compile(r"^\s*(from|import) drivers\b", re.M)
    hits = [str(f.relative_to(ROOT)) for d in ("gripperd", "drivers", "tests", "bench")
            for f in (ROOT / d).rglob("*.py") if pattern.search(f.read_text())]
    assert hits == []


def test_the_source_folder_is_the_installed_subpackage():
    link = ROOT / "gripperd" / "drivers"
    assert link.is_symlink() and link.resolve() == (ROOT / "drivers").resolve()
    import gripperd.drivers.hal as hal

    assert Path(hal.__file__).resolve() == (ROOT / "drivers" / "hal.py").resolve()


def test_the_wheel_runs_anywhere(tmp_path: Path):
    """Built wheel, fresh venv outside the repository, a ``drivers/`` folder in the working
    directory (a notebook's, say): design and simulate work, and ``drivers`` is not ours."""
    dist = tmp_path / "dist"
    r = subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps",
                        "-q", "-w", str(dist), str(ROOT)], capture_output=True, text=True,
                       timeout=600)
    assert r.returncode == 0, r.stderr[-2000:]
    wheel = next(dist.glob("gripperd-*.whl"))
    venv = tmp_path / "venv"
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(venv)], check=True,
                   timeout=120)
    py = venv / "bin" / "python"
    site = Path(subprocess.run([str(py), "-c", "import sysconfig; print(sysconfig."
                                "get_paths()['purelib'])"], capture_output=True, text=True,
                               check=True).stdout.strip())
    # the dependencies come from this venv's site-packages (no download); gripperd itself only
    # from the wheel: the editable install's finder lives in a .pth that is not read from there
    (site / "deps.pth").write_text(sysconfig.get_paths()["purelib"] + "\n")
    r = subprocess.run([sys.executable, "-m", "pip", "--python", str(py), "install", "-q",
                        "--no-deps", str(wheel)], capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-2000:]
    work = tmp_path / "notebook"
    (work / "drivers").mkdir(parents=True)
    (work / "drivers" / "__init__.py").write_text("raise ImportError('a stranger drivers')\n")
    env = {k: v for k, v in os.environ.items() if k not in ("GRIPPERD_CONFIG", "PYTHONPATH")}
    for args in (["design", "--json"], ["simulate", "step", "--json"]):
        r = subprocess.run([str(venv / "bin" / "gripperd"), *args], cwd=work, env=env,
                           capture_output=True, text=True, timeout=600)
        assert r.returncode == 0, r.stderr[-2000:]
        assert r.stdout.startswith("{")
    r = subprocess.run([str(py), "-c", "import gripperd.config, gripperd.drivers.hal as h; "
                        "print(h.__file__)"], cwd=work, env=env, capture_output=True, text=True,
                       timeout=120)
    assert r.returncode == 0, r.stderr
    assert str(site) in r.stdout and str(ROOT) not in r.stdout
