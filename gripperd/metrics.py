"""Step-response and noise figures, shared by the design report, the simulated experiments and
`gripperctl plot`: the figures of one grip (``step_summary``) and their text beside the bounds."""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from gripperd.bounds import SPEC_BOUNDS, Bound

if TYPE_CHECKING:
    from gripperd.actuation import InputMap
    from gripperd.config import Config
    from gripperd.design import Design


@dataclass(frozen=True)
class StepFigures:
    """Figures of a force step: settling to 5 %, overshoot and the voltage excursion."""

    t95_ms: float
    overshoot_pct: float
    v_dev_peak_V: float

    def as_dict(self) -> dict[str, float]:
        return asdict(self)


def settling_time_s(t: np.ndarray, y: np.ndarray, y0: float, target: float, band: float = 0.05
                    ) -> float:
    """Time from t[0] until y last leaves the band |y - target| <= band |target - y0|.

    ``nan`` when the signal is still outside the band at the end.
    """
    tol = band * abs(target - y0)
    outside = np.flatnonzero(np.abs(y - target) > tol)
    if outside.size == 0:
        return 0.0
    last = outside[-1]
    if last == len(y) - 1:
        return float("nan")
    return float(t[last + 1] - t[0])


def overshoot_pct(y: np.ndarray, y0: float, target: float) -> float:
    """Peak excursion beyond the target, in % of the step (0 when there is none)."""
    step = target - y0
    if step == 0:
        return 0.0
    peak = np.max((y - target) * np.sign(step))
    return float(max(0.0, peak / abs(step) * 100.0))


def step_figures(t: np.ndarray, force: np.ndarray, f0: float, target: float,
                 voltage_dev: np.ndarray) -> StepFigures:
    """t95, overshoot and peak |V - V0| of a step from f0 to target."""
    return StepFigures(
        t95_ms=settling_time_s(t, force, f0, target) * 1e3,
        overshoot_pct=overshoot_pct(force, f0, target),
        v_dev_peak_V=float(np.max(np.abs(voltage_dev))),
    )


LOWPASS_HZ = 1000.0
"""Below the arms' modes (~1.8 kHz): what is left is the force the controller moves."""


def lowpass_force(force: np.ndarray, rate_Hz: float, cutoff_Hz: float = LOWPASS_HZ) -> np.ndarray:
    """Zero-phase 4th-order Butterworth low-pass of a force record (no lag, so peaks stay put)."""
    import scipy.signal

    if len(force) < 30:
        return np.asarray(force, dtype=float)
    sos = scipy.signal.butter(4, cutoff_Hz, fs=rate_Hz, output="sos")
    return scipy.signal.sosfiltfilt(sos, force)


def noise_reduction(estimate_error: np.ndarray, measurement_error: np.ndarray) -> float:
    """1 - std(F_hat - F) / std(F_meas - F), as a fraction."""
    return float(1.0 - np.std(estimate_error) / np.std(measurement_error))


def expected_std_at(d: Design, imap: InputMap, volts: float) -> float:
    """The running filter's predicted estimate-error std when the plant sits at ``volts``.

    The input noise is a voltage noise; in the model's input coordinate it is worth
    du/dV = imap.slope(V) times more (the electrostatic force grows ~V), so the process noise
    at the grip voltage is larger than at V_in0, where the design's optimum is computed.
    """
    from gripperd.design import estimator_covariances

    _, post = estimator_covariances(d.model.A, d.Cy, d.M, d.Qw * imap.slope(volts) ** 2, d.Rv)
    return float(np.sqrt((d.model.C @ post @ d.model.C.T).item()))


def step_summary(cfg: Config, d: Design, imap: InputMap, data: np.ndarray) -> dict[str, Any]:
    """The acceptance table's figures (gripperd.bounds), measured on a recording of one grip."""
    from gripperd.supervisor import State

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
