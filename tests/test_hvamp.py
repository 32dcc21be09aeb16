"""HV amplifier drivers (drivers/hvamp.py): the analog path through the DAQ and the MDT69x
serial control channel, against scripted byte exchanges."""

from __future__ import annotations

import math

import pytest
import serial

from gripperd.drivers import daq_protocol as dp
from gripperd.drivers import hal
from gripperd.drivers.daq import SerialDaq
from gripperd.drivers.daq_protocol import CODE_MIN, Opcode
from gripperd.drivers.daq_protocol import FrameType as T
from gripperd.drivers.hal import DriverError
from gripperd.drivers.hvamp import AnalogHVAmp, MDT69xSerial
from gripperd.drivers.hwconfig import DaqParams
from tests.serial_fakes import FakeFirmware, ScriptedSerial


def connected(hv_max: float = 200.0, delay: int = 0, block: int = 1):
    fw = FakeFirmware(delay=delay, block=block)
    daq = SerialDaq(DaqParams(port="/dev/fake", block_samples=block, delay_measure_samples=40),
                    hv_max_V=hv_max, gain_V_per_V=20.0, serial_factory=fw, now=fw.clock.now,
                    sleep=fw.clock.sleep)
    daq.connect()
    daq.next_sample()
    return fw, daq


def sent_codes(fw: FakeFirmware, start: int = 0) -> dict[int, int]:
    out = {}
    for f in fw.host_frames[start:]:
        if f.type == T.OUTPUT:
            out.update({f.idx + i: c for i, c in enumerate(dp.parse_output(f))})
    return out


def drive(daq: SerialDaq, amp: AnalogHVAmp, volts: list[float]) -> list[int]:
    """One tick per value; returns the sample index each value answered."""
    tags = []
    for v in volts:
        daq.next_sample()
        amp.write_voltage(v)
        tags.append(daq.cur_id)
    daq.flush()
    return tags


# ------------------------------------------------------------------ analog path
def test_analog_amp_is_a_hal_amplifier_and_quantises():
    fw, daq = connected()
    amp = AnalogHVAmp(daq, gain_V_per_V=20.0, max_voltage_V=200.0, slew_V_per_s=1e9,
                      monitor_V_per_V=0.05)
    assert isinstance(amp, hal.Amplifier) and not amp.enabled
    amp.enable()
    start = len(fw.host_frames)
    tags = drive(daq, amp, [0.0, 10.0, 100.0, 200.0])
    codes = sent_codes(fw, start)
    lsb = 200.0 / 65535  # 10 V DAC over 16 bits, times the gain
    for tag, v in zip(tags, [0.0, 10.0, 100.0, 200.0], strict=True):
        assert abs(dp.code_to_volts(codes[tag], 0.0, 10.0) * 20.0 - v) <= lsb / 2 + 1e-12
    assert codes[tags[0]] == CODE_MIN and codes[tags[-1]] == 32767
    assert fw.commands.count(Opcode.ARM) == 1


def test_analog_amp_clamps_nan_negative_and_above_vmax():
    fw, daq = connected(hv_max=120.0)
    amp = AnalogHVAmp(daq, gain_V_per_V=20.0, max_voltage_V=120.0, slew_V_per_s=1e9)
    amp.enable()
    start = len(fw.host_frames)
    tags = drive(daq, amp, [math.nan, -5.0, 500.0, math.inf, 119.0])
    codes = sent_codes(fw, start)
    volts = [dp.code_to_volts(codes[t], 0.0, 10.0) * 20.0 for t in tags]
    assert volts[0] == volts[1] == 0.0
    assert volts[2] == volts[3] <= 120.0 and volts[2] == pytest.approx(120.0, abs=0.01)
    assert max(codes.values()) <= daq.limit_code
    assert amp.clamped == 2


def test_analog_amp_limit_code_holds_even_if_max_voltage_is_misconfigured():
    fw, daq = connected(hv_max=100.0)  # the limits frame says 100 V
    amp = AnalogHVAmp(daq, gain_V_per_V=20.0, max_voltage_V=200.0, slew_V_per_s=1e9)
    amp.enable()
    start = len(fw.host_frames)
    drive(daq, amp, [180.0])
    assert max(sent_codes(fw, start).values()) == daq.limit_code
    assert fw.limits.dac_max_code == daq.limit_code
    assert dp.code_to_volts(daq.limit_code, 0.0, 10.0) * 20.0 <= 100.0


