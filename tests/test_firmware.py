"""The DAQ firmware core in C (firmware/), through its host build: the worked examples of
docs/daq-protocol.md byte for byte, the C codec against the host's Python codec, and the
emulator's firmware watchdog while its sample clock waits."""

from __future__ import annotations

import ctypes
import random
import re
import time

import pytest

from gripperd.drivers import daq_protocol as dp
from gripperd.drivers.daq_protocol import FrameType as T
from gripperd.drivers.daq_protocol import Opcode
from gripperd.drivers.emulator import DaqEmulator, DecoderStats, firmware_library
from gripperd.drivers.hal import DriverError
from tests.conftest import ROOT
from tests.test_emulator import daq_for, rig_for, run_loop

DOC = ROOT / "docs" / "daq-protocol.md"
HEX_LINE = re.compile(r"^\s+((?:[0-9a-f]{2} )*[0-9a-f]{2})\s*$")


class CFrame(ctypes.Structure):
    """``daq_frame_t`` (firmware/include/daqfw/proto.h)."""

    _fields_ = [("type", ctypes.c_uint8), ("seq", ctypes.c_uint16), ("idx", ctypes.c_uint32),
                ("n", ctypes.c_uint16), ("flags", ctypes.c_uint16),
                ("payload", ctypes.c_void_p), ("len", ctypes.c_uint16)]


class CCodec:
    """The core's frame builder and incremental decoder."""

    def __init__(self) -> None:
        lib = firmware_library()
        u8, u16, u32, size = ctypes.c_uint8, ctypes.c_uint16, ctypes.c_uint32, ctypes.c_size_t
        buf = ctypes.c_char_p
        lib.daq_frame_raw.argtypes = [u8, u16, u32, u16, u16, buf, size, buf]
        lib.daq_frame_raw.restype = size
        lib.daq_frame_wrap.argtypes = [buf, size, buf]
        lib.daq_frame_wrap.restype = size
        lib.daq_decoder_init.argtypes = [ctypes.c_void_p]
        lib.daq_decoder_init.restype = None
        lib.daq_decoder_feed.argtypes = [ctypes.c_void_p, buf, size, ctypes.POINTER(CFrame),
                                         ctypes.POINTER(ctypes.c_bool)]
        lib.daq_decoder_feed.restype = size
        self.lib = lib
        n = lib.host_decoder_size()
        self._dec = ctypes.create_string_buffer(n)
        lib.daq_decoder_init(self._dec)
        self.stats = DecoderStats.from_buffer(self._dec, n - ctypes.sizeof(DecoderStats))

    def raw(self, ftype: int, seq: int, idx: int, n: int, flags: int, payload: bytes) -> bytes:
        out = ctypes.create_string_buffer(dp.MAX_FRAME)
        k = self.lib.daq_frame_raw(ftype, seq, idx, n, flags, payload, len(payload), out)
        return out.raw[:k]

    def wrap(self, raw: bytes) -> bytes:
        out = ctypes.create_string_buffer(dp.MAX_ENCODED + 1)
        k = self.lib.daq_frame_wrap(raw, len(raw), out)
        return out.raw[:k]

    def feed(self, data: bytes) -> list[dp.Frame]:
        frames, f, got = [], CFrame(), ctypes.c_bool()
        while data:
            used = self.lib.daq_decoder_feed(self._dec, data, len(data), ctypes.byref(f),
                                             ctypes.byref(got))
            if got.value:
                frames.append(dp.Frame(f.type, f.seq, f.idx, f.n, f.flags,
                                       ctypes.string_at(f.payload, f.len)))
            data = data[used:]
        return frames


def doc_examples() -> list[tuple[bytes, bytes | None]]:
    """Every ``raw :`` example of the protocol page with the ``wire:`` that follows it."""
    out: list[list] = []
    cur = None
    for line in DOC.read_text().splitlines():
        m = re.match(r"^\s+(raw|wire)\s*:\s*(.*)$", line)
        if m:
            cur = m.group(1)
            data = bytes.fromhex(m.group(2))
            if cur == "raw":
                out.append([data, None])
            else:
                out[-1][1] = data
            continue
        cont = HEX_LINE.match(line)
        if cur and cont:
            i = 0 if cur == "raw" else 1
            out[-1][i] += bytes.fromhex(cont.group(1))
        else:
            cur = None
    return [(r, w) for r, w in out]


def test_the_protocol_page_has_its_worked_examples():
    ex = doc_examples()
    assert len(ex) == 5 and all(w is not None for _, w in ex)
    assert {r[1] for r, _ in ex} == {T.HEARTBEAT, T.DATA, T.OUTPUT, T.CMD, T.ACK}


