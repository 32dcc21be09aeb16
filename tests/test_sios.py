"""SIOS interferometer driver (drivers/sios.py) against FakeSiosLibrary, and the ctypes loader."""

from __future__ import annotations

import ctypes.util
import math

import pytest

from gripperd.drivers import hal
from gripperd.drivers.hal import InterferometerStatus as S
from gripperd.drivers.hwconfig import InterferometerHwParams
from gripperd.drivers.sios import (
    IFM_MEAS_CH1,
    IFM_MEAS_LENGTH,
    IFM_TRIGGER_START,
    AbsentInterferometer,
    FakeSiosLibrary,
    SiosError,
    SiosInterferometer,
    load_library,
    map_status,
    open_interferometer,
)

STABLE = 0x0010


def ifm(lib: FakeSiosLibrary, **kw) -> SiosInterferometer:
    p = InterferometerHwParams(**{"library_path": "/opt/none.so", "channel": 1,
                                  "poll_every_ticks": 5, "dead_path_m": 0.012, **kw})
    dev = SiosInterferometer(p, library=lib)
    dev.configure()
    return dev


def test_configure_sequence_follows_the_library_lifecycle():
    lib = FakeSiosLibrary()
    dev = ifm(lib, output_word_rate_Hz=20000.0, address="3")
    names = [c[0] for c in lib.calls]
    assert names == ["IfmInit", "IfmOpenUSB", "IfmChannels", "IfmSetTrigger",
                     "IfmSetMeasurement", "IfmSetDeadPath", "IfmSetToZero", "IfmStart"]
    assert lib.calls[1] == ("IfmOpenUSB", 3)
    assert lib.calls[3] == ("IfmSetTrigger", 1, IFM_TRIGGER_START)
    assert lib.calls[4] == ("IfmSetMeasurement", 1, (IFM_MEAS_CH1 << 1) | IFM_MEAS_LENGTH,
                            20000.0)
    assert lib.calls[5] == ("IfmSetDeadPath", 1, 1, 12)  # mm, before the zero
    assert lib.calls[6] == ("IfmSetToZero", 1, 0b10)
    assert isinstance(dev, hal.Interferometer) and dev.status() == S.OK
    dev.close()
    assert [c[0] for c in lib.calls[-3:]] == ["IfmStop", "IfmCloseDevice", "IfmClose"]


def test_network_and_demo_transports():
    lib = FakeSiosLibrary()
    ifm(lib, transport="network", address="192.168.0.5:8100")
    assert ("IfmOpenNetwork", b"192.168.0.5", 8100) in lib.calls
    lib = FakeSiosLibrary()
    ifm(lib, transport="demo", address="2")
    assert ("IfmOpenDemo", 2) in lib.calls
    with pytest.raises(hal.DriverError, match="HOST:PORT"):
        ifm(FakeSiosLibrary(), transport="network", address="nohost")


def test_nanometres_become_metres_polled_every_few_ticks():
    lib = FakeSiosLibrary(lengths_nm=[100.0, 250.5, 1234.0], status=STABLE)
    dev = ifm(lib)
    out = [dev.read_displacement() for _ in range(5)]
    assert out[0] == pytest.approx(1234.0e-9)  # drained at the first call: the newest value
    assert all(v == out[0] for v in out) and dev.values_read == 3
    lib.lengths_nm = [-42.0]
    assert dev.read_displacement() == pytest.approx(-42.0e-9)  # the 6th call polls again
    assert dev.status() == S.OK


def test_status_mapping():
    assert map_status(STABLE) == S.OK
    assert map_status(STABLE | 0x0001) == S.BEAM_BREAK
    assert map_status(STABLE | 0x0002) == S.LOW_SIGNAL
    assert map_status(0) == S.LASER_UNSTABLE  # LASER_STABLE not set
    assert map_status(STABLE | 0x0020) == S.LASER_UNSTABLE
    assert map_status(STABLE | 0x0100) == S.OVERFLOW
    assert map_status(STABLE | 0x0200) == S.LOST_VALUES


def test_beam_break_latches_until_zero_and_lost_values_surface():
    lib = FakeSiosLibrary(lengths_nm=[10.0], status=STABLE | 0x0001)
    dev = ifm(lib, poll_every_ticks=1)
    assert math.isnan(dev.read_displacement()) and S.BEAM_BREAK in dev.status()
    lib.status_raw = STABLE
    lib.lengths_nm = [11.0]
    assert math.isnan(dev.read_displacement()) and S.BEAM_BREAK in dev.status()  # latched
    dev.zero()
    lib.lengths_nm = [12.0]
    lib.lost = 1
    assert dev.read_displacement() == pytest.approx(12e-9)
    assert dev.status() == S.LOST_VALUES


def test_unplugged_device_is_absent():
    lib = FakeSiosLibrary(lengths_nm=[5.0], status=STABLE)
    dev = ifm(lib, poll_every_ticks=1)
    lib.valid = False
    assert math.isnan(dev.read_displacement()) and dev.status() == S.ABSENT


