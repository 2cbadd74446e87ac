"""One thread policy for a whole run: how many cores mcfx uses, and per-frame work spread over them.

mcfx's per-frame stages (parallax, people detection, the depth engine, temporal fusion) are whole-frame
numpy / OpenCV / MediaPipe work that releases the GIL, so Python threads run them side by side: on two
cores the parallax stage runs 1.8x faster with two worker threads. Inside such a stage each worker runs
single-threaded BLAS and OpenCV, so that `threads` workers never ask for more than `threads` cores (two
stages never overlap; COLMAP's own thread count is set from the same number).

The number of threads: `threads` given by the caller (`mcfx depth --threads N`), else the environment
variable MCFX_THREADS, else every core this process may run on. Results do not depend on it: every frame
is computed exactly as it would be alone (tests compare 1 and 2 threads bit for bit).
"""

from __future__ import annotations

import os
from collections import deque
from concurrent.futures import ThreadPoolExecutor
from contextlib import contextmanager
from typing import Callable, Iterable, Iterator, TypeVar

from mcfx.errors import McfxError

ENV_THREADS = "MCFX_THREADS"

T = TypeVar("T")
R = TypeVar("R")


def available_cores() -> int:
    """Cores this process may run on (its CPU affinity, which containers and `taskset` narrow)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):  # not Linux
        return max(1, os.cpu_count() or 1)


def resolve_threads(threads: int | None = None) -> int:
    """The run's thread count: `threads`, else $MCFX_THREADS, else `available_cores()`."""
    source = "--threads"
    if threads is None:
        env = os.environ.get(ENV_THREADS, "").strip()
        if not env:
            return available_cores()
        source = ENV_THREADS
        try:
            threads = int(env)
        except ValueError:
            raise McfxError(f"{ENV_THREADS}={env!r} is not a whole number",
                            f"set {ENV_THREADS} to the number of cores to use, e.g. {ENV_THREADS}=2") from None
    if threads < 1:
        raise McfxError(f"{source} must be at least 1, got {threads}", "give the number of cores to use, e.g. 2")
    return int(threads)


@contextmanager
def single_threaded_libraries():
    """BLAS/OpenMP and OpenCV at one thread each (restored after): for code that runs in several worker
    threads at once, and for small solves that multi-threaded BLAS only slows down."""
    import cv2
    from threadpoolctl import threadpool_limits

    before = cv2.getNumThreads()
    cv2.setNumThreads(1)
    try:
        with threadpool_limits(1):
            yield
    finally:
        cv2.setNumThreads(before)


def map_ordered(fn: Callable[[T], R], items: Iterable[T], threads: int, lookahead: int = 2) -> Iterator[R]:
    """fn(item) for every item, yielded in the items' order, computed by `threads` worker threads.

    At most threads * lookahead items are in flight, so results are written (and freed) as they come,
    not held for the whole clip. threads == 1 runs inline in the caller's thread, libraries untouched.
    """
    if threads <= 1:
        for item in items:
            yield fn(item)
        return
    with single_threaded_libraries(), ThreadPoolExecutor(threads, thread_name_prefix="mcfx") as pool:
        pending: deque = deque()
        try:
            for item in items:
                pending.append(pool.submit(fn, item))
                if len(pending) >= threads * lookahead:
                    yield pending.popleft().result()
            while pending:
                yield pending.popleft().result()
        finally:  # an error or a consumer that stops early: do not start the rest
            for future in pending:
                future.cancel()
