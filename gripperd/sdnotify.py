"""sd_notify(3) in plain Python: readiness, status and watchdog messages to systemd.

``Notifier.from_env()`` reads ``$NOTIFY_SOCKET`` (an absolute path, or ``@name`` for an abstract
socket) and sends each message as one datagram on a non-blocking ``AF_UNIX``/``SOCK_DGRAM``
socket.  When ``$NOTIFY_SOCKET`` is unset (not run by systemd) nothing is opened and every
method is a no-op that returns False and counts nothing.

A send that fails (socket gone, receiver queue full, ...) never raises into the caller: it is
counted in ``errors`` and the last one is kept in ``last_error``.  No threads, no allocation
beyond the message bytes; a watchdog ping costs one ``sendto`` (a few µs), so the loop thread can
call ``watchdog_if_due(now_ns)`` every few ticks.

The watchdog interval comes from ``$WATCHDOG_USEC`` (set by ``WatchdogSec=``), honoured only when
``$WATCHDOG_PID`` is unset or names this process, as sd_watchdog_enabled(3) does; the ping
period is half of it.
"""

from __future__ import annotations

import os
import socket
from collections.abc import Mapping


def _address(value: str) -> bytes | None:
    """The socket address for a $NOTIFY_SOCKET value, or None if it is not one we can use."""
    if value.startswith("/"):
        return os.fsencode(value)
    if value.startswith("@") and len(value) > 1:
        return b"\0" + os.fsencode(value[1:])
    return None  # empty, relative, or a transport we do not speak (e.g. vsock:)


def _watchdog_usec(environ: Mapping[str, str], pid: int) -> int | None:
    """sd_watchdog_enabled(3): WATCHDOG_USEC if valid and meant for ``pid``, else None."""
    usec = environ.get("WATCHDOG_USEC")
    if not usec:
        return None
    try:
        value = int(usec)
    except ValueError:
        return None
    if value <= 0:
        return None
    wpid = environ.get("WATCHDOG_PID")
    if wpid:
        try:
            if int(wpid) != pid:
                return None
        except ValueError:
            return None
    return value


def _one_line(text: str) -> str:
    """A STATUS= value must not carry a newline (it would start another assignment)."""
    return " ".join(text.splitlines()) if ("\n" in text or "\r" in text) else text


class Notifier:
    """Sends sd_notify messages; inert when constructed without an address."""

    def __init__(self, address: bytes | str | None = None, watchdog_usec: int | None = None):
        self.address: bytes | None = (
            _address(address) if isinstance(address, str) else address)
        self._watchdog_usec = watchdog_usec
        self.sent = 0
        self.errors = 0
        self.last_error: str | None = None
        self._sock: socket.socket | None = None
        self._next_ping_ns = 0
        if self.address is not None:
            try:
                self._sock = socket.socket(
                    socket.AF_UNIX, socket.SOCK_DGRAM | socket.SOCK_CLOEXEC | socket.SOCK_NONBLOCK)
            except OSError as exc:
                self._fail(exc)

    @classmethod
    def from_env(cls, environ: Mapping[str, str] | None = None, *, unset: bool = False,
                 pid: int | None = None) -> Notifier:
        """The notifier systemd asked for through the environment (inert when not asked).

        ``unset=True`` then removes NOTIFY_SOCKET, WATCHDOG_USEC and WATCHDOG_PID from
        ``os.environ`` (when reading it), so child processes do not talk to systemd in the
        daemon's name.
        """
        env = os.environ if environ is None else environ
        value = env.get("NOTIFY_SOCKET", "")
        address = _address(value) if value else None
        notifier = cls(address, _watchdog_usec(env, os.getpid() if pid is None else pid))
        if value and address is None:
            notifier.errors += 1
            notifier.last_error = f"unsupported NOTIFY_SOCKET {value!r}"
        if unset and environ is None:
            for name in ("NOTIFY_SOCKET", "WATCHDOG_USEC", "WATCHDOG_PID"):
                os.environ.pop(name, None)
        return notifier

    @property
    def enabled(self) -> bool:
        """True when messages go somewhere (run by systemd with a notify socket)."""
        return self._sock is not None

    def _fail(self, exc: OSError) -> None:
        self.errors += 1
        self.last_error = f"{type(exc).__name__}: {exc.strerror or exc}"

    def notify(self, *assignments: str) -> bool:
        """Send ``KEY=VALUE`` assignments in one datagram; True when the kernel took it."""
        if self._sock is None:
            return False
        try:
            self._sock.sendto("\n".join(assignments).encode("utf-8", "replace"), self.address)
        except OSError as exc:
            self._fail(exc)
            return False
        self.sent += 1
        return True

    def ready(self, status: str | None = None) -> bool:
        """READY=1 (and STATUS=): the service is up; systemd ends the start job."""
        if status is None:
            return self.notify("READY=1")
        return self.notify("READY=1", "STATUS=" + _one_line(status))

    def status(self, text: str) -> bool:
        """STATUS=: the one-line status shown by ``systemctl status``."""
        return self.notify("STATUS=" + _one_line(text))

    def watchdog(self) -> bool:
        """WATCHDOG=1: keep-alive ping; systemd kills the service if pings stop."""
        return self.notify("WATCHDOG=1")

    def stopping(self, status: str | None = None) -> bool:
        """STOPPING=1 (and STATUS=): the service is shutting down."""
        if status is None:
            return self.notify("STOPPING=1")
        return self.notify("STOPPING=1", "STATUS=" + _one_line(status))

    def watchdog_interval_s(self) -> float | None:
        """WatchdogSec= as seen through $WATCHDOG_USEC, in seconds; None when no watchdog."""
        return None if self._watchdog_usec is None else self._watchdog_usec * 1e-6

    def watchdog_period_s(self) -> float | None:
        """How often to ping: half the watchdog interval (None when no watchdog)."""
        return None if self._watchdog_usec is None else self._watchdog_usec * 0.5e-6

    def watchdog_if_due(self, now_ns: int) -> bool:
        """Ping when half the watchdog interval has passed since the last ping (monotonic ns).

        Cheap enough for the loop thread: one comparison when not due.  Returns True when a ping
        was sent.  Does nothing without a watchdog or a notify socket.
        """
        if now_ns < self._next_ping_ns or self._watchdog_usec is None or self._sock is None:
            return False
        self._next_ping_ns = now_ns + self._watchdog_usec * 500  # half the interval, in ns
        return self.watchdog()

    def report(self) -> dict[str, object]:
        """For status output and logs: where messages go and how sending went."""
        return {
            "enabled": self.enabled,
            "watchdog_interval_s": self.watchdog_interval_s(),
            "sent": self.sent,
            "errors": self.errors,
            "last_error": self.last_error,
        }

    def close(self) -> None:
        if self._sock is not None:
            self._sock.close()
            self._sock = None

    def __enter__(self) -> Notifier:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