def test_negative_return_codes_name_the_error():
    with pytest.raises(SiosError, match=r"IfmSetMeasurement failed: OWR_TOOHIGHT \(-18\)"):
        ifm(FakeSiosLibrary(fail={"IfmSetMeasurement": -18}))
    with pytest.raises(SiosError, match="INVALID_USB_ID"):
        ifm(FakeSiosLibrary(fail={"IfmOpenUSB": -12}))
    with pytest.raises(hal.DriverError, match="no channel 1"):
        ifm(FakeSiosLibrary(channels=1))


def test_absent_library_is_a_clear_driver_error(tmp_path):
    missing = str(tmp_path / "libsiosifm.so")
    with pytest.raises(hal.DriverError, match="cannot load the SIOS library"):
        SiosInterferometer(InterferometerHwParams(library_path=missing)).configure()
    with pytest.raises(hal.DriverError, match="no SIOS library configured"):
        SiosInterferometer(InterferometerHwParams()).configure()
    absent = open_interferometer(InterferometerHwParams(library_path=missing))
    assert isinstance(absent, AbsentInterferometer) and "cannot load" in absent.reason
    assert math.isnan(absent.read_displacement()) and absent.status() == S.ABSENT
    with pytest.raises(hal.DriverError):
        open_interferometer(InterferometerHwParams(library_path=missing, absent_allowed=False))
    assert isinstance(open_interferometer(None), AbsentInterferometer)


def test_ctypes_loader_checks_every_function():
    libc = ctypes.util.find_library("c")
    if libc is None:
        pytest.skip("no C library to load")
    with pytest.raises(hal.DriverError, match="lacks IfmDLLVersion"):
        load_library(libc)


STUB_C = r"""
#include <string.h>
static int started, pos;
static double vals[3] = {100.0, 200.5, -3.25}, cur;
int IfmDLLVersion(void) { return 42; }
int IfmInit(void) { return 0; }
void IfmClose(void) {}
int IfmOpenUSB(int id) { return id == 7 ? 3 : -12; }
int IfmOpenCOM(const char *dev) { return strcmp(dev, "/dev/ttyS9") == 0 ? 4 : -1; }
int IfmOpenNetwork(const char *ip, int port) { return 5; }
int IfmOpenDemo(int channels) { return 6; }
void IfmCloseDevice(int dev) {}
int IfmDeviceValid(int dev) { return 1; }
int IfmChannels(int dev) { return 4; }
int IfmSetTrigger(int dev, unsigned int mode) { return 0; }
int IfmSetMeasurement(int dev, unsigned int flags, double owr) { return owr > 1e6 ? -18 : 0; }
int IfmSetDeadPath(int dev, int ch, int mm) { return 0; }
int IfmSetToZero(int dev, int mask) { return 0; }
int IfmStart(int dev) { started = 1; pos = 0; return 0; }
int IfmStop(int dev) { started = 0; return 0; }
int IfmValueCount(int dev) { return started ? 3 - pos : 0; }
int IfmGetValues(int dev) { cur = vals[pos++]; return 0; }
double IfmLengthValue(int dev, int ch) { return cur; }
unsigned int IfmStatus(int dev, int ch) { return 0x10; }
int IfmWasLostValues(int dev) { return 0; }
int IfmSignalQuality(int dev, int ch, int select) { return 99; }
"""


def test_real_ctypes_path_with_a_stub_library(tmp_path):
    """A C library with the vendor's prototypes: argument and return types go through ctypes."""
    import shutil
    import subprocess

    cc = shutil.which("cc") or shutil.which("gcc")
    if cc is None:
        pytest.skip("no C compiler")
    src, so = tmp_path / "stub.c", tmp_path / "libsiosifm.so"
    src.write_text(STUB_C)
    subprocess.run([cc, "-shared", "-fPIC", "-o", str(so), str(src)], check=True,
                   capture_output=True)
    lib = load_library(str(so))
    assert lib.IfmDLLVersion() == 42
    dev = SiosInterferometer(InterferometerHwParams(library_path=str(so), address="7",
                                                    poll_every_ticks=1))
    dev.configure()
    assert dev.read_displacement() == pytest.approx(-3.25e-9) and dev.status() == S.OK
    dev.close()
    com = SiosInterferometer(InterferometerHwParams(library_path=str(so), transport="com",
                                                    address="/dev/ttyS9"))
    com.configure()
    assert com.dev == 4
    with pytest.raises(SiosError, match="OWR_TOOHIGHT"):
        SiosInterferometer(InterferometerHwParams(library_path=str(so), address="7",
                                                  output_word_rate_Hz=2e6)).configure()
    with pytest.raises(SiosError, match="INVALID_USB_ID"):
        SiosInterferometer(InterferometerHwParams(library_path=str(so), address="1")).configure()
