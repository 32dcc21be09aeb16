"""The DAQ link protocol (drivers/cobs.py, drivers/daq_protocol.py): COBS, CRC, frames, payloads
and the incremental decoder on garbage, split, concatenated and corrupted input."""

from __future__ import annotations

import random

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from gripperd.drivers import daq_protocol as dp
from gripperd.drivers.cobs import (
    CobsError,
    cobs_decode,
    cobs_encode,
    crc16_mcrf4xx,
    crc16_mcrf4xx_reference,
    max_encoded_size,
)
from gripperd.drivers.daq_protocol import FrameType as T


# ------------------------------------------------------------------ CRC and COBS
def test_crc16_mcrf4xx_check_value():
    assert crc16_mcrf4xx(b"123456789") == 0x6F91  # the catalogue's check value
    assert crc16_mcrf4xx_reference(b"123456789") == 0x6F91
    assert crc16_mcrf4xx(b"") == 0xFFFF


@given(st.binary(max_size=600), st.integers(0, 600))
def test_crc_fast_equals_table_and_continues(data, cut):
    assert crc16_mcrf4xx(data) == crc16_mcrf4xx_reference(data)
    cut = min(cut, len(data))
    assert crc16_mcrf4xx(data[cut:], crc16_mcrf4xx(data[:cut])) == crc16_mcrf4xx(data)


@pytest.mark.parametrize(("raw", "enc"), [
    (b"", "01"),
    (b"\x00", "0101"),
    (b"\x00\x00", "010101"),
    (bytes([0x11, 0x22, 0x00, 0x33]), "0311220233"),
    (bytes([0x11, 0x22, 0x33, 0x44]), "0511223344"),
    (bytes([0x11, 0x00, 0x00, 0x00]), "0211010101"),
])
def test_cobs_known_vectors(raw, enc):
    assert cobs_encode(raw).hex() == enc
    assert cobs_decode(bytes.fromhex(enc)) == raw


def test_cobs_254_byte_groups():
    run = bytes(range(1, 255))  # 254 non-zero bytes: one full group, no trailing code
    assert cobs_encode(run) == b"\xff" + run
    run255 = bytes(range(1, 256))
    assert cobs_encode(run255) == b"\xff" + run255[:254] + b"\x02\xff"
    with_zero = bytes(range(0, 255))
    assert cobs_encode(with_zero) == b"\x01\xff" + bytes(range(1, 255))
    for data in (run, run255, with_zero, run + b"\x00", run + b"\x00" + run):
        assert cobs_decode(cobs_encode(data)) == data


@given(st.binary(max_size=1200))
def test_cobs_roundtrip_no_zero_bounded(data):
    enc = cobs_encode(data)
    assert 0 not in enc
    assert len(enc) <= max_encoded_size(len(data))
    assert cobs_decode(enc) == data


def test_cobs_decode_rejects_malformed():
    with pytest.raises(CobsError, match="0x00"):
        cobs_decode(b"\x03\x11\x00")
    with pytest.raises(CobsError, match="past the end"):
        cobs_decode(b"\x05\x11\x22")


# ------------------------------------------------------------------ frames
def test_frame_layout_golden_bytes():
    """The wire layout, pinned: ver 1, type, seq, idx, n, flags little-endian, then the CRC."""
    raw = dp.build_raw(T.HEARTBEAT, 0x0102, 0x0A0B0C0D, 0, 0x0003)
    assert raw[:12].hex() == "010602010d0c0b0a00000300"
    assert int.from_bytes(raw[12:], "little") == crc16_mcrf4xx(raw[:12])
    wire = dp.encode_frame(T.HEARTBEAT, 0x0102, 0x0A0B0C0D, 0, 0x0003)
    assert wire.endswith(b"\x00") and wire.count(0) == 1
    assert cobs_decode(wire[:-1]) == raw


