"""The truth plant (drivers/truth.py): each element moves the measured response in the documented
direction and by the documented amount (fixed seeds, the simulated clock)."""

import math

import numpy as np
import pytest
import scipy.signal

from gripperd.drivers.sim import SimRig
from gripperd.drivers.truth import FlickerNoise, TruthRig
from gripperd.physics import published_model
from gripperd.safety import Fault
from gripperd.supervisor import State


def _truth(cfg, sim=None, **truth):
    s = cfg.sim.model_copy(update={"plant": "truth", **(sim or {}),
                                   "truth": cfg.sim.truth.model_copy(update=truth)})
    return cfg.model_copy(update={"sim": s})


@pytest.fixture(scope="module")
def cfg(paper_cfg):
    return _truth(paper_cfg)


def _hold(rig, volts, ticks):
    """Drive the amplifier at ``volts`` for ``ticks`` ticks; (readout force, ifm force) each."""
    amp, s_n = rig.amplifier, rig.cfg.sensing.sensitivity_N_per_V
    k_ifm, off = rig.cfg.sensing.measured_tip_stiffness_N_per_m, rig.cfg.readout.offset_V
    amp.enable()
    meas, ifm, applied = [], [], []
    for _ in range(ticks):
        rig.clock.wait()
        meas.append((rig.readout.read_vout() - off) * s_n)
        ifm.append(k_ifm * rig.interferometer.read_displacement())
        applied.append(rig.applied_voltage_V)
        amp.write_voltage(volts if not callable(volts) else volts())
    return np.array(meas), np.array(ifm), np.array(applied)


def _ramp_to(rig, v_end, ticks=700):
    v = [0.0]

    def nxt():
        v[0] = min(v_end, v[0] + v_end / (ticks - 100))
        return v[0]
    return _hold(rig, nxt, ticks)


def test_plant_selection(paper_cfg, cfg):
    assert type(SimRig(paper_cfg, noise_profile="none")) is SimRig
    assert isinstance(SimRig(cfg, noise_profile="none"), TruthRig)


def test_nominal_small_signal_gain_is_eq17s(cfg):
    """kappa makes the linearised contact at V_in0 eq 17's DC gain (eq 16's parameters: -18 %)."""
    rig = SimRig(cfg, noise_profile="none")
    g17 = published_model(cfg.published_model).dc_gain()
    slope = (rig.static_force(60.1) - rig.static_force(60.0)) / 0.1
    assert slope == pytest.approx(g17, rel=0.01)
    assert 1.2 < rig.force_calibration < 1.35


def test_gain_factor_scales_the_force(cfg):
    base = SimRig(cfg, noise_profile="none")
    strong = SimRig(_truth(cfg, {"gain_factor": 1.2}), noise_profile="none")
    # same touch voltage, 1.2 x the force coefficient: the suspension is deflected further at
    # the touch and stiffer, so the force per volt near V_in0 grows 15 %, not 20 %
    ratio = ((strong.static_force(61.0) - strong.static_force(60.0))
             / (base.static_force(61.0) - base.static_force(60.0)))
    assert ratio == pytest.approx(1.154, abs=0.01)


def test_two_coupled_masses_have_a_mode_eq17_lacks(cfg):
    """In contact: the in-phase mode between eq 17's two, and the ball's compression mode."""
    rig = SimRig(cfg, noise_profile="none")
    (f1, z1), (f2, _) = rig.contact_modes()
    assert 1775.5 < f1 < 1807.7 + 5 and 0.015 < z1 < 0.03
    assert f2 > 10_000.0  # the ball mode: not in eq 17 (modes 1775.5, 1807.7 Hz)
    fast = SimRig(_truth(cfg, actuation_mode_Hz=1775.5 * 1.123, sensing_mode_Hz=1807.7 * 1.123),
                  noise_profile="none")
    assert fast.contact_modes()[0][0] == pytest.approx(1.123 * f1, rel=0.01)
    soft = SimRig(_truth(cfg, {"ball_stiffness_factor": 0.5}), noise_profile="none")
    assert soft.contact_modes()[1][0] == pytest.approx(f2 / math.sqrt(2), rel=0.02)


def test_damping_ratio_sets_the_ringing(cfg):
    """Open-loop 1 V step in contact: the in-phase mode rings longer with half the damping."""
    def ring(c):
        rig = SimRig(c, noise_profile="none")
        _ramp_to(rig, 60.0)
        _, f, _ = _hold(rig, 61.0, 400)
        return np.std(f[200:]) / np.std(f[:200])
    nominal = ring(cfg)
    light = ring(_truth(cfg, actuation_damping_ratio=0.0162, sensing_damping_ratio=0.0087))
    assert light > 1.5 * nominal


