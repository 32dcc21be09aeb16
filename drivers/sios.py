"""SIOS laser interferometer (SP-120 / SP 2000 / SP 5000) through the vendor library.

Validation only, never in the control path: the loop records the tip displacement next to the
force, the estimator never sees it.  The vendor's ``siosifm`` library (``libsiosifm.so`` /
``siosifm.dll``) is loaded with ctypes from the configured path; its wire protocol is closed and
is not re-implemented.  API, flags and error codes as in the public headers (``siosifmdll.h``,
``siosifmdef.h``; docs/devices.md, "SIOS interferometers").  Lifecycle: ``IfmInit`` ->
``IfmOpenUSB``/``COM``/``Network``/``Demo`` -> ``IfmSetTrigger`` -> ``IfmSetMeasurement(dev,
flags, owr)`` -> ``IfmSetDeadPath`` (before!) ``IfmSetToZero`` -> ``IfmStart``; then
``IfmValueCount``/``IfmGetValues`` (FIFO pop) and ``IfmLengthValue`` (nanometres) /
``IfmStatus``; ``IfmStop``, ``IfmCloseDevice``, ``IfmClose``.

``read_displacement`` is called every tick, so it returns a cached value and drains the
library's FIFO only every ``poll_every_ticks`` calls (bounded work).  Beam breaks latch until
``zero``.  A missing library raises ``DriverError`` at ``configure``; ``open_interferometer``
turns any configure failure into an ``AbsentInterferometer`` (nan, ``ABSENT``, with the reason)
when the configuration allows an absent interferometer.
``FakeSiosLibrary`` has the same function names, for tests and machines without the library.
"""

from __future__ import annotations

import ctypes
import math
import os
from collections.abc import Callable
from typing import Any

from gripperd.drivers.hal import DriverError, InterferometerStatus
from gripperd.drivers.hwconfig import InterferometerHwParams

# siosifmdef.h
IFM_MEAS_CH1 = 0x0100
IFM_MEAS_LENGTH = 0x0002
IFM_MEAS_SINCOS = 0x0004
IFM_MEAS_CLOCKCOUNT = 0x0020
IFM_MEAS_BEAMBREAK_OFF = 0x0040
IFM_MEAS_SAMPLECOUNT = 0x0080
IFM_MEAS_FILTER_OFF = 0x1000
IFM_MEAS_FILTER_USER = 0x2000
IFM_TRIGGER_START = 0x0001
IFM_TRIGGER_STARTSTOP = 0x0004
IFM_TRIGGER_CLOCK = 0x0008
IFM_TRIGGER_EVENT = 0x0010
IFM_TRIGGER_SET_TO_ZERO = 0x8000

IFM_STATUS_BEAMBREAK_QUADRANT = 0x0001
IFM_STATUS_BEAMBREAK_LEVEL = 0x0002
IFM_STATUS_LASER_STABLE = 0x0010
IFM_STATUS_LASER_WAS_UNSTABLE = 0x0020
IFM_STATUS_BUFFER_OVERFLOW_DEV = 0x0100
IFM_STATUS_BUFFER_OVERFLOW_DLL = 0x0200
IFM_STATUS_BLOCKMODE = 0x0400
IFM_STATUS_BAD_REQUEST = 0x8000

IFM_ERRORS = {
    -1: "DEVICE_INVALID", -2: "BAD_CHANNEL", -3: "BAD_DEVICETYPE", -4: "DATALEN",
    -6: "UNKNOWN", -10: "DEVICECOUNT_OVERFLOW", -11: "BAD_REQUESTTYPE", -12: "INVALID_USB_ID",
    -13: "CREATE_HANDLE", -15: "I2C", -16: "I2C", -17: "I2C", -18: "OWR_TOOHIGHT",
    -19: "INFO_NOT_AVAILABLE", -20: "BAD_SENSOR", -22: "BAD_PARAMETER", -100: "NOT_IMPLEMENTED",
}

