"""The Monte Carlo study: draws within the stated ranges, counts from gripperd.bounds, the keys the
command line promises.  (The full study, n = 200, takes ~4 minutes: `gripperd simulate
montecarlo`; here n = 2 and synthetic rows.)"""

import json
import math
import subprocess
import sys

import numpy as np
import pytest

from gripperd.bounds import SPEC_BOUNDS
from gripperd.montecarlo import (
    _design_summary,
    _worst,
    design_configs,
    draw_parameters,
    with_draw,
)


def test_draws_stay_in_the_stated_ranges(default_cfg):
    mc, tp = default_cfg.sim.montecarlo, default_cfg.sim.truth
    rng = np.random.default_rng(0)
    draws = [draw_parameters(default_cfg, rng) for _ in range(500)]
    f = np.array([d["actuation_mode_Hz"] / tp.actuation_mode_Hz for d in draws])
    assert f.min() >= 1 - mc.mode_frequency_spread and f.max() <= 1 + mc.mode_frequency_spread
    z = np.array([d["sensing_damping_ratio"] / tp.sensing_damping_ratio for d in draws])
    assert z.min() >= 0.5 and z.max() <= 2.0 and np.median(z) == pytest.approx(1.0, abs=0.15)
    g = np.array([d["gain_factor"] for d in draws])
    assert g.min() >= 0.8 and g.max() <= 1.2
    e = np.array([d["sensitivity_error"] for d in draws])
    assert np.abs(e).max() <= 0.05
    k = np.array([d["ball_stiffness_factor"] for d in draws])
    assert k.min() >= 0.5 and k.max() <= 2.0


def test_a_draw_becomes_a_truth_plant(default_cfg):
    params = draw_parameters(default_cfg, np.random.default_rng(1))
    c = with_draw(design_configs(default_cfg)["paper"], params)
    assert c.sim.plant == "truth" and c.sim.gain_factor == params["gain_factor"]
    assert c.sim.truth.sensing_mode_Hz == params["sensing_mode_Hz"]
    assert c.design.offset_free == "none" and c.design.transport_delay_samples == 0
    assert design_configs(default_cfg)["offset_free"].design.offset_free == "disturbance_observer"
    assert design_configs(default_cfg)["default"] is default_cfg


def _row(draw, figures, **safety):
    return {"draw": draw, "noise_seed": 0, "unstable": False, "fault": "", "limit": False,
            **safety, "calibrated": figures, "raw": figures,
            "misses": [b.label for b in SPEC_BOUNDS if not b.met(figures.get(b.figure))]}


GOOD = {"t95_ms": 4.0, "overshoot_pct": 1.0, "v_dev_peak_V": 8.5, "force_error_mean_N": 1e-8,
        "estimate_error_max_N": 1e-7, "noise_reduction_pct": 92.0}


def test_counting_per_bound_all_and_unsafe():
    rows = [_row(0, GOOD), _row(1, {**GOOD, "t95_ms": math.nan}),
            _row(2, {**GOOD, "force_error_mean_N": -0.2e-6, "overshoot_pct": 2.5}),
            _row(3, GOOD, limit=True), _row(4, GOOD, fault="FORCE_LIMIT")]
    rows[4]["calibrated"] = rows[4]["raw"] = {**GOOD, "failed": "FORCE_LIMIT"}
    rows[4]["misses"] = ["failed"]
    s = _design_summary(rows, [{} for _ in rows])
    assert s["pass_counts"]["pass_all"] == 2  # draws 0 and 3 (a limit hit is counted apart)
    assert s["pass_fraction"]["t95_ms"] == 3 / 5 and s["pass_fraction"]["overshoot_pct"] == 3 / 5
    assert s["unsafe"] == 2 and s["limit_hits"] == 1 and s["faulted"] == 1 and s["unstable"] == 0
    assert math.isinf(s["worst"]["t95_ms"])  # never settles
    assert s["worst"]["force_error_mean_N"] == -0.2e-6
    assert [f["draw"] for f in s["failing"]] == [1, 2, 4]


def test_worst_follows_the_kind_of_bound():
    assert _worst([1.0, 3.0, 2.0], "max") == 3.0
    assert _worst([91.0, 89.0], "min") == 89.0
    assert _worst([0.05e-6, -0.08e-6], "abs") == -0.08e-6


@pytest.mark.slow
def test_cli_json_keys_and_counts():
    out = subprocess.run([sys.executable, "-m", "gripperd.cli", "simulate", "montecarlo",
                          "--n", "2", "--seed", "3", "--json"], capture_output=True, text=True,
                         timeout=300, check=True)
    s = json.loads(out.stdout)
    assert s["n"] == 2 and set(s["designs"]) == {"paper", "offset_free", "default"}
    for d in s["designs"].values():
        assert 0.0 <= d["pass_all_fraction"] <= 1.0 and d["unsafe"] >= 0
        assert set(d["pass_fraction"]) == {b.figure for b in SPEC_BOUNDS}
        assert set(d["worst"]) == {b.figure for b in SPEC_BOUNDS}
        k = d["pass_counts"]
        assert d["pass_all_fraction"] == k["pass_all"] / 2 and k["n"] == 2
        assert k["pass_all"] <= min(k["pass"].values())
    assert "montecarlo: 2/2 draws" in out.stderr
