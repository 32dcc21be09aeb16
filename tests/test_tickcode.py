"""The structured time update of the generated tick (gripperd/tickcode.py): what it finds in
the default design, that it reproduces the matrix product, and that the fused GRIP step written
with it follows the plain one to 1e-12 of each figure's scale over long runs."""

import math

import numpy as np
import pytest

from gripperd import gripstep, tickcode
from gripperd.actuation import InputMap
from gripperd.compensator import LqgCompensator
from gripperd.design import design
from gripperd.gripstep import build_grip_step
from gripperd.safety import SafetyChain


@pytest.fixture(scope="module")
def sim_design(default_cfg):
    """config/sim.toml's design: ten states (delay line, amplifier, filter, disturbance)."""
    return design(default_cfg)


def _rebuilt(d, plan):
    """The matrix [A | B] the plan's rows stand for (F = C x, Fn = C (A x + B u))."""
    A, B, C = d.model.A, d.model.B.ravel(), d.model.C.ravel()
    n = A.shape[0]
    out = np.hstack([A, B[:, None]]).copy()
    for j, k, rho, rows in plan.pairs:
        for i in rows:
            out[i, k] = out[i, j] * rho
    cx, cax = np.append(C, 0.0), np.append(C @ A, C @ B)
    for i, (alpha, beta, left) in plan.force_rows.items():
        out[i] = alpha * cx + beta * cax + left
    assert out.shape == (n, n + 1)
    return out


def test_the_default_design_has_the_structure_it_is_written_with(sim_design):
    d = sim_design
    plan = tickcode.plan_time_update(d)
    # the amplifier's mean output over the sample: x_amp + rho x_delay, read by the plant rows
    assert [(j, k, rows) for j, k, _, rows in plan.pairs] == [(4, 5, [0, 1, 2, 3])]
    # the sensor filter reads the plant through the force now and one sample on
    assert sorted(plan.force_rows) == [7, 8] and plan.plant == [0, 1, 2, 3]
    exact = np.hstack([d.model.A, d.model.B])
    np.testing.assert_allclose(_rebuilt(d, plan), exact, rtol=1e-13, atol=0.0)
    plain = tickcode.time_update(d, "u", plain=True)
    planned = tickcode.time_update(d, "u", force="F")
    assert tickcode.time_update_terms(planned) < tickcode.time_update_terms(plain)


def test_a_design_without_that_structure_is_the_plain_product(paper_cfg):
    d = design(paper_cfg)
    plan = tickcode.plan_time_update(d)
    assert not plan.pairs and not plan.force_rows
    assert tickcode.time_update(d, "u") == tickcode.time_update(d, "u", plain=True)


def test_ones_are_no_multiply_and_zeros_no_term():
    assert tickcode.dot([1.0, 0.0, -0.0, 2.5], ["a", "b", "c", "d"]) == "a + 2.5*d"
    assert tickcode.dot([0.0], ["a"]) == "0.0"


def _compare(runs, ref_runs):
    """Largest difference of each column relative to that column's scale in the reference."""
    a, b = np.array(runs), np.array(ref_runs)
    assert np.array_equal(np.isnan(a), np.isnan(b))  # NaN where the reference has NaN
    a, b = np.nan_to_num(a), np.nan_to_num(b)
    scale = np.max(np.abs(b), axis=0)
    scale[scale == 0.0] = 1.0
    return float(np.max(np.abs(a - b) / scale))


def test_the_structured_compensator_follows_the_plain_one(sim_design):
    d = sim_design
    fast, ref = LqgCompensator(d), LqgCompensator(d, plain=True)
    stage = d.gain_schedules[d.nominal_schedule].stages[0]
    for c in (fast, ref):
        c.set_gain(stage.M, stage.theta_min_input_V)
        c.reset(2.0)
    rng = np.random.default_rng(11)
    runs, ref_runs = [], []
    for k in range(20_000):
        y, r = float(rng.normal(0.0, 0.05)), float(rng.uniform(0.0, 20e-6))
        u1, u2 = fast.update(y, r), ref.update(y, r)
        applied = u2 if k % 5 else min(u2, 1.0)  # now and then a clamped input
        fast.predict(applied)
        ref.predict(applied)
        runs.append([u1, fast.force_estimate, *fast.state()])
        ref_runs.append([u2, ref.force_estimate, *ref.state()])
    assert _compare(runs, ref_runs) <= 1e-12


