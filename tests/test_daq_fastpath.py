"""The cheap per-block path of the DAQ link against the plain forms it replaces: the C COBS codec
against the pure-Python reference, the raw decoder and the one-call CRC check against
``parse_raw``, OUTPUT frames built in place against ``encode_frame``, and the driver's queued
outputs, byte for byte."""

from __future__ import annotations

import random
import struct

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from gripperd.drivers import cobs
from gripperd.drivers import daq_protocol as dp
from gripperd.drivers.daq_core import MAX_OUTPUTS_PER_FRAME
from gripperd.drivers.daq_protocol import FrameType as T
from tests.serial_fakes import FakeClock, FakeFirmware
from tests.test_daq import make


def test_the_c_codec_is_in_use():
    assert cobs.CODEC == "c"  # the declared dependency (pyproject: cobs)


@given(st.binary(max_size=1200))
def test_c_encode_equals_the_reference(data):
    assert cobs.cobs_encode(data) == cobs.cobs_encode_reference(data)
    assert cobs.cobs_decode(cobs.cobs_encode(data)) == data


@settings(max_examples=400)
@given(st.lists(st.sampled_from([0, 1, 2, 3, 0xFE, 0xFF, 0x11]) | st.integers(0, 255),
                max_size=600))
def test_c_decode_decides_as_the_reference(byte_list):
    """Valid or not, the C decoder gives what the reference gives (or both refuse)."""
    data = bytes(byte_list)
    try:
        want = cobs.cobs_decode_reference(data)
    except cobs.CobsError:
        want = None
    try:
        got = cobs.cobs_decode_fast(data)
    except cobs.COBS_ERRORS:
        got = None
    assert got == want
    if want is None:
        with pytest.raises(cobs.CobsError):
            cobs.cobs_decode(data)


def test_254_byte_groups_both_forms():
    run = bytes(range(1, 255))
    for enc in (b"\xff" + run, b"\xff" + run + b"\x01"):  # minimal and with a trailing code
        assert cobs.cobs_decode(enc) == cobs.cobs_decode_reference(enc) == run


