"""The fused GRIP tick equals the composition of its pieces."""

import math

import numpy as np
import pytest

from gripperd.actuation import InputMap
from gripperd.compensator import LqgCompensator, MatrixCompensator
from gripperd.design import design
from gripperd.gripstep import build_grip_step
from gripperd.safety import SafetyChain


def _with(cfg, **fields):
    return cfg.model_copy(update={"design": cfg.design.model_copy(update=fields)})


@pytest.mark.parametrize("kind", ["static", "quadratic", "none"])
def test_fused_step_equals_composition(paper_cfg, kind):
    cfg = _with(paper_cfg, input_linearisation=kind)
    d = design(cfg)
    imap = InputMap(cfg)
    fused_comp = LqgCompensator(d)
    step, counts, _ = build_grip_step(fused_comp, imap, SafetyChain(200.0, 2.0))
    ref = MatrixCompensator(d)
    ref_safety = SafetyChain(200.0, 2.0)
    rng = np.random.default_rng(7)
    v_prev_f = v_prev_r = 60.0
    worst = 0.0
    for _ in range(10_000):
        y = float(rng.normal(0.0, 0.05))
        # references that drive the map beyond V_max and below 0 now and then
        r = float(rng.choice([rng.uniform(0, 20e-6), rng.uniform(-2e-3, 5e-3)], p=[0.9, 0.1]))
        vf = step(y, r, v_prev_f)
        u = ref.update(y, r)
        vr = ref_safety.apply(imap.voltage(u), v_prev_r)
        ref.predict(imap.equivalent(vr))
        worst = max(worst, abs(vf - vr), abs(fused_comp.s[4] - ref.force_estimate) / 1e-6,
                    float(np.max(np.abs(np.array(fused_comp.s[:4]) - ref.x.ravel()))))
        v_prev_f, v_prev_r = vf, vr
    assert worst < 1e-9
    assert counts == [ref_safety.clamped, ref_safety.slewed]
    assert counts[0] > 0 and counts[1] > 0  # both limits were exercised


def test_nonfinite_returns_nan(paper_cfg):
    d = design(paper_cfg)
    step, _, _ = build_grip_step(LqgCompensator(d), InputMap(paper_cfg),
                                 SafetyChain(200.0, 50.0))
    assert math.isnan(step(float("nan"), 1e-5, 60.0))
    assert math.isnan(step(0.0, float("inf"), 60.0))
