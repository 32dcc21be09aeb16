"""The offset-free design's gain schedule, the smooth reference and the noise-adaptive TARE."""

import math

import numpy as np
import pytest

from gripperd.compensator import LqgCompensator, MatrixCompensator
from gripperd.design import NOISE_LEVELS, design
from gripperd.harness import LockstepHarness
from gripperd.studies import offset_free
from gripperd.supervisor import State, Supervisor
from tests.test_supervisor import FakeAmp, run


def _with(cfg, section, **fields):
    return cfg.model_copy(update={section: getattr(cfg, section).model_copy(update=fields)})


def test_stages_learn_fast_then_freeze(paper_cfg):
    d = design(offset_free(paper_cfg))
    p = paper_cfg.design
    sched = d.gain_schedules[d.nominal_schedule]
    ticks = [s.ticks for s in sched.stages]
    d_gain = [s.M[-1] for s in sched.stages]
    dt = 1.0 / paper_cfg.loop.rate_Hz
    # first stage disturbance_acquire_s, each next one twice as long, learn_s in all, then 0
    assert ticks[0] == round(p.disturbance_acquire_s / dt) and ticks[-1] == 0
    assert all(b == 2 * a for a, b in zip(ticks[:-3], ticks[1:-2], strict=True))
    assert sum(ticks) == round(p.disturbance_learn_s / dt)
    assert all(b < a for a, b in zip(d_gain, d_gain[1:], strict=False))  # ever longer memory
    # the last stage is the floor variance, and it is the design's M (reports, open loop)
    np.testing.assert_allclose(sched.stages[-1].M, d.M.ravel())
    # every stage is a stable steady-state filter
    A, Cy = d.model.A, d.Cy
    for s in sched.stages:
        M = np.asarray(s.M).reshape(-1, 1)
        assert np.max(np.abs(np.linalg.eigvals(A - A @ M @ Cy))) < 1.0


def test_noise_adaptive_has_one_schedule_per_level(paper_cfg):
    cfg = _with(offset_free(paper_cfg), "design", noise_adaptive=True)
    d = design(cfg)
    rv = paper_cfg.noise.measurement_variance_V2
    assert [g.measurement_variance_V2 for g in d.gain_schedules] == pytest.approx(
        [rv * f for f in NOISE_LEVELS])
    assert d.schedule_for(rv) == NOISE_LEVELS.index(1.0)
    assert NOISE_LEVELS[d.schedule_for(rv * 11.6)] == pytest.approx(2**3.5)  # worst case
    assert d.schedule_for(0.0) == 0
    # a noisier sensor gets a lower gain in every state
    quiet, loud = d.gain_schedules[0].stages[-1].M, d.gain_schedules[-1].stages[-1].M
    assert all(abs(b) < abs(a) for a, b in zip(quiet, loud, strict=True))


def test_paper_kalman_gain_refuses_noise_adaptation(paper_cfg):
    with pytest.raises(ValueError, match="one noise level"):
        design(_with(paper_cfg, "design", kalman="paper", noise_adaptive=True))


