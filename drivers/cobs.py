"""COBS framing and the CRC-16/MCRF4XX checksum of the DAQ link (docs/daq-protocol.md).

COBS (Consistent Overhead Byte Stuffing, Cheshire & Baker 1999) removes every 0x00 from a
frame, so 0x00 can delimit frames on the wire and a receiver resynchronises at the next one
after noise.  Overhead: one byte per 254 bytes of data, plus one.  The encoder emits the
minimal form (a frame ending exactly after a 254-byte group gets no trailing code byte).

CRC-16/MCRF4XX (MAVLink's checksum): polynomial 0x1021 reflected (0x8408), init 0xFFFF, no final
XOR; check value ``crc16_mcrf4xx(b"123456789") == 0x6F91``.  It is computed with
``binascii.crc_hqx`` (the non-reflected CRC-CCITT, in C) on bit-reversed bytes, which equals
the reflected algorithm; ``crc16_mcrf4xx_reference`` is the plain table form, for tests.
(``crc_hqx`` alone is CRC-16/XMODEM-style CCITT: same polynomial, not reflected; it does not
give the MCRF4XX value without the bit reversal.)  ``crc16_mcrf4xx_ok(raw)`` checks a frame
with its CRC appended in one call: the residue of a reflected CRC without final XOR is 0.

The codec: ``cobs_encode``/``cobs_decode`` use the C codec of the PyPI package ``cobs``
(``cobs.cobs``, ~0.08 us a frame against ~2 us here in Python) when it is installed, and the
pure-Python ``cobs_encode_reference``/``cobs_decode_reference`` otherwise; the tests compare
the two.  ``CODEC`` says which is in use.
"""

from __future__ import annotations

import binascii

try:  # the C codec (PyPI ``cobs``); its pure-Python fallback module is no faster than ours
    from cobs.cobs import DecodeError as _CDecodeError
    from cobs.cobs import decode as _c_decode
    from cobs.cobs import encode as _c_encode

    CODEC = "c" if type(_c_encode).__name__ == "builtin_function_or_method" else "python"
except ImportError:  # pragma: no cover - the dependency is declared
    _c_decode = _c_encode = None
    _CDecodeError = ValueError
    CODEC = "python"


class CobsError(ValueError):
    """Bytes that are not a valid COBS encoding."""


def _reverse8(b: int) -> int:
    return int(f"{b:08b}"[::-1], 2)


_REV8 = bytes(_reverse8(b) for b in range(256))


def _reverse16(x: int) -> int:
    return (_REV8[x & 0xFF] << 8) | _REV8[x >> 8]


_crc_hqx = binascii.crc_hqx


def crc16_mcrf4xx(data: bytes | bytearray | memoryview, crc: int = 0xFFFF) -> int:
    """CRC-16/MCRF4XX of ``data`` (``crc`` continues a previous call's result)."""
    if not isinstance(data, (bytes, bytearray)):
        data = bytes(data)
    r = _crc_hqx(data.translate(_REV8), (_REV8[crc & 0xFF] << 8) | _REV8[crc >> 8])
    return (_REV8[r & 0xFF] << 8) | _REV8[r >> 8]


def crc16_mcrf4xx_ok(raw: bytes | bytearray) -> bool:
    """True when ``raw`` ends with the right CRC-16/MCRF4XX (little-endian) of what precedes
    it: the CRC over the whole, CRC included, is 0 (one C call, no slicing)."""
    return _crc_hqx(raw.translate(_REV8), 0xFFFF) == 0


def _table() -> list[int]:
    out = []
    for b in range(256):
        c = b
        for _ in range(8):
            c = (c >> 1) ^ 0x8408 if c & 1 else c >> 1
        out.append(c)
    return out


_TABLE = _table()


def crc16_mcrf4xx_reference(data: bytes | bytearray, crc: int = 0xFFFF) -> int:
    """The same CRC, byte by byte with a 256-entry table (the form a firmware would use)."""
    for b in data:
        crc = (crc >> 8) ^ _TABLE[(crc ^ b) & 0xFF]
    return crc


_CODE = [bytes([i + 1]) for i in range(254)]


def cobs_encode_reference(data: bytes | bytearray) -> bytes:
    """COBS-encode ``data`` in Python; the result holds no 0x00 (no delimiter appended)."""
    blocks = bytes(data).split(b"\x00")
    if len(data) < 254:  # fast path: no group can reach 254 bytes
        return b"".join([_CODE[len(b)] + b for b in blocks])
    out = bytearray()
    last = len(blocks) - 1
    for i, block in enumerate(blocks):
        n, pos = len(block), 0
        while n - pos >= 254:
            out.append(0xFF)
            out += block[pos:pos + 254]
            pos += 254
        rest = n - pos
        if i < last or rest or pos == 0:
            out.append(rest + 1)
            out += block[pos:]
    return bytes(out)


def cobs_decode_reference(data: bytes | bytearray) -> bytes:
    """Decode one COBS frame (without its delimiter) in Python; raises ``CobsError`` if
    malformed."""
    data = bytes(data)
    if 0 in data:
        raise CobsError("0x00 inside a COBS frame")
    parts = []
    i, n = 0, len(data)
    full = False
    while i < n:
        code = data[i]
        j = i + code
        if j > n:
            raise CobsError(f"COBS group at byte {i} runs past the end ({code} > {n - i})")
        parts.append(data[i + 1:j])
        if code == 0xFF:
            full = True
        i = j
    if not full:
        return b"\x00".join(parts)
    out = bytearray()  # a 254-byte group has no implied zero after it
    i = 0
    for part in parts:
        out += part
        i += len(part) + 1
        if len(part) != 254 and i < n:
            out.append(0)
    return bytes(out)


if _c_encode is not None and CODEC == "c":
    cobs_decode_fast = _c_decode
    """The C decoder itself (raises ``COBS_ERRORS``): for the per-frame path."""

    def cobs_encode(data: bytes | bytearray) -> bytes:
        """COBS-encode ``data``; the result holds no 0x00 (the delimiter is not appended)."""
        return _c_encode(data if isinstance(data, (bytes, bytearray)) else bytes(data))

    def cobs_decode(data: bytes | bytearray) -> bytes:
        """Decode one COBS frame (without its delimiter); raises ``CobsError`` if malformed."""
        try:
            return _c_decode(data if isinstance(data, (bytes, bytearray)) else bytes(data))
        except _CDecodeError:
            return cobs_decode_reference(data)  # raises CobsError with the reference's reason
else:  # pragma: no cover - without the C codec
    cobs_encode = cobs_encode_reference
    cobs_decode = cobs_decode_reference
    cobs_decode_fast = cobs_decode_reference

COBS_ERRORS = (CobsError, _CDecodeError)
"""What ``cobs_decode_fast`` raises on a malformed frame."""


def max_encoded_size(n: int) -> int:
    """Largest COBS encoding of ``n`` bytes (without the delimiter)."""
    return n + n // 254 + 1
