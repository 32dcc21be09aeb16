"""MS3110 universal capacitive readout: static configuration and the calibration of its output.

The daemon only *samples* the MS3110's analog output Vout through the DAQ, at 20 kHz.  The chip's
own configuration (trim capacitors CS1/CS2/CF, gain, VREF, V2P25, output low-pass corner) is a
one-off bench step, recorded here as static configuration so that it is versioned with the rig
and checked at load.

**No register writes, no programmer.**  The MS3110's serial programming protocol (register and
EEPROM map, bit order, timing, EEPROM write voltage) is not publicly documented: no datasheet,
code or thread giving it was found (docs/devices.md, "MS3110 universal capacitive readout").
This module therefore never talks to the chip; program it with the vendor's tools and copy the
values into ``[hardware.ms3110.config]``.  The transfer function recalled from the datasheet is
unverified, so the force scale is an *empirical* calibration (``sensitivity_N_per_V``,
``offset_V``) fitted on the bench, not the datasheet constant.

The one check that matters for the loop: the output low-pass corner must sit well below the
Nyquist frequency of the 20 kHz sampling (here: corner <= fs/4), or noise above 10 kHz aliases
into the control band.
"""

from __future__ import annotations

import math
from typing import Annotated

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from gripperd.drivers.hal import DriverError

Positive = Annotated[float, Field(gt=0.0, allow_inf_nan=False)]
NonNegative = Annotated[float, Field(ge=0.0, allow_inf_nan=False)]
Finite = Annotated[float, Field(allow_inf_nan=False)]

LPF_MAX_FRACTION_OF_FS = 0.25
"""The output low-pass corner may be at most this fraction of the sampling rate."""


class _Frozen(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid")


class MS3110Config(_Frozen):
    """How the MS3110 on this bench was programmed (static; nothing is written to the chip).

    Ranges are only physical sanity: the datasheet's limits are not publicly available.
    """

    cs1_trim_F: NonNegative
    cs2_trim_F: NonNegative
    cf_F: Positive
    gain_V_per_V: Positive
    vref_V: Positive
    v2p25_V: Positive
    lpf_corner_Hz: Positive
    lpf_poles: Annotated[int, Field(ge=1, le=4)] = 2
    source: str = Field(min_length=1)  # who programmed it, when, which datasheet revision

    def check_sampling(self, sample_rate_Hz: float) -> None:
        """Raise ``ValueError`` unless the output low-pass corner suits ``sample_rate_Hz``."""
        top = LPF_MAX_FRACTION_OF_FS * sample_rate_Hz
        if self.lpf_corner_Hz > top:
            raise ValueError(
                f"MS3110 output low-pass corner {self.lpf_corner_Hz:g} Hz is too high for "
                f"{sample_rate_Hz:g} Hz sampling: it must be <= fs/4 = {top:g} Hz (Nyquist "
                f"{sample_rate_Hz / 2:g} Hz), or noise aliases into the control band; "
                "reprogram the chip's LPF and update ms3110.config.lpf_corner_Hz")

    def attenuation_at_nyquist_dB(self, sample_rate_Hz: float) -> float:
        """Attenuation of an ideal Butterworth low-pass of this corner and order at fs/2."""
        r = (sample_rate_Hz / 2.0) / self.lpf_corner_Hz
        return 10.0 * math.log10(1.0 + r ** (2 * self.lpf_poles))


class Ms3110Calibration(_Frozen):
    """Empirical calibration of Vout (fitted on the bench, jaws open, HV at 0 V)."""

    sensitivity_N_per_V: Positive  # S_n: newtons per volt of Vout
    offset_V: Finite  # Vout at zero force (nominal; TARE measures the day's value)
    saturation_margin_V: NonNegative = 0.05  # samples this close to an ADC rail are saturated
    noise_floor_V: NonNegative = 1e-4  # a std below this is a flat (dead) signal
    capacitance_per_V_F: Positive | None = None  # dC/dVout if measured; None: not calibrated
    source: str = ""


class CapReadout:
    """Pure conversions of sampled Vout (no I/O): force, capacitance change, saturation."""

    def __init__(self, calibration: Ms3110Calibration, adc_min_V: float, adc_max_V: float):
        if not adc_min_V < calibration.offset_V < adc_max_V:
            raise ValueError("the calibrated offset must lie inside the ADC range")
        self.cal = calibration
        self.adc_min_V = adc_min_V
        self.adc_max_V = adc_max_V
        self.lo = adc_min_V + calibration.saturation_margin_V
        self.hi = adc_max_V - calibration.saturation_margin_V
        self.tare_V = calibration.offset_V

    def set_tare(self, vout: np.ndarray | list[float]) -> float:
        """Average of samples taken with the jaws open and HV at 0 V becomes the zero."""
        v = np.asarray(vout, dtype=float)
        if v.size == 0 or np.any(self.is_saturated(v)):
            raise DriverError("cannot tare on saturated or missing samples")
        self.tare_V = float(v.mean())
        return self.tare_V

    def force_from_vout(self, vout: float | np.ndarray) -> float | np.ndarray:
        """Force in newtons: (Vout - tare) * S_n."""
        return (vout - self.tare_V) * self.cal.sensitivity_N_per_V

    def vout_from_force(self, force_N: float | np.ndarray) -> float | np.ndarray:
        return self.tare_V + force_N / self.cal.sensitivity_N_per_V

    def delta_c_from_vout(self, vout: float | np.ndarray) -> float | np.ndarray:
        """Capacitance change in farads from the empirical dC/dVout."""
        k = self.cal.capacitance_per_V_F
        if k is None:
            raise ValueError("ms3110.calibration.capacitance_per_V_F is not calibrated")
        return (vout - self.tare_V) * k

    def is_saturated(self, vout: float | np.ndarray) -> bool | np.ndarray:
        """True where Vout is within the saturation margin of either rail (or not finite)."""
        v = np.asarray(vout, dtype=float)
        out = ~((v > self.lo) & (v < self.hi))
        return bool(out) if out.ndim == 0 else out

    def headroom_V(self, vout: float | np.ndarray) -> float | np.ndarray:
        """Distance to the nearer saturation threshold (negative when saturated)."""
        v = np.asarray(vout, dtype=float)
        out = np.minimum(v - self.lo, self.hi - v)
        return float(out) if out.ndim == 0 else out

    def check_alive(self, vout: np.ndarray | list[float]) -> None:
        """Raise ``DriverError`` on a flat signal: an unprogrammed or erased part (stuck near
        VREF) or a lost supply (near 0 V) shows no noise at all."""
        v = np.asarray(vout, dtype=float)
        if v.size < 2:
            raise DriverError("need at least two samples to judge the signal")
        std = float(v.std())
        if std < self.cal.noise_floor_V:
            raise DriverError(
                f"MS3110 output is flat ({v.mean():.4f} V, std {std:.2e} V < noise floor "
                f"{self.cal.noise_floor_V:.1e} V): unprogrammed chip, lost supply or open input")
