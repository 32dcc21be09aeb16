"""The safety chain: what stands between a computed voltage and the actuator.

Order, every tick: finite? -> clamp to [0, V_max] -> slew limit against the last commanded value.
A non-finite value is a fault (the caller goes to FAULT and commands 0 V); clamping and slew
limiting are normal operation and are counted.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass

from gripperd.config import Config


class Fault(enum.IntEnum):
    """Why the supervisor entered FAULT (0 = none)."""

    NONE = 0
    NONFINITE = 1
    SENSOR_SATURATED = 2
    FORCE_LIMIT = 3
    DRIVER = 4
    LATE_TICKS = 5
    WATCHDOG = 6
    COMMAND_ABUSE = 7
    NO_CONTACT = 8  # no ball felt by the top of a scheduled approach, or a held ball lost in GRIP


@dataclass
class SafetyChain:
    """Voltage limits and slew, in volts and volts per tick."""

    v_max: float
    slew_per_tick: float
    clamped: int = 0
    slewed: int = 0

    @classmethod
    def from_config(cls, cfg: Config) -> SafetyChain:
        return cls(v_max=cfg.limits.voltage_max_V,
                   slew_per_tick=cfg.limits.slew_V_per_s / cfg.loop.rate_Hz)

    def apply(self, v: float, v_prev: float) -> float:
        """The voltage that may be commanded; ``nan`` when ``v`` is not finite (-> FAULT)."""
        if not math.isfinite(v):
            return math.nan
        if v > self.v_max:
            v = self.v_max
            self.clamped += 1
        elif v < 0.0:
            v = 0.0
            self.clamped += 1
        step = self.slew_per_tick
        if v > v_prev + step:
            v = v_prev + step
            self.slewed += 1
        elif v < v_prev - step:
            v = v_prev - step
            self.slewed += 1
        return v