def test_contact_is_unilateral_and_releases(cfg):
    rig = SimRig(cfg, noise_profile="none")
    _ramp_to(rig, 65.0, 800)
    assert rig.in_contact and rig.true_force_N > 4e-6
    forces = []
    for _ in range(400):  # drop to 40 V: the jaw leaves the ball, which never pulls
        rig.clock.wait()
        forces.append(rig.true_force_N)
        rig.amplifier.write_voltage(40.0)
    assert min(forces) >= 0.0 and not rig.in_contact and rig.true_force_N == 0.0
    assert rig.actuator_tip_m < rig.gap_m


def test_sensor_filter_delays_the_readout(cfg):
    """The MS3110 low-pass: the readout follows the interferometer ~1 tick later (2 poles at
    4 kHz: group delay sqrt(2)/(2 pi fc) = 56 us); without it they agree to the ADC's LSB."""
    def lag(c):
        rig = SimRig(c, noise_profile="none")
        _ramp_to(rig, 60.0)
        m, f, _ = _hold(rig, 65.0, 200)
        m, f = m - m[0], f - f[0]
        half = 0.5 * f[-1]
        return int(np.argmax(m > half)) - int(np.argmax(f > half)), np.max(np.abs(m - f))
    lag_on, diff_on = lag(cfg)
    lag_off, diff_off = lag(_truth(cfg, sensor_filter_Hz=0.0))
    lsb_N = 5.0 / (2**16 - 1) * cfg.sensing.sensitivity_N_per_V
    assert lag_off == 0 and diff_off <= lsb_N * 1.01
    assert lag_on in (1, 2) and diff_on > 20 * lsb_N


def test_adc_quantises_the_readout(cfg):
    rig = SimRig(cfg, seed=3)
    lsb = 5.0 / (2**16 - 1)
    m, _, _ = _hold(rig, 0.0, 100)
    codes = (m / cfg.sensing.sensitivity_N_per_V + cfg.readout.offset_V) / lsb
    assert np.allclose(codes, np.round(codes), atol=1e-6)


def test_sensitivity_error_scales_the_reading(cfg):
    """True S = S_n (1 + e): with e = +5 % the sensor reads the interferometer's force / 1.05."""
    rig = SimRig(_truth(cfg, sensitivity_error=0.05), noise_profile="none")
    _ramp_to(rig, 66.0, 1200)
    m, f, _ = _hold(rig, 66.0, 200)
    assert np.mean(m[-100:]) == pytest.approx(np.mean(f[-100:]) / 1.05, rel=2e-3)


def test_offset_drifts(cfg):
    rig = SimRig(_truth(cfg, {"sensor_offset_drift_N_per_s": 1e-6}), noise_profile="none")
    rig.amplifier.disable()
    m = []
    for _ in range(2001):
        rig.clock.wait()
        m.append((rig.readout.read_vout() - cfg.readout.offset_V) * cfg.sensing.sensitivity_N_per_V)
    assert m[2000] - m[0] == pytest.approx(0.1e-6, abs=5e-9)  # 1 uN/s for 0.1 s


def test_amplifier_bandwidth_and_transport_delay(cfg):
    """A 10 V command: 2 ticks later it reaches the actuator, first as the mean of a 10 kHz
    first-order rise over the tick (1 - (tau/T)(1 - exp(-T/tau)) = 0.696 of it)."""
    def applied(c):
        rig = SimRig(c, noise_profile="none", ball_present=False)
        return _hold(rig, 10.0, 6)[2]
    a = applied(cfg)
    assert list(a[:3]) == [0.0, 0.0, 0.0]  # written at tick 0: the plant sees it from tick 3
    tau, ts = 1.0 / (2 * math.pi * 1e4), 5e-5
    assert a[3] == pytest.approx(10.0 * (1 - tau / ts * (1 - math.exp(-ts / tau))), rel=1e-3)
    assert a[4] == pytest.approx(10.0, rel=0.05)
    b = applied(_truth(cfg, transport_delay_samples=0, amplifier_bandwidth_Hz=0.0))
    assert b[1] == pytest.approx(10.0, abs=0.01)


def test_noise_has_flicker_and_mains(cfg):
    """Jaws open, 0 V: the white variance of the paper, a 50 Hz line of the stated amplitude."""
    rig = SimRig(cfg, seed=7)
    m, _, _ = _hold(rig, 0.0, 2**15)
    v = m / cfg.sensing.sensitivity_N_per_V
    assert np.var(v) == pytest.approx(cfg.noise.measurement_variance_V2, rel=0.05)
    f, p = scipy.signal.periodogram(v * np.hanning(len(v)), fs=20_000, scaling="spectrum")
    amp_50 = math.sqrt(2 * p[np.argmin(abs(f - 50))] / np.mean(np.hanning(len(v))**2))
    assert amp_50 == pytest.approx(4e-4, rel=0.35)
    white = SimRig(_truth(cfg, measurement_mains_V=(), input_mains_V=()), seed=7)
    mw, _, _ = _hold(white, 0.0, 2**15)
    fw, pw = scipy.signal.periodogram((mw / cfg.sensing.sensitivity_N_per_V)
                                      * np.hanning(len(mw)), fs=20_000, scaling="spectrum")
    assert pw[np.argmin(abs(fw - 50))] < 0.1 * p[np.argmin(abs(f - 50))]