def test_the_fused_step_follows_the_plain_one(default_cfg, sim_design):
    """Tick by tick from the same state (the plain step is handed the structured one's state
    before each tick): the voltage, the next prior and the force estimate agree to 1e-12 of
    each figure's scale.  (Run free, two closed loops through the gain-error read of d part by
    rounding's worth within a few hundred ticks of these extreme references, as any two
    orderings of the sums would.)"""
    d = sim_design
    imap = InputMap(default_cfg)
    fused, plain = LqgCompensator(d), LqgCompensator(d, plain=True)
    counts = [[0, 0], [0, 0]]
    # the generated steps (the C step's time update is the plain product for either)
    steps = [build_grip_step(c, imap, SafetyChain(200.0, 2.0), counts=n, core="python")[0]
             for c, n in zip((fused, plain), counts, strict=True)]
    schedule = d.gain_schedules[d.nominal_schedule]
    rng = np.random.default_rng(5)
    v = 62.0
    runs, ref_runs = [], []
    scaled = 0
    for k in range(40_000):
        if k % 4000 == 0:  # the stages of the disturbance's gains, as after a reference change
            st = schedule.stages[min(k // 4000, len(schedule.stages) - 1)]
            for c in (fused, plain):
                c.set_gain(st.M, st.theta_min_input_V)
        y = float(rng.normal(0.0, 0.05)) + (-0.3 if k % 5000 < 400 else 0.0)
        r = float(rng.choice([rng.uniform(0, 20e-6), rng.uniform(-2e-3, 5e-3)], p=[0.9, 0.1]))
        plain.s[:], plain.g[:] = fused.s, fused.g
        scaled += abs(fused.g[0]) >= fused.g[3]
        v_ref = steps[1](y, r, v)
        v = steps[0](y, r, v)
        runs.append([v, *fused.s])
        ref_runs.append([v_ref, *plain.s])
    assert _compare(runs, ref_runs) <= 1e-12
    assert counts[0] == counts[1] and counts[0][0] > 0 and counts[0][1] > 0
    assert scaled > 1000  # d read as a gain error most of the time
    assert all(math.isfinite(x) for x in runs[-1])


def test_a_grip_on_the_truth_plant_is_the_same_with_either_form(default_cfg, monkeypatch):
    """The whole loop (supervisor, fused step, truth plant): the structured and the plain time
    update give the same grip to 1e-12 of each telemetry column's scale."""
    import functools

    from gripperd import engine
    from gripperd.harness import LockstepHarness
    from gripperd.supervisor import State

    outs = []
    for plain in (False, True):
        monkeypatch.setattr(engine, "LqgCompensator", functools.partial(LqgCompensator,
                                                                        plain=plain))
        b = LockstepHarness.build(default_cfg, 3)
        assert b.engine.comp.plain is plain
        b.engine.sup.cmd_grip(10e-6)
        b.run_until(lambda b=b: b.engine.sup.state == State.GRIP, 2.0, "GRIP")
        b.run(4000)
        outs.append(b.samples())
    names = [c for c in outs[0].dtype.names if c not in ("seq", "state")]
    got = np.column_stack([outs[0][c] for c in names])
    ref = np.column_stack([outs[1][c] for c in names])
    assert got.shape == ref.shape
    assert _compare(got, ref) <= 1e-12


@pytest.mark.parametrize("core", ["python", "c"])
def test_the_fused_step_stores_the_posterior_when_it_returns_nan(default_cfg, sim_design, core):
    """The posterior lives in locals; a non-finite control law leaves it in the state, as the
    composition of update and predict does (either core)."""
    if core == "c" and gripstep._gripcore is None:
        pytest.skip("gripperd._gripcore not built")
    d = sim_design
    comp = LqgCompensator(d)
    step, _, _ = build_grip_step(comp, InputMap(default_cfg), SafetyChain(200.0, 50.0),
                                 core=core)
    ref = LqgCompensator(d)
    comp.reset(1.0)
    ref.reset(1.0)
    assert math.isnan(step(0.01, float("nan"), 61.0))
    ref.update(0.01, float("nan"))
    assert comp.s[:comp.n] == ref.s[:ref.n]  # the posterior (NaN-free: r enters u only)
