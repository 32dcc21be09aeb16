"""The DAQ link protocol, version 1 (the specification is docs/daq-protocol.md).

Every frame on the wire is ``COBS(header | payload | crc16) 0x00``.  The header is twelve
little-endian bytes ``ver u8 | type u8 | seq u16 | idx u32 | n u16 | flags u16``; the CRC is
CRC-16/MCRF4XX over header and payload, appended little-endian.  ``idx`` is a sample index of
the DAQ's free-running 20 kHz counter (DATA: the first sample; OUTPUT: the tag of the first
value, i.e. the sample it answers; HEARTBEAT from the host: the last sample it consumed; other
device frames: the counter when sent).  Samples and outputs are int16 codes; a channel spanning
``[lo, hi]`` volts maps code -32768 to ``lo`` and +32767 to ``hi`` (``code_to_volts``).

This module is pure (no I/O): frame building and parsing, payload layouts, and the incremental
``Decoder`` that turns an arbitrary byte stream (split, concatenated, noisy) into frames and
counts what it had to throw away.

The per-block path of the host (drivers/daq.py) uses the cheap forms: ``Decoder.feed_raw``
(checked raw frames as bytes, no ``Frame`` objects; the C COBS codec and a one-call CRC check),
``DATA_FULL`` (header and DATA head in one precompiled unpack), ``CODES[k]`` (precompiled
unpackers of k int16 codes) and ``output_frame_into`` (an OUTPUT frame built in a reused
buffer the codes were packed into one by one).  They give the same bytes and the same
decisions as the plain forms, which stay the reference (tests/test_daq_fastpath.py).
"""

from __future__ import annotations

import enum
import struct
from collections.abc import Sequence
from dataclasses import dataclass
from typing import NamedTuple

from gripperd.drivers.cobs import (  # noqa: F401 - cobs_decode: part of this module's interface
    COBS_ERRORS,
    cobs_decode,
    cobs_decode_fast,
    cobs_encode,
    crc16_mcrf4xx,
    crc16_mcrf4xx_ok,
    max_encoded_size,
)

VERSION = 1
HEADER = struct.Struct("<BBHIHH")
CRC = struct.Struct("<H")
_unpack_header = HEADER.unpack_from
MAX_FRAME = 512
"""Largest frame before COBS: header + payload + CRC."""
MAX_PAYLOAD = MAX_FRAME - HEADER.size - CRC.size
MAX_ENCODED = max_encoded_size(MAX_FRAME)
NO_INDEX = 0xFFFFFFFF
"""HEARTBEAT ``idx`` when the host has consumed no sample yet."""
CAP_HOST_PACED = 0x0001
"""ID ``caps`` bit: the sample clock waits for the host (the emulator's lockstep test mode);
real firmware never sets it."""
CODE_MIN, CODE_MAX = -32768, 32767
CODE_SPAN = 65535


class FrameType(enum.IntEnum):
    DATA = 0x01  # device -> host: n samples x channels int16
    OUTPUT = 0x02  # host -> device: n int16 DAC codes, tagged with the samples they answer
    CMD = 0x03  # host -> device: request id, opcode, arguments
    ACK = 0x04  # device -> host: request id, opcode, result
    STATUS = 0x05  # device -> host: counters and state
    HEARTBEAT = 0x06  # both ways
    ID = 0x07  # device -> host: identity, sample rate, channel ranges


class DeviceFlag(enum.IntFlag):
    """``flags`` of every device frame: the firmware's state when the frame was built."""

    NONE = 0
    ARMED = 0x0001  # the HV-enable line is on
    STREAMING = 0x0002
    WATCHDOG_TRIPPED = 0x0004  # latched until ARM
    LIMITS_SET = 0x0008
    ECHO_VALID = 0x0010  # DATA: out_tag / out_applied_idx name a real output
    OUTPUT_LATE = 0x0020  # since the previous DATA frame an output missed its slot
    OUTPUT_CLAMPED = 0x0040  # since the previous DATA frame an output was clamped to the limit
    ADC_SATURATED = 0x0080  # a sample of this frame sits on a rail code
    TX_OVERRUN = 0x0100  # the device dropped DATA frames before this one (see the index gap)
    FAULT = 0x0200  # a firmware fault; HV is disarmed


