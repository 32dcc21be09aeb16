"""The FT-G100 model against the figures the paper states (docs/model.md, "The model in brief")."""

import numpy as np
import pytest

from gripperd.physics import (
    FTG100,
    SERIES_BELOW,
    Actuator,
    SensingArm,
    published_model,
    q_bracket,
    u_minus_tanh,
)

V = np.round(np.arange(0.0, 200.0 + 1e-9, 0.1), 1)


@pytest.fixture(scope="module")
def act(paper_cfg):
    return Actuator(paper_cfg.actuator)


def test_eq1_coefficient(act):
    assert act.force_coefficient_N_per_V2 == pytest.approx(4.79e-8, rel=1e-3)
    assert act.electrostatic_force(60.0) == pytest.approx(4.794e-8 * 3600, rel=1e-3)


def test_series_and_direct_forms_agree_across_the_switch():
    u = np.linspace(0.5 * SERIES_BELOW, 2 * SERIES_BELOW, 101)
    t = np.tanh(u)
    direct_umt = u - t
    direct_q = 1.5 - 0.5 * t * t - 1.5 * t / u
    np.testing.assert_allclose(u_minus_tanh(u), direct_umt, rtol=1e-9)
    np.testing.assert_allclose(q_bracket(u), direct_q, rtol=1e-8)
    # leading terms at tiny u, where the direct forms would be pure rounding noise
    tiny = np.array([1e-8, 1e-5, 1e-3])
    np.testing.assert_allclose(u_minus_tanh(tiny), tiny**3 / 3, rtol=1e-5)
    np.testing.assert_allclose(q_bracket(tiny), 2 * tiny**4 / 15, rtol=1e-5)


@pytest.mark.parametrize("method", ["solve", "polynomial"])
def test_no_nan_or_inf_on_0_to_200V(act, method):
    for values in (act.u_of_voltage(V, method), act.stiffness(V, method),
                   act.tip_displacement(V, method), *act.tangent_terms(V, method)):
        assert np.all(np.isfinite(values))


def test_solved_u_is_continuous_increasing_and_solves_eq8(act):
    u = act.u_of_voltage(V, "solve")
    assert u[0] == 0.0
    assert np.all(np.diff(u) > 0)
    assert np.max(np.diff(u)) < 0.02  # continuous: no jump beyond the local slope
    np.testing.assert_allclose(act.suspension_force(u[1:]), act.electrostatic_force(V[1:]),
                               rtol=1e-9)


def test_polynomial_u_is_continuous_but_not_monotone_near_zero(act):
    """eq 9 as printed: u(0) = 0.0071 and u decreases below ~3.3 V (docs/model.md)."""
    u = act.u_of_voltage(V, "polynomial")
    assert u[0] == pytest.approx(0.0071)
    assert np.max(np.abs(np.diff(u))) < 0.02
    assert np.all(np.diff(u[V >= 3.4]) > 0)
    assert np.any(np.diff(u[V < 3.3]) < 0)


def test_knl_at_60V_with_polynomial(act):
    k, slope = act.tangent_terms(60.0, "polynomial")
    assert float(k) == pytest.approx(28.95, rel=0.01)
    # paper: dK/dy*y0 "about 8.6 N/m"; the printed polynomial gives 7.08 (docs/model.md)
    assert float(slope) == pytest.approx(7.08, rel=0.01)


def test_knl_tends_to_kl(act):
    kl = act.linear_stiffness_N_per_m
    assert kl == pytest.approx(48 * 190e9 * 2.13e-21 / 915e-6**3)
    assert abs(float(act.stiffness(0.5, "solve")) / kl - 1) < 1e-6
    assert float(act.stiffness(0.0, "solve")) == kl
    # eq 9 has u(0) = 0.0071, so K_nl/K_l - 1 = 0.4 u^2 ~ 1.6e-5 at 0.5 V: measured, not 1e-6
    rel_poly = abs(float(act.stiffness(0.5, "polynomial")) / kl - 1)
    assert rel_poly == pytest.approx(0.4 * float(act.u_of_voltage(0.5, "polynomial")) ** 2,
                                     rel=1e-3)


def test_linear_theory_at_30V(act):
    assert float(act.linear_tip_displacement(30.0)) == pytest.approx(7.86e-6, rel=0.02)
    # the solved nonlinear model stays within 3 % of the linear one up to 30 V
    v = np.linspace(0.5, 30.0, 60)
    lin, nl = act.linear_tip_displacement(v), act.tip_displacement(v, "solve")
    assert np.max(np.abs(nl / lin - 1)) < 0.03


def test_flexure_and_sensing_stiffness(paper_cfg, act):
    assert act.flexure_stiffness_N_per_m == pytest.approx(0.80, rel=0.02)
    arm = SensingArm(paper_cfg.sensing, paper_cfg.actuator.arm_length_m)
    assert arm.tip_stiffness(paper_cfg.actuator.youngs_modulus_Pa) == pytest.approx(6.48, rel=0.02)


def test_published_model_gain_and_modes(paper_cfg):
    m = published_model(paper_cfg.published_model)
    assert 10.0 * m.dc_gain() == pytest.approx(11e-6, abs=0.3e-6)
    (f1, z1), (f2, z2) = m.modes()
    assert f1 == pytest.approx(1775.5, rel=1e-3) and f2 == pytest.approx(1807.7, rel=1e-3)
    assert 0 < z1 < 0.1 and 0 < z2 < 0.1


def test_linearisation_and_coupled_model(paper_cfg, act):
    g = FTG100.from_config(paper_cfg)
    lin = g.actuator_linearised(60.0)
    # static gain of eq 12 = (L/x_ea) dF/dV / K_la
    expect = act.lever * 2 * act.force_coefficient_N_per_V2 * 60.0 / float(
        act.tangent_stiffness(60.0))
    assert lin.dc_gain() == pytest.approx(expect, rel=1e-9)
    # assumed M_a puts the free actuator mode at eq 17's actuation mode
    assert lin.modes()[0][0] == pytest.approx(1775.5, rel=1e-3)
    coupled = g.coupled(60.0)
    assert coupled.A.shape == (4, 4)
    # docs/model.md, "Inconsistency 3": eq 16 with the printed M_b and k0 puts a mode far from
    # eq 17's
    freqs = [f for f, _ in coupled.modes()]
    assert max(freqs) > 10_000.0
    d = coupled.discretise(20000.0)
    assert d.dt == pytest.approx(5e-5)
    assert d.dc_gain() == pytest.approx(coupled.dc_gain(), rel=1e-9)
