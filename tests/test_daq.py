"""The DAQ driver (drivers/daq.py) against scripted serial exchanges and an in-process firmware
(tests/serial_fakes.py); the bench hardware configuration (drivers/hwconfig.py, rig.toml) and
the MS3110 calibration (drivers/ms3110.py)."""

from __future__ import annotations

import math

import numpy as np
import pytest
import serial

from gripperd.config import ConfigError, load_config
from gripperd.drivers import daq_core, hal
from gripperd.drivers import daq_protocol as dp
from gripperd.drivers.bench import open_bench_rig
from gripperd.drivers.daq import DaqReadout, DeviceClock, PySerialDaq, SerialDaq
from gripperd.drivers.daq_protocol import CODE_MAX, CODE_MIN, NO_INDEX, Opcode
from gripperd.drivers.daq_protocol import DeviceFlag as Flag
from gripperd.drivers.daq_protocol import FrameType as T
from gripperd.drivers.hal import DriverError
from gripperd.drivers.hvamp import AnalogHVAmp, PyAnalogHVAmp
from gripperd.drivers.hwconfig import DaqParams, HardwareParams, check_against
from gripperd.drivers.ms3110 import CapReadout, Ms3110Calibration, MS3110Config
from tests.conftest import ROOT
from tests.serial_fakes import FakeClock, FakeFirmware, ScriptedSerial, frame

RIG = ROOT / "config" / "rig.toml"
P = 1 / 20000


@pytest.fixture(autouse=True, params=["c", "python"])
def core(request, monkeypatch):
    """Every test here on both cores of the driver (drivers/daq_core.py): ``SerialDaq`` is the
    C one where it is built, ``PySerialDaq`` the Python reference."""
    if request.param == "c" and not issubclass(SerialDaq, daq_core.CCore or ()):
        pytest.skip("the C core is not built")
    cls = SerialDaq if request.param == "c" else PySerialDaq
    monkeypatch.setitem(globals(), "SerialDaq", cls)
    monkeypatch.setitem(globals(), "AnalogHVAmp",
                        AnalogHVAmp if request.param == "c" else PyAnalogHVAmp)
    return request.param


@pytest.fixture(scope="module")
def rig_cfg():
    return load_config(RIG)


def params(**kw) -> DaqParams:
    base = dict(port="/dev/fake-daq", block_samples=1, delay_measure_samples=40,
                watchdog_ms=50, heartbeat_ms=10)
    base.update(kw)
    return DaqParams(**base)


def make(fw: FakeFirmware, **kw) -> SerialDaq:
    return SerialDaq(params(block_samples=fw.block, **kw), hv_max_V=200.0, gain_V_per_V=20.0,
                     adc_range_V=(0.0, 5.0), serial_factory=fw, now=fw.clock.now,
                     sleep=fw.clock.sleep)


def rig_parts(daq: SerialDaq):
    return (DeviceClock(daq), DaqReadout(daq),
            AnalogHVAmp(daq, gain_V_per_V=20.0, max_voltage_V=200.0, slew_V_per_s=1e7))


