"""Supervisor states, commands and the safety chain, driven tick by tick with synthetic Vout."""

import math

import pytest
from hypothesis import given
from hypothesis import strategies as st

from gripperd.compensator import LqgCompensator
from gripperd.design import design
from gripperd.safety import Fault, SafetyChain
from gripperd.supervisor import CommandError, State, Supervisor


class FakeAmp:
    max_voltage_V = 200.0

    def __init__(self):
        self.enabled = False
        self.written: list[float] = []

    def enable(self):
        self.enabled = True

    def disable(self):
        self.enabled = False

    def write_voltage(self, v):
        self.written.append(v)

    def read_monitor(self):
        return math.nan


@pytest.fixture()
def sup(paper_cfg):
    return Supervisor(paper_cfg, LqgCompensator(design(paper_cfg)), FakeAmp())


def run(sup, ticks, vout=2.25):
    return [sup.tick(vout) for _ in range(ticks)]


def test_starts_idle_at_zero(sup):
    assert sup.state == State.IDLE and not sup.amp.enabled
    assert run(sup, 10) == [0.0] * 10


def test_tare_averages_vout(sup):
    sup.cmd_tare()
    assert sup.state == State.TARE
    run(sup, sup.tare_ticks, vout=2.3)
    assert sup.state == State.IDLE and sup.tared
    assert sup.tare_V == pytest.approx(2.3)


def test_grip_sequence_tare_approach_bumpless_grip(sup, paper_cfg):
    sup.cmd_grip(10e-6)
    assert sup.state == State.TARE  # never tared: tare first
    run(sup, sup.tare_ticks)
    assert sup.state == State.APPROACH and sup.amp.enabled
    volts = []
    while sup.state == State.APPROACH:
        volts.append(sup.tick(2.25))
        assert len(volts) < 10_000
    steps = [b - a for a, b in zip(volts, volts[1:], strict=False)]
    assert max(steps) <= sup.approach_step + 1e-12
    assert volts[-1] == paper_cfg.design.operating_voltage_V
    assert sup.state == State.GRIP
    # bumpless: the first closed-loop voltage moves from V0 by the reference step's
    # feed-forward only (Lc r), not by an estimator transient
    first = sup.tick(2.25)
    lc_step = sup.comp.design.Lc * 10e-6
    assert abs(first - 60.0) <= lc_step * 1.05


@pytest.mark.parametrize("bad", [math.nan, math.inf, -1e-6, 0.0, 150e-6, "10"])
def test_bad_force_is_refused_and_changes_nothing(sup, bad):
    with pytest.raises(CommandError):
        sup.cmd_grip(bad)
    assert sup.state == State.IDLE and sup.target == 0.0


def test_setpoint_only_while_gripping(sup):
    with pytest.raises(CommandError, match="only while gripping"):
        sup.cmd_setpoint(5e-6)


def test_estop_latches_zero_volts(sup):
    sup.cmd_grip(10e-6)
    run(sup, sup.tare_ticks + 200)
    assert sup.state == State.APPROACH and sup.v_cmd > 0
    sup.cmd_estop()
    assert sup.state == State.ESTOP and not sup.amp.enabled and sup.amp.written[-1] == 0.0
    assert run(sup, 5) == [0.0] * 5
    with pytest.raises(CommandError, match="reset first"):
        sup.cmd_grip(5e-6)
    sup.cmd_reset()
    assert sup.state == State.IDLE
    with pytest.raises(CommandError, match="nothing to reset"):
        sup.cmd_reset()


@pytest.mark.parametrize(("vout", "fault"), [(math.nan, Fault.NONFINITE),
                                             (5.0, Fault.SENSOR_SATURATED),
                                             (0.0, Fault.SENSOR_SATURATED)])
def test_sensor_faults(sup, vout, fault):
    sup.cmd_grip(10e-6)
    run(sup, sup.tare_ticks + 100)
    assert sup.tick(vout) == 0.0
    assert sup.state == State.FAULT and sup.fault == fault and not sup.amp.enabled


def test_force_limit_faults_in_grip(sup, paper_cfg):
    sup.cmd_grip(10e-6)
    while sup.state != State.GRIP:
        sup.tick(2.25)
    # a raw reading beyond F_max plus ten noise standard deviations trips at once
    assert sup.f_max_raw > paper_cfg.limits.force_max_N
    big = 2.25 + 1.05 * sup.f_max_raw / paper_cfg.sensing.sensitivity_N_per_V
    assert big < 5.0 - paper_cfg.readout.saturation_margin_V
    assert sup.tick(big) == 0.0
    assert sup.state == State.FAULT and sup.fault == Fault.FORCE_LIMIT


def test_release_ramps_down_then_idle(sup):
    sup.cmd_grip(10e-6)
    while sup.state != State.GRIP:
        sup.tick(2.25)
    run(sup, 100)
    sup.cmd_release()
    volts = []
    while sup.state == State.RELEASE:
        volts.append(sup.tick(2.25))
    assert volts[-1] == 0.0 and all(b <= a for a, b in zip(volts, volts[1:], strict=False))
    assert sup.state == State.IDLE and not sup.amp.enabled


def test_move_and_hold_voltage(sup):
    sup.cmd_tare()
    run(sup, sup.tare_ticks)
    sup.cmd_move(30.0)
    run(sup, 1000)
    assert sup.state == State.APPROACH and sup.v_cmd == 30.0
    with pytest.raises(CommandError):
        sup.cmd_move(250.0)
    with pytest.raises(CommandError, match="only while gripping"):
        sup.cmd_hold_voltage(1.0)


@given(v=st.floats(allow_nan=True, allow_infinity=True, width=64),
       prev=st.floats(min_value=0.0, max_value=200.0))
def test_safety_chain_never_leaves_limits(v, prev):
    chain = SafetyChain(v_max=200.0, slew_per_tick=50.0)
    out = chain.apply(v, prev)
    if not math.isfinite(v):
        assert math.isnan(out)
    else:
        assert 0.0 <= out <= 200.0
        assert abs(out - prev) <= 50.0 + 1e-9
