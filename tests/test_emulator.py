"""The bench drivers against the pty DAQ emulator (drivers/emulator.py): a real pty, pyserial,
the protocol, the simulated plant behind it, and the faults the link can have."""

from __future__ import annotations

import contextlib
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from gripperd import allocations
from gripperd.config import load_config
from gripperd.drivers import daq_core, hal
from gripperd.drivers import daq_protocol as dp
from gripperd.drivers.daq import DaqReadout, DeviceClock, PySerialDaq, SerialDaq
from gripperd.drivers.daq_protocol import CODE_MAX, Opcode
from gripperd.drivers.emulator import DaqEmulator
from gripperd.drivers.hal import DriverError
from gripperd.drivers.hvamp import AnalogHVAmp
from gripperd.drivers.hwconfig import DaqParams
from gripperd.drivers.sim import SimRig
from gripperd.drivers.sios import AbsentInterferometer
from gripperd.engine import LoopEngine
from gripperd.supervisor import State
from tests.allocations import beyond_the_loop
from tests.conftest import ROOT

RIG = ROOT / "config" / "rig.toml"
GAIN = 20.0


@pytest.fixture(scope="module")
def cfg():
    return load_config(RIG)


# In real time an output must reach the device before its slot for the delay to be the
# playout delay: blocks of 20 samples (1 ms) and a pty under load want some 3 ms of it
REALTIME_DELAY = 60


def daq_for(emu: DaqEmulator, hv_max_V: float = 200.0, cls: type = SerialDaq,
            **kw) -> SerialDaq:
    p = dict(port=emu.port, block_samples=4, output_delay_samples=0, watchdog_ms=500,
             delay_measure_samples=200, stall_timeout_s=0.5)
    p.update(kw)
    return cls(DaqParams(**p), hv_max_V=hv_max_V, gain_V_per_V=GAIN,
               adc_range_V=(emu.adc_range[0], emu.adc_range[1]))


def rig_for(daq: SerialDaq) -> hal.Rig:
    amp = AnalogHVAmp(daq, gain_V_per_V=GAIN, max_voltage_V=daq.hv_max_V, slew_V_per_s=1e7,
                      monitor_V_per_V=0.05)
    return hal.Rig(DeviceClock(daq), DaqReadout(daq), amp, AbsentInterferometer(), name="bench")


