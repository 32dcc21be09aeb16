"""Pieces the simulated rigs share: the HAL objects (lockstep clock, readout, amplifier,
interferometer), the noise block size and the table helpers.

``drivers/sim.py`` (the design-model plant) and ``drivers/truth.py`` (the truth plant) both build
on ``SimulatedBench``: a plant that advances one sample per ``clock.wait()`` and exposes the
same HAL objects and inspection properties.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import TYPE_CHECKING, Literal

import numpy as np

from gripperd.drivers.hal import InterferometerStatus, Rig

if TYPE_CHECKING:
    from gripperd.config import Config

NoiseProfile = Literal["paper", "worst_case", "none"]
InterferometerTarget = Literal["sensing", "actuated"]

NOISE_BLOCK = 256
"""Noise samples drawn per refill of each stream (a power of 2).  Measured on the 20 kHz host
clock: with 1024 the refilling tick missed its deadline often enough to make 0.12 % of all ticks
late; with 256 (~15 us per refill of the three streams) 0.04 %."""
PHI_STEP_V = 0.005
"""Voltage step of the quasi-static contact-force table."""
FREE_TABLE_SEGMENTS = 8192
"""Segments of the uniform restoring-force table of the free actuator."""
MIN_SUBSTEPS = 8
MAX_OMEGA_DT = 0.2
"""Largest omega * dt of a substep at the stiffest tabulated point (semi-implicit Euler)."""
Y_RANGE_FACTOR = 2.5
"""The free table covers +-Y_RANGE_FACTOR y_static(V_max) (a step at most doubles y)."""


def _slope_table(x0: float, step: float, values: np.ndarray) -> tuple[list[float], list[float]]:
    """Per-segment (offset, slope) so that value(x) = off[i] + slope[i] * x on segment i."""
    slope = np.diff(values) / step
    nodes = x0 + step * np.arange(len(values) - 1)
    return (values[:-1] - slope * nodes).tolist(), slope.tolist()


class SimClock:
    """Lockstep clock: each ``wait()`` advances the plant one sample and returns the tick index
    (the first call returns 0 and only samples the initial state).  ``wait`` is the rig's step
    function itself, bound at construction (one call less per tick)."""

    wait: Callable[[], int]
    lockstep = True  # never late: the engine skips its lateness bookkeeping

    def __init__(self, rig: SimulatedBench, step: Callable[[], int]) -> None:
        self.period_s = rig.period_s
        self.late_after_s = rig.period_s
        self.wait = step

    def lateness_s(self) -> float:
        return 0.0


class SimReadout:
    """The MS3110 Vout through the DAQ's ADC, one sample per tick."""

    def __init__(self, rig: SimulatedBench) -> None:
        self.adc_min_V = rig.cfg.readout.adc_min_V
        self.adc_max_V = rig.cfg.readout.adc_max_V
        self._vout = rig.cfg.readout.offset_V

    def read_vout(self) -> float:
        """Vout of the current tick, volts (clipped and quantised)."""
        return self._vout


class SimAmplifier:
    """The HV amplifier: clamp, 16-bit DAC on its input, gain, slew limit, enable."""

    DAC_BITS = 16

    def __init__(self, rig: SimulatedBench) -> None:
        cfg = rig.cfg
        gain, in_max = cfg.amplifier.gain_V_per_V, cfg.amplifier.input_max_V
        self.max_voltage_V = min(cfg.limits.voltage_max_V, gain * in_max)
        self._lsb = gain * in_max / (2**self.DAC_BITS - 1)
        self._inv_lsb = 1.0 / self._lsb
        # the highest DAC output that does not exceed the limit
        self._top = math.floor(self.max_voltage_V * self._inv_lsb * (1 + 1e-12)) * self._lsb
        self._slew = cfg.amplifier.slew_V_per_s * rig.period_s
        self._enabled = False
        self._target = 0.0  # the DAC value times the gain: what the output slews to
        self._held = 0.0  # output over the previous interval
        self._level = 0.0  # output over the current interval

    def write_voltage(self, volts: float) -> None:
        """Command the voltage for the interval that starts now (clamped, quantised)."""
        if volts > 0.0:  # NaN fails this
            target = int(volts * self._inv_lsb + 0.5) * self._lsb if volts < self._top \
                else self._top
        else:
            target = 0.0
        self._target = target
        if self._enabled:
            held, s = self._held, self._slew
            d = target - held
            if d > s:
                target = held + s
            elif d < -s:
                target = held - s
            self._level = target

    def enable(self) -> None:
        """Switch the output on; it slews from 0 V to the held command."""
        if not self._enabled:
            self._enabled = True
            self._held = self._level = 0.0
            self.write_voltage(self._target)

    def disable(self) -> None:
        """0 V from the current interval on (not slew-limited); the DAC is reset to 0."""
        self._enabled = False
        self._target = self._held = self._level = 0.0

    @property
    def enabled(self) -> bool:
        return self._enabled

    def read_monitor(self) -> float:
        """Noise-free output voltage over the current interval."""
        return self._level


class SimInterferometer:
    """SIOS interferometer on the sensing-arm tip (default) or the actuated tip."""

    def __init__(self, rig: SimulatedBench) -> None:
        self._rig = rig

    def read_displacement(self) -> float:
        """Tip displacement of the current tick, metres (with the interferometer noise)."""
        return self._rig._interferometer_sample()

    def status(self) -> InterferometerStatus:
        return InterferometerStatus.OK


class SimulatedBench:
    """What every simulated plant offers besides its own physics (``_build_step``)."""

    cfg: Config
    period_s: float
    ball_present: bool
    seed: int
    noise_profile: NoiseProfile
    clock: SimClock
    readout: SimReadout
    amplifier: SimAmplifier
    interferometer: SimInterferometer
    _k: int
    _va: float
    _v_contact: float
    _phi_grid_V: np.ndarray
    _phi: np.ndarray

    def as_rig(self) -> Rig:
        """The HAL bundle the loop engine takes."""
        return Rig(self.clock, self.readout, self.amplifier, self.interferometer, name="sim")

    @property
    def tick(self) -> int:
        """Index of the current tick (-1 before the first ``wait``)."""
        return self._k

    @property
    def time_s(self) -> float:
        """Simulated time of the current tick."""
        return max(self._k, 0) * self.period_s

    @property
    def applied_voltage_V(self) -> float:
        """Voltage at the actuator over [k-1, k), the interval that produced the current state
        (including the input noise)."""
        return self._va

    @property
    def contact_voltage_V(self) -> float:
        """Static voltage at which the jaw touches this ball (inf without a ball)."""
        return self._v_contact if self.ball_present else math.inf

    def static_force(self, volts: float | np.ndarray) -> float | np.ndarray:
        """phi(V): quasi-static gripping force at a constant voltage, newtons (0 without a ball)."""
        v = np.asarray(volts, dtype=float)
        out = np.interp(v, self._phi_grid_V, self._phi) if self.ball_present else np.zeros_like(v)
        return float(out) if out.ndim == 0 else out

    def _interferometer_sample(self) -> float:
        raise NotImplementedError
