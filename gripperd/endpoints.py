"""Where the daemon listens by default: ipc sockets in its runtime directory.

The runtime directory is systemd's ``$RUNTIME_DIRECTORY`` when run as the service, else
``$XDG_RUNTIME_DIR/gripperd``, else ``/tmp/gripperd-<uid>``.  ``gripperctl`` computes the same
defaults, so both sides agree without configuration; ``GRIPPERD_ENDPOINT`` and
``GRIPPERD_TELEMETRY`` override them for the client.
"""

from __future__ import annotations

import os
from pathlib import Path

ENV_COMMAND = "GRIPPERD_ENDPOINT"
ENV_TELEMETRY = "GRIPPERD_TELEMETRY"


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


def client_command_endpoint(explicit: str | None = None) -> str:
    return explicit or os.environ.get(ENV_COMMAND) or default_command_endpoint()


def client_telemetry_endpoint(explicit: str | None = None) -> str:
    return explicit or os.environ.get(ENV_TELEMETRY) or default_telemetry_endpoint()
