"""The generated scalar tick equals the plain matrix form."""

import numpy as np
import pytest

from gripperd.compensator import LqgCompensator, MatrixCompensator
from gripperd.design import design


def _with(cfg, **fields):
    return cfg.model_copy(update={"design": cfg.design.model_copy(update=fields)})


@pytest.mark.parametrize(("kalman", "delay", "offset_free"),
                         [("dare", 0, "none"), ("paper", 0, "none"), ("dare", 2, "none"),
                          ("dare", 0, "disturbance_observer")])
def test_scalar_tick_equals_matrix_form(paper_cfg, kalman, delay, offset_free):
    d = design(_with(paper_cfg, kalman=kalman, transport_delay_samples=delay,
                     offset_free=offset_free))
    fast, ref = LqgCompensator(d), MatrixCompensator(d)
    rng = np.random.default_rng(1234)
    y = rng.normal(0.0, 0.05, 10_000)          # Vout deviations, volts
    r = rng.uniform(0.0, 20e-6, 10_000)        # references, newtons
    clamp = rng.uniform(-12.0, 12.0, 10_000)   # the safety chain may apply a different voltage
    worst = 0.0
    for k in range(10_000):
        u1 = fast.update(float(y[k]), float(r[k]))
        u2 = ref.update(float(y[k]), float(r[k]))
        worst = max(worst, abs(u1 - u2) / max(1.0, abs(u2)),
                    abs(fast.force_estimate - ref.force_estimate) / 1e-6)
        applied = min(u1, clamp[k]) if k % 3 == 0 else u1
        fast.predict(applied)
        ref.predict(applied)
        x_fast = np.array(fast.state())
        worst = max(worst, float(np.max(np.abs(x_fast - ref.x.ravel()))
                                 / max(1.0, float(np.max(np.abs(ref.x))))))
    assert worst < 1e-12


def test_bumpless_reset_is_the_steady_state(paper_cfg):
    d = design(paper_cfg)
    c = LqgCompensator(d)
    c.reset(3.0)
    x = np.array(c.state())
    np.testing.assert_allclose(d.model.A @ x + d.model.B.ravel() * 3.0, x, atol=1e-12)
    # at that steady state with a consistent measurement, the update changes nothing
    y = (d.Cy @ x).item()
    c.update(y, 0.0)
    np.testing.assert_allclose(np.array(c.state()), x, atol=1e-15)
    assert c.force_estimate == pytest.approx((d.model.C @ x).item(), rel=1e-12)


def test_generated_tick_shows_in_tracebacks(sim_cfg):
    """The generated source is registered with linecache: a traceback names the line."""
    import traceback

    from gripperd.compensator import LqgCompensator as Comp
    from gripperd.design import design as make_design

    comp = Comp(make_design(sim_cfg))
    try:
        comp.update(None, 0.0)  # type: ignore[arg-type]
    except TypeError:
        text = traceback.format_exc()
    assert "<gripperd-lqg-tick-" in text
    assert "e = y - (" in text  # the generated line itself, not just its number


def test_show_tick_prints_both_generated_functions(capsys):
    from gripperd.cli import main

    assert main(["design", "--show-tick"]) == 0
    out = capsys.readouterr().out
    assert "def update(" in out and "def predict(" in out and "def step(" in out
    assert out.count("u = -(") == 2  # the control law, once in each, from one builder
    compile(out, "<shown>", "exec")  # what is shown is the code that runs: valid Python
