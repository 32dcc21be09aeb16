"""The DAQ driver's two cores (drivers/daq_core.py): the C one (drivers/_daqcore.c) held to the
Python reference on the same exchanges, tick by tick and byte by byte, through lost samples,
corrupted frames, backlogs, saturated codes, device flags, output runs with gaps and a watchdog
trip."""

from __future__ import annotations

import contextlib
import math
import os
import random
import struct

import pytest
import serial
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from gripperd.allocations import uncounted
from gripperd.drivers import daq, daq_core, hvamp
from gripperd.drivers import daq_protocol as dp
from gripperd.drivers.daq_protocol import CODE_MAX, CODE_MIN
from gripperd.drivers.daq_protocol import DeviceFlag as Flag
from gripperd.drivers.hal import DriverError
from tests.allocations import beyond_the_loop
from tests.serial_fakes import FakeFirmware
from tests.test_daq import params

CORES = {"c": daq.SerialDaq, "python": daq.PySerialDaq}
AMPS = {daq.SerialDaq: hvamp.AnalogHVAmp, daq.PySerialDaq: hvamp.PyAnalogHVAmp}


def test_the_c_core_is_built_and_in_use():
    """`make test` builds it (pip install, with the C compiler the firmware tests need too)."""
    if os.environ.get("GRIPPERD_DAQ_CORE") == "python":
        pytest.skip("the Python core was asked for")
    assert daq_core.CCore is not None, "gripperd.drivers._daqcore is not built: pip install -e ."
    assert daq_core.CORE == "c" and issubclass(daq.SerialDaq, daq_core.CCore)
    assert issubclass(hvamp.AnalogHVAmp, daq_core.CAmpCore)
    assert not issubclass(daq.PySerialDaq, daq_core.CCore)
    assert not issubclass(hvamp.PyAnalogHVAmp, daq_core.CAmpCore)


def _connected(cls: type, block: int, delay: int = 0, **kw) -> tuple:
    """A driver of class ``cls`` connected to an in-process firmware; (driver, firmware)."""
    fw = FakeFirmware(delay=delay, block=block)
    d = cls(params(block_samples=block, **kw), hv_max_V=200.0, gain_V_per_V=20.0,
            adc_range_V=(0.0, 5.0), serial_factory=fw, now=fw.clock.now, sleep=fw.clock.sleep)
    d.connect()
    return d, fw


def _vout_code(j: int) -> int:
    r = (j * 2654435761) & 0xFFFF
    if r % 97 == 0:
        return CODE_MAX  # the rails, now and then
    if r % 89 == 0:
        return CODE_MIN
    return r - 32768


def run(cls: type, seed: int, block: int, ticks: int = 1500) -> dict:
    """One scripted session through the driver: every tick's figures and every error, the
    counters, and every frame the host wrote."""
    rng = random.Random(seed)
    fw = FakeFirmware(delay=3, block=block)
    fw.vout_codes = _vout_code
    lagged = {t for t in range(1000, 1000 + 3 * ticks) if rng.random() < 0.05}
    fw.output_lag = lambda tag: 2 if tag in lagged else 0
    d = cls(params(block_samples=block, delay_measure_samples=200), hv_max_V=200.0,
            gain_V_per_V=20.0, adc_range_V=(0.0, 5.0), serial_factory=fw, now=fw.clock.now,
            sleep=fw.clock.sleep)
    d.connect()
    clock = daq.DeviceClock(d)
    readout = daq.DaqReadout(d)
    amp = AMPS[cls](d, gain_V_per_V=20.0, max_voltage_V=200.0, slew_V_per_s=2e5)
    trace: list[tuple] = []
    for i in range(ticks):
        if i == 20:
            amp.enable()
        u = rng.random()
        if u < 0.01:
            fw.skip |= {fw.k + rng.randrange(1, 3 * block + 2) for _ in range(rng.randrange(1, 4))}
        elif u < 0.015:
            fw.corrupt_next = 1
        elif u < 0.02:
            fw.frames_per_read = rng.choice((1, 2, 4))
        elif u < 0.03:
            fw.flags_or = rng.choice((0, 0, int(Flag.OUTPUT_LATE), int(Flag.OUTPUT_CLAMPED),
                                      int(Flag.TX_OVERRUN | Flag.OUTPUT_LATE)))
        elif u < 0.035:
            fw.clock.t += rng.random() * 2e-3  # the host was away: late samples
        if i == ticks - 100:  # the firmware's watchdog trips while the host has HV armed
            fw.armed = False
            fw.flags_or = int(Flag.WATCHDOG_TRIPPED)
        if i == ticks - 60:
            fw.flags_or = 0
        try:
            k = clock.wait()
            trace.append((k, readout.read_vout(), clock.lateness_s(), d.backlog_s(), d.cur_id,
                          d.monitor_V()))
            for _ in range(rng.choice((0, 1, 1, 1, 2))):  # no write, one, or two (the last wins)
                v = rng.choice((rng.uniform(0.0, 150.0), rng.uniform(-20.0, 400.0), math.nan))
                amp.write_voltage(v)
        except DriverError as exc:
            trace.append(("error", str(exc)))
    d.flush()
    frames = [(f.type, f.seq, f.idx, f.n, f.flags, f.payload) for f in fw.host_frames]
    return {"trace": trace, "stats": d.stats.as_dict(), "decoder": vars(d.decoder.stats).copy(),
            "frames": frames, "clamped": amp.clamped, "slewed": amp.slewed,
            "steady_refills": getattr(d, "_steady_refills", 0)}


