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