class Opcode(enum.IntEnum):
    IDENTIFY = 0x01
    CONFIGURE = 0x02
    SET_LIMITS = 0x03
    ARM = 0x04
    DISARM = 0x05
    START = 0x06
    STOP = 0x07
    GET_STATUS = 0x08


class Result(enum.IntEnum):
    OK = 0
    UNKNOWN_OPCODE = -1
    BAD_ARGS = -2
    BAD_STATE = -3
    ABOVE_LIMIT = -4


class ProtocolError(ValueError):
    """A frame whose CRC is right but whose content is not (length, version, fields)."""


class CrcError(ValueError):
    """The frame's CRC does not match its content."""


# ------------------------------------------------------------------------------ scaling
def code_to_volts(code: int, lo: float, hi: float) -> float:
    """Volts of an int16 code on a channel spanning [lo, hi]."""
    return lo + (code - CODE_MIN) * (hi - lo) / CODE_SPAN


def volts_to_code(volts: float, lo: float, hi: float) -> int:
    """Nearest int16 code of ``volts`` on a channel spanning [lo, hi] (clipped to the range)."""
    c = int(round((volts - lo) * CODE_SPAN / (hi - lo))) + CODE_MIN
    return CODE_MIN if c < CODE_MIN else CODE_MAX if c > CODE_MAX else c


# ------------------------------------------------------------------------------ frames
class Frame(NamedTuple):
    """One decoded frame (header fields and the raw payload)."""

    type: int
    seq: int
    idx: int
    n: int
    flags: int
    payload: bytes


def build_raw(ftype: int, seq: int, idx: int, n: int, flags: int, payload: bytes = b"") -> bytes:
    """Header + payload + CRC (before COBS)."""
    if len(payload) > MAX_PAYLOAD:
        raise ValueError(f"payload of {len(payload)} bytes exceeds {MAX_PAYLOAD}")
    body = HEADER.pack(VERSION, ftype, seq & 0xFFFF, idx & 0xFFFFFFFF, n, flags) + payload
    return body + CRC.pack(crc16_mcrf4xx(body))


def wrap(raw: bytes) -> bytes:
    """COBS-encode a raw frame and append the 0x00 delimiter."""
    return cobs_encode(raw) + b"\x00"


def encode_frame(ftype: int, seq: int, idx: int, n: int = 0, flags: int = 0,
                 payload: bytes = b"") -> bytes:
    """The bytes of one frame on the wire."""
    return wrap(build_raw(ftype, seq, idx, n, flags, payload))


def parse_raw(raw: bytes) -> Frame:
    """Check CRC and header of a COBS-decoded frame.  Raises ``CrcError`` or
    ``ProtocolError``."""
    if len(raw) < HEADER.size + CRC.size:
        raise ProtocolError(f"frame of {len(raw)} bytes is shorter than header + CRC")
    body = raw[:-2]
    (crc,) = CRC.unpack_from(raw, len(raw) - 2)
    if crc16_mcrf4xx(body) != crc:
        raise CrcError("CRC mismatch")
    ver, ftype, seq, idx, n, flags = _unpack_header(body)
    if ver != VERSION:
        raise ProtocolError(f"protocol version {ver}, expected {VERSION}")
    return Frame(ftype, seq, idx, n, flags, body[12:])


# ------------------------------------------------------------------------------ payloads
DATA_HEAD = struct.Struct("<BBIIh")  # channels, reserved, out_tag, out_applied_idx, out_code
CMD_HEAD = struct.Struct("<HBB")  # req_id, opcode, reserved
ACK_HEAD = struct.Struct("<HBb")  # req_id, opcode, result
CONFIGURE_ARGS = struct.Struct("<HHHBB")  # block_samples, watchdog_ms, output_delay, channels, -
LIMITS_ARGS = struct.Struct("<hHff")  # dac_max_code, reserved, hv_max_V, gain_V_per_V
STATUS_BODY = struct.Struct("<HHIIIIIhhHH")
ID_HEAD = struct.Struct("<BBBBIHHIffhH16s")
ID_CHANNEL = struct.Struct("<ff")


