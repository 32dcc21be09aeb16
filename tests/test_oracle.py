"""The Monte Carlo oracle: the truth plant's linearisation against its own tick, the LQG designed
on it through design.design_on, and the classification of the default's misses, on real draws
(two grips per draw, ~15 s in all)."""

import math

import numpy as np
import pytest

from gripperd.bounds import SPEC_BOUNDS, classify_misses, reachability_counts
from gripperd.design import (
    design,
    design_on,
    force_rate_weight,
    matched_force_rate_weight,
    nominal_plant,
    step_delay_s,
    weights,
)
from gripperd.drivers.truth import TruthRig
from gripperd.montecarlo import compare_with_oracle, oracle_plant, with_draw


def _nominal(cfg) -> dict[str, float]:
    """The draw that is the nominal truth plant (what draw_parameters returns, at the centre)."""
    tp = cfg.sim.truth
    return {"actuation_mode_Hz": tp.actuation_mode_Hz, "sensing_mode_Hz": tp.sensing_mode_Hz,
            "actuation_damping_ratio": tp.actuation_damping_ratio,
            "sensing_damping_ratio": tp.sensing_damping_ratio, "gain_factor": 1.0,
            "ball_stiffness_factor": 1.0, "sensing_stiffness_N_per_m": 6.48,
            "sensitivity_error": 0.0, "sensor_offset_drift_N_per_s": 0.0,
            "contact_voltage_V": 60.0}


def test_the_linearisation_is_the_truth_plants_tick(default_cfg):
    """Held at the grip point the linearisation predicts, and a 0.5 V step from there follows
    it to 1 % (the rest: the suspension's curvature over the step, the DAC's and ADC's steps)."""
    params = {**_nominal(default_cfg), "gain_factor": 0.9, "ball_stiffness_factor": 1.4,
              "sensitivity_error": 0.03, "contact_voltage_V": 59.0}
    cfg = with_draw(default_cfg, params)
    rig = TruthRig(cfg, seed=0, noise_profile="none")
    lin = rig.linearisation(10e-6)
    k_cal = cfg.sensing.measured_tip_stiffness_N_per_m

    def force() -> float:  # the interferometer force as the sensor's calibration reads it
        return k_cal * rig.sensing_tip_m / 1.03

    amp, wait = rig.amplifier, rig.clock.wait
    amp.enable()
    v0, vg = lin.operating_voltage_V, lin.grip_voltage_V
    for k in range(4000):
        amp.write_voltage(min(v0, 0.02 * k))
        wait()
    for _ in range(6000):
        wait()
    assert force() == pytest.approx(lin.contact_force_N, rel=2e-3)
    for k in range(4000):
        amp.write_voltage(v0 + (vg - v0) * min(1.0, k / 2000))
        wait()
    for _ in range(8000):
        wait()
    assert force() == pytest.approx(lin.grip_force_N, rel=2e-4)
    f0, vout0, held = force(), rig.readout.read_vout(), amp._target
    amp.write_voltage(vg + 0.5)
    dv = amp._target - held  # the DAC's step
    measured, vout = [], []
    for _ in range(300):
        wait()
        measured.append(force() - f0)
        vout.append(rig.readout.read_vout() - vout0)
    x = np.zeros((lin.A.shape[0], 1))
    predicted, predicted_vout = [], []
    for _ in range(300):
        x = lin.A @ x + lin.B * dv
        predicted.append(float((lin.C @ x)[0, 0]))
        predicted_vout.append(float((lin.Cm @ x)[0, 0]))
    scale = max(abs(v) for v in predicted)
    assert max(abs(a - b) for a, b in zip(measured, predicted, strict=True)) < 0.01 * scale
    # the 2-tick transport delay: nothing for two ticks, then the step
    assert abs(measured[1]) < 1e-6 * scale and abs(measured[2]) > 0.01 * scale
    scale_v = max(abs(v) for v in predicted_vout)
    assert max(abs(a - b) for a, b in zip(vout, predicted_vout, strict=True)) < 0.015 * scale_v
    assert lin.input_noise_variance_V2 == pytest.approx(0.0, abs=1e-6)  # noise "none": the DAC's
    assert lin.dc_gain() > 0.0 and len(lin.modes()) == 2


def test_design_on_the_nominal_plant_is_the_design(default_cfg):
    a, b = design(default_cfg), design_on(default_cfg, nominal_plant(default_cfg))
    assert np.array_equal(a.Kc, b.Kc) and np.array_equal(a.M, b.M) and a.Lc == b.Lc


def test_the_force_rate_weight_matches_the_configured_speed(default_cfg, paper_cfg):
    w = matched_force_rate_weight(default_cfg)
    p = nominal_plant(default_cfg).plant
    _, R = weights(default_cfg)
    import control

    def delay(Q):
        Kc = np.asarray(control.dlqr(p.A, p.B, Q, R)[0]).reshape(1, -1)
        from gripperd.design import prefilter

        return step_delay_s(p, Kc, prefilter(p, Kc))

    assert delay(force_rate_weight(p, w)) == pytest.approx(
        delay(nominal_plant(default_cfg).Q), rel=1e-6)
    with pytest.raises(ValueError, match="no force-rate weight"):
        matched_force_rate_weight(paper_cfg)  # eq 17 without a delay: no such weight