_i32, _u32, _dbl, _str = ctypes.c_int32, ctypes.c_uint32, ctypes.c_double, ctypes.c_char_p
SIGNATURES: dict[str, tuple[list[Any], Any]] = {
    "IfmDLLVersion": ([], _i32),
    "IfmInit": ([], _i32),
    "IfmClose": ([], None),
    "IfmOpenUSB": ([_i32], _i32),
    "IfmOpenCOM": ([_i32] if os.name == "nt" else [_str], _i32),
    "IfmOpenNetwork": ([_str, _i32], _i32),
    "IfmOpenDemo": ([_i32], _i32),
    "IfmCloseDevice": ([_i32], None),
    "IfmDeviceValid": ([_i32], _i32),
    "IfmChannels": ([_i32], _i32),
    "IfmSetTrigger": ([_i32, _u32], _i32),
    "IfmSetMeasurement": ([_i32, _u32, _dbl], _i32),
    "IfmSetDeadPath": ([_i32, _i32, _i32], _i32),
    "IfmSetToZero": ([_i32, _i32], _i32),
    "IfmStart": ([_i32], _i32),
    "IfmStop": ([_i32], _i32),
    "IfmValueCount": ([_i32], _i32),
    "IfmGetValues": ([_i32], _i32),
    "IfmLengthValue": ([_i32, _i32], _dbl),
    "IfmStatus": ([_i32, _i32], _u32),
    "IfmWasLostValues": ([_i32], _i32),
    "IfmSignalQuality": ([_i32, _i32, _i32], _i32),
}
"""The functions used, with the C prototypes of siosifmdll.h (int32 / uint32 / double)."""


class SiosError(DriverError):
    """A negative return code of the SIOS library, with its name."""

    def __init__(self, call: str, code: int) -> None:
        self.call = call
        self.code = code
        super().__init__(f"{call} failed: {IFM_ERRORS.get(code, 'error')} ({code})")


def load_library(path: str | None) -> Any:
    """The vendor library through ctypes, every used function typed; ``DriverError`` if the
    file is missing or lacks a function (another DLL version)."""
    if not path:
        raise DriverError("no SIOS library configured (hardware.interferometer.library_path)")
    try:
        lib = ctypes.CDLL(path)
    except OSError as exc:
        raise DriverError(f"cannot load the SIOS library {path}: {exc}") from None
    for name, (args, res) in SIGNATURES.items():
        try:
            fn = getattr(lib, name)
        except AttributeError:
            raise DriverError(f"the SIOS library {path} lacks {name} (unsupported version)"
                              ) from None
        fn.argtypes = args
        fn.restype = res
    return lib


def map_status(raw: int) -> InterferometerStatus:
    """IfmStatus bits -> ``hal.InterferometerStatus``."""
    s = InterferometerStatus.OK
    if raw & IFM_STATUS_BEAMBREAK_QUADRANT:
        s |= InterferometerStatus.BEAM_BREAK
    if raw & IFM_STATUS_BEAMBREAK_LEVEL:
        s |= InterferometerStatus.LOW_SIGNAL
    if raw & IFM_STATUS_LASER_WAS_UNSTABLE or not raw & IFM_STATUS_LASER_STABLE:
        s |= InterferometerStatus.LASER_UNSTABLE
    if raw & IFM_STATUS_BUFFER_OVERFLOW_DEV:
        s |= InterferometerStatus.OVERFLOW
    if raw & IFM_STATUS_BUFFER_OVERFLOW_DLL:
        s |= InterferometerStatus.LOST_VALUES
    return s


class AbsentInterferometer:
    """``hal.Interferometer`` when there is none: ``nan`` and ``ABSENT``."""

    def __init__(self, reason: str = "no interferometer configured") -> None:
        self.reason = reason

    def read_displacement(self) -> float:
        return math.nan

    def status(self) -> InterferometerStatus:
        return InterferometerStatus.ABSENT