class DataBlock(NamedTuple):
    """A DATA frame: ``codes`` is sample-major (s0c0, s0c1, s1c0, ...)."""

    first_idx: int
    n: int
    flags: int
    channels: int
    out_tag: int
    out_applied_idx: int
    out_code: int
    codes: tuple[int, ...]


def data_payload(channels: int, out_tag: int, out_applied_idx: int, out_code: int,
                 codes: Sequence[int]) -> bytes:
    return (DATA_HEAD.pack(channels, 0, out_tag & 0xFFFFFFFF, out_applied_idx & 0xFFFFFFFF,
                           out_code) + struct.pack(f"<{len(codes)}h", *codes))


def parse_data(f: Frame) -> DataBlock:
    if len(f.payload) < DATA_HEAD.size:
        raise ProtocolError("DATA payload shorter than its head")
    ch, _, tag, applied, code = DATA_HEAD.unpack_from(f.payload)
    want = DATA_HEAD.size + 2 * f.n * ch
    if ch == 0 or len(f.payload) != want:
        raise ProtocolError(f"DATA of {f.n} samples x {ch} channels needs {want} payload bytes, "
                            f"got {len(f.payload)}")
    codes = struct.unpack_from(f"<{f.n * ch}h", f.payload, DATA_HEAD.size)
    return DataBlock(f.idx, f.n, f.flags, ch, tag, applied, code, codes)


def output_payload(codes: Sequence[int]) -> bytes:
    return struct.pack(f"<{len(codes)}h", *codes)