def test_the_oracle_designs_on_the_exact_plant(default_cfg):
    cfg = with_draw(default_cfg, _nominal(default_cfg))
    pm, lin = oracle_plant(cfg, matched_force_rate_weight(default_cfg))
    assert pm.plant.A.shape == (9, 9) and "exact truth plant" in pm.source
    assert np.max(np.abs(np.linalg.eigvals(pm.plant.A))) < 1.0
    # rescaled states, the same model: its DC gain per model volt is the linearisation's per
    # volt over du/dV at the grip voltage (~68.5 V, 8.5 V above V_in0)
    from gripperd.actuation import InputMap

    slope = InputMap(cfg).slope(lin.grip_voltage_V)
    assert pm.plant.dc_gain() == pytest.approx(lin.dc_gain() / slope, rel=1e-9)
    assert 1.1 < slope < 1.16 and 8.0 < lin.grip_voltage_V - lin.operating_voltage_V < 9.0


def test_classify_and_count():
    good = {b.figure: (b.limit * 0.5 if b.kind != "min" else b.limit + 1.0) for b in SPEC_BOUNDS}
    est = {**good, "estimate_error_max_N": 0.2e-6}
    both = {**est, "noise_reduction_pct": 89.0}
    runs = [good, est, both, {**good, "failed": "FORCE_LIMIT"}, est]
    floors = [good, est, {**good, "estimate_error_max_N": 0.16e-6}, good, {"failed": "x"}]
    classes = classify_misses(runs, floors)
    assert classes == [{}, {"est. max err": "unreachable"},
                       {"est. max err": "unreachable", "noise reduct.": "reachable"},
                       {"failed": "reachable"}, {"est. max err": "unmeasured"}]
    c = reachability_counts(classes)
    assert c["per_bound"]["estimate_error_max_N"] == {"missed": 3, "unreachable": 2,
                                                      "reachable": 0, "unmeasured": 1}
    assert c["missed_any"] == 4 and c["only_unreachable"] == 1 and c["some_reachable"] == 2
    assert c["pass_or_unreachable"] == 2 and c["n"] == 5


def test_a_low_damping_draw_is_out_of_reach_and_a_nominal_one_is_met(default_cfg):
    """Both arms' damping x0.5 (the bottom of the drawn range): the LQG that knows the plant
    exactly misses the estimate bound too, so the default's miss is classified unreachable;
    the nominal draw: both meet every bound, nothing to classify."""
    d = design(default_cfg)
    nominal = _nominal(default_cfg)
    low = {**nominal, "actuation_damping_ratio": nominal["actuation_damping_ratio"] * 0.5,
           "sensing_damping_ratio": nominal["sensing_damping_ratio"] * 0.5}
    r = compare_with_oracle(default_cfg, low, 1, d)
    assert r["oracle"]["calibrated"]["estimate_error_max_N"] > 0.15e-6
    assert "est. max err" in r["default"]["misses"]
    assert r["classes"]["est. max err"] == "unreachable"
    assert all(v in ("unreachable", "reachable") for v in r["classes"].values())
    # without a grip: the exact plant's Kalman error std over the raw measurement's is more
    # than 10 %, so no causal linear estimator reaches a 90 % noise reduction on this plant
    raw_std = math.sqrt(default_cfg.noise.measurement_variance_V2) \
        * default_cfg.sensing.sensitivity_N_per_V
    assert 1.0 - r["floors"]["kalman_std_N"] / raw_std < 0.90
    r = compare_with_oracle(default_cfg, nominal, 1, d)
    assert r["default"]["misses"] == [] and r["oracle"]["misses"] == [] and r["classes"] == {}
    assert 1.0 - r["floors"]["kalman_std_N"] / raw_std > 0.91
    assert math.isfinite(r["oracle"]["calibrated"]["t95_ms"])


@pytest.mark.slow
def test_the_study_prints_and_returns_the_classification(default_cfg):
    from gripperd.montecarlo import study_montecarlo

    r = study_montecarlo(default_cfg, 1, None, n=2, oracle=True)
    s = r.summary
    assert set(s["designs"]) == {"paper", "offset_free", "default", "oracle"}
    reach = s["reachability"]
    assert reach["n"] == 2 and set(reach["per_bound"]) == {b.figure for b in SPEC_BOUNDS}
    assert len(reach["floors"]["static_dV_V"]) == 2 and s["oracle_rate_weight"] > 0.0
    assert "all bounds met or out of reach" in r.text and "oracle" in r.text
    assert len(s["designs"]["oracle"]["figures"]) == 2
