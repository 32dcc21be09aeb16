"""The fused GRIP tick in C (gripperd/_gripcore.c) against the generated Python step: bit for bit
with the plain time update, tick by tick (voltage, state, force estimate, gain-error memory,
safety counters), over the designs and input maps; bad lists refused, nothing changed."""

import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from gripperd import gripstep, studies
from gripperd.actuation import InputMap
from gripperd.compensator import LqgCompensator
from gripperd.design import design
from gripperd.gripstep import build_c_grip_step, build_grip_step, step_lists
from gripperd.safety import SafetyChain

pytestmark = pytest.mark.skipif(gripstep._gripcore is None, reason="gripperd._gripcore not built")


def _with(cfg, **fields):
    return cfg.model_copy(update={"design": cfg.design.model_copy(update=fields)})


def _bits(xs):
    return [float(x).hex() for x in xs]


def _pair(cfg, offset_free=False):
    """Two plain compensators of one design, the generated step on one, the C step on the
    other, each with its own counters."""
    d = design(cfg)
    imap = InputMap(cfg)
    out = []
    for core in ("python", "c"):
        comp = LqgCompensator(d, plain=True)
        if offset_free:  # the first stage of the disturbance's gains: theta in play
            first = d.gain_schedules[d.nominal_schedule].stages[0]
            comp.set_gain(first.M, first.theta_min_input_V)
        step, counts, _ = build_grip_step(comp, imap, SafetyChain(200.0, 2.0), core=core)
        out.append((comp, step, counts))
    return d, out


def _inputs(rng, k):
    # now and then a sensor far off the model (an offset-free d into its bounds), references
    # beyond V_max and below 0
    y = float(rng.normal(0.0, 0.05)) + (-0.3 if k % 2000 < 300 else 0.0)
    r = float(rng.choice([rng.uniform(0, 20e-6), rng.uniform(-2e-3, 5e-3)], p=[0.9, 0.1]))
    return y, r


@pytest.mark.parametrize(("kind", "offset_free"), [("static", False), ("quadratic", False),
                                                   ("none", False), ("static", True)])
def test_the_c_step_is_the_generated_step_bit_for_bit(paper_cfg, kind, offset_free):
    cfg = _with(paper_cfg, input_linearisation=kind)
    if offset_free:
        cfg = studies.offset_free(cfg)
    d, ((cp, sp, kp), (cc, sc, kc)) = _pair(cfg, offset_free)
    assert type(sp).__name__ == "function" and type(sc).__name__ == "builtin_function_or_method"
    rng = np.random.default_rng(11)
    vp = vc = 60.0
    scaled = 0
    for k in range(6000):
        y, r = _inputs(rng, k)
        vp, vc = sp(y, r, vp), sc(y, r, vc)
        assert vp.hex() == vc.hex(), k
        assert _bits(cp.s) == _bits(cc.s), k
        assert _bits(cp.g[:1]) == _bits(cc.g[:1]), k
        assert kp == kc, k
        scaled += bool(offset_free and abs(cc.g[0]) >= cc.g[3])
    assert kc[0] > 0 and kc[1] > 0  # both limits exercised
    if offset_free:
        assert scaled > 1000  # theta in play
    if kind == "static":  # the table's both branches and its top were used
        assert max(abs(x) for x in cc.s[:d.model.A.shape[0]]) > 0


def test_the_build_under_test_is_the_one_asked_for():
    """``GRIPPERD_GRIP_CORE_LIB`` (the sanitizer build of make gripcore-san) is what runs."""
    lib = os.environ.get("GRIPPERD_GRIP_CORE_LIB")
    if lib:
        assert os.path.samefile(gripstep._gripcore.__file__, lib)
    assert ("python" if os.environ.get("GRIPPERD_GRIP_CORE") == "python"
                             else "c") == gripstep.CORE


def test_the_environment_selects_the_generated_step():
    """``GRIPPERD_GRIP_CORE=python``: the supervisor's step is the generated one."""
    code = ("from gripperd import gripstep; from gripperd.harness import LockstepHarness; "
            "from gripperd.config import load_config; "
            "h = LockstepHarness.build(load_config('config/sim.toml'), 0); "
            "print(gripstep.CORE, type(h.engine.sup._grip_step).__name__)")
    env = {**os.environ, "GRIPPERD_GRIP_CORE": "python"}
    env.pop("GRIPPERD_GRIP_CORE_LIB", None)
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True,
                         cwd=Path(__file__).resolve().parents[1], timeout=120)
    assert out.returncode == 0, out.stderr[-800:]
    assert out.stdout.split() == ["python", "function"]


def test_a_gain_switched_in_place_is_read_the_next_tick(paper_cfg):
    d, ((cp, sp, _), (cc, sc, _)) = _pair(_with(paper_cfg, input_linearisation="static"))
    rng = np.random.default_rng(3)
    vp = vc = 60.0
    for k in range(400):
        if k == 200:  # the gain stage switched: both compensators, in place
            for comp in (cp, cc):
                comp.set_gain(np.asarray(comp.m) * 0.5, math.inf)
        y, r = _inputs(rng, k)
        vp, vc = sp(y, r, vp), sc(y, r, vc)
        assert vp.hex() == vc.hex() and _bits(cp.s) == _bits(cc.s), k


