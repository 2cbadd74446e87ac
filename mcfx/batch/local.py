"""The batch on this machine: `jobs` worker processes (`python -m mcfx.batch`), one clip each.

Each worker starts with its thread limit in the environment (mcfx.parallel.thread_env) and its stdout and
stderr in the clip's log. Workers die with the batch process (however it dies), so a resumed batch finds
no workspace still locked. A worker that dies on its own (a signal: killed, out of memory) is started
again up to `retries` times; its clip continues from its finished steps and stages.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from collections import deque
from dataclasses import dataclass
from pathlib import Path

from mcfx.batch.core import FAILED, PENDING, RUNNING, BatchOptions, BatchState, ClipRow
from mcfx.batch.worker import ClipJob, load_result, read_status
from mcfx.progress import Progress
from mcfx.parallel import thread_env


@dataclass
class _Running:
    job: ClipJob
    row: ClipRow
    process: subprocess.Popen
    log: object


def _start(job: ClipJob, row: ClipRow) -> _Running:
    path = job.save()
    log = open(Path(job.clip_dir) / "log.txt", "ab", buffering=0)
    env = thread_env(job.threads)
    process = subprocess.Popen([sys.executable, "-m", "mcfx.batch", str(path), "--parent", str(os.getpid())],
                               stdin=subprocess.DEVNULL, stdout=log, stderr=log, env=env)
    row.status = RUNNING
    row.attempts += 1
    return _Running(job, row, process, log)


def _signal_name(code: int) -> str:
    try:
        return signal.Signals(-code).name
    except ValueError:
        return f"signal {-code}"


def _finish(run: _Running, retries: int) -> bool:
    """Record a worker that exited; True when its clip should be started again."""
    run.log.close()
    code = run.process.returncode
    result = load_result(run.job.clip_dir)
    if result is not None and result.finished and result.pid == run.process.pid:
        run.row.finish(result)
        return False
    if run.row.attempts <= retries:
        with open(Path(run.job.clip_dir) / "log.txt", "a") as log:
            log.write(f"\nworker {run.process.pid} died ({_signal_name(code) if code < 0 else f'exit {code}'}); "
                      "starting it again\n")
        run.row.status = PENDING
        return True
    run.row.status = FAILED
    how = f"killed by {_signal_name(code)}" if code < 0 else f"exited with {code} without a result"
    run.row.reason = f"the worker was {how} ({run.row.attempts} attempts); see {run.job.clip_dir}/log.txt"
    run.row.exit_code = 1
    if result is not None:
        run.row.seconds, run.row.frames = result.seconds, result.frames or run.row.frames
    return False


def _note(running: list[_Running], finished: int, total: int) -> str:
    parts = [f"clips {finished}/{total}"]
    for run in running:
        st = read_status(run.job.clip_dir)
        stage = st.get("stage", "starting")
        if st.get("total"):
            stage += f" {st.get('done', 0)}/{st['total']}"
        command = st.get("step", "").split(" ")[0]
        parts.append(f"{run.job.name}: {stage if stage.startswith(command) else f'{command} {stage}'}")
    return " | ".join(parts)


def _stop(running: list[_Running]) -> None:
    """Ctrl-C / SIGTERM on the batch: ask every worker to stop (their writes are atomic), then make sure."""
    for run in running:
        if run.process.poll() is None:
            run.process.send_signal(signal.SIGTERM)
    deadline = time.monotonic() + 10
    for run in running:
        try:
            run.process.wait(timeout=max(0.1, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            run.process.kill()
            run.process.wait()
        run.log.close()
        run.row.status = PENDING


def run_local(todo: list[tuple[ClipJob, ClipRow, int]], options: BatchOptions, state: BatchState,
              progress: Progress) -> None:
    queue = deque((job, row) for job, row, _ in todo)
    total_frames = sum(row.frames or 1 for _, row, _ in todo)
    running: list[_Running] = []
    finished = 0
    with progress.stage(f"batch ({options.jobs} x {todo[0][0].threads} threads)", total=total_frames) as tick:
        try:
            while queue or running:
                while queue and len(running) < options.jobs:
                    running.append(_start(*queue.popleft()))
                    state.save()
                for run in list(running):
                    if run.process.poll() is None:
                        continue
                    running.remove(run)
                    if _finish(run, options.retries):
                        queue.appendleft((run.job, run.row))
                    else:
                        finished += 1
                        tick.advance(run.row.frames or 1)
                        progress.message(f"{run.row.name}: {run.row.status}"
                                         + (f" ({run.row.reason})" if run.row.reason else ""))
                    state.save()
                tick.note(_note(running, finished, len(todo)))
                time.sleep(0.2)
        except BaseException:
            _stop(running)
            state.save()
            raise