def test_frame_roundtrip_all_types():
    for t in T:
        wire = dp.encode_frame(t, 65535, 2**32 - 1, 3, 0xFFFF, b"\x00\x01\x02")
        (f,) = dp.Decoder().feed(wire)
        assert (f.type, f.seq, f.idx, f.n, f.flags, f.payload) == (t, 65535, 2**32 - 1, 3,
                                                                   0xFFFF, b"\x00\x01\x02")


def test_oversized_payload_refused():
    with pytest.raises(ValueError):
        dp.build_raw(T.DATA, 0, 0, 0, 0, bytes(dp.MAX_PAYLOAD + 1))
    assert len(dp.build_raw(T.DATA, 0, 0, 0, 0, bytes(dp.MAX_PAYLOAD))) == dp.MAX_FRAME


def test_data_payload_roundtrip_and_checks():
    codes = [-32768, 32767, 0, -1, 123, -456]
    wire = dp.encode_frame(T.DATA, 7, 1000, 3, int(dp.DeviceFlag.ECHO_VALID),
                           dp.data_payload(2, 998, 1000, 555, codes))
    (f,) = dp.Decoder().feed(wire)
    blk = dp.parse_data(f)
    assert blk.first_idx == 1000 and blk.n == 3 and blk.channels == 2
    assert (blk.out_tag, blk.out_applied_idx, blk.out_code) == (998, 1000, 555)
    assert blk.codes == tuple(codes)
    bad = dp.Frame(T.DATA, 0, 0, 4, 0, f.payload)  # n disagrees with the payload
    with pytest.raises(dp.ProtocolError):
        dp.parse_data(bad)


def test_command_ack_status_identity_roundtrip():
    c = dp.parse_cmd(dp.Frame(T.CMD, 0, 0, 0, 0, dp.cmd_payload(9, dp.Opcode.CONFIGURE,
                                                                 dp.Configure(4, 50, 8, 2).pack())))
    assert (c.req_id, c.opcode) == (9, dp.Opcode.CONFIGURE)
    assert dp.Configure.unpack(c.args) == dp.Configure(4, 50, 8, 2)
    lim = dp.Limits(12345, 200.0, 20.0)
    assert dp.Limits.unpack(lim.pack()) == lim
    ack = dp.parse_ack(dp.Frame(T.ACK, 0, 0, 0, 0, dp.ack_payload(9, 3, dp.Result.ABOVE_LIMIT)))
    assert ack == dp.Ack(9, 3, -4)
    s = dp.Status(1, 2, 3, 4, 5, 6, -7, 8, 50, 2)
    assert dp.Status.unpack(s.pack()) == s
    ident = dp.Identity(2, (1, 3), 20000, 100, 64, 42, (0.0, 10.0), 32767, "daq",
                        ((0.0, 5.0), (0.0, 10.0)))
    assert dp.Identity.unpack(ident.pack()) == ident
    with pytest.raises(dp.ProtocolError):
        dp.Identity.unpack(ident.pack()[:-1])


def test_code_scaling_ends_and_middle():
    assert dp.code_to_volts(-32768, 0.0, 5.0) == 0.0
    assert dp.code_to_volts(32767, 0.0, 5.0) == 5.0
    assert dp.volts_to_code(0.0, 0.0, 10.0) == -32768
    assert dp.volts_to_code(10.0, 0.0, 10.0) == 32767
    assert dp.volts_to_code(99.0, 0.0, 10.0) == 32767 and dp.volts_to_code(-1.0, 0, 10) == -32768
    lsb = 5.0 / 65535
    for c in (-32768, -1, 0, 1, 1234, 32767):
        assert dp.volts_to_code(dp.code_to_volts(c, 0.0, 5.0), 0.0, 5.0) == c
    assert dp.code_to_volts(0, 0.0, 5.0) == pytest.approx(2.5 + lsb / 2)


# ------------------------------------------------------------------ decoder
def _stream(n: int = 30) -> tuple[bytes, list[tuple]]:
    rng = random.Random(1)
    wire, expect = b"", []
    for i in range(n):
        payload = bytes(rng.randrange(256) for _ in range(rng.randrange(0, 80)))
        t = rng.choice(list(T))
        wire += dp.encode_frame(t, i, 1000 + i, i % 5, i, payload)
        expect.append((t, i, 1000 + i, i % 5, i, payload))
    return wire, expect