def test_a_non_finite_control_leaves_the_posterior_as_the_python_step_does(paper_cfg):
    d, ((cp, sp, _), (cc, sc, _)) = _pair(_with(paper_cfg, input_linearisation="static"))
    n = d.model.A.shape[0]
    for step in (sp, sc):
        step(0.01, 10e-6, 60.0)
    vp, vc = sp(math.nan, 10e-6, 60.0), sc(math.nan, 10e-6, 60.0)
    assert math.isnan(vp) and math.isnan(vc)
    assert _bits(cp.s[:n]) == _bits(cc.s[:n]) and all(math.isnan(x) for x in cc.s[:n])


def test_the_c_step_is_what_build_grip_step_returns_by_default(paper_cfg):
    d = design(paper_cfg)
    comp = LqgCompensator(d)
    step, _, source = build_grip_step(comp, InputMap(paper_cfg), SafetyChain(200.0, 2.0))
    assert (type(step).__name__ == "builtin_function_or_method") == (gripstep.CORE == "c")
    assert source.startswith("def step(")  # the generated reference, either way
    for core in ("python", "c"):  # each works on the compensator's own lists
        s, m, g = step_lists(build_grip_step(comp, InputMap(paper_cfg), SafetyChain(200.0, 2.0),
                                             core=core)[0])
        assert s is comp.s and m is comp.m and g is comp.g


def test_bad_lists_are_refused_and_nothing_changes(paper_cfg):
    d = design(paper_cfg)
    imap, safety = InputMap(paper_cfg), SafetyChain(200.0, 2.0)
    n = d.model.A.shape[0]
    comp = LqgCompensator(d, plain=True)
    counts = [0, 0]
    with pytest.raises(TypeError, match="counts"):
        build_c_grip_step(comp, imap, safety, counts=[0])
    comp.s.append(0.0)  # longer is allowed; shorter is not
    comp.s.pop()
    step = build_c_grip_step(comp, imap, safety, counts)
    step(0.01, 10e-6, 60.0)
    before = (_bits(comp.s), list(counts), _bits(comp.g[:1]))
    comp.s[3] = "3"  # not a number
    with pytest.raises(TypeError):
        step(0.01, 10e-6, 60.0)
    comp.s[3] = float.fromhex(before[0][3])
    assert (_bits(comp.s), list(counts), _bits(comp.g[:1])) == before
    gain = comp.m[2]
    comp.m[2] = None  # a gain that is not a number
    with pytest.raises(TypeError):
        step(0.01, 10e-6, 60.0)
    comp.m[2] = gain
    assert (_bits(comp.s), list(counts), _bits(comp.g[:1])) == before
    with pytest.raises(TypeError):
        step(0.01, "r", 60.0)
    assert _bits(comp.s) == before[0]
    with pytest.raises(TypeError, match="3 arguments"):
        step(0.01, 10e-6)
    del comp.s[n]
    with pytest.raises(ValueError, match="shortened"):
        step(0.01, 10e-6, 60.0)
    assert _bits(comp.s) == before[0][:n]


_plain = st.floats(-1.0, 1.0)
_any = st.floats(allow_nan=True, allow_infinity=True)
_tick = st.tuples(st.one_of(_plain, _any), st.one_of(st.floats(-5e-3, 5e-3), _any),
                  st.one_of(st.floats(0.0, 200.0), _any))


@pytest.fixture(scope="module")
def fuzz_designs(paper_cfg):
    out = {}
    for kind in ("static", "quadratic", "none"):
        cfg = _with(paper_cfg, input_linearisation=kind)
        out[kind] = (design(cfg), InputMap(cfg))
    cfg = studies.offset_free(_with(paper_cfg, input_linearisation="static"))
    out["offset-free"] = (design(cfg), InputMap(cfg))
    return out


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow,
                                                                  HealthCheck.function_scoped_fixture])
@given(kind=st.sampled_from(["static", "quadratic", "none", "offset-free"]),
       ticks=st.lists(_tick, min_size=1, max_size=40))
def test_any_inputs_the_same_as_the_python_step_or_a_voltage_within_limits(fuzz_designs, kind,
                                                                           ticks):
    """Any inputs (NaN, infinities, huge values): where the Python step answers, the C step's
    answer and state are the same bits; where it raises (floor of an infinite map argument,
    theta = d / 0), the C step gives NaN or a voltage within [0, v_max]."""
    d, imap = fuzz_designs[kind]
    safety = SafetyChain(200.0, 2.0)
    comps, steps, counts = [], [], []
    for core in ("python", "c"):
        comp = LqgCompensator(d, plain=True)
        if kind == "offset-free":
            first = d.gain_schedules[d.nominal_schedule].stages[0]
            comp.set_gain(first.M, first.theta_min_input_V)
        step, cnt, _ = build_grip_step(comp, imap, safety, core=core)
        comps.append(comp)
        steps.append(step)
        counts.append(cnt)
    for y, r, v_prev in ticks:
        vc = steps[1](y, r, v_prev)
        try:
            vp = steps[0](y, r, v_prev)
        except (OverflowError, ZeroDivisionError, ValueError):
            assert math.isnan(vc) or 0.0 <= vc <= 200.0 or not 0.0 <= v_prev <= 200.0
            return
        assert vp.hex() == vc.hex()  # (every NaN's hex is "nan")
        assert _bits(comps[0].s) == _bits(comps[1].s)
        assert counts[0] == counts[1]
        if not math.isnan(vc) and 0.0 <= v_prev <= 200.0:  # (the slew follows a v_prev)
            assert 0.0 <= vc <= 200.0
