"""The simulated rig (drivers/sim.py), exercised through the HAL with fixed seeds."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from gripperd.config import Config, load_config
from gripperd.drivers import hal
from gripperd.drivers.sim import SimRig
from gripperd.physics import Actuator, published_model

ROOT = Path(__file__).parents[1]
FS = 20_000.0


@pytest.fixture(scope="module")
def cfg() -> Config:
    return load_config(ROOT / "config" / "paper.toml")


def with_sim(cfg: Config, **sim) -> Config:
    return cfg.model_copy(update={"sim": cfg.sim.model_copy(update=sim)})


def force_of(cfg: Config, vout: np.ndarray | float) -> np.ndarray | float:
    return (np.asarray(vout) - cfg.readout.offset_V) * cfg.sensing.sensitivity_N_per_V


def run(rig: SimRig, volts, ticks: int) -> list[float]:
    """``ticks`` loop iterations through the HAL (wait, read, write); returns the Vout samples.
    ``volts`` is a constant or a function of the tick index."""
    clock, readout, amp = rig.clock, rig.readout, rig.amplifier
    out = []
    for _ in range(ticks):
        k = clock.wait()
        out.append(readout.read_vout())
        amp.write_voltage(volts(k) if callable(volts) else volts)
    return out


def ramp(rate_V_per_s: float, v0: float, v1: float, k0: int):
    """Voltage ramp from v0 to v1 starting at tick k0."""
    step = math.copysign(rate_V_per_s / FS, v1 - v0)
    lo, hi = min(v0, v1), max(v0, v1)
    return lambda k: min(hi, max(lo, v0 + step * (k - k0)))


def era_modes_Hz(h: np.ndarray, order: int, rows: int = 60) -> np.ndarray:
    """Natural frequencies of an ERA (Ho-Kalman) realisation of the Markov parameters ``h``."""
    cols = len(h) - rows - 1
    h0 = np.array([h[i:i + cols] for i in range(rows)])
    h1 = np.array([h[i + 1:i + 1 + cols] for i in range(rows)])
    u, s, vt = np.linalg.svd(h0, full_matrices=False)
    sr = np.diag(1.0 / np.sqrt(s[:order]))
    a = sr @ u[:, :order].T @ h1 @ vt[:order].T @ sr
    poles = np.log(np.linalg.eigvals(a).astype(complex)) * FS
    return np.sort(np.abs(poles[poles.imag > 0]) / (2 * np.pi))


def test_hal_protocols_and_tick_semantics(cfg):
    rig = SimRig(cfg, noise_profile="none")
    r = rig.as_rig()
    assert isinstance(r, hal.Rig)
    assert isinstance(r.clock, hal.Clock) and isinstance(r.readout, hal.ForceReadout)
    assert isinstance(r.amplifier, hal.Amplifier)
    assert isinstance(r.interferometer, hal.Interferometer)
    assert not rig.amplifier.enabled and rig.amplifier.read_monitor() == 0.0
    assert [rig.clock.wait() for _ in range(3)] == [0, 1, 2]
    assert rig.clock.lateness_s() == 0.0 and rig.clock.period_s == pytest.approx(50e-6)
    assert rig.interferometer.status() == hal.InterferometerStatus.OK


def test_no_direct_feedthrough(cfg):
    """A write during tick k reaches the force at tick k+1, never at tick k (eq 17)."""
    rig = SimRig(cfg, noise_profile="none")
    rig.amplifier.enable()
    run(rig, ramp(2000.0, 0.0, 65.0, 0), 2000)
    assert rig.in_contact
    clock, readout, amp = rig.clock, rig.readout, rig.amplifier
    before = readout.read_vout()
    amp.write_voltage(75.0)  # written during the tick whose sample is ``before``
    assert readout.read_vout() == before and rig.applied_voltage_V == pytest.approx(65.0, abs=4e-3)
    clock.wait()
    assert rig.applied_voltage_V == pytest.approx(75.0, abs=4e-3)
    assert readout.read_vout() > before


def test_small_signal_response_matches_eq17(cfg):
    """Step +1 V in contact near 60 V through the HAL: DC gain and both modes are eq 17's."""
    rig = SimRig(cfg, noise_profile="none")
    rig.amplifier.enable()
    # the 80 um ball is touched at exactly 60 V: start just inside contact, so that the step is
    # a small-signal one (at exactly 60 V a step would be the touch itself)
    v0 = 60.5
    run(rig, ramp(2000.0, 0.0, v0, 0), 605 + 4000)
    assert rig.in_contact
    settled = force_of(cfg, run(rig, v0, 400))
    f0, u0 = float(np.mean(settled)), rig.amplifier.read_monitor()
    rig.amplifier.write_voltage(v0 + 1.0)
    u1 = rig.amplifier.read_monitor()
    response = np.concatenate([[settled[-1]], force_of(cfg, run(rig, v0 + 1.0, 1200))])
    gain = (float(np.mean(response[-200:])) - f0) / (u1 - u0)
    model = published_model(cfg.published_model)
    g17 = model.dc_gain()
    print(f"\nDC gain at {v0:g}->{v0 + 1:g} V: {gain:.5e} N/V, eq 17: {g17:.5e} N/V "
          f"({100 * (gain / g17 - 1):+.2f} %)")
    assert gain == pytest.approx(g17, rel=0.05)

    markov = np.diff(response)[:400]
    modes = era_modes_Hz(markov, order=4)
    expected = np.sort([f for f, _ in model.modes()])
    print(f"identified modes {modes} Hz, eq 17 {expected} Hz")
    assert len(modes) == 2
    np.testing.assert_allclose(modes, expected, rtol=0.03)


