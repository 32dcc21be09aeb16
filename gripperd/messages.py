"""The wire protocol: command requests and replies (JSON, pydantic) and telemetry frames.

Commands (ROUTER socket; clients use DEALER or REQ): one JSON object per message,
``{"v": 1, "id": <any JSON scalar, echoed>, "cmd": "<name>", ...arguments}``.
Reply: ``{"v": 1, "id": ..., "ok": true, ...}`` or
``{"v": 1, "id": ..., "ok": false, "error": {"code": "...", "message": "..."}}``.

Telemetry (PUB socket): single-frame messages that start with a 4-byte topic:
``TLM\\0`` + header + rows (little-endian float64, columns in ``telemetry.field_names``) and
``STS\\0`` + the status object as JSON.  See docs/protocol.md.
"""

from __future__ import annotations

import json
import re
import struct
from typing import Annotated, Any, Union

import numpy as np
from pydantic import Field, TypeAdapter, ValidationError

from gripperd.commands import COMMANDS, REQUEST_MODELS, RequestId

PROTOCOL_VERSION = 1
MAX_REQUEST_BYTES = 4096

TOPIC_TELEMETRY = b"TLM\x00"
TOPIC_STATUS = b"STS\x00"
# magic, protocol version, columns, rows, first sequence number
TELEMETRY_HEADER = struct.Struct("<4sHHIQ")
TELEMETRY_MAGIC = b"GRPT"

Request = Annotated[Union[REQUEST_MODELS], Field(discriminator="cmd")]  # noqa: UP007
_REQUEST: TypeAdapter[Any] = TypeAdapter(Request)


class ProtocolError(Exception):
    """A request that cannot be parsed or validated; ``code`` goes into the reply."""

    def __init__(self, code: str, message: str, request_id: RequestId = None):
        super().__init__(message)
        self.code = code
        self.request_id = request_id


MAX_DEPTH = 8
"""Deepest nesting a request may have (a valid one has depth 1)."""


_STRING = re.compile(rb'"(?:[^"\\]|\\.)*"', re.DOTALL)
_NOT_BRACKET = bytes(b for b in range(256) if b not in b"[]{}")
_STEP = bytes.maketrans(b"[]{}", b"\x01\xff\x01\xff")  # +1 / -1 as int8


def _too_deep(raw: bytes) -> bool:
    """More than ``MAX_DEPTH`` open brackets at once, counted outside strings: no recursion and
    no per-byte Python loop (regex, translate and a cumulative sum, each in C), so a 4 kB
    request full of brackets costs a few microseconds, not the loop's slack."""
    if raw.count(b"[") + raw.count(b"{") <= MAX_DEPTH:  # the usual case: nothing to count
        return False
    brackets = _STRING.sub(b"", raw).translate(None, _NOT_BRACKET)
    if len(brackets) <= MAX_DEPTH:
        return False
    steps = np.frombuffer(brackets.translate(_STEP), dtype=np.int8)
    return int(np.cumsum(steps, dtype=np.int32).max()) > MAX_DEPTH


def parse_request(raw: bytes) -> Any:
    """Validate one request (a model of ``gripperd.commands``); raises ProtocolError with a
    clear message.  Size and nesting are checked before the JSON parser sees the bytes."""
    if len(raw) > MAX_REQUEST_BYTES:
        raise ProtocolError("too_large", f"request larger than {MAX_REQUEST_BYTES} bytes")
    if _too_deep(raw):
        raise ProtocolError("bad_request", f"request nested deeper than {MAX_DEPTH} levels")
    try:
        obj = json.loads(raw)
    except (UnicodeDecodeError, ValueError, RecursionError) as exc:
        raise ProtocolError("bad_json", f"request is not JSON: {exc}") from None
    if not isinstance(obj, dict):
        raise ProtocolError("bad_request", "request must be a JSON object")
    rid = obj.get("id")
    if isinstance(rid, bool) or not isinstance(rid, (int, str)) or (
            isinstance(rid, str) and len(rid) > 128):
        rid = None
    if type(obj.get("v")) is not int or obj["v"] != PROTOCOL_VERSION:
        raise ProtocolError("bad_version",
                            f"protocol version must be {PROTOCOL_VERSION} (field 'v')", rid)
    try:
        return _REQUEST.validate_python(obj)
    except ValidationError as exc:
        err = exc.errors()[0]
        where = ".".join(str(p) for p in err["loc"])
        if err["type"] == "union_tag_invalid" or where == "":
            msg = f"unknown command {obj.get('cmd')!r}; commands: {', '.join(COMMANDS)}"
            raise ProtocolError("unknown_command", msg, rid) from None
        raise ProtocolError("bad_request", f"field '{where}': {err['msg']}", rid) from None


