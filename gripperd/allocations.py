"""Counting the interpreter's allocator calls: the measure of "no allocation" in the tests and
the bench, over the C counter ``gripperd._alloccount`` (built by the install; None without a
C compiler)."""

from __future__ import annotations

import gc
import importlib
from collections.abc import Callable
from types import ModuleType
from typing import Any


def counter() -> ModuleType | None:
    """``gripperd._alloccount``, or None where the install did not build it."""
    try:
        return importlib.import_module("gripperd._alloccount")
    except ImportError:
        return None


def count(fn: Callable[[], object]) -> int:
    """The allocator calls this thread makes in ``fn()``, the collector off meanwhile
    (RuntimeError without the counter)."""
    ac = counter()
    if ac is None:
        raise RuntimeError("gripperd._alloccount is not built")
    enabled = gc.isenabled()
    gc.disable()
    ac.start()
    try:
        fn()
    finally:
        calls = ac.stop()
        if enabled:
            gc.enable()
    return calls


def uncounted(fn: Callable[..., Any]) -> Callable[..., Any]:
    """``fn`` with its own allocator calls left out of a count (a port's stand-in, say)."""
    ac = counter()
    if ac is None:
        return fn

    def call(*args: Any) -> Any:
        ac.pause()
        try:
            return fn(*args)
        finally:
            ac.resume()

    return call