# ------------------------------------------------------------------ handshake, byte for byte
def test_handshake_scripted_bytes():
    ident = dp.Identity(2, (1, 0), 20000, 100, 64, 7, (0.0, 10.0), CODE_MAX, "bench-daq",
                        ((0.0, 5.0), (0.0, 10.0)))

    def ack(seq, req, op, res=0):
        return dp.encode_frame(T.ACK, seq, 5, 0, 0, dp.ack_payload(req, op, res))

    identify = frame(T.CMD, 0, NO_INDEX, 0, dp.cmd_payload(1, Opcode.IDENTIFY))
    # the wire image of the first request, pinned (header, payload), then its CRC
    raw = dp.cobs_decode(identify[:-1])
    assert raw[:16].hex() == "01030000ffffffff0000000001000100"
    limits = dp.Limits(16383, 150.0, 20.0)  # 150 V / 20 = 7.5 V on a 0-10 V DAC
    script = [
        (identify, b"boot banner\r\n\x00" + dp.encode_frame(T.ID, 0, 5, 0, 0, ident.pack())
         + ack(1, 1, Opcode.IDENTIFY)),
        (frame(T.CMD, 1, NO_INDEX, 0, dp.cmd_payload(2, Opcode.CONFIGURE,
                                                     dp.Configure(4, 50, 8, 2).pack())),
         ack(2, 2, Opcode.CONFIGURE)),
        (frame(T.CMD, 2, NO_INDEX, 0, dp.cmd_payload(3, Opcode.SET_LIMITS, limits.pack())),
         ack(3, 3, Opcode.SET_LIMITS)),
        (frame(T.CMD, 3, NO_INDEX, 0, dp.cmd_payload(4, Opcode.START)), ack(4, 4, Opcode.START)),
    ]
    clock = FakeClock()
    port = ScriptedSerial(script, clock=clock, initial=b"stale bytes")
    daq = SerialDaq(params(block_samples=4, output_delay_samples=8), hv_max_V=150.0,
                    gain_V_per_V=20.0, adc_range_V=(0.0, 5.0), serial_factory=lambda **k: port,
                    now=clock.now, sleep=clock.sleep)
    daq.open()
    info = daq.identify()
    daq.configure()
    daq.set_limits()
    daq.start_stream()
    assert not port.script and port.resets == 1  # stale input flushed before IDENTIFY
    assert info.name == "bench-daq" and info.sample_rate_Hz == 20000
    assert daq.limit_code == 16383 and daq.zero_code == CODE_MIN
    assert dp.code_to_volts(daq.limit_code, 0.0, 10.0) * 20.0 <= 150.0
    assert daq.stats.decoder.resyncs == 1  # the banner
    assert daq.stats.seq_gaps == 0


def test_identity_mismatch_is_refused():
    fw = FakeFirmware(sample_rate_Hz=10000)
    daq = make(fw)
    with pytest.raises(DriverError, match="sample rate 10000"):
        daq.connect()
    assert not daq.connected
    fw = FakeFirmware(adc0=(-5.0, 5.0))
    with pytest.raises(DriverError, match="Vout channel spans"):
        make(fw).connect()


def test_no_answer_is_a_clear_error():
    port = ScriptedSerial([(None, b"")] * 3)
    daq = SerialDaq(params(), hv_max_V=200.0, gain_V_per_V=20.0,
                    serial_factory=lambda **k: port, now=port.clock.now, sleep=port.clock.sleep)
    daq.open()
    with pytest.raises(DriverError, match="no DAQ identity.*did not acknowledge IDENTIFY"):
        daq.identify()


def test_limits_refused_by_firmware():
    fw = FakeFirmware()
    fw.nak[Opcode.SET_LIMITS] = dp.Result.ABOVE_LIMIT
    with pytest.raises(DriverError, match="refused SET_LIMITS: ABOVE_LIMIT"):
        make(fw).connect()


# ------------------------------------------------------------------ delay, stream, outputs
@pytest.mark.parametrize(("delay", "block"), [(0, 1), (2, 3), (5, 4)])
def test_delay_measured_from_the_echo(delay, block):
    fw = FakeFirmware(delay=delay, block=block)
    daq = make(fw)
    assert daq.connect() == delay
    assert daq.stats.delay_min_samples == daq.stats.delay_max_samples == delay
    clock, readout, amp = rig_parts(daq)
    ks = [clock.wait() for _ in range(3)]
    assert ks == [0, 1, 2]
    assert fw.config == dp.Configure(block, 50, 0, 2) and fw.limits.dac_max_code == CODE_MAX


