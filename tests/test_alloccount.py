"""The allocator-call counter (gripperd/_alloccount.c, through gripperd/allocations.py) the "no
allocation" figures are measured with: it counts what allocates, not what the free lists
recycle, leaves out what runs paused, and puts the allocators back."""

import gc

import pytest

from gripperd import allocations

if allocations.counter() is None:
    pytest.skip("gripperd._alloccount not built", allow_module_level=True)

from gripperd import _alloccount as ac  # noqa: E402


def _count(fn) -> int:
    enabled = gc.isenabled()
    n = allocations.count(fn)
    assert gc.isenabled() == enabled  # the collector as it was
    return n


def test_it_counts_what_allocates() -> None:
    keep = []
    n = _count(lambda: keep.extend(bytes(100) for _ in range(1000)))
    assert n >= 1000  # a bytes object each, and the list's growth
    assert len(keep) == 1000


def test_free_lists_are_no_allocation() -> None:
    x = 1.5

    def floats() -> None:
        y = x
        for _ in range(200):  # the range's ints are below 257: the small-int cache
            y = y * 1.0000001 + 1e-9  # a float freed each time: the free list recycles it

    def loop() -> None:
        for _ in range(200):  # the range and its iterator: the only objects made
            pass

    def ints() -> None:
        for _ in range(1000):  # an int above 256 is a new object each time
            pass

    floats()  # the free list filled
    assert _count(floats) == _count(loop) <= 2
    assert _count(ints) >= 1000 - 257


def test_pause_leaves_out_and_resume_counts_again() -> None:
    def paused() -> None:
        ac.pause()
        [bytes(100) for _ in range(100)]
        ac.resume()

    assert _count(paused) == 0
    assert _count(lambda: (ac.pause(), ac.resume(), bytes(100))) >= 1
    quiet = allocations.uncounted(lambda n: [bytes(100) for _ in range(n)])
    assert _count(lambda: quiet(100)) == 0


def test_stop_puts_the_allocators_back_and_bad_calls_are_refused() -> None:
    assert _count(lambda: None) == 0
    with pytest.raises(RuntimeError, match="not running"):
        ac.stop()
    ac.start()
    with pytest.raises(RuntimeError, match="already running"):
        ac.start()
    raw, mem, obj = ac.counts()
    assert min(raw, mem, obj) >= 0
    ac.stop()
    # after stop nothing is counted: a new count starts from zero
    [bytes(100) for _ in range(100)]
    assert _count(lambda: None) == 0


def test_another_threads_allocations_are_not_counted() -> None:
    import threading

    go, done = threading.Event(), threading.Event()

    def other() -> None:
        go.wait()
        [bytes(100) for _ in range(10_000)]
        done.set()

    t = threading.Thread(target=other)
    t.start()
    ac.start()
    go.set()
    done.wait(30.0)  # this thread waits, allocating nothing, while the other allocates
    n = ac.stop()
    t.join()
    assert done.is_set() and n < 100
