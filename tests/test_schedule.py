"""Gain scheduling over the working range: approach until contact, grip at that voltage with
the nonlinear model's input map for it (simulate sweep)."""

import pytest

from gripperd.drivers.sim import SimRig
from gripperd.engine import LoopEngine
from gripperd.safety import Fault
from gripperd.scenarios import run_scenario
from gripperd.studies import scheduled
from gripperd.supervisor import State


def _ball(cfg, d):
    return cfg.model_copy(update={"sim": cfg.sim.model_copy(update={"ball_diameter_m": d})})


@pytest.mark.parametrize("d", [65e-6, 90e-6])
def test_scheduled_grip_meets_spec_where_the_fixed_one_cannot(sim_cfg, d):
    cfg = _ball(sim_cfg, d)
    touch = SimRig(cfg, noise_profile="none").contact_voltage_V
    s = run_scenario("step", scheduled(cfg), seed=0).summary
    assert abs(s["operating_voltage_V"] - touch) <= 1.5  # gripped where the ball is
    assert abs(s["force_error_mean_N"]) <= 0.1e-6
    assert s["t95_ms"] <= 6.0 and s["overshoot_pct"] <= 2.0
    assert s["estimate_error_max_N"] <= 0.15e-6 and s["noise_reduction_pct"] >= 90.0
    fixed = run_scenario("step", cfg, seed=0).summary
    assert abs(fixed["force_error_mean_N"]) > 0.5e-6  # V_in0 = 60 V is the wrong operating point


def test_low_voltage_balls_need_more_than_10V(sim_cfg):
    """Measured, not a bound met: at 34 V the comb drive gives less force per volt, so 10 uN
    needs more than 10 V at rest; the transient's peak adds almost nothing to that."""
    s = run_scenario("step", scheduled(_ball(sim_cfg, 95e-6)), seed=0).summary
    static = s["grip_voltage_V"] - s["operating_voltage_V"]
    assert 10.5 < static < 13.0
    assert static <= s["v_dev_peak_V"] <= static + 0.1


def test_sweep_names_what_each_ball_misses():
    from gripperd.bounds import misses as _spec_misses

    ok = {"t95_ms": 3.4, "overshoot_pct": 1.0, "v_dev_peak_V": 8.5, "force_error_mean_N": 1e-8,
          "estimate_error_max_N": 1e-7, "noise_reduction_pct": 93.0}
    assert _spec_misses(ok) == []
    assert _spec_misses(ok | {"v_dev_peak_V": 11.7}) == ["|dV| peak"]
    assert _spec_misses(ok | {"t95_ms": float("nan"), "noise_reduction_pct": 80.0}) == [
        "t95", "noise reduct."]
    assert _spec_misses({"failed": "F_max"}) == ["failed"]


def test_no_ball_no_contact_fault(sim_cfg):
    cfg = scheduled(sim_cfg)
    rig = SimRig(cfg, seed=0, ball_present=False)
    eng = LoopEngine(cfg, rig.as_rig())
    eng.sup.cmd_grip(10e-6)
    eng.run(200_000, until=lambda: eng.sup.state == State.FAULT, check_every=100)
    assert eng.sup.state == State.FAULT and eng.sup.fault == Fault.NO_CONTACT
    assert rig.amplifier.read_monitor() == 0.0 and not rig.amplifier.enabled
