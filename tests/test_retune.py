"""Identify, redesign, verify: a proposal adopted as the design model (strict validation), the
`design --model` option, and the loop on the simulated rig.  Fixed seeds, simulated clock."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from gripperd.config import load_config
from gripperd.design import design
from gripperd.identification_sim import identify_in_simulation
from gripperd.retune import ModelError, adopt_model
from gripperd.retune_sim import retune_in_simulation
from tests.conftest import SIM_PAPER as SIM


@pytest.fixture(scope="module")
def paper_run():
    return identify_in_simulation(load_config(SIM), seed=0)


def _table(A, B, C, fs=20_000.0):
    return {"published_model": {"A": A, "B": B, "C": C, "sample_rate_Hz": fs}}


def test_adopted_proposal_is_the_design_model(paper_run):
    cfg = load_config(SIM)
    new, d = adopt_model(cfg, paper_run.proposal())
    assert new.design.model == "published"
    # the design model's gain is the fit referred to the input map (eq 17's on this rig)
    assert d.plant_model.dc_gain() == pytest.approx(
        paper_run.gain_referred_to_input_map_N_per_V, rel=1e-6)
    assert d.plant_model.dc_gain() == pytest.approx(design(cfg).plant_model.dc_gain(), rel=0.01)
    assert d.closed_loop.overshoot_pct < 0.1


@pytest.mark.parametrize("table, match", [
    (_table([[2.0, 0], [0, 0.5]], [1, 1], [1, 1]), "not stable"),
    (_table([[0.5, 0], [0, 0.5]], [1, 1, 1], [1, 1]), "must hold"),
    (_table([[0.5, float("nan")], [0, 0.5]], [1, 1], [1, 1]), "non-finite"),
    (_table([[0.5, 0], [0, 0.5]], [1, 1], [1, 1], 10_000.0), "sampled at"),
    (_table([[0.5, 0], [0, 0.5]], [1, 1], [1, 1]), "states"),
    ({"sim": {}}, "no \\[published_model\\]"),
])
def test_malformed_models_are_refused(table, match):
    with pytest.raises(ModelError, match=match):
        adopt_model(load_config(SIM), table)


def test_design_with_model_option(paper_run, tmp_path):
    prop = tmp_path / "proposal.toml"
    prop.write_text(paper_run.proposal())
    out = subprocess.run([sys.executable, "-m", "gripperd.cli", "design", "--config", str(SIM),
                          "--model", str(prop), "--json"], capture_output=True, text=True,
                         timeout=120, check=True).stdout
    assert json.loads(out)  # the design report on the proposal
    bad = tmp_path / "bad.toml"
    bad.write_text("[published_model]\nA = [[1.5]]\nB = [1]\nC = [1]\nsample_rate_Hz = 20000.0\n")
    r = subprocess.run([sys.executable, "-m", "gripperd.cli", "design", "--config", str(SIM),
                        "--model", str(bad)], capture_output=True, text=True, timeout=120)
    assert r.returncode == 2 and "not stable" in r.stderr and len(r.stderr.splitlines()) == 1


def test_retune_on_the_design_plant_keeps_the_bounds():
    """On the design-model plant the identified model is eq 17 within the errors: the redesign
    grips as the old design does, inside the bounds."""
    r = retune_in_simulation(load_config(SIM), seed=0)
    assert r["failed_checks"] == []
    assert r["before"]["misses"] == [] and r["after"]["misses"] == []
    for k in ("t95_ms", "overshoot_pct"):
        assert np.isfinite(r["after"]["figures"][k])
