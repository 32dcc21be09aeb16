"""The paper's LQG design reproduced from config/paper.toml."""

import numpy as np
import pytest

from gripperd.design import closed_loop_step, design, estimator_covariances, with_input_delay
from gripperd.physics import published_model

PAPER_KC = [-0.0132, -0.0001, -0.8921, 1.5947]


def _with(cfg, **design_fields):
    return cfg.model_copy(update={"design": cfg.design.model_copy(update=design_fields)})


@pytest.fixture(scope="module")
def d(paper_cfg):
    return design(paper_cfg)


def test_kc_matches_paper(paper_cfg):
    np.testing.assert_allclose(design(paper_cfg).Kc.ravel(), PAPER_KC, atol=5e-4)


def test_pure_bryson_weights_differ_slightly(paper_cfg):
    """Pure Bryson (R = 1/sup(V)^2) scales R by 0.9025 against the paper's R = 1: Kc[2] moves
    by 1.3e-3, so the paper's printed Kc comes from its normalised weights (docs/model.md)."""
    kc = design(_with(paper_cfg, weighting="bryson")).Kc.ravel()
    np.testing.assert_allclose(kc, PAPER_KC, atol=2e-3)
    assert abs(kc[2] - PAPER_KC[2]) > 5e-4


def test_weights(d):
    np.testing.assert_allclose(np.diag(d.Q), [1.0, (9.5 / 3) ** 2, 1.0, (9.5 / 0.3) ** 2])
    assert d.R[0, 0] == 1.0


def test_prefilter_gives_unity_static_gain(d):
    n = d.model.A.shape[0]
    g = d.model.C @ np.linalg.solve(np.eye(n) - (d.model.A - d.model.B @ d.Kc), d.model.B)
    assert float(g[0, 0]) * d.Lc == pytest.approx(1.0, rel=1e-12)


def test_closed_loop_step_figures(d):
    cl = d.closed_loop
    assert cl.overshoot_pct <= 0.1
    assert cl.t95_ms <= 6.0
    assert cl.v_dev_peak_V <= 10.0
    t, f, _ = closed_loop_step(d.model, d.Kc, d.Lc, 10e-6, 400)
    assert f[-1] == pytest.approx(10e-6, rel=1e-4)


def test_kalman_from_covariances(d):
    # the DARE gain is the measurement-update gain; the predictor gain is A M
    A, Cy = d.model.A, d.Cy
    P = d.P_prior
    M = P @ Cy.T / (Cy @ P @ Cy.T + d.Rv).item()
    np.testing.assert_allclose(M, d.M, rtol=1e-9)
    np.testing.assert_allclose(d.predictor_gain, A @ d.M)
    # the prior covariance satisfies the filter Riccati equation
    resid = A @ (P - P @ Cy.T @ Cy @ P / (Cy @ P @ Cy.T + d.Rv).item()) @ A.T + d.Qw - P
    assert np.max(np.abs(resid)) < 1e-9 * np.max(np.abs(P))
    assert np.all(np.abs(d.estimator_poles()) < 1.0)
    # optimum estimation error: well below the raw measurement's 0.40 uN rms
    assert d.measurement_std_N == pytest.approx(0.398e-6, rel=1e-3)
    assert d.estimate_error_std_N == pytest.approx(2.548e-8, rel=1e-3)
    assert 1 - d.estimate_error_std_N / d.measurement_std_N > 0.90


def test_paper_kalman_preset_is_stable_and_suboptimal(paper_cfg, d):
    p = design(_with(paper_cfg, kalman="paper"))
    np.testing.assert_allclose(p.M.ravel(), [-0.11, 0.06, 0.0, -0.008])
    assert np.all(np.abs(p.estimator_poles()) < 1.0)
    assert p.estimate_error_std_N > d.estimate_error_std_N
    # for the optimal gain the general (Lyapunov/Joseph) covariance equals the DARE one
    prior, _ = estimator_covariances(d.model.A, d.Cy, d.optimal_M, d.Qw, d.Rv)
    np.testing.assert_allclose(prior, d.P_prior, rtol=1e-8)


