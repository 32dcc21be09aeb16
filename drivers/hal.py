"""The hardware abstraction layer: the small interfaces the loop sees, all in SI units.

The loop calls these once per tick (20 kHz), so every method is a plain scalar call: no
allocation, no blocking beyond ``Clock.wait``, no logging.  Drivers for the bench and the
simulated rig implement them; the loop never knows which it has.
"""

from __future__ import annotations

import enum
from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol, runtime_checkable


class DriverError(Exception):
    """A device failed or answered wrongly; the supervisor turns it into FAULT."""


class InterferometerStatus(enum.IntFlag):
    """Validity flags of an interferometer sample (names follow the SIOS library's)."""

    OK = 0
    BEAM_BREAK = 0x0001
    LOW_SIGNAL = 0x0002
    LASER_UNSTABLE = 0x0020
    OVERFLOW = 0x0100
    LOST_VALUES = 0x0200
    ABSENT = 0x8000


@runtime_checkable
class Clock(Protocol):
    """Paces the loop: ``wait`` returns when tick ``k`` is due (or its sample arrived)."""

    period_s: float
    lockstep: bool
    """True when the clock waits for the loop (simulated, or a host-paced emulator): the engine
    then judges no lateness, since real time means nothing to it."""
    late_after_s: float
    """A tick whose ``lateness_s`` exceeds this is late (consecutive late ticks latch FAULT):
    one period for the host clock (the next deadline has passed); for the DAQ's device clock
    the playout slack, beyond which the tick's output misses its slot at the device."""

    def wait(self) -> int:
        """Block until the next tick; return its index (0, 1, 2, ...)."""
        ...

    def lateness_s(self) -> float:
        """How late the tick just returned by ``wait`` started (0 for the simulated clock)."""
        ...


@runtime_checkable
class ForceReadout(Protocol):
    """The MS3110 output ``Vout`` as sampled by the DAQ at the current tick."""

    adc_min_V: float
    adc_max_V: float

    def read_vout(self) -> float:
        """Vout in volts for the current tick (quantised and clipped like the real ADC)."""
        ...


@runtime_checkable
class Amplifier(Protocol):
    """The high-voltage path to the comb drive: the voltage at the actuator, in volts."""

    max_voltage_V: float

    def write_voltage(self, volts: float) -> None:
        """Command the actuator voltage for the interval that starts now (clamped by the driver
        to [0, max_voltage_V] as a last line of defence)."""
        ...

    def enable(self) -> None: ...

    def disable(self) -> None:
        """Drive the output to 0 V and keep it there until ``enable``."""
        ...

    @property
    def enabled(self) -> bool: ...

    def read_monitor(self) -> float:
        """The measured output voltage, or ``nan`` when there is no monitor."""
        ...


@runtime_checkable
class Interferometer(Protocol):
    """Validation only, never in the control path: a tip displacement in metres and flags."""

    def read_displacement(self) -> float: ...

    def status(self) -> InterferometerStatus: ...


@dataclass
class Rig:
    """What a backend hands the loop engine."""

    clock: Clock
    readout: ForceReadout
    amplifier: Amplifier
    interferometer: Interferometer
    name: str = "rig"

    def link_stats(self) -> dict[str, int] | None:
        """Counters of the link to the device (CRC errors, resyncs, lost samples, ...), or None
        for a rig without one (the simulated rig)."""
        return None

    def on_wait(self, hook: Callable[[float], None] | None) -> None:
        """Have ``hook(waited_s)`` called every few milliseconds while the clock waits for a
        device that sends nothing (a stall), so that the caller's housekeeping (commands, the
        systemd watchdog) goes on in its one thread; rigs whose clock never waits on a device
        ignore it."""

    def close(self) -> None:
        """Leave the hardware safe: 0 V, amplifier disabled."""
        self.amplifier.disable()