@pytest.mark.parametrize(("raw", "wire"), doc_examples(),
                         ids=lambda v: v.hex()[:8] if isinstance(v, bytes) else "")
def test_doc_examples_through_the_c_encoder_and_decoder(raw, wire):
    c = CCodec()
    ver, ftype, seq, idx, n, flags = dp.HEADER.unpack_from(raw)
    payload = raw[dp.HEADER.size:-2]
    assert ver == dp.VERSION
    assert c.raw(ftype, seq, idx, n, flags, payload) == raw  # header, payload and CRC
    assert c.wrap(raw) == wire  # COBS and the delimiter
    frames = []
    for b in wire:  # one byte at a time: the decoder keeps its state between feeds
        frames += c.feed(bytes([b]))
    assert frames == [dp.Frame(ftype, seq, idx, n, flags, payload)]
    assert c.stats.frames == 1 and c.stats.resyncs == 0
    assert dp.wrap(dp.build_raw(ftype, seq, idx, n, flags, payload)) == wire  # the host agrees


def test_c_and_python_codecs_agree_on_frames_and_on_noise():
    rng = random.Random(11)
    c = CCodec()
    py = dp.Decoder()
    stream = bytearray()
    for _ in range(3000):
        payload = bytes(rng.choice((0, rng.randrange(256))) for _ in range(rng.randrange(120)))
        args = (rng.randrange(1, 8), rng.randrange(1 << 16), rng.randrange(1 << 32),
                rng.randrange(200), rng.randrange(1 << 16))
        wire = c.wrap(c.raw(*args, payload))
        assert wire == dp.encode_frame(*args, payload)
        kind = rng.randrange(6)
        if kind == 0:  # a flipped bit
            wire = bytearray(wire)
            wire[rng.randrange(len(wire) - 1)] ^= 1 << rng.randrange(8)
        elif kind == 1:  # cut short
            wire = wire[:rng.randrange(1, len(wire) - 1)] + b"\x00"
        elif kind == 2:  # noise
            wire = bytes(rng.randrange(1, 256) for _ in range(rng.randrange(1, 60))) + b"\x00"
        stream += wire
    stream = bytes(stream)
    want = py.feed(stream)
    got = []
    for i in range(0, len(stream), 97):  # uneven pieces
        got += c.feed(stream[i:i + 97])
    assert got == want and len(got) > 1500
    ps, cs = py.stats, c.stats
    assert (cs.frames, cs.crc_errors, cs.cobs_errors, cs.malformed, cs.resyncs) == (
        ps.frames, ps.crc_errors, ps.cobs_errors, ps.malformed, ps.resyncs)
    assert cs.oversize == 0


def test_c_decoder_drops_a_run_too_long_to_be_a_frame():
    c = CCodec()
    good = dp.encode_frame(T.HEARTBEAT, 1, 2)
    frames = c.feed(bytes([0x55]) * 600 + b"\x00" + good)
    assert [f.seq for f in frames] == [1]
    assert c.stats.oversize == 1 and c.stats.resyncs == 1 and c.stats.bytes_dropped == 600


def test_lockstep_stall_does_not_stop_the_firmware_watchdog(tmp_path):
    """The emulator's sample clock waits for the host in lockstep mode and sends nothing while
    stalled; the core's watchdog keeps wall time and trips anyway (it used to wait for the
    end of the stall)."""
    from gripperd.config import load_config

    cfg = load_config(ROOT / "config" / "rig.toml")
    with DaqEmulator(cfg, delay_samples=1, lockstep=True, noise_profile="none") as emu:
        daq = daq_for(emu, watchdog_ms=50)
        daq.connect()
        rig = rig_for(daq)
        rig.amplifier.enable()
        run_loop(rig, 400, volts=lambda k: 40.0)
        assert emu.armed and not emu.tripped
        emu.stall(30.0)  # far longer than the test waits
        k_stalled = emu.k
        t0 = time.monotonic()
        while not emu.tripped and time.monotonic() - t0 < 10.0:
            time.sleep(0.01)
        assert emu.tripped and not emu.armed and emu._stalled(time.monotonic())
        assert emu.dac_code == emu.zero_code and not emu.rig.amplifier.enabled
        assert emu.k == k_stalled  # the sample clock did wait
        assert emu.stats.watchdog_trips == 1
        emu.stall(0.0)
        with pytest.raises(DriverError, match="watchdog tripped"):
            run_loop(rig, 2000, volts=lambda k: 40.0)
        ack = daq.command(Opcode.GET_STATUS)
        assert ack.result == dp.Result.OK and daq.status.watchdog_trips == 1
        rig.close()