def program(k: int) -> float:
    """A voltage program with ramps and steps (volts for the interval after sample k)."""
    if k < 300:
        return 0.2 * k
    return 60.0 + (5.0 if (k // 250) % 2 else -5.0) + 0.01 * (k % 50)


def run_loop(rig: hal.Rig, n: int, volts=program):
    ks, vout, mon, late = [], [], [], []
    for _ in range(n):
        k = rig.clock.wait()
        ks.append(k)
        vout.append(rig.readout.read_vout())
        mon.append(rig.amplifier.read_monitor())
        late.append(rig.clock.lateness_s())
        rig.amplifier.write_voltage(volts(k))
    return np.array(ks), np.array(vout), np.array(mon), np.array(late)


# ------------------------------------------------------------------ the loop through the pty
@contextlib.contextmanager
def emulator_process(tmp_path: Path):
    """`python -m gripperd.drivers.emulator --lockstep` in its own process; yields its port."""
    link = tmp_path / "gripperd-daq"
    proc = subprocess.Popen(
        [sys.executable, "-m", "gripperd.drivers.emulator", "--config", str(RIG), "--lockstep",
         "--link", str(link), "--noise", "none"],
        cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        env={**os.environ, "PYTHONPATH": str(ROOT)})
    try:
        yield link, proc
    finally:
        proc.send_signal(signal.SIGTERM)
        proc.wait(timeout=10)


def test_the_steady_refill_allocates_nothing_over_the_pty(cfg, tmp_path):
    """The C core's steady state over pyserial's port (its descriptor, read and written in C):
    no allocator call a block.  The emulator runs in its own process (in a thread of this one it
    would share the interpreter's free lists).  What the loop makes besides is counted on the same
    loop with stand-ins that allocate as the loop's own calls must (a new int a tick: the sample
    index) and is taken off.  Through the port's methods (pyserial's read and write) the same
    loop makes objects every block."""
    if daq_core.CORE != "c" or allocations.counter() is None:
        pytest.skip("the C core or the allocation counter is not built")

    with emulator_process(tmp_path) as (link, proc):
        assert proc.stdout.readline().strip() == str(link)
        daq = SerialDaq(cfg.hardware.daq.model_copy(update={"port": str(link)}), hv_max_V=200.0,
                        gain_V_per_V=GAIN, adc_range_V=(0.0, 5.0))
        daq.connect()
        rig = rig_for(daq)
        rig.amplifier.enable()
        calls = rig.clock.wait, rig.readout.read_vout, rig.amplifier.write_voltage

        def blocks() -> int:
            return beyond_the_loop(calls, 250, 30.0)

        blocks()  # the steady state reached
        steady0 = daq._steady_refills
        extra_fd = blocks()
        steady = daq._steady_refills - steady0
        daq._port_fd = -1  # the same loop through pyserial's read and write
        extra_methods = blocks()
        rig.close()
    assert steady >= 1000 // 4 // 8  # the refills were the steady ones (up to 8 frames a read)
    assert extra_fd <= 25, extra_fd  # rare events only (a late-arrival count, say)
    assert extra_methods >= steady, (extra_methods, steady)


@pytest.mark.parametrize(("delay", "cls"), [(0, SerialDaq), (2, SerialDaq), (2, PySerialDaq)])
def test_loop_through_the_emulator_measures_the_delay_and_matches_the_plant(cfg, delay, cls):
    """On the C core (SerialDaq, where built) the steady refill reads and writes the pty's file
    descriptor itself; on the Python core everything goes through pyserial: both read the same
    plant."""
    with DaqEmulator(cfg, delay_samples=delay, lockstep=True, noise_profile="none") as emu:
        daq = daq_for(emu, cls=cls)
        assert daq.connect() == delay
        assert daq.stats.delay_min_samples == daq.stats.delay_max_samples == delay
        rig = rig_for(daq)
        assert rig.clock.lockstep  # the emulator's ID says it waits for the host
        assert isinstance(rig.clock, hal.Clock) and isinstance(rig.readout, hal.ForceReadout)
        assert isinstance(rig.amplifier, hal.Amplifier)
        rig.amplifier.enable()
        n = 2000
        ks, vout, mon, late = run_loop(rig, n)
        fd, steady = daq._port_fd, getattr(daq, "_steady_refills", 0)
        rig.close()
        st = daq.stats
    if cls is SerialDaq and daq_core.CORE == "c":  # pyserial's port: its descriptor, here
        assert fd >= 0 and steady >= n // 4 // 8, (fd, steady)  # up to 8 frames a read
    assert list(ks) == list(range(n))
    # lockstep: no backlog beyond the start-up transient (a frame already in flight)
    assert not late[10:].any() and late.max() <= 4 * 50e-6
    assert st.lost_samples == st.crc_errors == st.resyncs == st.seq_gaps == 0
    assert st.late_output_frames == 0 and st.delay_mismatch_frames == 0
    assert emu.stats.late_outputs == 0 and emu.stats.lockstep_timeouts == 0
    assert emu.error is None
    # the HV monitor shows the voltage written at sample k from sample k + d + 1 on
    cmd = np.array([program(k) for k in ks])
    q = 10.0 / 65535 / 0.05 + 200.0 / 65535  # monitor ADC step + DAC step, in HV volts
    assert np.abs(mon[delay + 1:] - cmd[:n - delay - 1]).max() <= q
    # and Vout is the simulated plant's, driven by the same voltages d samples later
    ref = SimRig(cfg, noise_profile="none")
    ref.amplifier.enable()
    amp = rig.amplifier
    expect = []
    for i in range(n):
        ref.clock.wait()
        expect.append(ref.readout.read_vout())
        v = cmd[i - delay] if i >= delay else 0.0
        ref.amplifier.write_voltage(dp.code_to_volts(amp.code_for(v), 0.0, 10.0) * GAIN)
    assert np.array_equal(vout, np.array(expect))
    assert vout.max() > cfg.readout.offset_V + 0.1  # the jaw did grip the ball


def test_engine_grips_through_the_emulator(cfg):
    """The daemon's loop engine, its LQG design with 2 delay states, over the pty."""
    cfg2 = cfg.model_copy(update={
        "design": cfg.design.model_copy(update={"transport_delay_samples": 2}),
        "loop": cfg.loop.model_copy(update={"tare_s": 0.01, "settle_s": 0.01})})
    with DaqEmulator(cfg2, delay_samples=2, lockstep=True, seed=3) as emu:
        daq = daq_for(emu)
        assert daq.connect() == cfg2.design.transport_delay_samples
        rig = rig_for(daq)
        eng = LoopEngine(cfg2, rig)
        sup = eng.sup
        sup.cmd_grip(10e-6)
        eng.run(20000, until=lambda: sup.state == State.GRIP, check_every=50)
        assert sup.state == State.GRIP
        forces = []
        for _ in range(40):
            eng.run(50)
            forces.append(emu.rig.true_force_N)
        sup.cmd_release()
        eng.run(20000, until=lambda: sup.state == State.IDLE, check_every=50)
        rig.close()
    assert sup.state == State.IDLE and eng.driver_errors == 0 and eng.late_ticks == 0
    assert np.mean(forces[20:]) == pytest.approx(10e-6, abs=0.5e-6)
    assert not emu.armed and emu.rig.applied_voltage_V == 0.0


# ------------------------------------------------------------------ link faults
def test_dropped_frames_are_lost_samples_counted_exactly(cfg):
    with DaqEmulator(cfg, delay_samples=3, lockstep=True, noise_profile="none") as emu:
        daq = daq_for(emu)
        daq.connect()
        rig = rig_for(daq)
        ks0, *_ = run_loop(rig, 100)
        emu.drop_frames(3)
        ks, *_ = run_loop(rig, 300)
        emu.drop_frames(1)
        ks2, *_ = run_loop(rig, 300)
        rig.close()
    lost = emu.stats.samples_dropped
    assert emu.stats.frames_dropped == 4 and lost >= 4
    assert daq.stats.lost_samples == lost and daq.stats.lost_spans in (2, 3, 4)
    steps = np.diff(np.concatenate([ks0, ks, ks2]))
    assert steps.sum() - len(steps) == lost  # the clock skipped exactly the lost samples
    assert daq.stats.crc_errors == 0 and emu.stats.lockstep_timeouts == 0


def test_corrupted_bytes_are_counted_and_survived(cfg):
    with DaqEmulator(cfg, delay_samples=3, lockstep=True, noise_profile="none") as emu:
        daq = daq_for(emu)
        daq.connect()
        rig = rig_for(daq)
        ks0, *_ = run_loop(rig, 100)
        emu.corrupt_frames(2)
        emu.inject_garbage(b"\x00\x13\x37 line noise \xff\xfe\x00")
        ks, vout, *_ = run_loop(rig, 500)
        rig.close()
    st = daq.stats
    assert st.crc_errors == 2
    assert st.lost_samples == emu.stats.samples_corrupted > 0
    assert st.cobs_errors + st.decoder.malformed == 1 and st.resyncs == 3
    assert ks[-1] - ks0[0] == 599 + st.lost_samples
    assert np.isfinite(vout).all()


def test_stall_shows_as_lateness_then_as_a_driver_error(cfg):
    with DaqEmulator(cfg, lockstep=False, noise_profile="none") as emu:
        daq = daq_for(emu, block_samples=20, stall_timeout_s=0.3,
                      output_delay_samples=REALTIME_DELAY)
        daq.connect()
        rig = rig_for(daq)
        assert not rig.clock.lockstep
        run_loop(rig, 2000)  # 0.1 s in real time: the host keeps up
        _, _, _, late0 = run_loop(rig, 2000)
        emu.stall(0.05)  # the DAQ buffers 50 ms of samples, then sends them
        _, _, _, late = run_loop(rig, 4000)
        emu.stall(1.0)
        t0 = time.monotonic()
        with pytest.raises(DriverError, match="stalled"):
            run_loop(rig, 20000)
        waited = time.monotonic() - t0
        rig.close()
    # the first samples after the stall are 50 ms old (whatever the machine's load)
    assert late.max() >= 0.045 and late.max() > np.median(late0) + 0.03
    assert 0.25 < waited < 0.9 and daq.stats.stalls == 1


def test_disconnect_raises_forces_hv_off_and_reconnects(cfg, tmp_path):
    link = tmp_path / "daq0"
    with DaqEmulator(cfg, delay_samples=1, lockstep=True, noise_profile="none",
                     link=link) as emu:
        daq = daq_for(emu, reconnect_backoff_initial_s=0.02)
        assert daq.connect() == 1
        rig = rig_for(daq)
        rig.amplifier.enable()
        ks, *_ = run_loop(rig, 200, volts=lambda k: 30.0)
        assert emu.armed and rig.amplifier.enabled
        emu.disconnect(reconnect_after_s=0.15)
        with pytest.raises(DriverError, match="link lost"):
            run_loop(rig, 10_000, volts=lambda k: 30.0)
        assert not rig.amplifier.enabled and not emu.armed
        assert not emu.rig.amplifier.enabled  # the emulated firmware dropped HV at once
        errors, t0 = 0, time.monotonic()
        while time.monotonic() - t0 < 5.0:
            try:
                k = rig.clock.wait()
                break
            except DriverError:
                errors += 1
        rig.amplifier.write_voltage(30.0)
        ks2, *_ = run_loop(rig, 100, volts=lambda k: 30.0)
        rig.close()
    assert errors >= 1 and daq.stats.disconnects == 1 and daq.stats.reconnects == 1
    assert k > ks[-1] and (np.diff(ks2) == 1).all()
    assert daq.stats.delay_samples == 1 and not emu.armed  # stays off until re-enabled
    assert emu.stats.disconnects == 1


def test_saturated_sensor_is_visible_at_the_rail(cfg):
    with DaqEmulator(cfg, delay_samples=0, lockstep=True, noise_profile="none") as emu:
        daq = daq_for(emu)
        daq.connect()
        rig = rig_for(daq)
        run_loop(rig, 50)
        emu.saturate(40, "high")
        _, vout, *_ = run_loop(rig, 200)
        emu.saturate(10, "low")
        _, vout2, *_ = run_loop(rig, 100)
        rig.close()
    top = rig.readout.adc_max_V
    assert top == cfg.readout.adc_max_V
    assert (vout == top).sum() == 40 and (vout2 == rig.readout.adc_min_V).sum() == 10
    assert daq.stats.saturated_samples == 50
    sat = np.flatnonzero(vout == top)
    assert (np.diff(sat) == 1).all()  # one contiguous run


def test_watchdog_drives_the_amplifier_input_to_zero_when_the_host_stops(cfg):
    with DaqEmulator(cfg, lockstep=False, noise_profile="none") as emu:
        daq = daq_for(emu, block_samples=20, watchdog_ms=100,
                      output_delay_samples=REALTIME_DELAY)
        daq.connect()
        rig = rig_for(daq)
        rig.amplifier.enable()
        _, _, mon, _ = run_loop(rig, 2000, volts=lambda k: 50.0)
        assert mon[-1] == pytest.approx(50.0, abs=0.05) and emu.armed
        last_tag = daq.cur_id
        daq.flush()
        t0 = time.monotonic()  # the host goes quiet (no output, no heartbeat)
        while not emu.tripped and time.monotonic() - t0 < 2.0:
            time.sleep(0.005)
        assert emu.tripped and not emu.armed and emu.dac_code == emu.zero_code
        assert not emu.rig.amplifier.enabled and emu.stats.watchdog_trips == 1
        # it tripped 100 ms (2000 samples) after the host's last frame, not before
        assert 1900 <= emu.trip_sample - last_tag <= 6000
        with pytest.raises(DriverError, match="watchdog tripped"):
            run_loop(rig, 20000, volts=lambda k: 50.0)
        assert not rig.amplifier.enabled
        ks, _, mon2, _ = run_loop(rig, 4000, volts=lambda k: 50.0)
        ids = ks - daq._k_off
        rig.close()
    assert daq.status is not None and daq.status.watchdog_trips == 1
    after = ids > emu.trip_sample  # the monitor of sample j shows the interval [j-1, j)
    assert after.sum() > 1000 and (mon2[after] == 0.0).all()  # 0 V from the trip on


def test_injected_watchdog_trip_reaches_the_loop_engine(cfg):
    with DaqEmulator(cfg, delay_samples=2, lockstep=True, noise_profile="none") as emu:
        daq = daq_for(emu)
        daq.connect()
        rig = rig_for(daq)
        eng = LoopEngine(cfg.model_copy(update={"design": cfg.design.model_copy(
            update={"transport_delay_samples": 2})}), rig)
        eng.sup.cmd_move(30.0)
        eng.run(400)
        assert emu.armed and eng.sup.state == State.APPROACH
        emu.trip_watchdog()
        eng.run(400)
        rig.close()
    assert eng.sup.state == State.FAULT and eng.driver_errors >= 1
    assert not emu.armed and emu.tripped and emu.rig.applied_voltage_V == 0.0


def test_limits_frame_clamps_in_the_firmware(cfg):
    limit = dp.volts_to_code(7.5, 0.0, 10.0)  # the device's own ceiling: 150 V
    with DaqEmulator(cfg, delay_samples=1, lockstep=True, noise_profile="none",
                     dac_abs_max_code=limit) as emu:
        daq = daq_for(emu, hv_max_V=100.0)
        daq.connect()
        assert emu.limit_code == daq.limit_code
        assert dp.code_to_volts(daq.limit_code, 0.0, 10.0) * GAIN <= 100.0
        rig = rig_for(daq)
        rig.amplifier.enable()
        for _ in range(50):  # a host bug bypassing the amplifier driver's clamp
            rig.clock.wait()
            daq.queue_output(CODE_MAX)
        _, _, mon, _ = run_loop(rig, 20, volts=lambda k: 100.0)
        assert emu.stats.clamped_outputs >= 50 and daq.stats.clamped_output_frames >= 1
        assert mon.max() <= 100.0 + 0.01
        with pytest.raises(DriverError, match="ABOVE_LIMIT"):
            daq.command(Opcode.SET_LIMITS, dp.Limits(limit + 1, 160.0, GAIN).pack())
        rig.close()
    with DaqEmulator(cfg, lockstep=True, noise_profile="none") as emu:
        daq = daq_for(emu)
        daq.open()
        daq.identify()
        with pytest.raises(DriverError, match="refused ARM: BAD_STATE"):
            daq.command(Opcode.ARM)  # no limits frame yet: the firmware refuses to arm
        daq.close()


# ------------------------------------------------------------------ `gripperd emulate`
def test_main_prints_the_port_and_serves_it(tmp_path):
    with emulator_process(tmp_path) as (link, proc):
        line = proc.stdout.readline().strip()
        assert line == str(link) and os.path.islink(link)
        cfg = load_config(RIG)
        daq = SerialDaq(cfg.hardware.daq.model_copy(update={"port": line}), hv_max_V=200.0,
                        gain_V_per_V=GAIN, adc_range_V=(0.0, 5.0))
        assert daq.connect() == cfg.hardware.daq.output_delay_samples  # the playout delay
        assert daq.info.name == "gripperd-emu" and daq.info.sample_rate_Hz == 20000
        daq.close()
    assert proc.returncode == 0 and not os.path.exists(link)


def test_emulator_refuses_bad_configure_and_unknown_opcode(cfg):
    with DaqEmulator(cfg, lockstep=True, noise_profile="none") as emu:
        daq = daq_for(emu)
        daq.open()
        daq.identify()
        with pytest.raises(DriverError, match="BAD_ARGS"):
            daq.command(Opcode.CONFIGURE, dp.Configure(500, 50, 0, 2).pack())
        with pytest.raises(DriverError, match="UNKNOWN_OPCODE"):
            daq.command(0x7F)
        daq.configure()
        daq.start_stream()
        with pytest.raises(DriverError, match="BAD_STATE"):
            daq.configure()  # not while streaming
        daq.close()
    assert math.isfinite(emu.stats.rx_frames)