def _same(a: dict, b: dict) -> None:
    assert len(a["trace"]) == len(b["trace"])
    for i, (x, y) in enumerate(zip(a["trace"], b["trace"], strict=True)):
        # floats compared bit for bit (struct), NaN included
        assert repr(x) == repr(y), f"tick {i}: {x} != {y}"
    for key in ("stats", "decoder", "frames", "clamped", "slewed"):
        assert a[key] == b[key], key


@pytest.mark.parametrize("block", [1, 4, 20])
@pytest.mark.parametrize("seed", [1, 2])
def test_the_c_core_does_what_the_python_core_does(block, seed):
    if daq_core.CCore is None:
        pytest.skip("the C core is not built")
    c, py = run(CORES["c"], seed, block), run(CORES["python"], seed, block)
    _same(c, py)
    st = py["stats"]
    # the session went through what it was meant to (else the comparison proves little)
    assert st["lost_samples"] > 0 and st["seq_gaps"] > 0 and st["saturated_samples"] > 0
    assert py["decoder"]["crc_errors"] > 0 and st["late_arrival_frames"] > 0
    assert st["late_output_frames"] > 0 and st["tx_overrun_frames"] > 0
    assert st["watchdog_trips"] == 1 and st["max_backlog_samples"] >= block
    assert st["delay_mismatch_frames"] > 0
    assert any(t[0] == "error" for t in py["trace"])
    assert py["clamped"] > 0 and py["slewed"] > 0
    outputs = [f for f in py["frames"] if f[0] == dp.FrameType.OUTPUT]
    assert len({f[3] for f in outputs}) > 1  # runs of several lengths
    # the C core's steady refill (one call) did some of the refills, its Python refill the
    # others (read ahead, runs of outputs, faults); the Python core has none
    assert py["steady_refills"] == 0 and c["steady_refills"] >= 0.1 * 1500 / block


def _writing(core: str, block: int, delay: int, ticks: int) -> tuple:
    """A driver on core ``core`` that has run ``ticks`` ticks with an output written in each;
    (driver, clock, amplifier, firmware)."""
    d, fw = _connected(CORES[core], block, delay=delay)
    clock = daq.DeviceClock(d)
    amp = AMPS[CORES[core]](d, gain_V_per_V=20.0, max_voltage_V=200.0, slew_V_per_s=1e7)
    clock.wait()
    amp.enable()
    for _ in range(ticks):
        clock.wait()
        amp.write_voltage(10.0)
    return d, clock, amp, fw


def _steady(core: str) -> tuple:
    """A driver in the steady state (an output queued every tick); the C core's steady refill
    in use."""
    d, clock, amp, fw = _writing(core, 4, 2, 40)
    assert getattr(d, "_steady_refills", 1) > 0
    return d, clock, amp, fw


class _PortFault(Exception):
    """Not the port's: raised on as it is."""