def test_static_tip_displacement_follows_nonlinear_theory(cfg):
    """Fig 4 scenario: no ball, interferometer on the actuated tip, 40 voltages 5..200 V."""
    rig = SimRig(cfg, noise_profile="none", ball_present=False, interferometer_target="actuated")
    act = Actuator(cfg.actuator)
    rig.amplifier.enable()
    worst = 0.0
    for v in np.linspace(0.0, 200.0, 41)[1:]:
        run(rig, float(v), 1200)  # 60 ms: > 20 time constants 2 M_a / sigma_a
        expected = float(act.tip_displacement(rig.amplifier.read_monitor()))
        got = rig.interferometer.read_displacement()
        worst = max(worst, abs(got / expected - 1))
    print(f"\nstatic tip displacement: max relative error {worst:.2e}")
    assert worst < 1e-3
    assert not rig.in_contact and rig.true_force_N == 0.0


def test_static_curve_polynomial_method(cfg):
    """u_of_v = "polynomial": the free plant rests on eq 9's curve (above its join, ~6.8 V)."""
    poly = cfg.model_copy(update={"actuator": cfg.actuator.model_copy(
        update={"u_of_v": "polynomial"})})
    rig = SimRig(poly, noise_profile="none", ball_present=False, interferometer_target="actuated")
    act = Actuator(poly.actuator)
    rig.amplifier.enable()
    worst = 0.0
    for v in (10.0, 30.0, 60.0, 120.0, 200.0):
        run(rig, v, 1200)
        expected = float(act.tip_displacement(rig.amplifier.read_monitor(), "polynomial"))
        worst = max(worst, abs(rig.actuator_tip_m / expected - 1))
    assert worst < 1e-3


def test_quasi_static_contact_force_and_calibration(cfg):
    rig = SimRig(cfg, noise_profile="none")
    g17 = published_model(cfg.published_model).dc_gain()
    assert rig.contact_voltage_V == pytest.approx(cfg.sim.contact_voltage_V, abs=1e-6)
    assert rig.static_force(59.0) == 0.0
    slope = (rig.static_force(60.05) - rig.static_force(60.0)) / 0.05
    assert slope == pytest.approx(g17, rel=2e-3)
    print(f"\nkappa = {rig.contact_gain_calibration:.4f} (physical dphi/dV at 60 V: "
          f"{rig.physical_contact_gain_N_per_V:.4e} N/V)")
    assert 1.0 < rig.contact_gain_calibration < 1.5
    # settled in contact at 70 V: force = phi(V), interferometer on the sensing arm sees F / k_b
    rig.amplifier.enable()
    run(rig, ramp(2000.0, 0.0, 70.0, 0), 700 + 4000)
    phi = rig.static_force(rig.amplifier.read_monitor())
    assert rig.true_force_N == pytest.approx(phi, rel=1e-6)
    assert force_of(cfg, rig.readout.read_vout()) == pytest.approx(phi, abs=4e-9)
    k_b = cfg.sensing.measured_tip_stiffness_N_per_m
    assert rig.interferometer.read_displacement() * k_b == pytest.approx(phi, rel=1e-9)
    # a smaller ball is touched later, and harder balls / gain_factor change the plant
    small = SimRig(with_sim(cfg, ball_diameter_m=78e-6), noise_profile="none")
    assert small.contact_voltage_V > 61.0
    act = Actuator(cfg.actuator)
    assert float(act.tip_displacement(small.contact_voltage_V)) == pytest.approx(
        rig.gap_m + 2e-6, rel=1e-5)
    double = SimRig(with_sim(cfg, gain_factor=2.0), noise_profile="none")
    assert double.static_force(80.0) == pytest.approx(2 * rig.static_force(80.0), rel=1e-12)


