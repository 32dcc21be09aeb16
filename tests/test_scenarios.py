"""The paper's experiments through the loop engine, lockstep with the simulated rig (the
acceptance table of gripperd/bounds.py).  Fixed seeds, simulated clock."""

import json
import subprocess
import sys

import numpy as np
import pytest

from gripperd.physics import Actuator
from gripperd.scenarios import run_scenario
from gripperd.supervisor import State


def _sim(cfg, **fields):
    return cfg.model_copy(update={"sim": cfg.sim.model_copy(update=fields)})


@pytest.fixture(scope="module", params=[0, 1])
def step(request, sim_cfg):
    return run_scenario("step", sim_cfg, seed=request.param).summary


def test_step_meets_spec_table(step):
    assert step["reference_N"] == pytest.approx(10e-6)
    assert step["t95_ms"] <= 6.0
    assert step["overshoot_pct"] <= 2.0
    assert step["v_dev_peak_V"] <= 10.0
    assert abs(step["force_error_mean_N"]) <= 0.1e-6
    assert step["estimate_error_max_N"] <= 0.15e-6


def test_step_noise_reduction(step):
    assert step["noise_reduction_pct"] >= 90.0
    # within 1 point of the optimum the running filter has at the grip voltage, where the input
    # noise (a voltage noise) is worth more force than at V_in0 (docs/model.md)
    assert abs(step["noise_reduction_pct"] - step["noise_reduction_expected_at_grip_pct"]) <= 1.0
    assert step["noise_reduction_expected_at_grip_pct"] <= step["noise_reduction_optimum_pct"]
    assert step["kalman_optimum_std_N"] == pytest.approx(2.548e-8, rel=1e-3)


def test_step_noise_free_has_no_overshoot(sim_cfg):
    s = run_scenario("step", _sim(sim_cfg, noise_profile="none"), seed=0).summary
    assert s["overshoot_pct"] <= 0.1
    assert abs(s["force_error_mean_N"]) <= 0.01e-6
    assert s["t95_ms"] <= 6.0


@pytest.mark.parametrize("profile", ["worst_case"])
def test_worst_case_noise_is_stable(sim_cfg, profile):
    r = run_scenario("step", _sim(sim_cfg, noise_profile=profile), seed=3)
    s, data = r.summary, r.samples
    grip = data[data["state"] == State.GRIP]
    assert grip.size > 0 and not np.any(data["state"] == State.FAULT)
    assert np.all(np.isfinite(grip["force_est_N"]))
    assert np.max(np.abs(grip["voltage_cmd_V"] - 60.0)) <= 10.0
    assert abs(s["force_error_mean_N"]) <= 0.3e-6  # reported in the issue note
    assert s["noise_reduction_pct"] >= 90.0


@pytest.mark.parametrize("gain", [0.8, 1.2])
def test_gain_mismatch_is_stable(sim_cfg, gain):
    r = run_scenario("step", _sim(sim_cfg, gain_factor=gain), seed=0)
    s, data = r.summary, r.samples
    grip = data[data["state"] == State.GRIP]
    assert not np.any(data["state"] == State.FAULT)
    tail = grip[-2000:]
    # settled: no growing oscillation, the force stays within 25 % of the reference
    assert np.ptp(tail["force_ifm_N"]) < 2e-6
    assert abs(s["force_error_mean_N"]) < 0.25 * 10e-6
    # the paper's design has no integral action: a plant gain error leaves a static error
    # of the same sign (the offset-free design is a later issue)
    assert np.sign(s["force_error_mean_N"]) == np.sign(gain - 1.0)


def test_static_agrees_with_model(sim_cfg):
    s = run_scenario("static", sim_cfg, seed=0).summary
    pts = s["points"]
    assert len(pts) == 40 and pts[0]["voltage_V"] == 0.0 and pts[-1]["voltage_V"] == 200.0
    for p in pts[1:]:
        assert p["measured_m"] == pytest.approx(p["nonlinear_m"], rel=0.01)
    assert abs(pts[0]["measured_m"]) < 1e-9
    act = Actuator(sim_cfg.actuator)
    v10 = pts[10]["voltage_V"]
    assert pts[10]["nonlinear_m"] == pytest.approx(float(act.tip_displacement(v10)))


def test_noise_scenario(sim_cfg):
    s = run_scenario("noise", sim_cfg, seed=0).summary
    assert s["static"]["noise_reduction_pct"] >= 90.0
    assert s["static"]["raw_std_N"] == pytest.approx(0.398e-6, rel=0.1)
    # the filter follows the 10 V step: its error stays far below the raw noise
    assert s["dynamic"]["filtered_max_abs_error_N"] < 0.5 * s["dynamic"]["raw_peak_to_peak_N"]
    assert 10e-6 < s["step_force_N"] < 14e-6


def test_cli_simulate_step_json(tmp_path):
    png = tmp_path / "step.png"
    out = subprocess.run([sys.executable, "-m", "gripperd.cli", "simulate", "step", "--json",
                          "--seed", "2", "--plot", str(png)], capture_output=True, text=True,
                         check=True)
    s = json.loads(out.stdout)
    for key in ("t95_ms", "overshoot_pct", "v_dev_peak_V", "force_error_mean_N",
                "estimate_error_max_N", "estimate_error_std_N", "kalman_optimum_std_N",
                "noise_reduction_pct", "ticks", "ticks_per_s"):
        assert key in s
    assert s["ticks"] / 20000.0 >= 0.2
    assert png.stat().st_size > 10_000


def test_cli_text_and_errors():
    out = subprocess.run([sys.executable, "-m", "gripperd.cli", "simulate", "static"],
                         capture_output=True, text=True, check=True)
    assert "ticks/s" in out.stdout
    bad = subprocess.run([sys.executable, "-m", "gripperd.cli", "simulate", "nope"],
                         capture_output=True, text=True)
    assert bad.returncode == 2 and bad.stderr.count("\n") == 1
    assert "invalid choice: 'nope'" in bad.stderr


def test_cli_output_into_a_closed_pipe_is_quiet():
    """`gripperd design | head -1`: the reader leaves early; no traceback, exit 141."""
    proc = subprocess.Popen([sys.executable, "-m", "gripperd.cli", "design"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    proc.stdout.close()  # the reader is gone before the report is written
    err = proc.stderr.read().decode()
    assert proc.wait(timeout=60) == 141
    assert "Traceback" not in err and err == ""