def test_analog_amp_slew_limit_per_sample():
    fw, daq = connected()
    amp = AnalogHVAmp(daq, gain_V_per_V=20.0, max_voltage_V=200.0, slew_V_per_s=2e5)  # 10 V/tick
    amp.enable()
    start = len(fw.host_frames)
    tags = drive(daq, amp, [100.0] * 4 + [0.0] * 2)
    codes = sent_codes(fw, start)
    volts = [round(dp.code_to_volts(codes[t], 0.0, 10.0) * 20.0, 2) for t in tags]
    assert volts == [10.0, 20.0, 30.0, 40.0, 30.0, 20.0]
    assert amp.slewed == 6


def test_analog_amp_disable_is_immediate_and_writes_zero():
    fw, daq = connected()
    amp = AnalogHVAmp(daq, gain_V_per_V=20.0, max_voltage_V=200.0, slew_V_per_s=1e9,
                      monitor_V_per_V=0.05)
    amp.enable()
    drive(daq, amp, [50.0, 50.0])
    assert amp.read_monitor() == pytest.approx(
        dp.code_to_volts(fw.applied[2], 0.0, 10.0) / 0.05, abs=1e-9)
    n = len(fw.commands)
    amp.disable()
    assert fw.commands[n:] == [Opcode.DISARM] and not amp.enabled and not fw.armed
    start = len(fw.host_frames)
    drive(daq, amp, [50.0, 80.0])
    assert set(sent_codes(fw, start).values()) == {CODE_MIN}
    amp.enable()
    drive(daq, amp, [0.0])
    assert fw.commands.count(Opcode.ARM) == 2


def test_analog_amp_without_monitor_reads_nan():
    _, daq = connected()
    amp = AnalogHVAmp(daq, gain_V_per_V=20.0, max_voltage_V=200.0, slew_V_per_s=1e9)
    assert math.isnan(amp.read_monitor())


# ------------------------------------------------------------------ MDT69x serial channel
CONNECT = [
    (b"echo=0\r", b"echo=0\r>"),  # echo still on for this one
    (b"id?\r", b"MDT693B Piezo Controller\rFirmware Version: 1.09\r>"),
    (b"vlimit?\r", b"[ 150]\r>"),
    (b"xmin=0\r", b">"),
    (b"xmax=100.000\r", b">"),
    (b"xmax?\r", b"[ 100.0]\r>"),
]


def mdt(script, **kw) -> tuple[MDT69xSerial, ScriptedSerial]:
    port = ScriptedSerial(script)
    dev = MDT69xSerial("/dev/ttyUSB1", max_voltage_V=kw.pop("max_voltage_V", 100.0),
                       serial_factory=lambda **k: port, **kw)
    return dev, port


def test_mdt_connect_sets_its_limit():
    dev, port = mdt(CONNECT)
    dev.connect()
    assert not port.script
    assert dev.identity.startswith("MDT693B") and dev.front_limit_V == 150.0


def test_mdt_setpoint_readback_settles():
    dev, port = mdt(CONNECT + [
        (b"xvoltage=24.680\r", b">"),
        (b"xvoltage?\r", b"[  24.5]\r>"),  # still moving
        (b"xvoltage?\r", b"[  24.8]\r>"),
        (b"xvoltage?\r", b"[  24.8]\r>"),  # two reads agree: settled
    ])
    dev.connect()
    assert dev.set_voltage(24.68) == pytest.approx(24.8)
    assert not port.script


def test_mdt_refuses_setpoints_above_the_limit_without_writing():
    dev, port = mdt(CONNECT)
    dev.connect()
    n = len(port.writes)
    for bad in (100.5, -1.0, math.nan):
        with pytest.raises(DriverError, match="refused|finite"):
            dev.set_voltage(bad)
    assert len(port.writes) == n


