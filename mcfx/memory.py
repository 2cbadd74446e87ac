"""Resident memory of this process: a stage's peak (for the run summary and benchmarks) and handing freed
heap back to the OS between stages. Linux-only details degrade to no-ops elsewhere."""

from __future__ import annotations

from pathlib import Path

_STATUS = Path("/proc/self/status")
_CLEAR_REFS = Path("/proc/self/clear_refs")


def _status_kb(field: str) -> int | None:
    try:
        for line in _STATUS.read_text().splitlines():
            if line.startswith(field + ":"):
                return int(line.split()[1])
    except (OSError, ValueError, IndexError):
        pass
    return None


def resident_mb() -> float | None:
    """Current resident set size in MB (None where /proc is unavailable)."""
    kb = _status_kb("VmRSS")
    return None if kb is None else kb / 1024


# The kernel keeps one high-water mark per process; `reset_peak` restarts it (and with it what getrusage and
# wait4 report), so the highest mark before the last reset is remembered here for `process_peak_mb`.
_peak_before_reset_kb = 0


def peak_mb() -> float | None:
    """The process's resident high-water mark in MB since it started or since the last `reset_peak`."""
    kb = _status_kb("VmHWM")
    return None if kb is None else kb / 1024


def process_peak_mb() -> float | None:
    """The process's resident high-water mark in MB since it started, across any `reset_peak`."""
    kb = _status_kb("VmHWM")
    return None if kb is None else max(kb, _peak_before_reset_kb) / 1024


def reset_peak() -> bool:
    """Start a new high-water mark at the current RSS (writing 5 to clear_refs), so `peak_mb` gives the peak of
    what follows; False where the kernel does not allow it (the peak then stays the process's)."""
    global _peak_before_reset_kb
    kb = _status_kb("VmHWM")
    try:
        _CLEAR_REFS.write_text("5")
    except OSError:
        return False
    _peak_before_reset_kb = max(_peak_before_reset_kb, kb or 0)
    return True


def release_freed_memory() -> None:
    """Hand memory that a finished stage freed back to the OS (glibc keeps freed heap pages, so the next
    stage's peak would stack on the last one's); no-op where the C library has no malloc_trim."""
    import ctypes

    try:  # (no gc.collect: arrays go when their last reference does; a full collection cost 40 ms a stage)
        ctypes.CDLL("libc.so.6").malloc_trim(0)
    except (OSError, AttributeError):
        pass