def test_input_delay_augmentation(paper_cfg):
    base = published_model(paper_cfg.published_model)
    aug = with_input_delay(base, 2)
    assert aug.A.shape == (6, 6)
    assert aug.dc_gain() == pytest.approx(base.dc_gain(), rel=1e-12)
    # impulse reaches the output two samples later than without delay
    u = np.zeros(10)
    u[0] = 1.0

    def run(m):
        x = np.zeros((m.A.shape[0], 1))
        out = []
        for uk in u:
            out.append((m.C @ x).item())
            x = m.A @ x + m.B * uk
        return np.array(out)

    np.testing.assert_allclose(run(aug)[2:], run(base)[:-2], atol=1e-20)
    dd = design(_with(paper_cfg, transport_delay_samples=2))
    assert dd.closed_loop.t95_ms <= 6.0 and dd.closed_loop.overshoot_pct <= 0.1


AWARE = {"transport_delay_samples": 2, "amplifier_bandwidth_Hz": 1e4, "sensor_filter_Hz": 4e3}


def _run(A, B, rows, u):
    x = np.zeros((A.shape[0], 1))
    out = []
    for uk in u:
        out.append([(r @ x).item() for r in rows])
        x = A @ x + B * uk
    return np.array(out)


def test_augmented_plant_delay_amplifier_filter(paper_cfg):
    """The design model with the chain around eq 17: same DC gain; the force moves 2 samples
    later and, through the amplifier, by less in its first sample; the measurement lags the
    force through the filter and agrees with it at rest."""
    from gripperd.design import augmented_plant

    base = published_model(paper_cfg.published_model)
    plant, G, Cm, notes = augmented_plant(_with(paper_cfg, **AWARE), base)
    assert plant.A.shape == (4 + 1 + 2 + 2,) * 2 and len(notes) == 3
    assert plant.dc_gain() == pytest.approx(base.dc_gain(), rel=1e-9)
    u = np.ones(400)
    y = _run(plant.A, plant.B, [plant.C, Cm], u)
    y0 = _run(base.A, base.B, [base.C], u)[:, 0]
    assert np.all(y[:3, 0] == 0.0) and y[3, 0] > 0.0
    tau, ts = 1 / (2 * np.pi * 1e4), 5e-5
    first = 1 - tau / ts * (1 - np.exp(-ts / tau))  # the amplifier's mean over the first sample
    assert y[3, 0] == pytest.approx(first * y0[1], rel=1e-9)
    xs = np.linalg.solve(np.eye(plant.A.shape[0]) - plant.A, plant.B)
    assert abs(y[4, 1]) < abs(y[4, 0]) and (Cm @ xs).item() == pytest.approx((plant.C @ xs).item())
    # the input noise enters after the amplifier: no delay on it
    x = _run(plant.A, G, [plant.C], np.r_[1.0, np.zeros(5)])[:, 0]
    assert x[1] == pytest.approx((base.C @ base.B).item())


def test_aware_design_is_stable_and_the_paper_unchanged(paper_cfg, d):
    da = design(_with(paper_cfg, **AWARE))
    assert np.max(np.abs(da.estimator_poles())) < 1 and np.max(np.abs(da.controller_poles())) < 1
    assert not np.allclose(da.Cy[0, :4], da.model.C[0, :4] / da.sensitivity_N_per_V)
    np.testing.assert_allclose(d.Cy, d.model.C / d.sensitivity_N_per_V)  # the paper's: C / S_n
    assert da.closed_loop.t95_ms <= 6.0 and da.closed_loop.overshoot_pct <= 2.0
    # the factor on the input noise changes the gains, not the covariances reported
    dp = design(_with(paper_cfg, process_noise_factor=4.0))
    assert not np.allclose(dp.M, d.M) and np.allclose(dp.Qw, d.Qw)