def test_mdt_cmd_not_defined_is_an_error():
    dev, _ = mdt(CONNECT + [(b"xvoltage=10.000\r", b"CMD_NOT_DEFINED>")])
    dev.connect()
    with pytest.raises(DriverError, match="rejected 'xvoltage=10.000': CMD_NOT_DEFINED"):
        dev.set_voltage(10.0)


def test_mdt_front_panel_limit_below_configuration():
    dev, port = mdt(CONNECT[:2] + [(b"vlimit?\r", b"[  75]\r>")])
    with pytest.raises(DriverError, match="front-panel limit 75 V is below the configured 100"):
        dev.connect()
    assert not port.is_open


def test_mdt_wrong_device_missing_prompt_and_compat_mode():
    dev, _ = mdt([CONNECT[0], (b"id?\r", b"LCC25 Liquid Crystal Controller\r>")])
    with pytest.raises(DriverError, match="not an MDT69x"):
        dev.connect()
    dev, _ = mdt([CONNECT[0], (b"id?\r", b"MDT693B")])  # no prompt before the timeout
    with pytest.raises(DriverError, match="no '>' prompt"):
        dev.connect()
    dev, _ = mdt([(b"echo=0\r", b"*")])
    with pytest.raises(DriverError, match="compatibility mode"):
        dev.connect()


def test_mdt_readback_out_of_tolerance_and_unsettled():
    dev, _ = mdt(CONNECT + [(b"xvoltage=50.000\r", b">")] + [(b"xvoltage?\r", b"[  47.0]\r>")] * 2)
    dev.connect()
    with pytest.raises(DriverError, match="reads 47 V after setting 50 V"):
        dev.set_voltage(50.0)
    dev, _ = mdt(CONNECT + [(b"xvoltage=5.000\r", b">")]
                 + [(b"xvoltage?\r", f"[  {v:.1f}]\r>".encode()) for v in range(10)],
                 settle_reads=10)
    dev.connect()
    with pytest.raises(DriverError, match="did not settle"):
        dev.set_voltage(5.0)


def test_mdt_close_returns_to_zero_and_port_errors_are_driver_errors():
    dev, port = mdt(CONNECT + [(b"xvoltage=0.000\r", b">")])
    dev.connect()
    dev.close()
    assert port.writes[-1] == b"xvoltage=0.000\r" and not port.is_open

    class Broken(ScriptedSerial):
        def write(self, data):
            raise serial.SerialException("write failed: [Errno 5] Input/output error")

    dev = MDT69xSerial("/dev/ttyUSB1", max_voltage_V=100.0, serial_factory=lambda **k: Broken([]))
    with pytest.raises(DriverError, match="Input/output error"):
        dev.connect()
    with pytest.raises(ValueError):
        MDT69xSerial("/dev/ttyUSB1", max_voltage_V=200.0)


def test_bench_rig_with_an_mdt69x_sets_its_limit_first():
    from gripperd.config import load_config
    from gripperd.drivers.bench import open_bench_rig
    from tests.conftest import ROOT

    cfg = load_config(ROOT / "config" / "rig.toml")
    hw = cfg.hardware
    amp = hw.amplifier.model_copy(update={"kind": "mdt69x", "port": "/dev/ttyUSB1",
                                          "rated_max_V": 150.0})
    cfg = cfg.model_copy(update={
        "hardware": hw.model_copy(update={"amplifier": amp}),
        "limits": cfg.limits.model_copy(update={"voltage_max_V": 150.0})})
    script = [CONNECT[0], CONNECT[1], CONNECT[2], CONNECT[3],
              (b"xmax=150.000\r", b">"), (b"xmax?\r", b"[ 150.0]\r>"),
              (b"xvoltage=0.000\r", b">")]
    port = ScriptedSerial(script)
    fw = FakeFirmware(delay=8, block=4)
    rig = open_bench_rig(cfg, serial_factory=fw, control_serial_factory=lambda **k: port)
    assert rig.control is not None and rig.control.front_limit_V == 150.0
    assert rig.amplifier.max_voltage_V == 150.0
    assert dp.code_to_volts(fw.limits.dac_max_code, 0.0, 10.0) * 20.0 <= 150.0
    rig.close()
    assert not port.script and not port.is_open  # back to 0 V, closed
