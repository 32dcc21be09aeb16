"""gripperd: real-time LQG force control of the FemtoTools FT-G100 microgripper.

``from gripperd import Gripper`` (or ``connect``, ``Status``, ``Samples``) is the Python API of a
running daemon (gripperd/api.py, docs/python-api.md); it is imported on first use, so
``import gripperd`` itself stays cheap.
"""

from typing import Any

__version__ = "0.1.0"

_API = ("Gripper", "connect", "Status", "Samples", "Recorder", "StateTimeout", "StateError")


def __getattr__(name: str) -> Any:
    if name in _API:
        from gripperd import api

        return getattr(api, name)
    raise AttributeError(f"module 'gripperd' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted([*globals(), *_API])
