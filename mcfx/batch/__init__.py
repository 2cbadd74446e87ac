"""Batch processing: a chain of single-clip commands over many clips, on this machine or on a Ray cluster.

    from mcfx.batch import BatchOptions, run_batch
    report = run_batch(["footage/"], "renders/", ["depth", "defocus --focus-person --f-stop 2"],
                       BatchOptions(jobs=2))

`core` plans the clips and keeps the resumable state (batch.json), `steps` parses the `--do` steps with
the commands' own click definitions, `worker` runs one clip, `local` and `ray_runner` run the workers.
"""

from mcfx.batch.core import (EXIT_OK, EXIT_SOME_FAILED, EXIT_SOME_REFUSED, BatchOptions, BatchReport, ClipRow,
                             memory_estimate_bytes, run_batch)

__all__ = ["BatchOptions", "BatchReport", "ClipRow", "run_batch", "memory_estimate_bytes", "EXIT_OK",
           "EXIT_SOME_REFUSED", "EXIT_SOME_FAILED"]