def test_contact_dynamics_is_the_hammerstein_eq17(cfg):
    """With the paper's noises, F(k) follows x+ = A17 x + B17 phi(V)/G17 exactly."""
    rig = SimRig(cfg, seed=3, noise_profile="paper")
    model = published_model(cfg.published_model)
    g17 = model.dc_gain()
    rig.amplifier.enable()
    run(rig, ramp(2000.0, 0.0, 64.0, 0), 640 + 100)
    assert rig.in_contact
    x = rig.contact_state
    c = model.C.ravel()
    assert float(c @ x) == pytest.approx(rig.true_force_N, rel=1e-9)
    worst = 0.0
    for k in range(2000):
        rig.amplifier.write_voltage(64.0 + 3.0 * math.sin(2 * math.pi * 300.0 * k / FS))
        rig.clock.wait()
        w = rig.static_force(rig.applied_voltage_V) / g17
        x = model.A @ x + model.B.ravel() * w
        worst = max(worst, abs(float(c @ x) - rig.true_force_N))
    assert rig.in_contact
    assert worst < 1e-15  # N


def test_determinism(cfg):
    def trace(seed: int) -> list[float]:
        rig = SimRig(cfg, seed=seed, noise_profile="paper")
        rig.amplifier.enable()
        return run(rig, ramp(2000.0, 0.0, 70.0, 0), 3000)

    a, b, c = trace(11), trace(11), trace(12)
    assert a == b
    assert a != c


def test_measurement_noise_statistics(cfg):
    n = 24_000
    rig = SimRig(cfg, seed=5, noise_profile="paper")
    vout = np.array(run(rig, 0.0, n))
    std = float(np.std(vout))
    print(f"\npaper profile: std(Vout) {std:.4e} V, sqrt(6.33e-5) {math.sqrt(6.33e-5):.4e} V")
    assert std == pytest.approx(math.sqrt(cfg.noise.measurement_variance_V2), rel=0.03)
    assert float(np.mean(vout)) == pytest.approx(cfg.readout.offset_V, abs=3e-4)

    rig = SimRig(cfg, seed=5, noise_profile="worst_case")
    std_N = float(np.std(force_of(cfg, run(rig, 0.0, n))))
    expected = cfg.noise.worst_case_peak_to_peak_N / cfg.noise.peak_to_peak_per_rms
    print(f"worst_case profile: std {std_N:.4e} N, expected {expected:.4e} N")
    assert std_N == pytest.approx(expected, rel=0.05)

    rig = SimRig(cfg, noise_profile="none")
    assert set(run(rig, 0.0, 100)) == {rig.readout.read_vout()}


def test_input_noise_reaches_the_actuator(cfg):
    rig = SimRig(cfg, seed=2, noise_profile="paper", ball_present=False)
    rig.amplifier.enable()
    applied = []
    for _ in range(20_000):
        rig.clock.wait()
        applied.append(rig.applied_voltage_V)
        rig.amplifier.write_voltage(60.0)
    applied = np.array(applied[10:])
    assert float(np.std(applied)) == pytest.approx(math.sqrt(cfg.noise.input_variance_V2),
                                                   rel=0.03)
    assert rig.amplifier.read_monitor() == pytest.approx(60.0, abs=2e-3)  # noise-free monitor


