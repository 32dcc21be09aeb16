"""Endpoint security: CURVE keys for tcp endpoints, authenticated on the loop's own poller.

``zmq.auth.Authenticator`` (the thread-free base class, not ThreadAuthenticator) binds the ZAP
socket; the daemon polls it with its command socket and answers each handshake between ticks, so
no Python thread is added to the loop's process.  Client public keys are the ``*.key`` files of
``api.curve_clients_dir``; an unknown key is refused, counted and logged.
"""

from __future__ import annotations

import inspect
from pathlib import Path

import zmq
import zmq.auth


class KeyError_(Exception):
    """A key file is missing or unreadable."""


def keygen(directory: str | Path, name: str) -> tuple[Path, Path]:
    """Write NAME.key (public) and NAME.key_secret (secret, mode 0600) into ``directory``."""
    d = Path(directory)
    d.mkdir(parents=True, exist_ok=True)
    public, secret = zmq.auth.create_certificates(str(d), name)
    Path(secret).chmod(0o600)
    return Path(public), Path(secret)


def load_secret(path: str | Path) -> tuple[bytes, bytes]:
    """(public, secret) from a ``.key_secret`` file."""
    try:
        public, secret = zmq.auth.load_certificate(str(path))
    except (OSError, ValueError) as exc:
        raise KeyError_(f"cannot read CURVE secret key {path}: {exc}") from None
    if secret is None:
        raise KeyError_(f"{path} holds no secret key (use the .key_secret file)")
    return public, secret


def load_public(path: str | Path) -> bytes:
    try:
        public, _ = zmq.auth.load_certificate(str(path))
    except (OSError, ValueError) as exc:
        raise KeyError_(f"cannot read CURVE public key {path}: {exc}") from None
    return public


def make_curve_server(sock: zmq.Socket, public: bytes, secret: bytes) -> None:
    sock.curve_server = True
    sock.curve_publickey = public
    sock.curve_secretkey = secret


def make_curve_client(sock: zmq.Socket, server_public: bytes, public: bytes,
                      secret: bytes) -> None:
    sock.curve_serverkey = server_public
    sock.curve_publickey = public
    sock.curve_secretkey = secret


class LoopAuthenticator(zmq.auth.Authenticator):
    """ZAP handler driven from the daemon's poller; remembers the handshakes it refused."""

    def __init__(self, context: zmq.Context, clients_dir: str | Path):
        super().__init__(context)
        if not Path(clients_dir).is_dir():
            raise KeyError_(f"CURVE clients directory {clients_dir} does not exist")
        self.clients_dir = str(clients_dir)
        self.accepted = 0
        self.denied = 0
        self.denials: list[str] = []  # rendered as log lines by the daemon, between ticks

    def start(self) -> None:
        super().start()
        self.configure_curve(domain="*", location=self.clients_dir)

    def handle_ready(self) -> None:
        """Answer one pending ZAP request (call when the ZAP socket polls readable).

        pyzmq's handler is a coroutine (it allows async credential callbacks); CURVE with a
        key directory never awaits, so it runs to completion in a single step here.
        """
        step = self.handle_zap_message(self.zap_socket.recv_multipart())
        if not inspect.iscoroutine(step):
            return
        try:
            step.send(None)
        except StopIteration:
            return
        step.close()
        raise RuntimeError("the ZAP handler awaited: only key-directory CURVE is supported")

    def _send_zap_reply(self, request_id: bytes, status_code: bytes, status_text: bytes,
                        user_id: str = "anonymous") -> None:
        if status_code == b"200":
            self.accepted += 1
        else:
            self.denied += 1
            self.denials.append(status_text.decode(errors="replace"))
        super()._send_zap_reply(request_id, status_code, status_text, user_id)
