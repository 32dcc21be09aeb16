"""High-voltage amplifiers for the comb drive.

``AnalogHVAmp`` (``hal.Amplifier``): the loop's path.  The DAQ's analog output drives the
amplifier input; the actuator sees ``gain x input``.  The driver clamps to [0, V_max] (NaN -> 0),
limits the slew per sample, quantises to the DAC code and queues it on the DAQ tagged with the
current sample (drivers/daq.py); that per-sample write is the DAQ core's (drivers/daq_core.py
``AmpCore``: C where built, ``PyAnalogHVAmp`` is the same on the Python write).
``enable``/``disable`` switch the DAQ's HV-enable digital line through the protocol's
ARM/DISARM commands; while disabled the DAC code is the 0 V code.  The
optional monitor is DAQ channel 1 scaled by ``monitor_V_per_V``.  V_max is also sent to the
firmware in the limits frame, which clamps every output again.

``MDT69xSerial``: the serial control channel of a Thorlabs MDT693B/694B (115200 8N1).  Static
setpoints only (millisecond round trips, ~0.1 V readback resolution: never in the loop).  On
connect it turns echo off, checks ``id?``, reads the front-panel ``vlimit?`` and sets the axis
limit (``xmax=``) to the configured maximum; it refuses setpoints above that maximum instead of
clamping them.  Reply format as seen in public drivers (docs/devices.md, "Thorlabs MDT693B /
MDT694B serial channel"): the device may echo the
command, answers (values bracketed, e.g. ``[  24.8]``) and ends with the ``>`` prompt; an unknown
command answers ``CMD_NOT_DEFINED``.  A ``*`` prompt means A-compatibility mode, which is refused.
"""

from __future__ import annotations

import contextlib
import math
import re
from collections.abc import Callable
from typing import Any, Protocol

import serial

from gripperd.drivers.daq_core import AmpCore, PyAmpCore
from gripperd.drivers.daq_protocol import CODE_MIN, CODE_SPAN
from gripperd.drivers.hal import DriverError

_NUMBER = re.compile(r"[-+]?\d+(?:\.\d*)?(?:[eE][-+]?\d+)?")


class DacLink(Protocol):
    """What the analog amplifier needs of the link to the DAQ (``gripperd.drivers.daq.SerialDaq``
    is one): the DAC's range and codes, the current sample, the output queue and the HV-enable
    line."""

    period_s: float
    dac_range_V: tuple[float, float]  # DAC output volts at the lowest and highest code
    zero_code: int  # the code of 0 V at the amplifier input
    limit_code: int  # the highest code the limits allow (the firmware clamps to it as well)
    cur_id: int  # the sample the current tick answers (output tag)
    armed: bool
    identified: bool  # the DAC range and codes above are the device's (its ID was read)

    def queue_output(self, code: int) -> None: ...

    def arm(self) -> None: ...

    def disarm(self) -> None: ...

    def monitor_V(self) -> float: ...


class _AnalogHVAmpBody:
    """``hal.Amplifier`` through the DAQ's analog output and HV-enable line; the per-sample
    ``write_voltage`` is the core's (drivers/daq_core.py ``AmpCore``)."""

    def __init__(self, daq: DacLink, *, gain_V_per_V: float, max_voltage_V: float,
                 slew_V_per_s: float, monitor_V_per_V: float | None = None) -> None:
        if not daq.identified:
            raise DriverError("the DAQ must be identified before the amplifier is used")
        lo, hi = daq.dac_range_V
        if lo > 0.0:
            raise DriverError(f"the DAQ's DAC range {daq.dac_range_V} V cannot output 0 V")
        self._daq = daq
        self.gain_V_per_V = gain_V_per_V
        self.max_voltage_V = min(max_voltage_V, gain_V_per_V * hi)
        self.monitor_V_per_V = monitor_V_per_V
        self._slew = slew_V_per_s * daq.period_s
        # code = floor(v * scale + off) + CODE_MIN, off >= 0.5 so that int() floors
        self._code_per_V = CODE_SPAN / (hi - lo) / gain_V_per_V
        self._code_off = -lo * CODE_SPAN / (hi - lo) + 0.5
        self._top = daq.limit_code
        self._last = 0.0
        self._prev = 0.0
        self._tick = -1
        self.clamped = 0
        self.slewed = 0

    def code_for(self, volts: float) -> int:
        """The DAC code for an actuator voltage (no clamping, no slew)."""
        return int(volts * self._code_per_V + self._code_off) + CODE_MIN

    def enable(self) -> None:
        """HV-enable line on (ARM); the output starts from 0 V."""
        self._last = self._prev = 0.0
        self._daq.arm()

    def disable(self) -> None:
        """0 V and HV-enable off at once (DISARM); never raises."""
        self._last = self._prev = 0.0
        self._daq.disarm()

    @property
    def enabled(self) -> bool:
        return self._daq.armed

    def read_monitor(self) -> float:
        """The amplifier's output voltage from the monitor channel, or ``nan`` without one."""
        m = self.monitor_V_per_V
        return math.nan if m is None else self._daq.monitor_V() / m


class AnalogHVAmp(_AnalogHVAmpBody, AmpCore):
    """``hal.Amplifier`` through the DAQ's analog output and HV-enable line, with the fastest
    core built (``daq_core.CORE``)."""


class PyAnalogHVAmp(_AnalogHVAmpBody, PyAmpCore):
    """The same with the pure-Python write: the reference the C one is held to (tests)."""


