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
import struct
from typing import Annotated, Any, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, TypeAdapter, ValidationError

PROTOCOL_VERSION = 1
MAX_REQUEST_BYTES = 4096

TOPIC_TELEMETRY = b"TLM\x00"
TOPIC_STATUS = b"STS\x00"
# magic, protocol version, columns, rows, first sequence number
TELEMETRY_HEADER = struct.Struct("<4sHHIQ")
TELEMETRY_MAGIC = b"GRPT"

Finite = Annotated[float, Field(allow_inf_nan=False, strict=False)]
RequestId = int | str | None


class _Request(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)
    v: Literal[1]
    id: RequestId = None


class StatusRequest(_Request):
    cmd: Literal["status"]


class StatsRequest(_Request):
    cmd: Literal["stats"]
    reset: bool = False  # start the histograms and counters afresh after this reply


class DescribeRequest(_Request):
    """The daemon's configuration (TOML text), design gains, telemetry columns, version."""

    cmd: Literal["describe"]


class GripRequest(_Request):
    cmd: Literal["grip"]
    force_N: Finite


class SetpointRequest(_Request):
    cmd: Literal["setpoint"]
    force_N: Finite


class ReleaseRequest(_Request):
    cmd: Literal["release"]


class TareRequest(_Request):
    cmd: Literal["tare"]


class EstopRequest(_Request):
    cmd: Literal["estop"]


class ResetRequest(_Request):
    cmd: Literal["reset"]


class MoveRequest(_Request):
    cmd: Literal["move"]
    voltage_V: Finite


class HoldVoltageRequest(_Request):
    cmd: Literal["hold_voltage"]
    dv_V: Finite


Request = Annotated[
    StatusRequest | StatsRequest | DescribeRequest | GripRequest | SetpointRequest
    | ReleaseRequest | TareRequest | EstopRequest | ResetRequest | MoveRequest
    | HoldVoltageRequest,
    Field(discriminator="cmd"),
]
_REQUEST = TypeAdapter(Request)
COMMANDS = ("status", "stats", "describe", "grip", "setpoint", "release", "tare", "estop",
            "reset", "move", "hold_voltage")


class ProtocolError(Exception):
    """A request that cannot be parsed or validated; ``code`` goes into the reply."""

    def __init__(self, code: str, message: str, request_id: RequestId = None):
        super().__init__(message)
        self.code = code
        self.request_id = request_id


def parse_request(raw: bytes) -> Request:
    """Validate one request; raises ProtocolError with a clear message."""
    if len(raw) > MAX_REQUEST_BYTES:
        raise ProtocolError("too_large", f"request larger than {MAX_REQUEST_BYTES} bytes")
    try:
        obj = json.loads(raw)
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ProtocolError("bad_json", f"request is not JSON: {exc}") from None
    if not isinstance(obj, dict):
        raise ProtocolError("bad_request", "request must be a JSON object")
    rid = obj.get("id") if isinstance(obj.get("id"), (int, str)) else None
    if obj.get("v") != PROTOCOL_VERSION:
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
    return json.dumps(_clean({"v": PROTOCOL_VERSION, "id": request_id, "ok": True, **payload})
                      ).encode()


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
