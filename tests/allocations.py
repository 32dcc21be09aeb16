"""The allocator calls a tick loop makes beyond its own (gripperd/_alloccount.c), for the tests
that require a driver's steady state to make none."""

from __future__ import annotations

import gc
import itertools
from collections.abc import Callable
from types import ModuleType


def _count(ac: ModuleType, wait: Callable[[], object], read: Callable[[], object],
           write: Callable[[float], object], blocks: int, volts: float) -> int:
    gc.disable()
    ac.start()
    try:
        for _ in range(blocks):  # blocks <= 256: the loop counters are cached small ints
            for _ in range(4):
                wait()
                read()
                write(volts)
    finally:
        n = ac.stop()
        gc.enable()
    return n


def beyond_the_loop(ac: ModuleType, calls: tuple[Callable[..., object], ...], blocks: int,
                    volts: float) -> int:
    """Calls of ``blocks`` x 4 ticks of ``wait(); read(); write(volts)`` (``calls``: the three)
    beyond the same loop's with stand-ins that allocate as the loop's own calls must: a new int
    a tick (the sample index), a float and a bool that are not new."""
    stand_ins = itertools.count(10**6).__next__, (1.5).__float__, volts.__eq__
    return _count(ac, *calls, blocks, volts) - _count(ac, *stand_ins, blocks, volts)


def uncounted(ac: ModuleType, fn: Callable[..., object]) -> Callable[..., object]:
    """``fn`` with its own allocator calls left out of the count (a port's stand-in, say)."""
    def call(*args: object) -> object:
        ac.pause()
        try:
            return fn(*args)
        finally:
            ac.resume()

    return call
