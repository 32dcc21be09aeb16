"""Client side of the ZeroMQ interface: commands (DEALER) and telemetry (SUB).

``Client.request`` sends one JSON request as a single frame (the daemon's ROUTER sees
``[identity, payload]``), waits up to ``timeout_s`` for the reply with the same ``id`` and
ignores stale replies to earlier, timed-out requests.  ``TelemetrySubscriber`` decodes the
``TLM`` blocks (dtype from the header's column count) and ``STS`` status objects;
``SequenceTracker`` counts the samples the PUB socket dropped, from gaps in ``seq``.
"""

from __future__ import annotations

import itertools
import json
import math
import secrets
import time
from typing import Any, Literal

import numpy as np
import zmq

from gripperd import telemetry
from gripperd.messages import (
    PROTOCOL_VERSION,
    TELEMETRY_HEADER,
    TOPIC_STATUS,
    TOPIC_TELEMETRY,
    ProtocolError,
    decode_status,
    decode_telemetry,
)
from gripperd.security import make_curve_client

_RESERVED = ("v", "id", "cmd")


class ClientError(Exception):
    """Base of the errors a client reports to its user."""


class DaemonTimeout(ClientError):
    """No reply from the daemon within the timeout (not running, wrong endpoint, stuck)."""


class DaemonError(ClientError):
    """The daemon answered ``ok: false``: it refused the command."""

    def __init__(self, code: str, message: str):
        super().__init__(f"{code}: {message}")
        self.code = code
        self.message = message


class ReplyError(ClientError):
    """A reply that does not follow the protocol (not JSON, wrong version, ...)."""


class Client:
    """Command connection to gripperd: one request at a time, each with a timeout."""

    def __init__(self, endpoint: str, timeout_s: float = 1.0,
                 context: zmq.Context | None = None,
                 curve: tuple[bytes, bytes, bytes] | None = None):
        if not (isinstance(timeout_s, (int, float)) and math.isfinite(timeout_s)
                and timeout_s > 0):
            raise ValueError(f"timeout must be a positive number of seconds, not {timeout_s!r}")
        self.endpoint = endpoint
        self.timeout_s = float(timeout_s)
        self._ids = itertools.count(secrets.randbelow(1 << 30) + 1)
        self._sock = (context or zmq.Context.instance()).socket(zmq.DEALER)
        self._sock.setsockopt(zmq.LINGER, 0)
        if curve is not None:  # (server public, client public, client secret)
            make_curve_client(self._sock, *curve)
        try:
            self._sock.connect(endpoint)
        except zmq.ZMQError:
            self._sock.close()
            raise
        self._poller = zmq.Poller()
        self._poller.register(self._sock, zmq.POLLIN)

    def request(self, cmd: str, **args: Any) -> dict[str, Any]:
        """Send ``cmd`` with ``args`` and return the daemon's reply (``ok`` is true).

        Raises DaemonTimeout, DaemonError (``ok: false``) or ReplyError.
        """
        clash = [k for k in args if k in _RESERVED]
        if clash:
            raise ValueError(f"argument names reserved by the protocol: {', '.join(clash)}")
        request_id = next(self._ids)
        payload = json.dumps({"v": PROTOCOL_VERSION, "id": request_id, "cmd": cmd, **args},
                             allow_nan=False).encode()
        deadline = time.monotonic() + self.timeout_s
        self._send(payload, deadline)
        while True:
            remaining = deadline - time.monotonic()
            if remaining <= 0 or not self._poller.poll(max(1, math.ceil(remaining * 1e3))):
                raise self._timeout()
            reply = self._decode(self._sock.recv_multipart())
            rid = reply.get("id")
            ok = reply.get("ok")
            # a reply with id null can only be an error about an unreadable request: ours
            if rid == request_id or (rid is None and ok is False):
                break
        if reply.get("v") != PROTOCOL_VERSION:
            raise ReplyError(f"reply has protocol version {reply.get('v')!r}, "
                             f"expected {PROTOCOL_VERSION}")
        if ok is True:
            return reply
        err = reply.get("error") if isinstance(reply.get("error"), dict) else {}
        raise DaemonError(str(err.get("code", "unknown")), str(err.get("message", "(no message)")))

    def _send(self, payload: bytes, deadline: float) -> None:
        while True:
            try:
                self._sock.send(payload, zmq.NOBLOCK)
                return
            except zmq.Again:
                remaining = deadline - time.monotonic()
                if remaining <= 0 or not self._sock.poll(max(1, math.ceil(remaining * 1e3)),
                                                         zmq.POLLOUT):
                    raise self._timeout() from None

    def _timeout(self) -> DaemonTimeout:
        return DaemonTimeout(f"no answer from gripperd at {self.endpoint} within "
                             f"{self.timeout_s:g} s: is it running?")

    @staticmethod
    def _decode(frames: list[bytes]) -> dict[str, Any]:
        try:
            reply = json.loads(frames[-1])
        except (UnicodeDecodeError, json.JSONDecodeError) as exc:
            raise ReplyError(f"reply is not JSON: {exc}") from None
        if not isinstance(reply, dict):
            raise ReplyError("reply is not a JSON object")
        return reply

    def close(self) -> None:
        if not self._sock.closed:
            self._poller.unregister(self._sock)
            self._sock.close(linger=0)

    def __enter__(self) -> Client:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


