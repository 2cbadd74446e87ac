"""One progress reporter for every stage: stage name, frame i/N, rate and ETA on stderr.

Library code receives a `Progress` and calls `progress.stage(name, total)`; the CLI decides whether it
prints (``--quiet`` / ``--json`` silence it). Nothing here is global. A `listener` (quiet or not) hears
every stage start, advance, end and message: `mcfx batch` uses it to show each worker's current stage.
"""

from __future__ import annotations

import sys
from contextlib import contextmanager
from dataclasses import dataclass, field
from typing import Callable, Iterator

from tqdm import tqdm


@dataclass
class StageTicker:
    """Counts work items of one stage; `advance()` once per item."""

    name: str
    total: int
    _bar: tqdm | None = None
    done: int = 0
    _listener: Callable[[str, str, int, int], None] | None = None

    def advance(self, n: int = 1) -> None:
        self.done += n
        if self._bar is not None:
            self._bar.update(n)
        if self._listener is not None:
            self._listener("advance", self.name, self.done, self.total)

    def note(self, text: str) -> None:
        """A short status shown beside the bar (e.g. the current attempt of a solve)."""
        if self._bar is not None:
            self._bar.set_postfix_str(text, refresh=True)


@dataclass
class Progress:
    """Reports stage progress on stderr unless quiet; also remembers each stage's wall time (and, for the
    pipeline's stages, `timed`, their peak resident memory)."""

    quiet: bool = False
    stream: object = field(default=None)
    timings: dict[str, float] = field(default_factory=dict)
    peak_rss_mb: dict[str, float] = field(default_factory=dict)
    # called as listener(event, name, done, total) with event "stage" | "advance" | "end" | "message"
    listener: Callable[[str, str, int, int], None] | None = None

    @contextmanager
    def stage(self, name: str, total: int) -> Iterator[StageTicker]:
        import time

        bar = None
        if not self.quiet:
            bar = tqdm(
                total=total,
                desc=name,
                unit="frame",
                file=self.stream or sys.stderr,
                dynamic_ncols=True,
                leave=True,
                bar_format="{desc}: {n_fmt}/{total_fmt} {bar} {rate_fmt} ETA {remaining}{postfix}",
            )
        ticker = StageTicker(name, total, bar, _listener=self.listener)
        if self.listener is not None:
            self.listener("stage", name, 0, total)
        start = time.perf_counter()
        try:
            yield ticker
        finally:
            self.timings[name] = self.timings.get(name, 0.0) + time.perf_counter() - start
            if bar is not None:
                bar.close()
            if self.listener is not None:
                self.listener("end", name, ticker.done, total)

    @contextmanager
    def timed(self, name: str) -> Iterator[None]:
        """One pipeline stage: its wall time goes to `timings[name]` and the process's peak resident memory
        while it ran to `peak_rss_mb[name]`; afterwards the heap it freed is handed back to the OS, so the
        next stage's peak does not stack on this one's."""
        import time

        from mcfx.memory import peak_mb, release_freed_memory, reset_peak

        fresh = reset_peak()
        start = time.perf_counter()
        try:
            yield
        finally:
            self.timings[name] = time.perf_counter() - start  # over any inner `stage` of the same name
            peak = peak_mb()
            if fresh and peak is not None:
                self.peak_rss_mb[name] = round(peak, 1)
            release_freed_memory()

    def message(self, text: str) -> None:
        """A one-line status message (stage skipped from cache, verdicts)."""
        if not self.quiet:
            print(text, file=self.stream or sys.stderr, flush=True)
        if self.listener is not None:
            self.listener("message", text, 0, 0)


