"""Where the daemon listens by default: ipc sockets in its runtime directory.

The runtime directory is systemd's ``$RUNTIME_DIRECTORY`` when run as the service, else
``$XDG_RUNTIME_DIR/gripperd``, else ``/tmp/gripperd-<uid>``.  ``gripperctl`` computes the same
defaults, so both sides agree without configuration, and falls back to the service's
``/run/gripperd`` when only that socket exists; ``GRIPPERD_ENDPOINT`` and ``GRIPPERD_TELEMETRY``
override them for the client.
"""

from __future__ import annotations

import os
from pathlib import Path

ENV_COMMAND = "GRIPPERD_ENDPOINT"
ENV_TELEMETRY = "GRIPPERD_TELEMETRY"
ENV_CURVE_SERVER = "GRIPPERD_CURVE_SERVER_KEY"
ENV_CURVE_CLIENT = "GRIPPERD_CURVE_CLIENT_KEY"
SERVICE_RUNTIME = Path("/run/gripperd")  # RuntimeDirectory= of systemd/gripperd.service


def runtime_dir() -> Path:
    if os.environ.get("RUNTIME_DIRECTORY"):
        return Path(os.environ["RUNTIME_DIRECTORY"].split(":")[0])
    if os.environ.get("XDG_RUNTIME_DIR"):
        return Path(os.environ["XDG_RUNTIME_DIR"]) / "gripperd"
    return Path(f"/tmp/gripperd-{os.getuid()}")


def default_command_endpoint() -> str:
    return f"ipc://{runtime_dir() / 'command.sock'}"


def default_telemetry_endpoint() -> str:
    return f"ipc://{runtime_dir() / 'telemetry.sock'}"


def _client_default(name: str) -> str:
    """The caller's own runtime directory, else the service's when its socket is there."""
    mine = runtime_dir() / name
    service = SERVICE_RUNTIME / name
    return f"ipc://{service if not mine.exists() and service.exists() else mine}"


def client_command_endpoint(explicit: str | None = None) -> str:
    return explicit or os.environ.get(ENV_COMMAND) or _client_default("command.sock")


def client_telemetry_endpoint(explicit: str | None = None) -> str:
    return explicit or os.environ.get(ENV_TELEMETRY) or _client_default("telemetry.sock")
