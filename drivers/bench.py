"""Rig assembly: the one place that builds the loop's rig from the configuration.

``build_rig(cfg)`` returns the HAL bundle the loop engine takes, for every kind of rig:

* no ``[hardware]`` table: the **simulated rig** (``drivers/sim.py``), unpaced lockstep with
  ``loop.clock = "sim"`` (tests, `gripperd simulate`) or paced in real time by the host clock
  with ``loop.clock = "host"`` (`gripperd run` without the rig);
* a ``[hardware]`` table: the **bench rig**, dispatching on ``hardware.daq.kind`` (``serial``:
  the USB-serial DAQ of docs/daq-protocol.md, ``drivers/daq.py``) and ``hardware.amplifier.kind``
  (``analog``: the amplifier input driven by the DAQ's DAC, ``mdt69x``: the same plus the
  Thorlabs serial channel that sets its limit), with the SIOS interferometer when configured.
  The DAQ's sample clock paces the loop (``loop.clock = "device"``).

The link driver knows nothing of amplifiers or of ``Config``; the amplifier sees the link only
through ``gripperd.drivers.hvamp.DacLink``.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from gripperd.clocks import HostClock
from gripperd.config import Config
from gripperd.drivers.daq import DaqReadout, DaqStats, DeviceClock, SerialDaq
from gripperd.drivers.hal import DriverError, Interferometer, Rig
from gripperd.drivers.hvamp import AnalogHVAmp, MDT69xSerial
from gripperd.drivers.hwconfig import HardwareParams, check_against
from gripperd.drivers.sios import open_interferometer

SerialFactory = Callable[..., Any]


@dataclass
class BenchRig(Rig):
    """The bench behind the HAL, plus the handles needed to shut it down."""

    daq: SerialDaq | None = None
    control: MDT69xSerial | None = None

    def link_stats(self) -> dict[str, int] | None:
        return self.daq.stats.as_dict() if self.daq is not None else None

    def on_wait(self, hook: Callable[[float], None] | None) -> None:
        if self.daq is not None:
            self.daq.wait_hook = hook

    def close(self) -> None:
        """0 V, HV disarmed, stream stopped, ports closed."""
        self.amplifier.disable()
        if self.daq is not None:
            self.daq.close()
        if self.control is not None:
            self.control.close()


@dataclass
class BuiltRig:
    """A rig and, when the host paces it in real time, the host clock (its lateness figures)."""

    rig: Rig
    host_clock: HostClock | None = None


def build_rig(cfg: Config, **bench_kw: Any) -> BuiltRig:
    """The rig ``cfg`` describes (see the module docstring); ``bench_kw`` go to
    ``open_bench_rig`` (test doubles for the serial ports and the SIOS library)."""
    if cfg.hardware is not None:
        return BuiltRig(open_bench_rig(cfg, **bench_kw))
    if cfg.loop.clock == "device":
        raise DriverError('loop.clock = "device" needs a [hardware] table (config/rig.toml)')
    from gripperd.drivers.sim import SimRig

    sim = SimRig(cfg)
    if cfg.loop.clock == "sim":  # unpaced lockstep (tests): as fast as the CPU goes
        return BuiltRig(sim.as_rig())
    step = sim.clock.wait

    def advance(n: int) -> None:  # n samples after a skipped deadline: the plant keeps time
        for _ in range(n):
            step()

    clock = HostClock(1.0 / cfg.loop.rate_Hz, cfg.loop.spin_margin_s, on_tick=advance)
    return BuiltRig(Rig(clock, sim.readout, sim.amplifier, sim.interferometer, name="sim"),
                    clock)


def _hardware(cfg: Config) -> HardwareParams:
    hw = cfg.hardware
    if hw is None:
        raise DriverError("the configuration has no [hardware] table (config/rig.toml)")
    if hw.daq.kind != "serial":  # the only kind today; the check names the dispatch point
        raise DriverError(f"hardware.daq.kind {hw.daq.kind!r} is not supported")
    return hw


def _serial_daq(cfg: Config, hw: HardwareParams, serial_factory: SerialFactory | None
                ) -> SerialDaq:
    return SerialDaq(hw.daq, hv_max_V=min(cfg.limits.voltage_max_V, hw.amplifier.rated_max_V),
                     gain_V_per_V=hw.amplifier.gain_V_per_V,
                     adc_range_V=(cfg.readout.adc_min_V, cfg.readout.adc_max_V),
                     serial_factory=serial_factory)


def open_bench_rig(cfg: Config, *, serial_factory: SerialFactory | None = None,
                   control_serial_factory: SerialFactory | None = None,
                   sios_library: object | None = None,
                   require_delay_match: bool = True) -> BenchRig:
    """Build the bench rig from ``cfg.hardware``: check the configuration, connect the DAQ
    (measuring the transport delay), the optional MDT69x control channel and interferometer."""
    hw = _hardware(cfg)
    try:
        check_against(hw, cfg)
    except ValueError as exc:
        raise DriverError(f"hardware configuration: {exc}") from None
    if cfg.loop.clock != "device":
        raise DriverError('the bench rig is paced by the DAQ: set loop.clock = "device"')
    amp_hw = hw.amplifier
    hv_max = min(cfg.limits.voltage_max_V, amp_hw.rated_max_V)
    control = None
    if amp_hw.kind == "mdt69x":
        control = MDT69xSerial(amp_hw.port or "", max_voltage_V=hv_max, axis=amp_hw.axis,
                               baud=amp_hw.baud, timeout_s=amp_hw.timeout_s,
                               tolerance_V=amp_hw.readback_tolerance_V,
                               serial_factory=control_serial_factory)
        control.connect()
    daq = _serial_daq(cfg, hw, serial_factory)
    try:
        d = daq.connect()
        if require_delay_match and d != cfg.design.transport_delay_samples:
            raise DriverError(
                f"measured transport delay {d} samples, but design.transport_delay_samples = "
                f"{cfg.design.transport_delay_samples}: set it to {d} so the design models "
                "the delay, and restart")
        amp = AnalogHVAmp(daq, gain_V_per_V=amp_hw.gain_V_per_V, max_voltage_V=hv_max,
                          slew_V_per_s=amp_hw.slew_V_per_s,
                          monitor_V_per_V=amp_hw.monitor_V_per_V)
        ifm: Interferometer = open_interferometer(hw.interferometer, library=sios_library)
    except BaseException:
        daq.close()
        if control is not None:
            control.close()
        raise
    return BenchRig(DeviceClock(daq), DaqReadout(daq), amp, ifm, name="bench", daq=daq,
                    control=control)


def measure_transport_delay(cfg: Config, *, serial_factory: SerialFactory | None = None
                            ) -> tuple[int, DaqStats]:
    """Connect the bench DAQ with HV disarmed, measure the transport delay, disconnect.  For
    ``gripperd design --measure-delay`` (the delay states of the design) and bench checks."""
    daq = _serial_daq(cfg, _hardware(cfg), serial_factory)
    try:
        d = daq.connect()
    finally:
        daq.close()
    return d, daq.stats
