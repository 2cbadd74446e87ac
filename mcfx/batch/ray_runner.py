"""The batch on a Ray cluster: one task per clip (`pip install 'mcfx[ray]'`).

Each task asks for `threads` CPUs and the memory `memory_estimate_bytes` gives for its clip, and runs
`mcfx.batch.worker.run_clip` in the Ray worker process, with that process's output in the clip's log.
The clips' sources, workspaces and outputs must be on storage every node sees (the paths are passed
as they are). A task whose worker process or node dies is retried by Ray (`retries` times); the retry
continues from the clip's finished steps and its workspace's finished stages.
"""

from __future__ import annotations

from mcfx.batch.core import FAILED, RUNNING, BatchOptions, BatchState, ClipRow
from mcfx.batch.worker import ClipJob, ClipResult, read_status
from mcfx.errors import McfxError
from mcfx.progress import Progress


def _clip_task(job_doc: dict) -> dict:
    """Body of the Ray task (imported by name on the worker; mcfx must be installed there)."""
    from pathlib import Path

    from mcfx.batch.worker import ClipJob, output_to_log, run_clip
    from mcfx.parallel import limit_threads

    job = ClipJob(**job_doc)
    Path(job.clip_dir).mkdir(parents=True, exist_ok=True)
    limit_threads(job.threads)
    with output_to_log(Path(job.clip_dir) / "log.txt"):
        return run_clip(job).as_dict()


def connect(address: str):
    """The `ray` module, connected to the cluster at `address` ("auto": the one this machine belongs to);
    an already initialised Ray (a library user's own `ray.init`) is used as it is."""
    try:
        import ray
    except ImportError:
        raise McfxError("--ray needs Ray, which is not installed", "pip install 'mcfx[ray]'") from None
    if not ray.is_initialized():
        try:
            ray.init(address=address, log_to_driver=False, logging_level="ERROR")
        except (ConnectionError, RuntimeError, ValueError) as err:
            first = str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__
            raise McfxError(f"cannot reach a Ray cluster at {address}: {first}",
                            "start one with `ray start --head` or pass its address (HOST:PORT)") from None
    return ray


def run_on_ray(todo: list[tuple[ClipJob, ClipRow, int]], options: BatchOptions, state: BatchState,
               progress: Progress) -> None:
    from dataclasses import asdict

    ray = connect(options.ray)
    task = ray.remote(_clip_task)
    pending = {}
    for job, row, memory in todo:
        job.save()
        ref = task.options(num_cpus=job.threads, memory=memory, max_retries=options.retries,
                           name=f"mcfx {job.name}").remote(asdict(job))
        pending[ref] = (job, row)
        row.status = RUNNING
        row.attempts = 1
    state.save()
    total_frames = sum(row.frames or 1 for _, row, _ in todo)
    finished = 0
    with progress.stage(f"batch (ray, {len(todo)} tasks)", total=total_frames) as tick:
        try:
            while pending:
                ready, _ = ray.wait(list(pending), num_returns=1, timeout=0.5)
                for ref in ready:
                    job, row = pending.pop(ref)
                    try:
                        result = ClipResult.from_dict(ray.get(ref))
                        row.finish(result)
                        row.attempts = result.attempt
                    except ray.exceptions.RayError as err:  # retries used up: the worker or node kept dying
                        row.status, row.exit_code = FAILED, 1
                        first = str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__
                        row.reason = f"the Ray task was lost {options.retries + 1} times ({first})"
                    finished += 1
                    tick.advance(row.frames or 1)
                    progress.message(f"{row.name}: {row.status}" + (f" ({row.reason})" if row.reason else ""))
                    state.save()
                running = []
                for job, _row in list(pending.values())[:4]:
                    st = read_status(job.clip_dir)
                    if st:
                        running.append(f"{job.name}: {st.get('stage', '')}")
                tick.note(" | ".join([f"clips {finished}/{len(todo)}", *running]))
        except BaseException:
            for ref in pending:
                ray.cancel(ref, force=True)
            raise