@pytest.mark.parametrize("core", sorted(CORES))
@pytest.mark.parametrize(("op", "exc", "match"), [
    ("write", serial.SerialTimeoutException("Write timeout"), "write timed out"),
    ("write", OSError(5, "Input/output error"), "link lost.*HV forced off"),
    ("read", serial.SerialException("device reports readiness to read but returned no data"),
     "link lost.*HV forced off"),
    ("read", OSError(5, "Input/output error"), "link lost.*HV forced off"),
    ("read", _PortFault("a bug"), "a bug"),
    ("write", _PortFault("a bug"), "a bug"),
])
def test_a_port_error_in_the_steady_refill_is_the_drivers(core, op, exc, match):
    """The port's errors in the middle of the steady state come out as the Python refill's:
    a write timeout, the link lost (HV forced off on this side, a reconnect due), anything
    else raised on as it is."""
    d, clock, amp, fw = _steady(core)
    port = d._ser

    def broken(*_a, **_k):
        raise exc

    setattr(port, op, broken)
    with pytest.raises(type(exc) if isinstance(exc, _PortFault) else DriverError, match=match):
        for _ in range(8):
            clock.wait()
            amp.write_voltage(10.0)
    lost = "link lost" in match
    assert d.stats.disconnects == (1 if lost else 0)
    assert d.connected is not lost and (not amp.enabled if lost else True)


@pytest.mark.parametrize("core", sorted(CORES))
def test_a_discard_in_the_steady_state_reports_progress_at_once(core):
    """Samples dropped while steady (a re-arm discards the buffer) are reported to the device
    at the next refill: a progress frame follows, as the Python refill sends it."""
    d, clock, amp, fw = _steady(core)
    d._discard_buffer()
    assert d._progress_pending
    n0 = len(fw.host_frames)
    for _ in range(8):
        clock.wait()
        amp.write_voltage(10.0)
    assert not d._progress_pending
    assert len(fw.host_frames) > n0


@pytest.mark.parametrize("core", sorted(CORES))
def test_a_bad_code_is_refused_and_the_queue_is_unchanged(core):
    d, fw = _connected(CORES[core], 2)
    d.next_sample()
    d.flush()
    n0 = len(fw.host_frames)
    d.queue_output(100)
    for bad in (CODE_MAX + 1, CODE_MIN - 1, 1 << 70, 1.0, None, True):
        with pytest.raises(ValueError, match="not an int"):
            d.queue_output(bad)
    assert d._q_n == 1
    d.flush()
    assert [dp.parse_output(f) for f in fw.host_frames[n0:]
            if f.type == dp.FrameType.OUTPUT] == [(100,)]


@pytest.mark.parametrize("core", sorted(CORES))
def test_a_state_change_and_a_sequence_gap_in_one_frame_count_the_gap_once(core):
    d, clock, amp, fw = _writing(core, 2, 0, 6)
    gaps = d.stats.seq_gaps
    fw.seq = (fw.seq + 5) & 0xFFFF  # five frames never sent ...
    fw.armed = False  # ... and the next says the watchdog tripped
    fw.flags_or = int(Flag.WATCHDOG_TRIPPED)
    with pytest.raises(DriverError, match="watchdog tripped"):
        for _ in range(4):
            clock.wait()
    assert d.stats.seq_gaps == gaps + 5 and d.stats.watchdog_trips == 1


@pytest.mark.parametrize("amp_cls", [hvamp.AnalogHVAmp, hvamp.PyAnalogHVAmp])
@pytest.mark.parametrize("daq_cls", [daq.SerialDaq, daq.PySerialDaq])
def test_either_amplifier_write_drives_either_core_alike(daq_cls, amp_cls):
    """The C amplifier write on a DAQ of the other core goes through its Python attributes and
    gives the same codes (the path a DacLink other than SerialDaq takes)."""
    got = {}
    for a in (hvamp.AnalogHVAmp, amp_cls):
        d, fw = _connected(daq_cls, 3)
        clock = daq.DeviceClock(d)
        amp = a(d, gain_V_per_V=20.0, max_voltage_V=150.0, slew_V_per_s=4e5)
        clock.wait()
        n0 = len(fw.host_frames)
        for i in range(40):
            if i == 5:
                amp.enable()
            clock.wait()
            amp.write_voltage([0.0, 70.0, 260.0, math.nan, -5.0, 149.99][i % 6])
        d.flush()
        got[a] = ([(f.idx, dp.parse_output(f)) for f in fw.host_frames[n0:]
                   if f.type == dp.FrameType.OUTPUT], amp.clamped, amp.slewed)
    assert got[hvamp.AnalogHVAmp] == got[amp_cls]
    assert got[amp_cls][1] > 0 and got[amp_cls][2] > 0