Message = tuple[Literal["telemetry"], np.ndarray] | tuple[Literal["status"], dict[str, Any]]


def telemetry_columns(frame: bytes) -> int:
    """Number of columns announced in a ``TLM`` frame's header."""
    if not frame.startswith(TOPIC_TELEMETRY) or \
            len(frame) < len(TOPIC_TELEMETRY) + TELEMETRY_HEADER.size:
        raise ProtocolError("bad_frame", "not a telemetry frame")
    _magic, _version, n_cols, _rows, _first = TELEMETRY_HEADER.unpack_from(
        frame, len(TOPIC_TELEMETRY))
    return int(n_cols)


def decode_telemetry_frame(frame: bytes) -> np.ndarray:
    """A ``TLM`` frame as a structured array; the state count follows from the header."""
    n_states = telemetry_columns(frame) - len(telemetry.BASE_FIELDS)
    if n_states < 0:
        raise ProtocolError("bad_frame", f"telemetry has fewer than {len(telemetry.BASE_FIELDS)}"
                            " columns")
    return decode_telemetry(frame, telemetry.block_dtype(n_states))


class TelemetrySubscriber:
    """SUB socket on the daemon's telemetry PUB: telemetry blocks and status objects."""

    def __init__(self, endpoint: str, topics: tuple[bytes, ...] = (TOPIC_TELEMETRY, TOPIC_STATUS),
                 context: zmq.Context | None = None, rcvhwm: int = 10_000,
                 curve: tuple[bytes, bytes, bytes] | None = None):
        self.endpoint = endpoint
        self._sock = (context or zmq.Context.instance()).socket(zmq.SUB)
        self._sock.setsockopt(zmq.LINGER, 0)
        if curve is not None:
            make_curve_client(self._sock, *curve)
        self._sock.setsockopt(zmq.RCVHWM, rcvhwm)
        for topic in topics:
            self._sock.setsockopt(zmq.SUBSCRIBE, topic)
        try:
            self._sock.connect(endpoint)
        except zmq.ZMQError:
            self._sock.close()
            raise

    def recv(self, timeout_s: float | None) -> Message | None:
        """The next message, or None when nothing arrives within ``timeout_s`` (None: wait).

        Frames with other topics are skipped; malformed frames raise ProtocolError.
        """
        deadline = None if timeout_s is None else time.monotonic() + max(0.0, timeout_s)
        while True:
            if deadline is None:
                wait_ms = -1
            else:
                remaining = deadline - time.monotonic()
                wait_ms = max(0, math.ceil(remaining * 1e3))
            if not self._sock.poll(wait_ms, zmq.POLLIN):
                return None
            frame = self._sock.recv()
            if frame.startswith(TOPIC_TELEMETRY):
                return "telemetry", decode_telemetry_frame(frame)
            if frame.startswith(TOPIC_STATUS):
                try:
                    status = decode_status(frame)
                except (UnicodeDecodeError, json.JSONDecodeError) as exc:
                    raise ProtocolError("bad_frame", f"status frame is not JSON: {exc}") from None
                if not isinstance(status, dict):
                    raise ProtocolError("bad_frame", "status frame is not a JSON object")
                return "status", status
            if deadline is not None and time.monotonic() >= deadline:
                return None

    def close(self) -> None:
        if not self._sock.closed:
            self._sock.close(linger=0)

    def __enter__(self) -> TelemetrySubscriber:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class SequenceTracker:
    """Counts samples lost between (and within) telemetry blocks from gaps in ``seq``.

    A sequence number lower than expected means the daemon restarted: counted in ``restarts``,
    not as loss.  Samples before the first block seen are not counted as lost.
    """

    def __init__(self) -> None:
        self.next_seq: int | None = None
        self.received = 0
        self.lost = 0
        self.blocks = 0
        self.restarts = 0

    def update(self, seq: np.ndarray) -> int:
        """Account for one block's ``seq`` column; returns the samples lost just before/in it."""
        s = np.asarray(seq, dtype=np.float64)
        if s.size == 0:
            return 0
        s = s.astype(np.int64)
        lost = 0
        if self.next_seq is not None:
            if s[0] < self.next_seq:
                self.restarts += 1
            else:
                lost += int(s[0] - self.next_seq)
        steps = np.diff(s)
        lost += int(np.sum(steps[steps > 1] - 1))
        self.restarts += int(np.count_nonzero(steps < 1))
        self.next_seq = int(s[-1]) + 1
        self.received += int(s.size)
        self.lost += lost
        self.blocks += 1
        return lost

    @property
    def loss_fraction(self) -> float:
        """Lost / (received + lost); 0 before anything arrived."""
        total = self.received + self.lost
        return self.lost / total if total else 0.0
