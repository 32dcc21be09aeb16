"""The cross-built firmware core on an emulated Cortex-M7 (QEMU's ``mps2-an500``, its UART on a
pty) against the host driver: the same C, compiled for Thumb-2 with the hard-float ABI,
identifies, streams, echoes and disarms by its watchdog.  Skipped where QEMU or the Arm
cross-compiler is not installed (``make firmware`` installs the compiler; QEMU is Debian's
``qemu-system-arm``)."""

from __future__ import annotations

import contextlib
import re
import shutil
import subprocess
import time

import pytest

from gripperd.drivers import daq_protocol as dp
from gripperd.drivers.daq import SerialDaq
from gripperd.drivers.daq_protocol import DeviceFlag as Flag
from gripperd.drivers.daq_protocol import Opcode
from gripperd.drivers.hal import DriverError
from gripperd.drivers.hwconfig import DaqParams
from tests.conftest import ROOT

FIRMWARE = ROOT / "firmware"
ELF = FIRMWARE / "build" / "mps2an500" / "gripperd-qemu.elf"

pytestmark = pytest.mark.skipif(
    shutil.which("qemu-system-arm") is None or shutil.which("arm-none-eabi-gcc") is None,
    reason="needs qemu-system-arm and arm-none-eabi-gcc")


@pytest.fixture()
def qemu_port():
    subprocess.run(["make", "-s", "-C", str(FIRMWARE), "mps2an500"], check=True,
                   capture_output=True, timeout=300)
    proc = subprocess.Popen(["qemu-system-arm", "-M", "mps2-an500", "-display", "none",
                             "-monitor", "none", "-serial", "pty", "-kernel", str(ELF)],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        line = proc.stdout.readline()  # "char device redirected to /dev/pts/N (label serial0)"
        m = re.search(r"(/dev/pts/\d+)", line)
        assert m, line
        yield m.group(1)
    finally:
        proc.terminate()
        with contextlib.suppress(subprocess.TimeoutExpired):
            proc.wait(timeout=10)
        if proc.poll() is None:
            proc.kill()


def test_the_cross_built_core_talks_to_the_host_driver(qemu_port):
    p = DaqParams(port=qemu_port, block_samples=20, output_delay_samples=8, watchdog_ms=100,
                  delay_measure_samples=400, stall_timeout_s=1.0, command_timeout_s=3.0)
    daq = SerialDaq(p, hv_max_V=100.0, gain_V_per_V=20.0, adc_range_V=(0.0, 5.0))
    # connect()'s steps one by one: identify, configure, limits, start, the delay from the echo
    daq.open()
    daq.identify()
    daq.reset_device()
    daq.configure()
    daq.set_limits()
    daq.start_stream()
    info = daq.info
    assert info.name == "gripperd-qemu" and info.sample_rate_Hz == 20000
    assert info.adc_ranges_V == ((0.0, 5.0), (0.0, 10.0)) and info.dac_range_V == (0.0, 10.0)
    # the emulated UART is slower than the stream, so outputs arrive late by varying amounts:
    # the echo says by how much, and the host refuses such a delay (no value most outputs saw)
    # unless they happened to agree; on a loaded machine the UART may lag so far behind that
    # no echo comes back within the measurement at all (the applied code is checked below, on
    # the monitor channel)
    try:
        d = daq.measure_delay()
    except DriverError as exc:
        assert ("most outputs reached the DAQ late" in str(exc)
                or "echoed no applied output" in str(exc)), exc
        d = daq.stats.delay_min_samples
    assert d >= 8 or d == -1  # -1: not measured (no echo yet)
    assert daq.stats.decoder.crc_errors == 0 and daq.stats.lost_samples == 0
    daq.next_sample()
    assert daq.vout == pytest.approx(2.25, abs=1e-3)  # the port's synthetic Vout code
    # armed, the port's monitor channel shows the DAC code the core applied
    daq.command(Opcode.ARM)
    target = 2.0  # volts at the amplifier input
    code = dp.volts_to_code(target, 0.0, 10.0)
    mon = []
    for _ in range(3000):
        daq.next_sample()
        mon.append(daq.monitor_V())
        daq.queue_output(code)
    daq.flush()
    assert max(mon) == pytest.approx(dp.code_to_volts(code, 0.0, 10.0), abs=1e-3)
    assert daq.limit_code >= code
    # the stream stops (the emulated UART would take long to drain 0.6 s of it), the host
    # goes quiet: the firmware's watchdog disarms and latches
    daq.command(Opcode.STOP)
    time.sleep(0.6)
    daq.command(Opcode.GET_STATUS)
    assert daq.status.watchdog_trips == 1 and daq.status.dac_code == dp.CODE_MIN
    assert daq.device_flags & Flag.WATCHDOG_TRIPPED and not daq.device_flags & Flag.ARMED
    daq.close()