def _frames(frames: list) -> list:
    """The queued frames as (first, n, channels, codes): each core keeps the codes its own way
    (C: the frame's int16 payload as bytes; Python: a tuple of ints)."""
    out = []
    for first, n, ch, codes, _ in frames:
        if isinstance(codes, bytes):
            codes = struct.unpack(f"<{len(codes) // 2}h", codes)
        out.append((first, n, ch, tuple(codes)))
    return out


def _streaming(cls: type):
    d, _ = _connected(cls, 4, delay=2)
    daq.DeviceClock(d).wait()
    return d


@st.composite
def _chunks(draw):
    """What a link may deliver in one read: DATA frames (any length, channels, flags, codes),
    other frames, damaged frames (a flipped bit, a cut, a stray 0x00), noise."""
    out = []
    for _ in range(draw(st.integers(1, 6))):
        kind = draw(st.sampled_from(["data", "data", "data", "ack", "noise"]))
        if kind == "noise":
            out.append(draw(st.binary(max_size=80)))
            continue
        if kind == "ack":
            payload, t, n = dp.ack_payload(draw(st.integers(0, 0xFFFF)), 4, 0), 4, 0
        else:
            ch = draw(st.integers(0, 3))
            n = draw(st.integers(0, 6))
            k = draw(st.sampled_from([n * ch, n * ch, max(0, n * ch - 1), n * ch + 1]))
            codes = draw(st.lists(st.sampled_from([0, 1, -1, CODE_MAX, CODE_MIN, 1234]),
                                  min_size=k, max_size=k))
            payload = dp.DATA_HEAD.pack(ch, 0, draw(st.integers(0, 0xFFFFFFFF)),
                                        draw(st.integers(0, 0xFFFFFFFF)), 0) \
                + struct.pack(f"<{k}h", *codes)
            t = dp.FrameType.DATA
        idx = draw(st.integers(1000, 1300) | st.integers(0, 0xFFFFFFFF))  # near the stream's
        frame = bytearray(dp.encode_frame(t, draw(st.integers(0, 0xFFFF)), idx, n,
                                          draw(st.integers(0, 0x3FF)), payload))
        damage = draw(st.sampled_from(["none", "none", "flip", "cut", "zero"]))
        if damage == "flip":
            i = draw(st.integers(0, len(frame) - 1))
            frame[i] ^= 1 << draw(st.integers(0, 7))
        elif damage == "cut":
            frame = frame[:draw(st.integers(0, len(frame)))]
        elif damage == "zero":
            frame.insert(draw(st.integers(0, len(frame))), 0)
        out.append(bytes(frame))
    return out


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(_chunks())
def test_any_bytes_from_the_link_fare_alike_on_both_cores(chunks):
    """A fuzz of the per-frame path: whatever bytes arrive, both cores keep the same frames,
    counters and state (and neither raises anything but the driver's own errors)."""
    if daq_core.CCore is None:
        pytest.skip("the C core is not built")
    result = []
    for cls in (daq.SerialDaq, daq.PySerialDaq):
        d = _streaming(cls)
        seen = []
        for data in chunks:
            d._read = lambda block, data=data: data  # the link delivers exactly this
            try:
                d._pump(False)
                seen.append("ok")
            except DriverError as exc:
                seen.append(str(exc))
        result.append((seen, _frames(d._in_frames), d.stats.as_dict(), vars(d.decoder.stats).copy(),
                       d._rx_seq, d._expect_idx, d._t_ref, d.device_flags, d.armed))
    assert result[0] == result[1]


def test_the_descriptor_is_used_for_pyserials_own_port_only():
    """The C core reads and writes the descriptor of pyserial's POSIX port only; a subclass that
    overrides the port's methods, or any other port object, is used through its methods."""
    import pty

    master, slave = pty.openpty()
    ports = []
    try:
        name = os.ttyname(slave)
        plain = serial.Serial(name, timeout=0.01)
        ports.append(plain)

        class Logged(serial.Serial):
            def write(self, data):
                return super().write(data)

        logged = Logged(name, timeout=0.01)
        ports.append(logged)
        assert daq._port_fd_of(plain) == plain.fd >= 0
        assert daq._port_fd_of(logged) == -1
        assert daq._port_fd_of(FakeFirmware()) == -1
        plain.close()
        assert daq._port_fd_of(plain) == -1  # closed: no descriptor
    finally:
        for p in ports:
            p.close()
        os.close(master)
        os.close(slave)