def _clean(value: Any) -> Any:
    """JSON has no NaN: non-finite floats become null."""
    if isinstance(value, float):
        return value if np.isfinite(value) else None
    if isinstance(value, dict):
        return {k: _clean(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_clean(v) for v in value]
    return value


def reply_ok(request_id: RequestId, **payload: Any) -> bytes:
    obj = {"v": PROTOCOL_VERSION, "id": request_id, "ok": True, **payload}
    try:  # a payload that holds no NaN pays no cleaning pass (the loop thread answers)
        return json.dumps(obj, allow_nan=False).encode()
    except ValueError:
        return json.dumps(_clean(obj)).encode()


def reply_prefix(request_id: RequestId) -> bytes:
    """The start of a success reply, to be followed by a pre-encoded payload: ``reply_prefix(id)
    + body[1:]`` where ``body`` is the payload's JSON object (``{...}``, not empty)."""
    return (b'{"v": 1, "id": ' + json.dumps(request_id).encode() + b', "ok": true, ')


def request_id_of(raw: bytes) -> RequestId:
    """The ``id`` of a request that will not be served (rate limited): the cheapest look that is
    still safe (size and depth checked first); None when it cannot be read."""
    if len(raw) > MAX_REQUEST_BYTES or _too_deep(raw):
        return None
    try:
        obj = json.loads(raw)
    except (UnicodeDecodeError, ValueError, RecursionError):
        return None
    rid = obj.get("id") if isinstance(obj, dict) else None
    if isinstance(rid, bool) or not isinstance(rid, (int, str)) or (
            isinstance(rid, str) and len(rid) > 128):
        return None
    return rid


def reply_error(request_id: RequestId, code: str, message: str) -> bytes:
    return json.dumps({"v": PROTOCOL_VERSION, "id": request_id, "ok": False,
                       "error": {"code": code, "message": message}}).encode()


def encode_telemetry(block: np.ndarray) -> bytes:
    """One telemetry frame: topic, header, then the rows as little-endian float64."""
    n_rows = int(block.shape[0])
    n_cols = len(block.dtype.names or ())
    first = int(block["seq"][0]) if n_rows else 0
    header = TELEMETRY_HEADER.pack(TELEMETRY_MAGIC, PROTOCOL_VERSION, n_cols, n_rows, first)
    return TOPIC_TELEMETRY + header + block.tobytes()


def decode_telemetry(frame: bytes, dtype: np.dtype) -> np.ndarray:
    """Inverse of ``encode_telemetry``; checks the header against the expected columns."""
    if not frame.startswith(TOPIC_TELEMETRY):
        raise ProtocolError("bad_frame", "not a telemetry frame")
    off = len(TOPIC_TELEMETRY)
    magic, version, n_cols, n_rows, _first = TELEMETRY_HEADER.unpack_from(frame, off)
    if magic != TELEMETRY_MAGIC or version != PROTOCOL_VERSION:
        raise ProtocolError("bad_frame", "telemetry header magic or version mismatch")
    if n_cols != len(dtype.names or ()):
        raise ProtocolError("bad_frame", f"telemetry has {n_cols} columns, expected "
                            f"{len(dtype.names or ())}")
    body = frame[off + TELEMETRY_HEADER.size:]
    if len(body) != n_rows * dtype.itemsize:
        raise ProtocolError("bad_frame", "telemetry frame length does not match its header")
    return np.frombuffer(body, dtype=dtype)


def encode_status(status: dict[str, Any]) -> bytes:
    """The status frame; a producer that already wrote null for non-finite values pays no
    cleaning pass (the loop thread sends this between ticks)."""
    try:
        text = json.dumps(status, allow_nan=False)
    except ValueError:
        text = json.dumps(_clean(status))
    return TOPIC_STATUS + text.encode()


def decode_status(frame: bytes) -> dict[str, Any]:
    if not frame.startswith(TOPIC_STATUS):
        raise ProtocolError("bad_frame", "not a status frame")
    return json.loads(frame[len(TOPIC_STATUS):])