def test_noise_blocks_are_prepared_a_piece_per_tick(cfg):
    """Each noise block is computed during the block before it, at most one piece (a draw, a
    flicker process, a mains harmonic, a conversion) per tick, and is ready when its first tick
    comes; the noise is the same as when each block is computed at once."""
    spread, whole = SimRig(cfg, seed=5), SimRig(cfg, seed=5)
    pieces_per_tick = []
    inner = spread._pieces

    def counted():
        for done in inner:
            counted.n += 1
            yield done

    counted.n = 0
    spread._pieces = counted()
    for rig in (spread, whole):
        rig.amplifier.enable()
    out = {id(spread): [], id(whole): []}
    blocks = 6
    for k in range(blocks * 256 + 3):
        before = counted.n
        for rig in (spread, whole):
            if rig is whole:  # the block after the one in use: all of it, right now
                while not rig._noise_ready:
                    rig._noise_piece()
            rig.clock.wait()
            out[id(rig)].append((rig.readout.read_vout(), rig.interferometer.read_displacement(),
                                 rig._va))
            rig.amplifier.write_voltage(min(70.0, 0.05 * k))
        if k % 256 == 0:
            # the first tick of a block only swaps in the block prepared during the last one
            assert counted.n == before, f"tick {k}: the block was not ready"
        pieces_per_tick.append(counted.n - before)
    assert out[id(spread)] == out[id(whole)]
    assert max(pieces_per_tick) == 1
    # blocks 1..6 complete, 7 begun (ticks 1537, 1538); a block: per stream a draw, its flicker
    # processes, its mains harmonics, a conversion; the interferometer's draw; the hand-over
    per_block = 2 + sum(2 + len(spread._flicker[i].a) + len(spread._mains[i]) for i in (0, 1))
    assert per_block > 20
    assert sum(pieces_per_tick) == blocks * per_block + 2


def test_flicker_psd_is_one_over_f():
    """1/f: its PSD equals the white one at the corner and falls as 1/f (within 30 %)."""
    std, fs = math.sqrt(6.33e-5), 20_000.0
    gen = FlickerNoise(std, 10.0, fs, np.random.default_rng(0))
    x = np.concatenate([gen.block(256) for _ in range(2000)])
    f, p = scipy.signal.welch(x, fs=fs, nperseg=2**14)
    s_white = 2 * std**2 / fs
    for q in (3.0, 10.0, 30.0, 100.0):
        assert p[np.argmin(abs(f - q))] / s_white == pytest.approx(10.0 / q, rel=0.3)


def test_interferometer_uses_the_arms_true_stiffness(cfg):
    """The interferometer sees the true tip: the ball force is k_b / 6.48 of the engine's
    interferometer force (k_b = 6.44: -0.6 %)."""
    rig = SimRig(_truth(cfg, sensing_stiffness_N_per_m=6.44), noise_profile="none")
    _ramp_to(rig, 66.0, 1500)
    _hold(rig, 66.0, 200)
    ifm = cfg.sensing.measured_tip_stiffness_N_per_m * rig.sensing_tip_m
    assert rig.true_force_N / ifm == pytest.approx(6.44 / 6.48, rel=2e-3)


def test_supervisor_faults_when_the_ball_is_lost(default_cfg):
    """Unilateral contact in the loop: a ball that falls out during GRIP is seen (NO_CONTACT)."""
    from gripperd.harness import LockstepHarness

    b = LockstepHarness.build(default_cfg, 0)
    sup = b.engine.sup
    sup.cmd_grip(10e-6)
    b.run_until(lambda: sup.state == State.GRIP, 1.0, "GRIP")
    b.run(b.seconds(0.05))
    assert sup.state == State.GRIP and abs(b.rig.true_force_N - 10e-6) < 1e-6
    b.rig.remove_ball()
    b.run(b.seconds(0.05))
    assert sup.state == State.FAULT and sup.fault == Fault.NO_CONTACT
    assert b.rig.amplifier.enabled is False


def test_default_config_is_the_truth_plant_and_paper_is_the_design(default_cfg, paper_cfg):
    assert default_cfg.sim.plant == "truth" and paper_cfg.sim.plant == "design"