def _fields(frames):
    return [(f.type, f.seq, f.idx, f.n, f.flags, f.payload) for f in frames]


def test_decoder_concatenated_and_byte_by_byte():
    wire, expect = _stream()
    assert _fields(dp.Decoder().feed(wire)) == expect
    d = dp.Decoder()
    got = []
    for i in range(len(wire)):
        got += d.feed(wire[i:i + 1])
    assert _fields(got) == expect
    assert d.stats == dp.DecoderStats(frames=len(expect))


@settings(max_examples=60)
@given(st.lists(st.integers(1, 200), min_size=1, max_size=40))
def test_decoder_any_split(cuts):
    wire, expect = _stream(12)
    d, got, pos = dp.Decoder(), [], 0
    for c in cuts:
        got += d.feed(wire[pos:pos + c])
        pos += c
    got += d.feed(wire[pos:])
    assert _fields(got) == expect


def test_decoder_garbage_before_between_and_banner():
    wire, expect = _stream(5)
    frames = wire.split(b"\x00")[:-1]
    banner = b"gripper-daq v1 boot\r\n"
    noisy = banner + b"\x00"  # a text banner at connect, then a delimiter
    for f in frames:
        noisy += f + b"\x00" + b"\x07\x07\x07\x00"  # a garbage frame after every real one
    d = dp.Decoder()
    assert _fields(d.feed(noisy)) == expect
    s = d.stats
    assert s.frames == 5
    assert s.cobs_errors + s.crc_errors + s.malformed == s.resyncs == 1 + 5
    assert s.bytes_dropped == len(banner) + 5 * 3


def test_decoder_unterminated_noise_costs_exactly_the_next_frame():
    wire, expect = _stream(4)
    d = dp.Decoder()
    got = d.feed(b"\xff\xfe\x01" + wire)  # noise glued to the first frame
    assert _fields(got) == expect[1:]
    assert d.stats.resyncs == 1 and d.stats.frames == 3


def test_decoder_crc_corruption_counted_and_resynced():
    wire, expect = _stream(6)
    parts = wire.split(b"\x00")[:-1]
    bad = bytearray(parts[2])
    bad[5] = bad[5] ^ 0x10 or 0x01  # stays non-zero: the COBS structure survives
    parts[2] = bytes(bad)
    d = dp.Decoder()
    got = d.feed(b"\x00".join(parts) + b"\x00")
    assert _fields(got) == expect[:2] + expect[3:]
    assert d.stats.crc_errors + d.stats.cobs_errors == 1 and d.stats.resyncs == 1
    assert d.stats.bytes_dropped == len(parts[2])


def test_decoder_bad_version_and_short_frames_are_malformed():
    raw = bytearray(dp.build_raw(T.DATA, 0, 0, 0, 0))
    raw[0] = 2
    body = bytes(raw[:-2])
    raw[-2:] = crc16_mcrf4xx(body).to_bytes(2, "little")
    d = dp.Decoder()
    assert d.feed(dp.wrap(bytes(raw)) + dp.wrap(b"\x01\x02")) == []
    assert d.stats.malformed == 2 and d.stats.resyncs == 2


def test_decoder_drops_runaway_input_and_recovers():
    wire, expect = _stream(3)
    d = dp.Decoder()
    noise = b"\x55" * (dp.MAX_ENCODED + 10)  # no delimiter for longer than any frame
    assert d.feed(noise) == []
    assert d.feed(b"\x55" * 100) == []
    got = d.feed(b"\x00" + wire)
    assert _fields(got) == expect
    assert d.stats.resyncs == 1 and d.stats.bytes_dropped == len(noise) + 100


def test_decoder_reset_forgets_partial_frame():
    wire, expect = _stream(2)
    d = dp.Decoder()
    d.feed(wire[:7])
    d.reset()
    assert _fields(d.feed(wire[wire.index(0) + 1:])) == expect[1:]
