"""How many threads one mcfx process may use: `MCFX_THREADS` (unset: all cores).

`mcfx batch` runs several clips side by side and gives each worker a share of the cores, so that
workers x threads <= cores. It sets MCFX_THREADS and the native libraries' own variables in a worker's
environment before the worker starts (`thread_env`), and `limit_threads` applies the same limit inside a
process that is already running (a Ray task). Single-clip commands honour MCFX_THREADS too.
"""

from __future__ import annotations

import os

ENV = "MCFX_THREADS"
# the variables the native thread pools read when they start (OpenMP: torch, OpenCV's fallbacks; BLAS)
NATIVE_ENV = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "VECLIB_MAXIMUM_THREADS",
              "NUMEXPR_NUM_THREADS")


def available_cores() -> int:
    """Cores this process may run on (its CPU affinity, not the machine's total)."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # pragma: no cover - not Linux
        return os.cpu_count() or 1


def configured_threads() -> int:
    """MCFX_THREADS as a positive int, or -1 (libraries choose: all cores) when unset or invalid."""
    try:
        n = int(os.environ.get(ENV, ""))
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
    env[ENV] = str(threads)
    for name in NATIVE_ENV:
        env[name] = str(threads)
    return env


def limit_threads(threads: int) -> None:
    """Limit this running process: the environment (for libraries that start later), BLAS/OpenMP pools,
    OpenCV and torch (when already imported)."""
    import sys

    from threadpoolctl import threadpool_limits

    os.environ.update(thread_env(threads, {}))
    threadpool_limits(threads)
    import cv2

    cv2.setNumThreads(threads)
    if "torch" in sys.modules:
        sys.modules["torch"].set_num_threads(threads)
