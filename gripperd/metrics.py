"""Step-response and noise figures of force records (numpy only), shared by the design report,
the simulated experiments and `gripperctl plot` (through gripperd/grip_summary.py)."""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np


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
