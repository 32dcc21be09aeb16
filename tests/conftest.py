"""Shared fixtures: the repository's configuration files."""

from pathlib import Path

import pytest

from gripperd.config import Config, load_config

ROOT = Path(__file__).resolve().parents[1]
PAPER = ROOT / "config" / "paper.toml"
SIM = ROOT / "config" / "sim.toml"
SIM_PAPER = ROOT / "tests" / "sim_paper.toml"
"""sim.toml pinned to the paper's reproduction: the design-model plant and the paper's design
(the figures the paper's experiments are checked against)."""


@pytest.fixture(scope="session")
def paper_cfg() -> Config:
    return load_config(PAPER)


@pytest.fixture(scope="session")
def sim_cfg() -> Config:
    """The simulated rig as the paper's experiments see it (``SIM_PAPER``)."""
    return load_config(SIM_PAPER)


@pytest.fixture(scope="session")
def default_cfg() -> Config:
    """config/sim.toml as shipped: the truth plant and the project's default design."""
    return load_config(SIM)