def test_amplifier_limits_nan_disable_and_slew(cfg):
    rig = SimRig(cfg, noise_profile="none")
    amp, clock = rig.amplifier, rig.clock
    assert amp.max_voltage_V == 200.0
    clock.wait()
    amp.write_voltage(150.0)  # disabled: nothing comes out
    clock.wait()
    assert rig.applied_voltage_V == 0.0 and amp.read_monitor() == 0.0
    amp.enable()
    for v in (1e3, math.inf, 250.0):
        amp.write_voltage(v)
        clock.wait()
        assert rig.applied_voltage_V == amp.max_voltage_V == amp.read_monitor()
    for v in (math.nan, -5.0, -math.inf):
        amp.write_voltage(v)
        clock.wait()
        assert rig.applied_voltage_V == 0.0
    amp.write_voltage(100.0)
    clock.wait()
    assert rig.applied_voltage_V == pytest.approx(100.0, abs=2e-3)
    amp.disable()
    assert not amp.enabled and amp.read_monitor() == 0.0
    clock.wait()
    assert rig.applied_voltage_V == 0.0

    slow = cfg.model_copy(update={"amplifier": cfg.amplifier.model_copy(
        update={"slew_V_per_s": 1e5})})  # 5 V per sample
    rig = SimRig(slow, noise_profile="none")
    rig.clock.wait()
    rig.amplifier.enable()
    rig.amplifier.write_voltage(100.0)
    levels = []
    for _ in range(25):
        rig.clock.wait()  # no further writes: the output keeps slewing to the command
        levels.append(rig.applied_voltage_V)
    steps = np.diff([0.0, *levels])
    assert np.all(steps <= 5.0 + 1e-9) and levels[-1] == pytest.approx(100.0, abs=2e-3)
    assert levels[0] == pytest.approx(5.0)


def test_adc_rails(cfg):
    hard = with_sim(cfg, gain_factor=3.0)
    rig = SimRig(hard, noise_profile="paper", seed=1)
    rig.amplifier.enable()
    vout = run(rig, ramp(2000.0, 0.0, 200.0, 0), 2000 + 200)
    assert rig.true_force_N / cfg.sensing.sensitivity_N_per_V + cfg.readout.offset_V > 5.5
    assert vout[-1] == cfg.readout.adc_max_V
    assert max(vout) == cfg.readout.adc_max_V

    drifting = with_sim(cfg, sensor_offset_drift_N_per_s=-1e-2)  # -2.25 V after 11.25 ms
    rig = SimRig(drifting, noise_profile="paper", seed=1)
    vout = run(rig, 0.0, 400)
    assert vout[-1] == cfg.readout.adc_min_V and min(vout) == cfg.readout.adc_min_V


@pytest.mark.parametrize("profile", ["none", "paper"])
def test_release_returns_to_free_motion(cfg, profile):
    rig = SimRig(cfg, seed=4, noise_profile=profile, interferometer_target="actuated")
    rig.amplifier.enable()
    run(rig, ramp(2000.0, 0.0, 80.0, 0), 800 + 400)
    assert rig.in_contact and rig.true_force_N > 20e-6
    k0 = rig.tick + 1
    trace = []
    for _ in range(800 + 4000):
        k = rig.clock.wait()
        trace.append((rig.readout.read_vout(), rig.true_force_N, rig.actuator_tip_m,
                      rig.interferometer.read_displacement(), rig.applied_voltage_V,
                      rig.in_contact))
        rig.amplifier.write_voltage(ramp(2000.0, 80.0, 0.0, k0)(k))
    data = np.array(trace, dtype=float)
    assert np.all(np.isfinite(data))
    assert not rig.in_contact and rig.true_force_N == 0.0
    released = int(np.argmin(data[:, 5]))  # first tick out of contact
    assert data[released, 4] <= rig.contact_voltage_V + 0.05
    assert abs(rig.actuator_tip_m) < 1e-9
    if profile == "none":
        assert rig.readout.read_vout() == pytest.approx(cfg.readout.offset_V, abs=1e-4)


def test_unknown_options_are_refused(cfg):
    with pytest.raises(ValueError):
        SimRig(cfg, noise_profile="loud")
    with pytest.raises(ValueError):
        SimRig(cfg, interferometer_target="ball")  # type: ignore[arg-type]
    with pytest.raises(ValueError):
        SimRig(with_sim(cfg, ball_diameter_m=120e-6))  # squeezed already at 0 V
