"""The offset-free design (input-disturbance observer) against the paper's, on the simulated rig."""

import numpy as np
import pytest

from gripperd.design import design
from gripperd.scenarios import Bench, run_scenario
from gripperd.studies import offset_free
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


def test_no_windup_against_the_voltage_limit(sim_cfg):
    cfg = offset_free(sim_cfg.model_copy(update={
        "limits": sim_cfg.limits.model_copy(update={"voltage_max_V": 66.0})}))
    cfg = _sim(cfg, noise_profile="none")
    b = Bench.build(cfg, 0)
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
