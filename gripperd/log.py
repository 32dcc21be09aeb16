"""structlog set-up: JSON lines when stderr is not a terminal, readable lines when it is.

Under systemd (stderr is the journal stream that ``$JOURNAL_STREAM`` names by device and
inode) every line starts with its syslog priority, ``<3>`` error, ``<4>`` warning, ``<6>``
info, ``<7>`` debug (sd-daemon(3)): journald strips the prefix and files the line at that
priority, so ``journalctl -u gripperd -p err`` shows FAULT and ESTOP lines.

The loop never logs inside a tick: the supervisor appends events to a bounded ring and the
daemon renders them between ticks (``drain``).
"""

from __future__ import annotations

import logging
import os
import sys
from typing import Any, TextIO

import structlog

PRIORITY = {"critical": 2, "exception": 3, "error": 3, "warning": 4, "warn": 4, "info": 6,
            "debug": 7}
"""structlog level -> syslog priority of the journal prefix."""
ENV_JOURNAL = "JOURNAL_STREAM"


def journal_stream(stream: TextIO) -> bool:
    """True when ``stream`` is the journal stream systemd connected (``$JOURNAL_STREAM`` is
    ``device:inode`` of it; a redirected stderr does not match)."""
    value = os.environ.get(ENV_JOURNAL, "")
    try:
        dev, ino = (int(x) for x in value.split(":"))
        st = os.fstat(stream.fileno())
    except (ValueError, OSError, AttributeError):
        return False
    return (st.st_dev, st.st_ino) == (dev, ino)


class JournalPrefix:
    """Wraps a renderer: the line starts with ``<priority>`` of the event's level."""

    def __init__(self, renderer: Any):
        self.renderer = renderer

    def __call__(self, logger: Any, method: str, event: dict[str, Any]) -> str:
        level = str(event.get("level", method)).lower()
        return f"<{PRIORITY.get(level, 6)}>{self.renderer(logger, method, event)}"


def configure(level: str = "info", stream: TextIO | None = None) -> None:
    """Log to ``stream`` (default stderr): console lines on a terminal, JSON lines otherwise,
    with the journal's priority prefix when ``stream`` is the journal."""
    out = sys.stderr if stream is None else stream
    renderer: Any = (structlog.dev.ConsoleRenderer(colors=False) if out.isatty()
                     else structlog.processors.JSONRenderer())
    if journal_stream(out):
        renderer = JournalPrefix(structlog.processors.JSONRenderer())
    structlog.configure(
        processors=[
            structlog.processors.add_log_level,
            structlog.processors.TimeStamper(fmt="iso", utc=True),
            renderer,
        ],
        wrapper_class=structlog.make_filtering_bound_logger(
            logging.getLevelNamesMapping()[level.upper()]),
        logger_factory=structlog.PrintLoggerFactory(file=out),
        cache_logger_on_first_use=True,
    )


def get(name: str = "gripperd") -> structlog.typing.FilteringBoundLogger:
    return structlog.get_logger(name)


class Throttle:
    """Bounds the log lines one kind of event may write: ``burst`` lines, then ``per_s`` a
    second; the rest are counted and reported in one line by the caller (``take_suppressed``).

    For the lines a client can cause (a command, a refused command, a refused CURVE handshake):
    a flood of them must not become a flood of log lines (disk, journald, the loop's time).
    ``now`` is seconds on any monotonic clock; nothing here reads the time.
    """

    def __init__(self, per_s: float = 5.0, burst: int = 20, max_keys: int = 256):
        self.per_s = per_s
        self.burst = float(burst)
        self.max_keys = max_keys
        self._tokens: dict[str, tuple[float, float]] = {}  # key -> (tokens, at)
        self.suppressed: dict[str, int] = {}

    def allow(self, key: str, now: float) -> bool:
        """True when a line of kind ``key`` may be written now; otherwise it is counted."""
        tokens, at = self._tokens.get(key, (self.burst, now))
        tokens = min(self.burst, tokens + (now - at) * self.per_s)
        if tokens >= 1.0:
            if key in self._tokens or len(self._tokens) < self.max_keys:
                self._tokens[key] = (tokens - 1.0, now)
            return True
        self._tokens[key] = (tokens, now)
        self.suppressed[key] = self.suppressed.get(key, 0) + 1
        return False

    def take_suppressed(self) -> dict[str, int]:
        """The lines suppressed since the last call, per kind (and forget them)."""
        out, self.suppressed = self.suppressed, {}
        return out
