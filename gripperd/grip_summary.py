"""The acceptance figures of one recorded grip, and their text beside the bounds.

``step_summary`` measures the closed-loop table (gripperd/bounds.py) on the telemetry of a grip
(the interferometer force stands for the true force); ``format_step`` prints it.  Used by
`gripperd simulate`, the studies and `gripperctl plot`, on simulated and bench recordings alike.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from gripperd.actuation import InputMap
from gripperd.bounds import SPEC_BOUNDS, Bound
from gripperd.config import Config
from gripperd.design import Design, estimator_covariances
from gripperd.metrics import lowpass_force, noise_reduction, overshoot_pct, step_figures
from gripperd.supervisor import State


def expected_std_at(d: Design, imap: InputMap, volts: float) -> float:
    """The running filter's predicted estimate-error std when the plant sits at ``volts``.

    The input noise is a voltage noise; in the model's input coordinate it is worth
    du/dV = imap.slope(V) times more (the electrostatic force grows ~V), so the process noise
    at the grip voltage is larger than at V_in0, where the design's optimum is computed.
    """
    _, post = estimator_covariances(d.model.A, d.Cy, d.M, d.Qw * imap.slope(volts) ** 2, d.Rv)
    return float(np.sqrt((d.model.C @ post @ d.model.C.T).item()))


def step_summary(cfg: Config, d: Design, imap: InputMap, data: np.ndarray) -> dict[str, Any]:
    """The acceptance table's figures (gripperd.bounds), measured on a recording of one grip."""
    kalman_optimum_std_N = d.estimate_error_std_N
    grip = np.flatnonzero(data["state"] == State.GRIP)
    if grip.size == 0:
        raise RuntimeError("the recording has no GRIP phase")
    g = data[grip[0]:grip[-1] + 1]
    t = g["t_s"] - g["t_s"][0]
    f0 = float(g["reference_N"][0])
    target = float(g["reference_N"][-1])
    f_true = g["force_ifm_N"]
    # the voltage excursion from the operating point (V_in0, or the scheduled contact voltage)
    fig = step_figures(t, f_true, f0, target, g["voltage_cmd_V"] - g["voltage_cmd_V"][0])
    # the same peak without the arms' ~1.8 kHz ringing (the amplifier's noise excites it in any
    # design): the controller's own overshoot
    lowpass = overshoot_pct(lowpass_force(f_true, cfg.loop.rate_Hz), f0, target)
    steady = g[t >= 0.03]
    err_true = steady["force_ifm_N"] - steady["reference_N"]
    est_err = steady["force_est_N"] - steady["force_ifm_N"]
    meas_err = steady["force_meas_N"] - steady["force_ifm_N"]
    reduction = noise_reduction(est_err, meas_err)
    meas_std = float(np.std(meas_err))
    optimum = 1.0 - kalman_optimum_std_N / meas_std
    v_grip = float(np.mean(steady["voltage_cmd_V"]))
    at_grip = expected_std_at(d, imap, v_grip)
    return {
        "reference_N": target,
        "operating_voltage_V": float(g["voltage_cmd_V"][0]),
        "contact_force_N": f0,
        **fig.as_dict(),
        "overshoot_lowpass_pct": lowpass,
        "force_error_mean_N": float(np.mean(err_true)),
        "estimate_error_max_N": float(np.max(np.abs(est_err))),
        "estimate_error_mean_N": float(np.mean(est_err)),
        "estimate_error_std_N": float(np.std(est_err)),
        "measurement_error_std_N": float(np.std(meas_err)),
        "kalman_optimum_std_N": kalman_optimum_std_N,
        "noise_reduction_pct": 100.0 * reduction,
        "noise_reduction_optimum_pct": 100.0 * optimum,
        "grip_voltage_V": v_grip,
        "expected_std_at_grip_N": at_grip,
        "noise_reduction_expected_at_grip_pct": 100.0 * (1.0 - at_grip / meas_std),
        "steady_window_s": float(t[-1] - 0.03),
    }


def format_step(s: dict[str, Any], bounds: tuple[Bound, ...] = SPEC_BOUNDS) -> str:
    """The step's figures beside their bounds (the acceptance table), one line each."""
    b = {x.figure: x for x in bounds}

    def row(name: str, value: str, bound: str) -> str:
        return f"  {name:<14} {value:<18} {bound}"

    return "\n".join([
        f"gripperd simulate step  (seed {s['seed']}, noise {s['noise_profile']})",
        row("reference", f"{s['reference_N'] * 1e6:.2f} uN", f"(contact force F0 "
            f"{s['contact_force_N'] * 1e6:+.3f} uN)"),
        row("t95", f"{s['t95_ms']:.2f} ms", b["t95_ms"].text()),
        row("overshoot", f"{s['overshoot_pct']:.2f} %",
            f"{b['overshoot_pct'].text()} ({s['overshoot_lowpass_pct']:.2f} % below 1 kHz)"),
        row("|dV| peak", f"{s['v_dev_peak_V']:.2f} V", b["v_dev_peak_V"].text()),
        row("mean error", f"{s['force_error_mean_N'] * 1e6:+.4f} uN",
            b["force_error_mean_N"].text()),
        row("est. max err", f"{s['estimate_error_max_N'] * 1e6:.4f} uN",
            b["estimate_error_max_N"].text()),
        row("est. std err", f"{s['estimate_error_std_N'] * 1e6:.4f} uN",
            f"Kalman optimum {s['kalman_optimum_std_N'] * 1e6:.4f} uN"),
        row("noise reduct.", f"{s['noise_reduction_pct']:.1f} %",
            f"{b['noise_reduction_pct'].text()}, optimum {s['noise_reduction_optimum_pct']:.1f} %"
            f" at V_in0, {s['noise_reduction_expected_at_grip_pct']:.1f} % expected at"
            f" {s['grip_voltage_V']:.1f} V"),
    ])