class MDT69xSerial:
    """Thorlabs MDT693B/694B serial control channel: limits and static setpoints."""

    def __init__(self, port: str, *, max_voltage_V: float, axis: str = "x",
                 baud: int = 115_200, timeout_s: float = 0.5, tolerance_V: float = 1.0,
                 settle_reads: int = 10, terminator: bytes = b"\r",
                 serial_factory: Callable[..., Any] | None = None) -> None:
        if axis not in ("x", "y", "z"):
            raise ValueError("axis must be x, y or z")
        if not 0.0 < max_voltage_V <= 150.0:
            raise ValueError("an MDT69x output limit lies in (0, 150] V")
        self.port = port
        self.max_voltage_V = max_voltage_V
        self.axis = axis
        self.baud = baud
        self.timeout_s = timeout_s
        self.tolerance_V = tolerance_V
        self.settle_reads = settle_reads
        self.terminator = terminator
        self._factory = serial_factory if serial_factory is not None else serial.Serial
        self._ser: Any = None
        self.identity = ""
        self.front_limit_V = math.nan

    # ------------------------------------------------------------------ transport
    def _transact(self, cmd: str) -> str:
        """Send one command, read to the prompt; return the reply without echo and prompt."""
        if self._ser is None:
            raise DriverError("MDT69x is not connected")
        try:
            self._ser.reset_input_buffer()
            self._ser.write(cmd.encode("ascii") + self.terminator)
            raw = self._ser.read_until(b">")
        except (serial.SerialException, OSError) as exc:
            raise DriverError(f"MDT69x on {self.port}: {exc}") from None
        text = raw.decode("ascii", "replace")
        if "CMD_NOT_DEFINED" in text or "CMD_ARG_INVALID" in text:
            reason = text.strip(" >\r\n")
            raise DriverError(f"MDT69x rejected {cmd!r}: {reason}")
        if not text.endswith(">"):
            if text.rstrip().endswith("*"):
                raise DriverError("MDT69x is in A-compatibility mode ('*' prompt): set cm=0")
            raise DriverError(f"MDT69x: no '>' prompt after {cmd!r} within {self.timeout_s:g} s "
                              f"(got {text!r})")
        body = text[:-1]
        stripped = body.lstrip("\r\n ")
        if stripped.startswith(cmd):
            body = stripped[len(cmd):]
        return body.strip("\r\n ")

    @staticmethod
    def _number(reply: str, what: str) -> float:
        m = _NUMBER.search(reply)
        if m is None:
            raise DriverError(f"MDT69x: no number in the reply to {what}: {reply!r}")
        return float(m.group())

    # ------------------------------------------------------------------ public
    def connect(self) -> None:
        """Open, echo off, check identity, check the front-panel limit, set the axis limit."""
        try:
            self._ser = self._factory(port=self.port, baudrate=self.baud, bytesize=8,
                                      parity="N", stopbits=1, timeout=self.timeout_s,
                                      write_timeout=self.timeout_s, exclusive=True)
        except (serial.SerialException, OSError, ValueError) as exc:
            raise DriverError(f"cannot open the MDT69x port {self.port}: {exc}") from None
        try:
            self._transact("echo=0")
            self.identity = self._transact("id?")
            if "MDT69" not in self.identity.upper():
                raise DriverError(f"{self.port} is not an MDT69x (id? -> {self.identity!r})")
            self.front_limit_V = self._number(self._transact("vlimit?"), "vlimit?")
            if self.front_limit_V < self.max_voltage_V:
                raise DriverError(
                    f"MDT69x front-panel limit {self.front_limit_V:g} V is below the configured "
                    f"{self.max_voltage_V:g} V: set the switch or lower the configuration")
            self._transact(f"{self.axis}min=0")
            self._transact(f"{self.axis}max={self.max_voltage_V:.3f}")
            got = self._number(self._transact(f"{self.axis}max?"), f"{self.axis}max?")
            if abs(got - self.max_voltage_V) > self.tolerance_V:
                raise DriverError(f"MDT69x {self.axis}max reads {got:g} V after setting "
                                  f"{self.max_voltage_V:g} V")
        except DriverError:
            self._close_port()
            raise

    def set_voltage(self, volts: float) -> float:
        """Set a static output voltage; refuses (never clamps) values outside [0, max].  Waits
        until two readbacks agree and returns the settled readback."""
        if not isinstance(volts, (int, float)) or not math.isfinite(volts):
            raise DriverError("MDT69x setpoint must be a finite number of volts")
        if not 0.0 <= volts <= self.max_voltage_V:
            raise DriverError(f"MDT69x setpoint {volts:g} V outside [0, {self.max_voltage_V:g}]"
                              " V: refused")
        self._transact(f"{self.axis}voltage={volts:.3f}")
        prev = math.nan
        for _ in range(self.settle_reads):
            got = self.read_voltage()
            if abs(got - prev) <= 0.1:
                if abs(got - volts) > self.tolerance_V:
                    raise DriverError(f"MDT69x {self.axis} reads {got:g} V after setting "
                                      f"{volts:g} V (tolerance {self.tolerance_V:g} V)")
                return got
            prev = got
        raise DriverError(f"MDT69x {self.axis} output did not settle at {volts:g} V")

    def read_voltage(self) -> float:
        return self._number(self._transact(f"{self.axis}voltage?"), f"{self.axis}voltage?")

    def _close_port(self) -> None:
        if self._ser is not None:
            with contextlib.suppress(Exception):
                self._ser.close()
        self._ser = None

    def close(self) -> None:
        """Back to 0 V (best effort), then close."""
        if self._ser is not None:
            with contextlib.suppress(DriverError):
                self._transact(f"{self.axis}voltage=0.000")
        self._close_port()