def test_set_gain_switches_the_generated_tick_like_the_matrix_form(paper_cfg):
    d = design(offset_free(paper_cfg))
    fast, ref = LqgCompensator(d), MatrixCompensator(d)
    stages = d.gain_schedules[0].stages
    rng = np.random.default_rng(3)
    worst = 0.0
    for k in range(3000):
        if k % 500 == 0:
            M = stages[(k // 500) % len(stages)].M
            fast.set_gain(M)
            ref.set_gain(M)
        y, r = float(rng.normal(0, 0.05)), float(rng.uniform(0, 20e-6))
        u1, u2 = fast.update(y, r), ref.update(y, r)
        fast.predict(u1)
        ref.predict(u2)
        worst = max(worst, abs(u1 - u2) / max(1.0, abs(u2)))
    assert worst < 1e-12
    with pytest.raises(ValueError, match="entries"):
        fast.set_gain((1.0, 2.0))


def _gripping(cfg):
    sup = Supervisor(cfg, LqgCompensator(design(cfg)), FakeAmp())
    sup.cmd_grip(10e-6)
    run(sup, sup.tare_ticks)
    while sup.state != State.GRIP:
        sup.tick(2.25)
    return sup


def test_supervisor_walks_the_stages_from_each_reference_change(paper_cfg):
    cfg = offset_free(paper_cfg)
    sup = _gripping(cfg)
    stages = sup._stages
    move = math.ceil(10e-6 / sup.ramp_step)  # the reference move from F0 = 0
    assert sup.comp.m == list(stages[0].M)
    run(sup, move + stages[0].ticks - 1)
    assert sup.comp.m == list(stages[0].M)  # the first stage lasts the move and its own time
    run(sup, 1)
    assert sup.comp.m == list(stages[1].M)
    run(sup, sum(s.ticks for s in stages[1:]) + 10)
    assert sup.comp.m == list(stages[-1].M) and sup._stage_left == 0
    sup.cmd_setpoint(10e-6)  # the same target: no change, the memory is kept
    assert sup.comp.m == list(stages[-1].M)
    sup.cmd_setpoint(12e-6)
    assert sup.comp.m == list(stages[0].M)


def test_smooth_reference_is_the_minimum_jerk_curve(paper_cfg):
    cfg = _with(offset_free(paper_cfg), "limits", force_ramp_N_per_s=2e-3)
    sup = _gripping(cfg)
    n = math.ceil(10e-6 / sup.ramp_step)
    refs = []
    for _ in range(n + 5):
        sup.tick(2.25)
        refs.append(sup.reference)
    p = np.arange(1, n + 6) / n
    expected = 10e-6 * np.where(p < 1, p**3 * (10 - 15 * p + 6 * p**2), 1.0)
    np.testing.assert_allclose(refs, expected, rtol=1e-12, atol=1e-18)
    assert refs[n - 1] == 10e-6 and np.all(np.diff(refs) >= 0)
    # a new target mid-move starts a new curve from where the reference is
    sup.cmd_setpoint(4e-6)
    sup.tick(2.25)
    assert 4e-6 < sup.reference < 10e-6


def test_tare_measures_the_readout_noise_and_picks_its_gains(sim_cfg):
    cfg = _with(sim_cfg, "design", noise_adaptive=True)
    for profile, level in (("paper", 1.0), ("worst_case", 2**3.5), ("none", 0.25)):
        b = LockstepHarness.build(_with(cfg, "sim", noise_profile=profile), seed=0)
        sup = b.engine.sup
        sup.cmd_tare()
        b.run_until(lambda sup=sup: sup.tared, 1.0, "tare")
        true = b.rig.measurement_noise_std_V
        if true > 0:
            assert sup.tare_noise_V == pytest.approx(true, rel=0.06)
        assert NOISE_LEVELS[sup.gain_level] == pytest.approx(level)
        assert sup.comp.m == list(sup._schedules[sup.gain_level].stages[-1].M)


def test_theta_is_trusted_only_where_the_input_makes_it_known(paper_cfg):
    d = design(offset_free(paper_cfg))
    stages = d.gain_schedules[d.nominal_schedule].stages
    limits = [s.theta_min_input_V for s in stages]
    assert limits[0] > 2.0 and limits[-1] == 1.0  # a noisy first stage needs a large input
    assert all(b <= a for a, b in zip(limits, limits[1:], strict=False))
    assert not design(paper_cfg).gain_error and d.gain_error
    additive = design(_with(offset_free(paper_cfg), "design", disturbance_model="additive"))
    assert not additive.gain_error


def test_a_gain_error_is_followed_through_the_move(sim_cfg):
    """Noise-free plant 30 % weak: d read as a gain error moves with the input, so the grip
    settles with the move; a constant d has to be learnt after it."""
    cfg = _with(offset_free(sim_cfg), "sim", gain_factor=0.7, noise_profile="none")
    from gripperd.scenarios import run_scenario

    gain = run_scenario("step", cfg).summary
    additive = run_scenario("step", _with(cfg, "design", disturbance_model="additive")).summary
    assert gain["t95_ms"] < 5.0 < 7.0 < additive["t95_ms"]
    assert abs(gain["force_error_mean_N"]) < 0.02e-6
