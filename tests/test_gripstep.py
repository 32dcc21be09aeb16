"""The fused GRIP tick equals the composition of its pieces."""

import math

import numpy as np
import pytest

from gripperd import gripstep, studies
from gripperd.actuation import InputMap
from gripperd.compensator import LqgCompensator, MatrixCompensator
from gripperd.design import GAIN_ERROR_BOUNDS, design
from gripperd.gripstep import build_grip_step
from gripperd.safety import SafetyChain


def _with(cfg, **fields):
    return cfg.model_copy(update={"design": cfg.design.model_copy(update=fields)})


@pytest.fixture(params=["python", "c"])
def core(request):
    """Each GRIP step: the generated one and the C one (gripperd/_gripcore.c)."""
    if request.param == "c" and gripstep._gripcore is None:
        pytest.skip("gripperd._gripcore not built")
    return request.param


@pytest.mark.parametrize(("kind", "offset_free"), [("static", False), ("quadratic", False),
                                                   ("none", False), ("static", True)])
def test_fused_step_equals_composition(paper_cfg, kind, offset_free, core):
    cfg = _with(paper_cfg, input_linearisation=kind)
    if offset_free:  # five states, the gain-error disturbance and its stages
        cfg = studies.offset_free(cfg)
    d = design(cfg)
    n = d.model.A.shape[0]
    imap = InputMap(cfg)
    fused_comp = LqgCompensator(d)
    step, counts, _ = build_grip_step(fused_comp, imap, SafetyChain(200.0, 2.0), core=core)
    ref = MatrixCompensator(d)
    if offset_free:  # the first, fastest stage of the disturbance's gains
        first = d.gain_schedules[d.nominal_schedule].stages[0]
        fused_comp.set_gain(first.M, first.theta_min_input_V)
        ref.set_gain(first.M, first.theta_min_input_V)
    ref_safety = SafetyChain(200.0, 2.0)
    rng = np.random.default_rng(7)
    v_prev_f = v_prev_r = 60.0
    worst = 0.0
    scaled = bounded = 0
    for k in range(10_000):
        # now and then a sensor far off the model, so an offset-free d runs into its bounds
        y = float(rng.normal(0.0, 0.05)) + (-0.3 if k % 2000 < 300 else 0.0)
        # references that drive the map beyond V_max and below 0 now and then
        r = float(rng.choice([rng.uniform(0, 20e-6), rng.uniform(-2e-3, 5e-3)], p=[0.9, 0.1]))
        vf = step(y, r, v_prev_f)
        u = ref.update(y, r)
        vr = ref_safety.apply(imap.voltage(u), v_prev_r)
        scaled += ref.theta is not None
        bounded += ref.theta in GAIN_ERROR_BOUNDS
        ref.predict(imap.equivalent(vr))
        worst = max(worst, abs(vf - vr), abs(fused_comp.s[n] - ref.force_estimate) / 1e-6,
                    float(np.max(np.abs(np.array(fused_comp.s[:n]) - ref.x.ravel()))))
        v_prev_f, v_prev_r = vf, vr
    assert worst < 1e-9
    assert counts == [ref_safety.clamped, ref_safety.slewed]
    assert counts[0] > 0 and counts[1] > 0  # both limits were exercised
    if offset_free:  # d read as a gain error, theta within and at its bounds
        assert scaled > 1000 and 0 < bounded < scaled


def test_nonfinite_returns_nan(paper_cfg, core):
    d = design(paper_cfg)
    step, _, _ = build_grip_step(LqgCompensator(d), InputMap(paper_cfg),
                                 SafetyChain(200.0, 50.0), core=core)
    assert math.isnan(step(float("nan"), 1e-5, 60.0))
    assert math.isnan(step(0.0, float("inf"), 60.0))