class SiosInterferometer:
    """``hal.Interferometer`` over the SIOS library: metres and mapped status flags."""

    MAX_VALUES_PER_POLL = 256

    def __init__(self, params: InterferometerHwParams, library: Any | None = None,
                 loader: Callable[[str | None], Any] = load_library) -> None:
        self.params = params
        self._lib = library
        self._loader = loader
        self.dev = -1
        self._value_m = math.nan
        self._status = InterferometerStatus.ABSENT
        self._latched = InterferometerStatus.OK
        self._countdown = 0
        self.raw_status = 0
        self.values_read = 0

    def _check(self, call: str, ret: int) -> int:
        if ret < 0:
            raise SiosError(call, ret)
        return ret

    def configure(self) -> None:
        """Load the library, open the device, set the measurement, zero, start."""
        p = self.params
        if self._lib is None:
            self._lib = self._loader(p.library_path)
        lib = self._lib
        self._check("IfmInit", lib.IfmInit())
        if p.transport == "usb":
            dev = lib.IfmOpenUSB(int(p.address))
        elif p.transport == "com":
            dev = lib.IfmOpenCOM(int(p.address) if os.name == "nt" else p.address.encode())
        elif p.transport == "network":
            host, _, port = p.address.rpartition(":")
            if not host or not port.isdigit():
                raise DriverError("interferometer network address must be HOST:PORT")
            dev = lib.IfmOpenNetwork(host.encode(), int(port))
        else:
            dev = lib.IfmOpenDemo(int(p.address))
        self.dev = self._check(f"IfmOpen ({p.transport} {p.address})", dev)
        if p.channel >= self._check("IfmChannels", lib.IfmChannels(self.dev)):
            raise DriverError(f"the interferometer has no channel {p.channel}")
        self._check("IfmSetTrigger", lib.IfmSetTrigger(self.dev, IFM_TRIGGER_START))
        flags = (IFM_MEAS_CH1 << p.channel) | IFM_MEAS_LENGTH
        self._check("IfmSetMeasurement",
                    lib.IfmSetMeasurement(self.dev, flags, float(p.output_word_rate_Hz)))
        self.zero()
        self._check("IfmStart", lib.IfmStart(self.dev))
        self._status = InterferometerStatus.OK

    def zero(self) -> None:
        """Dead path first, then zero the channel; clears the latched beam break."""
        lib, p = self._lib, self.params
        dead_mm = round(p.dead_path_m * 1e3)
        self._check("IfmSetDeadPath", lib.IfmSetDeadPath(self.dev, p.channel, dead_mm))
        self._check("IfmSetToZero", lib.IfmSetToZero(self.dev, 1 << p.channel))
        self._latched = InterferometerStatus.OK
        self._value_m = math.nan

    def poll(self) -> int:
        """Drain up to MAX_VALUES_PER_POLL values from the library's FIFO; keep the newest."""
        lib, dev, ch = self._lib, self.dev, self.params.channel
        if not lib.IfmDeviceValid(dev):
            self._status = InterferometerStatus.ABSENT
            self._value_m = math.nan
            return 0
        count = min(self._check("IfmValueCount", lib.IfmValueCount(dev)),
                    self.MAX_VALUES_PER_POLL)
        raw = 0
        for _ in range(count):
            self._check("IfmGetValues", lib.IfmGetValues(dev))
            self._value_m = lib.IfmLengthValue(dev, ch) * 1e-9
            raw |= lib.IfmStatus(dev, ch)
        if count:
            self.raw_status = raw
            st = map_status(raw)
            if lib.IfmWasLostValues(dev) > 0:
                st |= InterferometerStatus.LOST_VALUES
            self._latched |= st & InterferometerStatus.BEAM_BREAK
            self._status = st | self._latched
            self.values_read += count
        return count

    def read_displacement(self) -> float:
        """Tip displacement in metres (the newest value; polled every few ticks)."""
        self._countdown -= 1
        if self._countdown <= 0:
            self._countdown = self.params.poll_every_ticks
            self.poll()
        return math.nan if self._latched else self._value_m

    def status(self) -> InterferometerStatus:
        return self._status

    def close(self) -> None:
        lib = self._lib
        if lib is not None and self.dev >= 0:
            lib.IfmStop(self.dev)
            lib.IfmCloseDevice(self.dev)
            lib.IfmClose()
        self.dev = -1
        self._status = InterferometerStatus.ABSENT


