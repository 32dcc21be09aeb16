"""The offset-free design (input-disturbance observer) against the paper's, on the simulated rig."""

import numpy as np
import pytest

from gripperd.design import design
from gripperd.harness import LockstepHarness
from gripperd.report import design_report, format_design
from gripperd.scenarios import run_scenario
from gripperd.studies import MISMATCHES, offset_free, scheduled, study_robustness
from gripperd.supervisor import State


def _sim(cfg, **fields):
    return cfg.model_copy(update={"sim": cfg.sim.model_copy(update=fields)})


def test_design_augments_and_keeps_the_paper_gains(sim_cfg):
    paper, of = design(sim_cfg), design(offset_free(sim_cfg))
    assert of.model.A.shape == (5, 5) and of.model.A[4, 4] == 1.0
    np.testing.assert_allclose(of.Kc.ravel()[:4], paper.Kc.ravel())
    assert of.Kc.ravel()[4] == 1.0 and of.Lc == pytest.approx(paper.Lc)
    assert np.all(np.abs(of.estimator_poles()) < 1.0)
    assert of.closed_loop.t95_ms == pytest.approx(paper.closed_loop.t95_ms)


@pytest.mark.parametrize("gain", [0.7, 1.3])
def test_offset_free_removes_the_static_error_of_a_gain_mismatch(sim_cfg, gain):
    cfg = _sim(sim_cfg, gain_factor=gain, noise_profile="none")
    paper = run_scenario("step", cfg, seed=0).summary
    of = run_scenario("step", offset_free(cfg), seed=0).summary
    assert abs(paper["force_error_mean_N"]) > 2e-6  # the paper's design: ~30 % of 10 uN
    assert abs(of["force_error_mean_N"]) <= 0.01 * 10e-6


@pytest.mark.parametrize("case", [c for c in MISMATCHES if "noise" not in c[0]],
                         ids=lambda c: c[0])
def test_every_mismatch_meets_the_bounds_without_noise(sim_cfg, case):
    """The design itself, without the noise (measured with noise: the robustness study)."""
    _, sim = case
    s = run_scenario("step", offset_free(_sim(sim_cfg, noise_profile="none", **sim))).summary
    assert abs(s["force_error_mean_N"]) <= 0.1e-6
    assert s["overshoot_pct"] <= 1.0 and s["t95_ms"] <= 8.0


def test_with_noise_the_model_errors_leave_no_static_error(sim_cfg):
    """Seed 3, the paper's noise: mismatches the paper's design leaves 1-34 % of the step."""
    rows = {r["case"]: r for r in study_robustness(sim_cfg, 3, None).summary["rows"]}
    for case in ("plant gain x0.7", "plant gain x1.3", "ball stiffness x0.5", "ball stiffness x2"):
        assert abs(rows[case]["offset_free"]["force_error_mean_N"]) <= 0.05e-6, case
        assert rows[case]["offset_free"]["t95_ms"] <= 9.0, case
    assert abs(rows["plant gain x0.7"]["paper"]["force_error_mean_N"]) > 3e-6
    # the sensor drift: the offset since the tare is seen as force (about 0.1 uN here)
    assert abs(rows["sensor offset drift 1 uN/s"]["offset_free"]["force_error_mean_N"]) < 0.15e-6
    assert abs(rows["worst-case noise"]["offset_free"]["force_error_mean_N"]) <= 0.1e-6


def test_scheduled_and_offset_free_together(sim_cfg):
    cfg = scheduled(offset_free(sim_cfg.model_copy(update={
        "sim": sim_cfg.sim.model_copy(update={"ball_diameter_m": 90e-6, "gain_factor": 1.2})})))
    s = run_scenario("step", cfg, seed=1).summary
    assert 42.0 <= s["operating_voltage_V"] <= 44.0  # gripped where the 90 um ball is
    assert abs(s["force_error_mean_N"]) <= 0.1e-6


def test_design_report_of_the_offset_free_design(sim_cfg):
    cfg = offset_free(sim_cfg)
    r = design_report(cfg, design(cfg))
    assert r["dc_gain_N_per_V"] == pytest.approx(1.1084e-6, rel=1e-3)  # the plant's, not d's
    assert len(r["gain_stages"]) > 3 and r["gain_stages"][-1]["duration_s"] == 0.0
    assert len(r["noise_levels"]) == 15
    text = format_design(r)
    assert "d gain stages" in text and "noise-adaptive" in text


def test_no_windup_against_the_voltage_limit(sim_cfg):
    cfg = offset_free(sim_cfg.model_copy(update={
        "limits": sim_cfg.limits.model_copy(update={"voltage_max_V": 66.0})}))
    cfg = _sim(cfg, noise_profile="none")
    b = LockstepHarness.build(cfg, 0)
    sup = b.engine.sup
    sup.cmd_grip(10e-6)  # needs ~68.5 V: unreachable, the chain clamps at 66 V
    b.run_until(lambda: sup.state == State.GRIP, 1.0, "GRIP")
    b.run(b.seconds(0.2))
    assert sup.v_cmd == 66.0 and sup.clamped > 1000
    start = b.engine.ticks
    sup.cmd_setpoint(4e-6)  # reachable again
    b.run(b.seconds(0.05))
    data = b.samples()
    after = data[data["seq"] >= start]
    t = (after["seq"] - start) / cfg.loop.rate_Hz
    settled = after[t >= 0.015]
    # within 15 ms at the new setpoint (a wound-up integrator would take far longer)
    assert np.max(np.abs(settled["force_ifm_N"] - 4e-6)) < 0.05 * 4e-6


def test_the_readme_config_is_the_study_preset(sim_cfg, tmp_path):
    """README's "Beyond the paper" TOML gives the daemon the design the robustness table shows."""
    from gripperd.config import load_config
    from tests.conftest import ROOT
    from tests.conftest import SIM_PAPER as SIM

    text = (ROOT / "README.md").read_text()
    block = text[text.index("**Beyond the paper.**"):].split("\n\n")[1]
    toml = tmp_path / "offset-free.toml"
    toml.write_text(f'extends = "{SIM}"\n' + "\n".join(line[4:] for line in block.splitlines()))
    cfg, preset = load_config(toml), offset_free(sim_cfg)
    assert cfg.design == preset.design and cfg.limits == preset.limits
    assert cfg.loop == preset.loop
