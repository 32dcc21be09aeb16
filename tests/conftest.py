"""Shared fixtures: the repository's configuration files."""

from pathlib import Path

import pytest

from gripperd.config import Config, load_config

ROOT = Path(__file__).resolve().parents[1]
PAPER = ROOT / "config" / "paper.toml"
SIM = ROOT / "config" / "sim.toml"


@pytest.fixture(scope="session")
def paper_cfg() -> Config:
    return load_config(PAPER)


@pytest.fixture(scope="session")
def sim_cfg() -> Config:
    return load_config(SIM)