def open_interferometer(params: InterferometerHwParams | None, library: Any | None = None
                        ) -> SiosInterferometer | AbsentInterferometer:
    """A configured interferometer, or an absent one when none is configured or (if allowed)
    its library is missing."""
    if params is None:
        return AbsentInterferometer()
    ifm = SiosInterferometer(params, library=library)
    try:
        ifm.configure()
    except DriverError as exc:
        if params.absent_allowed:
            return AbsentInterferometer(str(exc))
        raise
    return ifm


class FakeSiosLibrary:
    """A Python stand-in with the library's function names (hence camelCase): scripted lengths
    (nm) and status, failing calls (``fail = {"IfmSetMeasurement": -18}``), a log of calls."""

    def __init__(self, lengths_nm: list[float] | None = None, status: int = 0x0010,
                 channels: int = 4, fail: dict[str, int] | None = None) -> None:
        self.lengths_nm = list(lengths_nm or [])
        self.status_raw = status
        self.channels = channels
        self.fail = dict(fail or {})
        self.calls: list[tuple[Any, ...]] = []
        self.valid = True
        self.lost = 0
        self.started = False
        self._current = math.nan

    def _log(self, name: str, *args: Any) -> int:
        self.calls.append((name, *args))
        return self.fail.get(name, 0)

    def IfmDLLVersion(self) -> int:
        return 1

    def IfmInit(self) -> int:
        return self._log("IfmInit")

    def IfmClose(self) -> None:
        self._log("IfmClose")

    def IfmOpenUSB(self, unique_id: int) -> int:
        return self._log("IfmOpenUSB", unique_id) or 1

    def IfmOpenCOM(self, dev: bytes | int) -> int:
        return self._log("IfmOpenCOM", dev) or 1

    def IfmOpenNetwork(self, host: bytes, port: int) -> int:
        return self._log("IfmOpenNetwork", host, port) or 1

    def IfmOpenDemo(self, channels: int) -> int:
        return self._log("IfmOpenDemo", channels) or 1

    def IfmCloseDevice(self, dev: int) -> None:
        self._log("IfmCloseDevice", dev)

    def IfmDeviceValid(self, dev: int) -> int:
        return int(self.valid)

    def IfmChannels(self, dev: int) -> int:
        return self._log("IfmChannels", dev) or self.channels

    def IfmSetTrigger(self, dev: int, mode: int) -> int:
        return self._log("IfmSetTrigger", dev, mode)

    def IfmSetMeasurement(self, dev: int, flags: int, owr: float) -> int:
        return self._log("IfmSetMeasurement", dev, flags, owr)

    def IfmSetDeadPath(self, dev: int, ch: int, mm: int) -> int:
        return self._log("IfmSetDeadPath", dev, ch, mm)

    def IfmSetToZero(self, dev: int, mask: int) -> int:
        return self._log("IfmSetToZero", dev, mask)

    def IfmStart(self, dev: int) -> int:
        self.started = True
        return self._log("IfmStart", dev)

    def IfmStop(self, dev: int) -> int:
        self.started = False
        return self._log("IfmStop", dev)

    def IfmValueCount(self, dev: int) -> int:
        return len(self.lengths_nm) if self.started else 0

    def IfmGetValues(self, dev: int) -> int:
        self._current = self.lengths_nm.pop(0)
        return 0

    def IfmLengthValue(self, dev: int, ch: int) -> float:
        return self._current

    def IfmStatus(self, dev: int, ch: int) -> int:
        return self.status_raw

    def IfmWasLostValues(self, dev: int) -> int:
        return self.lost

    def IfmSignalQuality(self, dev: int, ch: int, select: int) -> int:
        return 100