@pytest.mark.skipif(daq_core.CORE != "c", reason="the C core is not built")
def test_the_steady_refill_makes_one_object_a_block_on_a_port_object():
    """On a port object (no descriptor: here the in-process firmware, its own read and write
    left out of the count), the C core's steady refill makes one object a block, the OUTPUT
    frame's bytes handed to the port's write; the DATA frames of a read are kept in C (1, 2 and 4
    frames a read).  The loop's own calls are counted with stand-ins and taken off."""
    pytest.importorskip("gripperd._alloccount")
    for frames in (1, 2, 4):
        d, clock, amp, fw = _writing("c", 4, 2, 40)
        fw.frames_per_read = frames
        fw.read, fw.write = uncounted(fw.read), uncounted(fw.write)
        calls = clock.wait, daq.DaqReadout(d).read_vout, amp.write_voltage
        beyond_the_loop(calls, 200, 10.0)  # the steady state reached
        refills0, steady0 = d.stats.reads, d._steady_refills
        extra = beyond_the_loop(calls, 200, 10.0)
        refills, steady = d.stats.reads - refills0, d._steady_refills - steady0
        assert steady == refills == 800 // (4 * frames), (frames, steady, refills)
        assert extra == refills, (frames, extra, refills)  # the OUTPUT frame's bytes


@pytest.mark.parametrize("frames", [2, 4])
def test_a_watchdog_trip_inside_a_read_of_several_frames_fares_alike(frames):
    """The firmware's watchdog trips at a frame in the middle of a read of several: the frames
    before it and the frames after it (the C core keeps a steady read's frames in C) are counted,
    skipped and used as on the Python core."""
    seen = {}
    for core in sorted(CORES):
        d, clock, amp, fw = _writing(core, 4, 2, 40)
        fw.frames_per_read = frames
        for _ in range(8):
            clock.wait()
            amp.write_voltage(10.0)
        trace = []
        fw.trip_at = fw.k + 4 * frames + 4  # the second frame of the read after the next
        for _ in range(60):
            try:
                k = clock.wait()
                trace.append((k, d.read_vout(), d.cur_id, d.backlog_s(), d.armed))
                amp.write_voltage(10.0)
            except DriverError as exc:
                trace.append(("error", str(exc)))
        assert any(t[0] == "error" for t in trace), core  # the trip reached the driver
        seen[core] = (trace, d.stats.as_dict(), vars(d.decoder.stats).copy(), _frames(d._frames))
    assert seen["c"] == seen["python"]


@pytest.mark.skipif(daq_core.CORE != "c", reason="the C core is not built")
@pytest.mark.parametrize(("fault", "match"), [
    ("full", "write timed out"),  # the peer reads nothing: the write waits, then times out
    ("closed", "link lost.*Broken pipe.*HV forced off"),  # the peer is gone: the write fails
    ("eof", "link lost.*returned no data.*HV forced off"),  # it stopped sending: the read ends
])
def test_the_descriptor_paths_errors_are_pyserials(fault, match):
    """The steady refill on a descriptor (a socket pair standing in for the port's): its errors
    are pyserial's, and come out as the driver's, as through pyserial's methods."""
    import fcntl
    import socket

    d, clock, amp, fw = _steady("c")
    ours, peer = socket.socketpair()
    try:
        ours.setblocking(False)
        if fault == "full":
            with contextlib.suppress(BlockingIOError):
                while True:
                    ours.send(b"\x55" * 65536)
        elif fault == "closed":
            peer.close()
        else:
            peer.shutdown(socket.SHUT_WR)
        assert fcntl.fcntl(ours.fileno(), fcntl.F_GETFL) & os.O_NONBLOCK
        d._port_fd, d._port_write_timeout_s, d._port_timeout_s = ours.fileno(), 0.02, 0.02
        steady0 = d._steady_refills
        with pytest.raises(DriverError, match=match):
            for _ in range(8):
                clock.wait()
                amp.write_voltage(10.0)
        lost = "link lost" in match
        assert d.stats.disconnects == (1 if lost else 0) and d._steady_refills == steady0
        assert d.connected is not lost and (not amp.enabled if lost else True)
    finally:
        ours.close()
        peer.close()
