"""structlog set-up: JSON lines when stderr is not a terminal, readable lines when it is.

The loop never logs inside a tick: the supervisor appends events to a bounded ring and the
daemon renders them between ticks (``drain``).
"""

from __future__ import annotations

import logging
import sys

import structlog


def configure(level: str = "info") -> None:
    renderer = (structlog.dev.ConsoleRenderer(colors=False) if sys.stderr.isatty()
                else structlog.processors.JSONRenderer())
    structlog.configure(
        processors=[
            structlog.processors.add_log_level,
            structlog.processors.TimeStamper(fmt="iso", utc=True),
            renderer,
        ],
        wrapper_class=structlog.make_filtering_bound_logger(
            logging.getLevelNamesMapping()[level.upper()]),
        logger_factory=structlog.PrintLoggerFactory(file=sys.stderr),
        cache_logger_on_first_use=True,
    )


def get(name: str = "gripperd") -> structlog.typing.FilteringBoundLogger:
    return structlog.get_logger(name)
