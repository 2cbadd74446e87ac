"""One thread policy for a whole run: how many cores mcfx uses, and per-frame work spread over them.

mcfx's per-frame stages (parallax, people detection, the depth engine, temporal fusion) are whole-frame
numpy / OpenCV / MediaPipe work that releases the GIL, so Python threads run them side by side: on two
cores the parallax stage runs 1.8x faster with two worker threads. Inside such a stage each worker runs
single-threaded BLAS and OpenCV, so that `threads` workers never ask for more than `threads` cores (two
stages never overlap; COLMAP's own thread count is set from the same number).

The number of threads: `threads` given by the caller (`mcfx depth --threads N`), else the environment
variable MCFX_THREADS, else every core this process may run on. Results do not depend on it: every frame
is computed exactly as it would be alone (tests compare 1 and 2 threads bit for bit).

`mcfx batch` runs several clips side by side and gives each worker a share of the cores, so that
workers x threads <= cores: it sets MCFX_THREADS and the native libraries' own variables in a worker's
environment before the worker starts (`thread_env`); `limit_threads` applies the same limit inside a
process that is already running (a Ray task).
"""

from __future__ import annotations

import os
from collections import deque
from concurrent.futures import ThreadPoolExecutor
from contextlib import contextmanager
from typing import Callable, Iterable, Iterator, TypeVar

from mcfx.errors import McfxError

ENV_THREADS = "MCFX_THREADS"
# the variables the native thread pools read when they start (OpenMP: torch, OpenCV's fallbacks; BLAS)
NATIVE_ENV = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "VECLIB_MAXIMUM_THREADS",
              "NUMEXPR_NUM_THREADS")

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


def configured_threads() -> int:
    """$MCFX_THREADS as a positive int, or -1 (libraries choose: all cores) when unset or invalid: the
    default of settings handed straight to a library (COLMAP's num_threads)."""
    try:
        n = int(os.environ.get(ENV_THREADS, ""))
    except ValueError:
        return -1
    return n if n > 0 else -1


def threads_per_worker(jobs: int, cores: int | None = None) -> int:
    """Threads for each of `jobs` workers so that jobs x threads <= cores (at least 1)."""
    cores = cores or available_cores()
    return max(1, cores // max(1, jobs))


def thread_env(threads: int, base: dict | None = None) -> dict:
    """A copy of the environment `base` (default: this process's) limited to `threads` threads."""
    env = dict(os.environ if base is None else base)
    env[ENV_THREADS] = str(threads)
    for name in NATIVE_ENV:
        env[name] = str(threads)
    return env


def limit_threads(threads: int) -> None:
    """Limit this running process: the environment (for libraries that start later and for
    `resolve_threads`), BLAS/OpenMP pools, OpenCV and torch (when already imported)."""
    import sys

    import cv2
    from threadpoolctl import threadpool_limits

    os.environ.update(thread_env(threads, {}))
    threadpool_limits(threads)
    cv2.setNumThreads(threads)
    if "torch" in sys.modules:
        sys.modules["torch"].set_num_threads(threads)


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
