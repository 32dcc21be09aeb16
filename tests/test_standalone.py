"""The repository stands on its own: nothing points at a briefing document, an issue number or
a path of some machine.  Every decision the code relies on is in docs/."""

import re
import subprocess
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SUFFIXES = {".py", ".md", ".toml", ".c", ".h", ".sh", ".service", ".rules", ".txt", ".cfg",
            ".ini", ".yml", ".yaml", ".json"}
NAMES = {"Makefile", "run"}

BRIEFING = re.compile(r"\b(DESIGN\.md|DEVICES\.md|SPEC\.md|SPEC\b(?!IFIC|TRUM|S\b))")
ISSUE = re.compile(r"\b[Ii]ssues? ?#?\d+|(?<![\w\"])#\d{1,4}\b(?! SMP)")
# an absolute path outside the install locations a bench uses, or a home directory
ABSOLUTE = re.compile(r"(?<![\w.:/~])(?:/(?:work|home|root|Users|mnt|srv|workspace)/[\w.-]+"
                      r"|/tmp/(?!gripperd)[\w.-]+)")


def _tracked() -> list[Path]:
    out = subprocess.run(["git", "ls-files", "--cached", "--others", "--exclude-standard"],
                         cwd=ROOT, capture_output=True, text=True, check=True).stdout
    files = [ROOT / line for line in out.splitlines()]
    return [f for f in files if f.is_file() and (f.suffix in SUFFIXES or f.name in NAMES)
            and f.name != "test_standalone.py"]


def _hits(pattern: re.Pattern[str], tests: bool = True) -> list[str]:
    hits = []
    for f in _tracked():
        if not tests and f.parts[len(ROOT.parts)] == "tests":
            continue
        for n, line in enumerate(f.read_text(errors="replace").splitlines(), 1):
            m = pattern.search(line)
            if m:
                hits.append(f"{f.relative_to(ROOT)}:{n}: {m.group(0)!r} in {line.strip()[:90]}")
    return hits


def test_no_reference_to_briefing_documents():
    assert _hits(BRIEFING) == []


def test_no_issue_numbers():
    assert _hits(ISSUE) == []


def test_no_absolute_paths_of_a_machine():
    """(Tests may hold example paths, e.g. a home-directory interpreter the installer refuses.)"""
    assert _hits(ABSOLUTE, tests=False) == []


def test_the_patterns_catch_what_they_are_for():
    design_md = "DESIGN" + ".md"  # spelled in two halves: this file is scanned too
    assert BRIEFING.search(f"see {design_md}") and BRIEFING.search("SPEC's table")
    assert not BRIEFING.search("SPECIFIC") and not BRIEFING.search("a spec")
    assert ISSUE.search("(issue 9, part 3)") and ISSUE.search("fixes #12")
    assert not ISSUE.search('uname -v   # "#1 SMP PREEMPT_RT"')
    work = "/wo" + "rk"
    assert ABSOLUTE.search(f"`{work}/shared/x.md`") and ABSOLUTE.search("/home/me/rig.toml")
    assert not ABSOLUTE.search("/etc/gripperd/rig.toml") and not ABSOLUTE.search("/dev/ttyACM0")
    assert not ABSOLUTE.search("/tmp/gripperd-daq") and not ABSOLUTE.search(f"https://x.org{work}/")
    assert not ABSOLUTE.search("ProtectHome= hides /root and /home")


def test_readme_and_architecture_list_every_module():
    """A newcomer finds every module in the README's table and on the architecture page."""
    readme = (ROOT / "README.md").read_text()
    arch = (ROOT / "docs" / "architecture.md").read_text()
    for pkg in ("gripperd", "drivers"):
        for f in sorted((ROOT / pkg).glob("*.py")):
            if f.name == "__init__.py":
                continue
            assert re.search(rf"`({pkg}/)?{re.escape(f.name)}`", readme), f"README: {pkg}/{f.name}"
            assert re.search(rf"`({pkg}/)?{re.escape(f.name)}`", arch), f"architecture: {f.name}"
