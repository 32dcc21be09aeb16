"""Where the daemon listens by default: ipc sockets in its runtime directory.

The runtime directory is systemd's ``$RUNTIME_DIRECTORY`` when run as the service, else
``$XDG_RUNTIME_DIR/gripperd``, else ``/tmp/gripperd-<uid>``.  The last one lives in a directory
every local user can write to, so it is trusted only when it is a real directory (not a
symlink) owned by this user with no access for anyone else (``check_private_dir``): the daemon
creates it 0700 and refuses to start, and gripperctl refuses to connect, when another user made
it first or its mode is looser.  Any directory the daemon binds a socket in must not be
writable by others (unless sticky) nor owned by another user than this one or root, and an
existing socket path is replaced only when it is this user's socket (``check_socket_path``).

``gripperctl`` computes the same defaults, so both sides agree without configuration, and falls
back to the service's ``/run/gripperd`` when only that socket exists; ``GRIPPERD_ENDPOINT`` and
``GRIPPERD_TELEMETRY`` override them for the client.
"""

from __future__ import annotations

import os
import stat
from pathlib import Path

ENV_COMMAND = "GRIPPERD_ENDPOINT"
ENV_TELEMETRY = "GRIPPERD_TELEMETRY"
ENV_CURVE_SERVER = "GRIPPERD_CURVE_SERVER_KEY"
ENV_CURVE_CLIENT = "GRIPPERD_CURVE_CLIENT_KEY"
SERVICE_RUNTIME = Path("/run/gripperd")  # RuntimeDirectory= of systemd/gripperd.service
FALLBACK_BASE = Path("/tmp")


class UnsafePath(Exception):
    """A runtime directory or socket path another user could control; the message says why."""


def fallback_runtime_dir() -> Path:
    return FALLBACK_BASE / f"gripperd-{os.getuid()}"


def runtime_dir() -> Path:
    if os.environ.get("RUNTIME_DIRECTORY"):
        return Path(os.environ["RUNTIME_DIRECTORY"].split(":")[0])
    if os.environ.get("XDG_RUNTIME_DIR"):
        return Path(os.environ["XDG_RUNTIME_DIR"]) / "gripperd"
    return fallback_runtime_dir()


def check_private_dir(path: Path, create: bool) -> None:
    """``path`` is a directory of this user's alone (0700 or stricter, not a symlink); with
    ``create`` it is made so when missing.  Raises UnsafePath."""
    if create:
        try:
            os.mkdir(path, 0o700)
        except FileExistsError:
            pass
        except OSError as exc:
            raise UnsafePath(f"cannot create the runtime directory {path}: {exc.strerror}"
                             ) from None
    try:
        st = os.lstat(path)
    except FileNotFoundError:
        if create:
            raise UnsafePath(f"the runtime directory {path} vanished") from None
        return
    if not stat.S_ISDIR(st.st_mode):
        raise UnsafePath(f"the runtime directory {path} is not a directory (a symlink?): "
                         "someone else may have made it; remove it or set XDG_RUNTIME_DIR")
    if st.st_uid != os.getuid():
        raise UnsafePath(f"the runtime directory {path} belongs to uid {st.st_uid}, not to "
                         f"this user ({os.getuid()}): refusing to use it; remove it or set "
                         "XDG_RUNTIME_DIR")
    if stat.S_IMODE(st.st_mode) & 0o077:
        raise UnsafePath(f"the runtime directory {path} has mode "
                         f"{stat.S_IMODE(st.st_mode):#o}, not 0700: refusing to use it; "
                         f"chmod 700 {path} or remove it")


def check_socket_dir(path: Path) -> None:
    """A directory the daemon may bind in: not writable by other users (unless sticky) and
    owned by this user or root.  Raises UnsafePath."""
    try:
        st = os.stat(path)
    except FileNotFoundError:
        return
    mode = stat.S_IMODE(st.st_mode)
    if st.st_uid not in (os.getuid(), 0):
        raise UnsafePath(f"{path} belongs to uid {st.st_uid}: another user could swap the "
                         "daemon's socket there")
    if mode & 0o002 and not mode & stat.S_ISVTX:
        raise UnsafePath(f"{path} is writable by every user (mode {mode:#o}): another user "
                         "could swap the daemon's socket there")


def check_socket_path(path: Path) -> bool:
    """True when ``path`` exists as this user's socket (a stale one may be replaced), False when
    it does not exist; raises UnsafePath for anything else."""
    try:
        st = os.lstat(path)
    except FileNotFoundError:
        return False
    if not stat.S_ISSOCK(st.st_mode):
        raise UnsafePath(f"{path} exists and is not a socket: refusing to replace it")
    if st.st_uid != os.getuid():
        raise UnsafePath(f"{path} is a socket of uid {st.st_uid}, not of this user: refusing "
                         "to replace it")
    return True


def default_command_endpoint() -> str:
    return f"ipc://{runtime_dir() / 'command.sock'}"


def default_telemetry_endpoint() -> str:
    return f"ipc://{runtime_dir() / 'telemetry.sock'}"


def _client_default(name: str) -> str:
    """The caller's own runtime directory, else the service's when its socket is there.  The
    fallback directory in /tmp is checked first (UnsafePath when another user controls it)."""
    here = runtime_dir()
    if here == fallback_runtime_dir():
        check_private_dir(here, create=False)
    mine = here / name
    service = SERVICE_RUNTIME / name
    return f"ipc://{service if not mine.exists() and service.exists() else mine}"


def client_command_endpoint(explicit: str | None = None) -> str:
    return explicit or os.environ.get(ENV_COMMAND) or _client_default("command.sock")


def client_telemetry_endpoint(explicit: str | None = None) -> str:
    return explicit or os.environ.get(ENV_TELEMETRY) or _client_default("telemetry.sock")
