"""The bench hardware configuration: the ``[hardware]`` table of config/rig.toml.

Frozen pydantic models, unknown keys refused, SI units in the names.  Checked at load: the MS3110
low-pass corner against the DAQ sample rate, the amplifier's own rating, an MDT69x's 150 V
ceiling, and, as a field of ``Config``, the agreement with the rest of the configuration
(``check_against``: sample rate = loop rate, ``limits.voltage_max_V`` <= the amplifier's rating,
gain and S_n equal to the model's).  The bench rig checks again before touching the hardware.
The HV limit is thus enforced at configuration, in the amplifier driver (drivers/hvamp.py) and
in the DAQ firmware through the protocol's limits frame (docs/daq-protocol.md).
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Annotated, Any, Literal

from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    GetCoreSchemaHandler,
    ValidationInfo,
    model_validator,
)
from pydantic_core import core_schema

from gripperd.drivers.ms3110 import Ms3110Calibration, MS3110Config

if TYPE_CHECKING:
    from gripperd.config import Config

Positive = Annotated[float, Field(gt=0.0, allow_inf_nan=False)]
NonNegative = Annotated[float, Field(ge=0.0, allow_inf_nan=False)]

MDT69X_MAX_V = 150.0
"""Highest output of a Thorlabs MDT693B/694B (front switch 75/100/150 V)."""


class _Frozen(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid")


class DaqParams(_Frozen):
    """The USB-serial DAQ that samples Vout, drives the amplifier input and paces the loop."""

    kind: Literal["serial"] = "serial"  # docs/daq-protocol.md over USB serial (drivers/daq.py)
    port: str = Field(min_length=1)  # e.g. /dev/serial/by-id/usb-...-if00 (stable across plugs)
    baud: Annotated[int, Field(gt=0)] = 2_000_000  # ignored by native USB CDC devices
    vid_pid: Annotated[str, Field(pattern=r"^[0-9a-fA-F]{4}:[0-9a-fA-F]{4}$")] | None = None
    rtscts: bool = False
    sample_rate_Hz: Positive = 20_000.0
    channels: Annotated[int, Field(ge=1, le=8)] = 2  # 0: MS3110 Vout, 1: HV monitor
    block_samples: Annotated[int, Field(ge=1, le=100)] = 4  # samples per DATA frame
    # fixed playout delay the firmware applies to outputs (0: at the first tick after arrival)
    output_delay_samples: Annotated[int, Field(ge=0, le=64)] = 0
    heartbeat_ms: Annotated[int, Field(ge=1, le=1000)] = 10
    watchdog_ms: Annotated[int, Field(ge=2, le=10_000)] = 50
    stall_timeout_s: Positive = 0.1  # no sample for this long -> DriverError
    command_timeout_s: Positive = 0.5
    delay_measure_samples: Annotated[int, Field(ge=20, le=100_000)] = 400
    reconnect_backoff_initial_s: Positive = 0.05
    reconnect_backoff_max_s: Positive = 2.0

    @model_validator(mode="after")
    def _timing(self) -> DaqParams:
        if self.watchdog_ms < 2 * self.heartbeat_ms:
            raise ValueError("watchdog_ms must be at least twice heartbeat_ms")
        if self.reconnect_backoff_max_s < self.reconnect_backoff_initial_s:
            raise ValueError("reconnect_backoff_max_s must be >= reconnect_backoff_initial_s")
        return self


class Ms3110Params(_Frozen):
    """The capacitive readout: how it was programmed, and how its output is calibrated."""

    config: MS3110Config
    calibration: Ms3110Calibration


class AmplifierHwParams(_Frozen):
    """The HV amplifier driven by the DAQ's analog output (kind ``analog``), optionally a
    Thorlabs MDT693B/694B whose serial port also sets its limit (kind ``mdt69x``)."""

    kind: Literal["analog", "mdt69x"] = "analog"
    gain_V_per_V: Positive
    rated_max_V: Annotated[float, Field(gt=0.0, le=200.0)]  # the amplifier's own ceiling
    slew_V_per_s: Positive
    monitor_V_per_V: Positive | None = None  # monitor ADC volts per output volt; None: none
    port: str | None = None  # mdt69x serial control channel
    axis: Literal["x", "y", "z"] = "x"
    baud: Annotated[int, Field(gt=0)] = 115_200
    readback_tolerance_V: Positive = 1.0
    timeout_s: Positive = 0.5

    @model_validator(mode="after")
    def _kind(self) -> AmplifierHwParams:
        if self.kind == "mdt69x":
            if not self.port:
                raise ValueError("amplifier.kind = 'mdt69x' needs amplifier.port")
            if self.rated_max_V > MDT69X_MAX_V:
                raise ValueError(f"an MDT69x gives at most {MDT69X_MAX_V:g} V; "
                                 f"rated_max_V = {self.rated_max_V:g}")
        return self


class InterferometerHwParams(_Frozen):
    """SIOS interferometer through the vendor library (validation only, never in the loop)."""

    library_path: str | None = None  # libsiosifm.so / siosifm.dll; None: none installed
    transport: Literal["usb", "com", "network", "demo"] = "usb"
    address: str = "0"  # usb: unique id; com: device; network: host:port; demo: channels
    channel: Annotated[int, Field(ge=0, le=3)] = 0
    output_word_rate_Hz: Positive = 20_000.0
    dead_path_m: NonNegative = 0.0
    poll_every_ticks: Annotated[int, Field(ge=1, le=10_000)] = 20
    absent_allowed: bool = True  # a missing library gives an absent interferometer (nan)


class HardwareParams(_Frozen):
    """Everything the bench rig needs beyond the model."""

    daq: DaqParams
    ms3110: Ms3110Params
    amplifier: AmplifierHwParams
    interferometer: InterferometerHwParams | None = None

    @model_validator(mode="after")
    def _cross(self) -> HardwareParams:
        self.ms3110.config.check_sampling(self.daq.sample_rate_Hz)
        if self.amplifier.monitor_V_per_V is not None and self.daq.channels < 2:
            raise ValueError("an amplifier monitor needs daq.channels >= 2 (channel 1)")
        return self

    @classmethod
    def __get_pydantic_core_schema__(cls, source: Any, handler: GetCoreSchemaHandler
                                     ) -> core_schema.CoreSchema:
        """As a field of ``Config``, also check against the sibling tables validated before it
        (loop, limits, amplifier, sensing, readout): the mismatch is a load-time error."""

        def against_siblings(hw: HardwareParams, info: ValidationInfo) -> HardwareParams:
            data = info.data or {}
            if all(k in data for k in _SIBLINGS):
                _check(hw, **{k: data[k] for k in _SIBLINGS})
            return hw

        return core_schema.with_info_after_validator_function(against_siblings, handler(source))


_SIBLINGS = ("loop", "limits", "amplifier", "sensing", "readout")


def _check(hw: HardwareParams, *, loop: Any, limits: Any, amplifier: Any, sensing: Any,
           readout: Any) -> None:
    bad: list[str] = []
    if not math.isclose(hw.daq.sample_rate_Hz, loop.rate_Hz):
        bad.append(f"hardware.daq.sample_rate_Hz {hw.daq.sample_rate_Hz:g} != loop.rate_Hz "
                   f"{loop.rate_Hz:g}")
    v_max = limits.voltage_max_V
    if v_max > hw.amplifier.rated_max_V:
        bad.append(f"limits.voltage_max_V {v_max:g} V exceeds hardware.amplifier.rated_max_V "
                   f"{hw.amplifier.rated_max_V:g} V")
    if not math.isclose(hw.amplifier.gain_V_per_V, amplifier.gain_V_per_V):
        bad.append(f"hardware.amplifier.gain_V_per_V {hw.amplifier.gain_V_per_V:g} != "
                   f"amplifier.gain_V_per_V {amplifier.gain_V_per_V:g} (the model's)")
    s_n = hw.ms3110.calibration.sensitivity_N_per_V
    if not math.isclose(s_n, sensing.sensitivity_N_per_V, rel_tol=1e-9):
        bad.append(f"hardware.ms3110.calibration.sensitivity_N_per_V {s_n:g} != "
                   f"sensing.sensitivity_N_per_V {sensing.sensitivity_N_per_V:g}")
    if not readout.adc_min_V < hw.ms3110.calibration.offset_V < readout.adc_max_V:
        bad.append("hardware.ms3110.calibration.offset_V lies outside the readout ADC range")
    if bad:
        raise ValueError("; ".join(bad))


def check_against(hw: HardwareParams, cfg: Config) -> None:
    """Raise ``ValueError`` naming every field where the hardware and the model disagree
    (also run when a configuration file is loaded)."""
    _check(hw, loop=cfg.loop, limits=cfg.limits, amplifier=cfg.amplifier, sensing=cfg.sensing,
           readout=cfg.readout)
