"""The allocator calls a tick loop makes beyond its own (gripperd.allocations), for the tests
that require a driver's steady state to make none."""

from __future__ import annotations

import itertools
from collections.abc import Callable

from gripperd.allocations import count


def _count(wait: Callable[[], object], read: Callable[[], object],
           write: Callable[[float], object], blocks: int, volts: float) -> int:
    def loop() -> None:
        for _ in range(blocks):  # blocks <= 256: the loop counters are cached small ints
            for _ in range(4):
                wait()
                read()
                write(volts)

    return count(loop)


def beyond_the_loop(calls: tuple[Callable[..., object], ...], blocks: int, volts: float) -> int:
    """Calls of ``blocks`` x 4 ticks of ``wait(); read(); write(volts)`` (``calls``: the three)
    beyond the same loop's with stand-ins that allocate as the loop's own calls must: a new int
    a tick (the sample index), a float and a bool that are not new."""
    stand_ins = itertools.count(10**6).__next__, (1.5).__float__, volts.__eq__
    return _count(*calls, blocks, volts) - _count(*stand_ins, blocks, volts)