@given(st.binary(max_size=600))
def test_crc_residue_check(body):
    raw = body + struct.pack("<H", cobs.crc16_mcrf4xx(body))
    assert cobs.crc16_mcrf4xx_ok(raw)
    if body:
        bad = bytearray(raw)
        bad[len(body) // 2] ^= 0x10
        assert not cobs.crc16_mcrf4xx_ok(bytes(bad))


def _reference_feed(chunks):
    """What the plain decoding (split, cobs_decode_reference, parse_raw) makes of a stream."""
    out, counts, buf = [], {"crc": 0, "cobs": 0, "malformed": 0}, b""
    for data in chunks:
        parts = (buf + data).split(b"\x00")
        buf = parts.pop()
        for part in parts:
            if not part:
                continue
            try:
                out.append(dp.parse_raw(cobs.cobs_decode_reference(part)))
            except cobs.CobsError:
                counts["cobs"] += 1
            except dp.CrcError:
                counts["crc"] += 1
            except dp.ProtocolError:
                counts["malformed"] += 1
    return out, counts


@pytest.mark.parametrize("seed", range(6))
def test_raw_decoder_decides_as_parse_raw(seed):
    rnd = random.Random(seed)
    stream = bytearray()
    for i in range(300):
        n = rnd.randint(0, 20)
        payload = dp.data_payload(2, i, i + 3, -5, [rnd.randint(-32768, 32767)
                                                    for _ in range(2 * n)])
        wire = bytearray(dp.encode_frame(T.DATA, i, 1000 + i, n, 0x13, payload))
        r = rnd.random()
        if r < 0.05:
            wire[rnd.randrange(len(wire) - 1)] ^= 1 << rnd.randrange(8)  # noise
        elif r < 0.08:  # version 2, CRC right
            body = b"\x02" + dp.build_raw(T.DATA, i, 1000 + i, n, 0x13, payload)[1:-2]
            wire = bytearray(dp.wrap(body + struct.pack("<H", cobs.crc16_mcrf4xx(body))))
        elif r < 0.1:
            wire = bytearray(b"\x03\x11\x22\x00")  # too short for a header
        stream += wire
    cuts = sorted(rnd.sample(range(1, len(stream)), 40))
    chunks = [bytes(stream[a:b]) for a, b in zip([0, *cuts], [*cuts, len(stream)], strict=True)]
    want, counts = _reference_feed(chunks)
    dec = dp.Decoder()
    got = [f for c in chunks for f in dec.feed(c)]
    assert got == want
    assert dec.stats.crc_errors == counts["crc"]
    assert dec.stats.cobs_errors == counts["cobs"]
    assert dec.stats.malformed == counts["malformed"]
    dec2 = dp.Decoder()
    raws = [r for c in chunks for r in dec2.feed_raw(c)]
    assert [dp.frame_of(r) for r in raws] == want
    assert dp.DATA_FULL.unpack_from(raws[0])[:6] == (1, T.DATA, *want[0][1:5])


@given(st.lists(st.integers(-32768, 32767), min_size=1, max_size=MAX_OUTPUTS_PER_FRAME),
       st.integers(0, 0xFFFF), st.integers(0, 0xFFFFFFFF))
def test_output_frame_built_in_place_equals_encode_frame(codes, seq, first):
    buf = bytearray(dp.MAX_FRAME)
    for i, c in enumerate(codes):
        dp.PACK_CODE(buf, dp.OUTPUT_CODES_AT + 2 * i, c)
    got = dp.output_frame_into(buf, seq, first, len(codes))
    assert got == dp.encode_frame(T.OUTPUT, seq, first, len(codes), 0,
                                  dp.output_payload(codes))


def test_codes_unpackers_cover_every_frame():
    raw = bytes(range(256)) * 2
    for k in (0, 1, 8, 242, len(dp.CODES) - 1):
        assert dp.CODES[k](raw, 3) == struct.unpack_from(f"<{k}h", raw, 3)


def _expected_output_frames(tags_codes, seq0):
    """The OUTPUT frames of the plain algorithm: runs of consecutive tags (the last write of a
    tag wins), split every MAX_OUTPUTS_PER_FRAME."""
    runs = []
    for tag, code in tags_codes:
        if runs and tag == runs[-1][0] + len(runs[-1][1]):
            runs[-1][1].append(code)
        elif runs and tag == runs[-1][0] + len(runs[-1][1]) - 1:
            runs[-1][1][-1] = code
        else:
            runs.append((tag, [code]))
    out, seq = b"", seq0
    for first, codes in runs:
        for j in range(0, len(codes), MAX_OUTPUTS_PER_FRAME):
            chunk = codes[j:j + MAX_OUTPUTS_PER_FRAME]
            out += dp.encode_frame(T.OUTPUT, seq, first + j, len(chunk), 0,
                                   dp.output_payload(chunk))
            seq = (seq + 1) & 0xFFFF
    return out


@pytest.mark.parametrize("pattern", ["contiguous", "rewrites", "gaps", "long"])
def test_queued_outputs_are_sent_byte_exact(pattern):
    fw = FakeFirmware(delay=0, block=4, clock=FakeClock())
    daq = make(fw)
    daq.connect()
    rnd = random.Random(pattern)
    writes = []
    tag = 5000
    n = 450 if pattern == "long" else 40
    for _ in range(n):
        tag += 1 if pattern != "gaps" or rnd.random() < 0.8 else rnd.choice([3, -2, 7])
        daq.cur_id = tag
        for _ in range(2 if pattern == "rewrites" and rnd.random() < 0.5 else 1):
            code = rnd.randint(-32768, 32767)
            daq.queue_output(code)
            writes.append((tag, code))
    seq0 = daq._tx_seq
    sent = []
    daq._write = sent.append  # type: ignore[method-assign]
    daq.flush()
    assert len(sent) == 1
    assert sent[0] == _expected_output_frames(writes, seq0)


class _Trickle:
    """A port where the first byte must be waited for, and the rest of the frame is waiting
    once it has come (as a USB packet lands: its first byte wakes the blocked read)."""

    def __init__(self, data: bytes) -> None:
        self.data, self.woken, self.reads = data, False, 0

    @property
    def in_waiting(self) -> int:
        return len(self.data) if self.woken else 0

    def read(self, size: int = 1) -> bytes:
        self.reads += 1
        self.woken = True
        out, self.data = self.data[:size], self.data[size:]
        return out


def test_a_blocking_read_takes_what_came_with_its_first_byte():
    """One driver read for one frame: the byte that ended the wait and what came with it (no
    second pass through the decoder for the rest)."""
    daq = make(FakeFirmware())
    frame_bytes = dp.encode_frame(T.HEARTBEAT, 3, 1000, 0, 0, b"")
    port = _Trickle(frame_bytes)
    daq._ser = port
    assert daq._read(block=True) == frame_bytes
    assert port.reads == 2 and daq.stats.reads == 1
    assert daq._read(block=False) == b"" and daq.stats.reads == 1  # nothing more waiting