# ------------------------------------------------------------------------------ the per-block path
DATA_FULL = struct.Struct("<BBHIHHBBIIh")
"""Header and DATA head of a raw DATA frame: ver, type, seq, idx, n, flags, channels, -,
out_tag, out_applied_idx, out_code (24 bytes; the codes follow, then the CRC)."""
DATA_CODES_AT = DATA_FULL.size
DATA_RAW_MIN = DATA_FULL.size + CRC.size
"""The length of a raw DATA frame (header | head | crc) without samples."""
CODES = [struct.Struct(f"<{k}h").unpack_from for k in range(MAX_PAYLOAD // 2 + 1)]
"""``CODES[k](raw, offset)``: k little-endian int16 codes, precompiled for every k a frame can
hold."""
OUTPUT_CODES_AT = HEADER.size
"""Where an OUTPUT frame's codes start in the buffer ``output_frame_into`` builds from."""
PACK_CODE = struct.Struct("<h").pack_into
"""``PACK_CODE(buf, OUTPUT_CODES_AT + 2 * i, code)``: the i-th code of an OUTPUT frame."""
_pack_header_into = HEADER.pack_into
_pack_crc_into = CRC.pack_into
_T_OUTPUT = 0x02


def output_frame_into(buf: bytearray, seq: int, first: int, n: int) -> bytes:
    """The wire bytes of the OUTPUT frame tagged ``first`` whose ``n`` codes were packed at
    ``buf[OUTPUT_CODES_AT:OUTPUT_CODES_AT + 2 n]`` (``PACK_CODE``); the header and CRC are
    written around them in ``buf`` (at least ``MAX_FRAME`` bytes long)."""
    end = OUTPUT_CODES_AT + 2 * n
    _pack_header_into(buf, 0, VERSION, _T_OUTPUT, seq & 0xFFFF, first & 0xFFFFFFFF, n, 0)
    _pack_crc_into(buf, end, crc16_mcrf4xx(buf[:end]))
    return cobs_encode(buf[:end + 2]) + b"\x00"


def frame_of(raw: bytes) -> Frame:
    """The ``Frame`` of a raw frame that ``Decoder.feed_raw`` returned (checked already)."""
    _, ftype, seq, idx, n, flags = _unpack_header(raw)
    return Frame(ftype, seq, idx, n, flags, raw[12:-2])


def parse_output(f: Frame) -> tuple[int, ...]:
    if len(f.payload) != 2 * f.n:
        raise ProtocolError(f"OUTPUT of {f.n} values needs {2 * f.n} bytes, got {len(f.payload)}")
    return struct.unpack(f"<{f.n}h", f.payload)


@dataclass(frozen=True, slots=True)
class Command:
    req_id: int
    opcode: int
    args: bytes


def cmd_payload(req_id: int, opcode: int, args: bytes = b"") -> bytes:
    return CMD_HEAD.pack(req_id & 0xFFFF, opcode, 0) + args


def parse_cmd(f: Frame) -> Command:
    if len(f.payload) < CMD_HEAD.size:
        raise ProtocolError("CMD payload shorter than its head")
    req, op, _ = CMD_HEAD.unpack_from(f.payload)
    return Command(req, op, f.payload[CMD_HEAD.size:])


@dataclass(frozen=True, slots=True)
class Ack:
    req_id: int
    opcode: int
    result: int


def ack_payload(req_id: int, opcode: int, result: int) -> bytes:
    return ACK_HEAD.pack(req_id & 0xFFFF, opcode, result)


def parse_ack(f: Frame) -> Ack:
    if len(f.payload) != ACK_HEAD.size:
        raise ProtocolError(f"ACK payload must be {ACK_HEAD.size} bytes")
    return Ack(*ACK_HEAD.unpack(f.payload))


@dataclass(frozen=True, slots=True)
class Configure:
    block_samples: int
    watchdog_ms: int
    output_delay_samples: int
    channels: int

    def pack(self) -> bytes:
        return CONFIGURE_ARGS.pack(self.block_samples, self.watchdog_ms,
                                   self.output_delay_samples, self.channels, 0)

    @classmethod
    def unpack(cls, args: bytes) -> Configure:
        if len(args) != CONFIGURE_ARGS.size:
            raise ProtocolError("CONFIGURE arguments have the wrong length")
        b, w, d, c, _ = CONFIGURE_ARGS.unpack(args)
        return cls(b, w, d, c)


@dataclass(frozen=True, slots=True)
class Limits:
    """The limits frame: the firmware clamps every output code to ``dac_max_code``."""

    dac_max_code: int
    hv_max_V: float
    gain_V_per_V: float

    def pack(self) -> bytes:
        return LIMITS_ARGS.pack(self.dac_max_code, 0, self.hv_max_V, self.gain_V_per_V)

    @classmethod
    def unpack(cls, args: bytes) -> Limits:
        if len(args) != LIMITS_ARGS.size:
            raise ProtocolError("SET_LIMITS arguments have the wrong length")
        code, _, hv, gain = LIMITS_ARGS.unpack(args)
        return cls(code, hv, gain)


@dataclass(frozen=True, slots=True)
class Status:
    watchdog_trips: int
    rx_frames: int
    rx_errors: int
    late_outputs: int
    clamped_outputs: int
    tx_overruns: int
    dac_code: int
    dac_max_code: int
    watchdog_ms: int
    output_delay_samples: int

    def pack(self) -> bytes:
        return STATUS_BODY.pack(self.watchdog_trips & 0xFFFF, 0, self.rx_frames, self.rx_errors,
                                self.late_outputs, self.clamped_outputs, self.tx_overruns,
                                self.dac_code, self.dac_max_code, self.watchdog_ms,
                                self.output_delay_samples)

    @classmethod
    def unpack(cls, payload: bytes) -> Status:
        if len(payload) != STATUS_BODY.size:
            raise ProtocolError(f"STATUS payload must be {STATUS_BODY.size} bytes")
        v = STATUS_BODY.unpack(payload)
        return cls(v[0], *v[2:])


@dataclass(frozen=True, slots=True)
class Identity:
    """The ID frame: who the device is and how to scale its codes."""

    n_channels: int
    fw_version: tuple[int, int]
    sample_rate_Hz: int
    max_block: int
    max_output_delay: int
    serial: int
    dac_range_V: tuple[float, float]
    dac_abs_max_code: int
    name: str
    adc_ranges_V: tuple[tuple[float, float], ...]
    caps: int = 0  # CAP_* bits

    def pack(self) -> bytes:
        head = ID_HEAD.pack(VERSION, self.n_channels, *self.fw_version, self.sample_rate_Hz,
                            self.max_block, self.max_output_delay, self.serial,
                            *self.dac_range_V, self.dac_abs_max_code, self.caps,
                            self.name.encode("ascii")[:16])
        return head + b"".join(ID_CHANNEL.pack(*r) for r in self.adc_ranges_V)

    @classmethod
    def unpack(cls, payload: bytes) -> Identity:
        if len(payload) < ID_HEAD.size:
            raise ProtocolError("ID payload shorter than its head")
        (ver, nch, fw_major, fw_minor, rate, max_block, max_delay, serial, dac_lo, dac_hi,
         dac_abs, caps, name) = ID_HEAD.unpack_from(payload)
        if ver != VERSION:
            raise ProtocolError(f"device speaks protocol {ver}, expected {VERSION}")
        if len(payload) != ID_HEAD.size + nch * ID_CHANNEL.size:
            raise ProtocolError(f"ID with {nch} channels has the wrong length")
        ranges = tuple(ID_CHANNEL.unpack_from(payload, ID_HEAD.size + i * ID_CHANNEL.size)
                       for i in range(nch))
        return cls(nch, (fw_major, fw_minor), rate, max_block, max_delay, serial,
                   (dac_lo, dac_hi), dac_abs, name.rstrip(b"\x00").decode("ascii", "replace"),
                   ranges, caps)


# ------------------------------------------------------------------------------ decoder
_MIN_RAW = HEADER.size + CRC.size

@dataclass
class DecoderStats:
    """What the decoder saw and what it threw away (cumulative)."""

    frames: int = 0
    crc_errors: int = 0
    cobs_errors: int = 0
    malformed: int = 0  # CRC right, header wrong (version, length)
    resyncs: int = 0  # times bytes were thrown away up to the next delimiter
    bytes_dropped: int = 0


class Decoder:
    """Incremental frame decoder: ``feed`` any chunk of the byte stream, get the complete,
    valid frames it finished.  Bad frames are counted and dropped; decoding resumes at the next
    0x00.  A run of more than ``MAX_ENCODED`` bytes without a delimiter is dropped as noise."""

    def __init__(self, max_encoded: int = MAX_ENCODED) -> None:
        self.max_encoded = max_encoded
        self.stats = DecoderStats()
        self._buf = b""
        self._discarding = False

    def reset(self) -> None:
        """Forget a partial frame (after a reconnect); the counters stay."""
        self._buf = b""
        self._discarding = False

    def feed(self, data: bytes | bytearray) -> list[Frame]:
        """The complete, valid frames this chunk finished, as ``Frame`` objects."""
        return [frame_of(raw) for raw in self.feed_raw(data)]

    def feed_raw(self, data: bytes | bytearray) -> list[bytes]:
        """As ``feed``, but each frame as its raw bytes (header | payload | crc), checked:
        COBS, length, CRC and version are right.  The same counters as ``feed``."""
        if not data:
            return []
        st = self.stats
        buf = self._buf
        if buf:
            data = buf + data
        elif type(data) is not bytes:
            data = bytes(data)
        parts = data.split(b"\x00")
        self._buf = parts.pop()
        out: list[bytes] = []
        for part in parts:
            if self._discarding:
                self._discarding = False
                st.bytes_dropped += len(part)
                continue
            if not part:
                continue
            try:
                raw = cobs_decode_fast(part)
            except COBS_ERRORS:
                st.cobs_errors += 1
            else:
                if len(raw) < _MIN_RAW:  # the order of parse_raw's checks: length, CRC, version
                    st.malformed += 1
                elif not crc16_mcrf4xx_ok(raw):
                    st.crc_errors += 1
                elif raw[0] != VERSION:
                    st.malformed += 1
                else:
                    st.frames += 1
                    out.append(raw)
                    continue
            st.resyncs += 1
            st.bytes_dropped += len(part)
        if len(self._buf) > self.max_encoded:
            if not self._discarding:
                st.resyncs += 1
            st.bytes_dropped += len(self._buf)
            self._buf = b""
            self._discarding = True
        return out
