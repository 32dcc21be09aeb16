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
