"""Test stand-ins for the daemon's sockets: a ZeroMQ socket bound and served by a thread."""

from __future__ import annotations

import threading

import zmq


class ServedSocket:
    """Binds ``socket_type`` on ``endpoint`` in a thread and runs ``serve(sock)`` until stopped.

    Subclasses set their own attributes before calling ``super().__init__`` (the thread starts
    there) and watch ``self._stop`` in ``serve``.
    """

    socket_type: int

    def __init__(self, endpoint: str):
        self.endpoint = endpoint
        self._stop = threading.Event()
        self._ready = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()
        assert self._ready.wait(5.0)

    def configure(self, sock: zmq.Socket) -> None:
        """Socket options to set before binding."""

    def serve(self, sock: zmq.Socket) -> None:
        raise NotImplementedError

    def _run(self) -> None:
        sock = zmq.Context.instance().socket(self.socket_type)
        sock.setsockopt(zmq.LINGER, 0)
        self.configure(sock)
        sock.bind(self.endpoint)
        self._ready.set()
        try:
            self.serve(sock)
        finally:
            sock.close(linger=0)

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(5.0)