def test_delay_is_what_most_outputs_saw():
    """An output that reached the device late was applied later: a few of them (a host that
    stalled for a moment) do not change the measured delay; most of them are refused."""
    fw = FakeFirmware(delay=5, block=4)
    fw.output_lag = lambda tag: 7 if (tag // 20) % 10 == 0 else 0  # runs of 20, 1 in 10
    daq = make(fw, delay_measure_samples=800)
    assert daq.connect() == 5
    assert daq.stats.delay_min_samples == 5 and daq.stats.delay_max_samples > 5
    fw = FakeFirmware(delay=5, block=4)
    fw.output_lag = lambda tag: 3 * ((tag // 20) % 4)  # 0, 3, 6, 9 late: no delay most saw
    with pytest.raises(DriverError, match="most outputs reached the DAQ late"):
        make(fw, delay_measure_samples=800).connect()


def test_no_echo_means_no_delay():
    fw = FakeFirmware(echo=False)
    with pytest.raises(DriverError, match="echoed no applied output"):
        make(fw).connect()


def test_blocks_read_and_answered_in_few_syscalls():
    fw = FakeFirmware(delay=4, block=4)
    daq = make(fw)
    daq.connect()
    clock, readout, amp = rig_parts(daq)
    amp.enable()
    clock.wait()  # the first refill drains what queued since the start (its own test)
    while daq._i != daq._len - 1:
        clock.wait()
    r0, w0, f0 = fw.reads, fw.writes, daq.stats.output_frames
    n = 400
    for _ in range(n):
        clock.wait()
        amp.write_voltage(12.0)
    frames = n // 4
    assert fw.reads - r0 <= 2 * frames + 2  # one blocking byte + the rest, per block
    assert fw.writes - w0 <= frames + 2  # all the block's outputs in one write
    assert daq.stats.output_frames - f0 in (frames - 1, frames)  # the last block: next wait
    assert all(f.n <= 4 for f in fw.host_frames if f.type == T.OUTPUT)


def test_outputs_tagged_with_their_sample_and_last_write_wins():
    fw = FakeFirmware(delay=1, block=2)
    daq = make(fw)
    daq.connect()
    clock, _, amp = rig_parts(daq)
    amp.enable()
    start = len(fw.host_frames)
    tags = {}
    for _ in range(10):
        clock.wait()
        amp.write_voltage(5.0)
        amp.write_voltage(30.0)  # rewritten in the same tick: only this one is sent
        tags[daq.cur_id] = amp.code_for(30.0)
    clock.wait()
    sent = {}
    for f in fw.host_frames[start:]:
        if f.type == T.OUTPUT:
            sent.update({f.idx + i: c for i, c in enumerate(dp.parse_output(f))})
    assert {t: sent[t] for t in tags} == tags


def test_lost_samples_counted_exactly_and_skipped_by_the_clock():
    fw = FakeFirmware(delay=0, block=4)
    daq = make(fw)
    daq.connect()
    clock, _, _ = rig_parts(daq)
    k0 = clock.wait()
    base = daq.cur_id
    fw.skip = set(range(base + 20, base + 27)) | {base + 60}
    ks = [clock.wait() for _ in range(100)]
    jumps = [b - a for a, b in zip(ks, ks[1:], strict=False) if b - a != 1]
    assert sorted(jumps) == [2, 8] and ks[0] == k0 + 1
    assert daq.stats.lost_samples == 8 and daq.stats.lost_spans == 2
    assert daq.stats.seq_gaps == 0  # frames were not lost, samples were never sent


def test_crc_corruption_counted_resynced_and_survived():
    fw = FakeFirmware(delay=0, block=4)
    daq = make(fw)
    daq.connect()
    clock, _, _ = rig_parts(daq)
    clock.wait()
    fw.corrupt_next = 3
    ks = [clock.wait() for _ in range(60)]
    assert daq.stats.crc_errors == 3 and daq.stats.resyncs == 3
    assert daq.stats.lost_samples == 12  # three frames of four
    assert daq.stats.seq_gaps == 3
    assert ks[-1] - ks[0] == 59 + 12


def test_backlog_is_lateness():
    fw = FakeFirmware(delay=3, block=4)
    daq = make(fw)
    daq.connect()
    clock, _, _ = rig_parts(daq)
    clock.wait()
    while daq._i != daq._len - 1:  # finish the current block
        clock.wait()
    assert clock.lateness_s() == 0.0
    fw.frames_per_read = 3  # the host fell behind: three blocks arrive in one read
    late = []
    for _ in range(12):
        clock.wait()
        late.append(clock.lateness_s())
    # due: the frame's earliest arrival plus one period per sample before it in the frame
    assert late == pytest.approx([P * i for i in (8, 7, 6, 5, 4, 3, 2, 1, 0, 0, 0, 0)])
    assert daq.stats.max_backlog_samples == 8
    assert not clock.lockstep


def test_first_tick_skips_what_queued_before_the_loop_ran():
    """Frames that queued in the link between the stream's start and the first tick (the
    daemon's start-up) are read through until the link delivers at the device's pace: the loop
    starts on a current sample, on time, not on a backlog it then handles late."""
    fw = FakeFirmware(delay=3, block=4)
    daq = make(fw)
    daq.connect()
    clock, _, _ = rig_parts(daq)
    fw.frames_per_read = 40  # 160 samples queued: the tty hands them over in pieces
    k_queue_end = fw.k + 40 * 4  # the first sample after the queue
    fw.clock.t += 40 * 4 / 20000  # ... taken while the host was busy
    skipped0 = daq.stats.skipped_samples
    clock.wait()
    fw.frames_per_read = 1
    assert daq.cur_id >= k_queue_end  # past the whole queue
    assert daq.stats.skipped_samples - skipped0 >= 160
    while daq._i != daq._len - 1:
        clock.wait()
        assert clock.lateness_s() == 0.0
    for _ in range(8):  # and on time from there on
        clock.wait()
        assert clock.lateness_s() == 0.0


def test_late_is_past_the_playout_slack_and_late_arrivals_are_counted():
    """The device clock's tick is late when its output can no longer make its playout slot: the
    measured delay less the block still in flight; a frame that arrives later than the
    earliest-arrival schedule is counted as the link's."""
    fw = FakeFirmware(delay=8, block=4)
    daq = make(fw)
    daq.connect()
    clock, _, _ = rig_parts(daq)
    assert clock.late_after_s == pytest.approx(4 * P)
    for _ in range(16):
        clock.wait()
    while daq._i != daq._len - 1:
        clock.wait()
    arrivals0 = daq.stats.late_arrival_frames
    fw.clock.t += 10 * P  # the next frame reaches the host 10 periods late
    clock.wait()
    assert clock.lateness_s() > clock.late_after_s  # a late tick
    assert daq.stats.late_arrival_frames - arrivals0 >= 1
    fw = FakeFirmware(delay=2, block=4)  # never below one period
    daq = make(fw)
    daq.connect()
    assert rig_parts(daq)[0].late_after_s == pytest.approx(P)


def test_stall_raises_then_recovers():
    fw = FakeFirmware(delay=0, block=2)
    daq = make(fw, stall_timeout_s=0.05)
    daq.connect()
    clock, _, _ = rig_parts(daq)
    clock.wait()
    clock.wait()
    fw.silent = True
    t0 = fw.clock.t
    with pytest.raises(DriverError, match="stalled"):
        clock.wait()
    assert fw.clock.t - t0 == pytest.approx(0.05, abs=0.01)
    fw.silent = False
    clock.wait()
    assert daq.stats.stalls == 1


def test_saturated_vout_reaches_the_rail():
    fw = FakeFirmware(delay=0, block=4)
    daq = make(fw)
    daq.connect()
    clock, readout, _ = rig_parts(daq)
    clock.wait()
    fw.vout_codes = lambda j: CODE_MAX
    for _ in range(8):
        clock.wait()
    assert readout.read_vout() == readout.adc_max_V == 5.0
    fw.vout_codes = lambda j: CODE_MIN
    for _ in range(4):
        clock.wait()
    assert readout.read_vout() == 0.0
    assert daq.stats.saturated_samples >= 8


# ------------------------------------------------------------------ arming, watchdog
def test_arm_refused_surfaces_at_the_next_wait():
    fw = FakeFirmware(delay=0, block=2)
    fw.nak[Opcode.ARM] = dp.Result.BAD_STATE
    daq = make(fw)
    daq.connect()
    clock, _, amp = rig_parts(daq)
    clock.wait()
    amp.enable()
    assert amp.enabled  # asked for; the answer comes with the stream
    with pytest.raises(DriverError, match="refused ARM: BAD_STATE"):
        for _ in range(6):
            clock.wait()
    assert not amp.enabled


def test_watchdog_trip_reported_as_driver_error():
    fw = FakeFirmware(delay=0, block=2)
    daq = make(fw)
    daq.connect()
    clock, _, amp = rig_parts(daq)
    clock.wait()
    amp.enable()
    for _ in range(6):
        clock.wait()
        amp.write_voltage(40.0)
    assert fw.armed and daq.armed
    fw.armed = False
    fw.flags_or = int(Flag.WATCHDOG_TRIPPED)
    with pytest.raises(DriverError, match="watchdog tripped"):
        for _ in range(6):
            clock.wait()
    assert not amp.enabled and daq.stats.watchdog_trips == 1
    n = len(fw.host_frames)
    clock.wait()
    amp.write_voltage(40.0)  # disabled: only the 0 V code goes out
    daq.flush()
    outs = [f for f in fw.host_frames[n:] if f.type == T.OUTPUT]
    assert outs and all(set(dp.parse_output(f)) == {CODE_MIN} for f in outs)


def test_disable_sends_disarm_at_once_and_heartbeats_when_idle():
    fw = FakeFirmware(delay=0, block=2)
    daq = make(fw)
    daq.connect()
    clock, _, amp = rig_parts(daq)
    clock.wait()
    amp.enable()
    clock.wait()
    clock.wait()
    n = len(fw.commands)
    amp.disable()
    assert fw.commands[n:] == [Opcode.DISARM] and not fw.armed
    hb = sum(f.type == T.HEARTBEAT for f in fw.host_frames)
    fw.clock.t += 1.0
    daq.flush()  # nothing queued: a heartbeat carries the last consumed sample
    last = fw.host_frames[-1]
    assert last.type == T.HEARTBEAT and last.idx == daq.cur_id
    assert sum(f.type == T.HEARTBEAT for f in fw.host_frames) == hb + 1


# ------------------------------------------------------------------ disconnect, reconnect
def test_disconnect_forces_hv_off_and_reconnects_with_backoff():
    clock = FakeClock()
    fw = FakeFirmware(delay=2, block=2, clock=clock)
    attempts = []

    def factory(**kw):
        attempts.append(kw["port"])
        if 2 <= len(attempts) <= 3:
            raise serial.SerialException("could not open port: No such file or directory")
        return fw(**kw)

    daq = SerialDaq(params(block_samples=2, reconnect_backoff_initial_s=0.05),
                    hv_max_V=200.0, gain_V_per_V=20.0, serial_factory=factory, now=clock.now,
                    sleep=clock.sleep)
    daq.connect()
    dclock, _, amp = rig_parts(daq)
    amp.enable()
    ks = [dclock.wait() for _ in range(10)]
    assert amp.enabled
    fw.fail_reads = True
    with pytest.raises(DriverError, match="link lost.*HV forced off"):
        for _ in range(10):
            ks.append(dclock.wait())
    assert not amp.enabled and daq.stats.disconnects == 1
    amp.write_voltage(50.0)  # the engine writes 0 V / anything: must not raise
    fw.fail_reads = False
    fw.armed = False  # the firmware's watchdog disarmed it meanwhile
    errors = 0
    for _ in range(200):
        try:
            ks.append(dclock.wait())
            break
        except DriverError:
            errors += 1
    assert daq.stats.reconnects == 1 and daq.stats.reconnect_failures == 2
    assert errors >= 3 and len(attempts) == 4
    big = [s for s in clock.sleeps if s > 0]
    assert sum(big) == pytest.approx(0.05 + 0.1 + 0.2, abs=0.02)  # doubling backoff
    assert not amp.enabled and not fw.armed  # stays safe until the supervisor re-enables
    ks += [dclock.wait() for _ in range(5)]
    assert all(b > a for a, b in zip(ks, ks[1:], strict=False))
    assert fw.commands.count(Opcode.IDENTIFY) == 2 and fw.commands.count(Opcode.START) == 2


def test_reconnect_with_another_delay_is_fatal():
    fw = FakeFirmware(delay=1, block=2)
    daq = make(fw)
    daq.connect()
    dclock, _, _ = rig_parts(daq)
    dclock.wait()
    fw.fail_reads = True
    with pytest.raises(DriverError):
        for _ in range(4):
            dclock.wait()
    fw.fail_reads = False
    fw.delay = 3
    msg = ""
    for _ in range(100):
        try:
            dclock.wait()
        except DriverError as exc:
            msg = str(exc)
            if "no longer" in msg:
                break
    assert "transport delay is 3 samples, not 1" in msg
    with pytest.raises(DriverError, match="no longer"):
        dclock.wait()


# ------------------------------------------------------------------ the rig
def test_bench_rig_implements_the_hal(rig_cfg):
    fw = FakeFirmware(delay=8, block=4)
    rig = open_bench_rig(rig_cfg, serial_factory=fw)
    assert isinstance(rig, hal.Rig)
    assert isinstance(rig.clock, hal.Clock) and isinstance(rig.readout, hal.ForceReadout)
    assert isinstance(rig.amplifier, hal.Amplifier)
    assert isinstance(rig.interferometer, hal.Interferometer)
    assert rig.clock.period_s == pytest.approx(50e-6)
    assert rig.amplifier.max_voltage_V == 200.0 and rig.readout.adc_max_V == 5.0
    assert fw.config == dp.Configure(4, 50, 8, 2)
    assert rig.interferometer.status() == hal.InterferometerStatus.ABSENT  # no SIOS library
    assert math.isnan(rig.interferometer.read_displacement())
    assert [rig.clock.wait() for _ in range(3)] == [0, 1, 2]
    rig.amplifier.write_voltage(20.0)
    rig.close()
    assert fw.commands[-2:] == [Opcode.DISARM, Opcode.STOP] and not fw.is_open


def test_bench_rig_refuses_a_design_without_the_measured_delay(rig_cfg):
    fw = FakeFirmware(delay=3, block=4)
    with pytest.raises(DriverError, match="measured transport delay 3 samples.*= 8"):
        open_bench_rig(rig_cfg, serial_factory=fw)
    assert not fw.is_open


def test_bench_rig_needs_the_device_clock_and_hardware(rig_cfg, paper_cfg):
    with pytest.raises(DriverError, match="no \\[hardware\\] table"):
        open_bench_rig(paper_cfg)
    cfg = rig_cfg.model_copy(update={"loop": rig_cfg.loop.model_copy(update={"clock": "host"})})
    with pytest.raises(DriverError, match='loop.clock = "device"'):
        open_bench_rig(cfg)


# ------------------------------------------------------------------ configuration
def test_rig_toml_loads_and_matches_the_model(rig_cfg):
    hw = rig_cfg.hardware
    assert isinstance(hw, HardwareParams) and rig_cfg.loop.clock == "device"
    assert hw.daq.sample_rate_Hz == rig_cfg.loop.rate_Hz
    assert rig_cfg.design.transport_delay_samples == hw.daq.output_delay_samples
    check_against(hw, rig_cfg)


def _rig_text(**subs: str) -> str:
    text = RIG.read_text().replace('extends = "paper.toml"',
                                   f'extends = "{ROOT / "config" / "paper.toml"}"')
    for old, new in subs.items():
        assert old in text
        text = text.replace(old, new)
    return text


def test_lpf_corner_too_high_for_20_kHz_is_a_clear_error(tmp_path):
    p = tmp_path / "rig.toml"
    p.write_text(_rig_text(**{"lpf_corner_Hz = 4000.0": "lpf_corner_Hz = 8000.0"}))
    with pytest.raises(ConfigError, match="low-pass corner 8000 Hz is too high.*<= fs/4 = 5000"):
        load_config(p)


def test_hardware_tables_are_strict(tmp_path):
    p = tmp_path / "rig.toml"
    p.write_text(_rig_text(**{"block_samples = 4": "block_samples = 4\nblocksize = 4"}))
    with pytest.raises(ConfigError, match="hardware.daq.blocksize.*Extra inputs"):
        load_config(p)
    p.write_text(_rig_text(**{'kind = "analog"': 'kind = "mdt69x"\nport = "/dev/ttyUSB0"'}))
    with pytest.raises(ConfigError, match="MDT69x gives at most 150 V"):
        load_config(p)
    p.write_text(_rig_text(**{"watchdog_ms = 50": "watchdog_ms = 15"}))
    with pytest.raises(ConfigError, match="at least twice heartbeat_ms"):
        load_config(p)


def test_hv_limit_checked_against_the_amplifier(tmp_path, rig_cfg):
    p = tmp_path / "rig.toml"
    p.write_text(_rig_text(**{"rated_max_V = 200.0": "rated_max_V = 150.0"}))
    with pytest.raises(ConfigError, match="field 'hardware'.*voltage_max_V 200 V exceeds "
                                          "hardware.amplifier.rated_max_V 150 V"):
        load_config(p)  # at load time: the limit is above what this amplifier may give
    p.write_text(_rig_text(**{"gain_V_per_V = 20.0 ": "gain_V_per_V = 15.0 "}))
    with pytest.raises(ConfigError, match="gain_V_per_V 15 != amplifier.gain_V_per_V 20"):
        load_config(p)
    hw = rig_cfg.hardware
    weak = hw.model_copy(update={"amplifier": hw.amplifier.model_copy(
        update={"rated_max_V": 150.0, "gain_V_per_V": 15.0})})
    with pytest.raises(ValueError, match="voltage_max_V 200 V exceeds .*rated_max_V 150.*gain"):
        check_against(weak, rig_cfg)
    cfg = rig_cfg.model_copy(update={"hardware": weak})
    with pytest.raises(DriverError, match="hardware configuration"):
        open_bench_rig(cfg, serial_factory=FakeFirmware())
    with pytest.raises(Exception, match="frozen"):
        hw.daq.port = "/dev/null"


# ------------------------------------------------------------------ MS3110
def test_ms3110_config_is_static_and_checks_sampling():
    cfg = MS3110Config(cs1_trim_F=1e-12, cs2_trim_F=2e-12, cf_F=10e-12, gain_V_per_V=2.0,
                       vref_V=2.25, v2p25_V=2.25, lpf_corner_Hz=5000.0, source="bench log")
    cfg.check_sampling(20000.0)  # exactly fs/4 is allowed
    assert cfg.attenuation_at_nyquist_dB(20000.0) == pytest.approx(12.3, abs=0.1)
    with pytest.raises(ValueError, match="fs/4"):
        cfg.check_sampling(19000.0)
    assert not any(hasattr(cfg, a) for a in ("write_register", "burn_eeprom", "program"))


def test_cap_readout_calibration():
    cal = Ms3110Calibration(sensitivity_N_per_V=50e-6, offset_V=2.25, saturation_margin_V=0.05,
                            noise_floor_V=1e-4)
    r = CapReadout(cal, 0.0, 5.0)
    assert r.force_from_vout(2.45) == pytest.approx(10e-6)
    rng = np.random.default_rng(0)
    r.set_tare(2.30 + 1e-3 * rng.standard_normal(1000))
    assert r.tare_V == pytest.approx(2.30, abs=2e-4)
    assert r.vout_from_force(r.force_from_vout(3.1)) == pytest.approx(3.1)
    assert list(r.is_saturated(np.array([0.01, 0.06, 2.5, 4.94, 4.96, np.nan]))) == \
        [True, False, False, False, True, True]
    assert r.headroom_V(4.0) == pytest.approx(0.95)
    with pytest.raises(DriverError, match="saturated"):
        r.set_tare([2.2, 4.99])
    with pytest.raises(DriverError, match="flat"):
        r.check_alive([2.25] * 100)  # an unprogrammed part sits at VREF without noise
    r.check_alive(2.25 + 1e-3 * rng.standard_normal(100))
    with pytest.raises(ValueError, match="capacitance_per_V_F"):
        r.delta_c_from_vout(2.3)


def test_measure_transport_delay_for_the_design(rig_cfg):
    from gripperd.drivers.bench import measure_transport_delay

    fw = FakeFirmware(delay=6, block=4)
    d, stats = measure_transport_delay(rig_cfg, serial_factory=fw)
    assert d == 6 and stats.delay_min_samples == 6 and not fw.is_open and not fw.armed
    assert Opcode.ARM not in fw.commands  # HV never enabled for the measurement
