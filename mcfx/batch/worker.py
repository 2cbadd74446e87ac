"""One clip of a batch: its steps in order, each through its own click command, results to files.

`run_clip(job)` runs in the process it is called in (a Ray task calls it directly); the local runner
starts `python -m mcfx.batch JOB` (this module's `main`) per clip, with stdout and stderr going to the clip's log. Files in
the clip's folder (`<out>/<name>/`):

    job.json      what to run (written by the batch)
    log.txt       everything the steps print, native libraries' messages included, and tracebacks
    status.json   the step and stage now running (for the batch's progress line); pid of the worker
    result.json   per-step status, seconds and the command's --json summary; the clip's status and reason

A step's summary is the command's own `--json` output, captured from Python's sys.stdout (never from the
process's stdout, where native libraries may print). Steps already recorded as done in result.json are
skipped, so a retried or resumed clip continues with its next step, and inside a step the workspace's
stage cache skips finished stages.
"""

from __future__ import annotations

import contextlib
import io
import json
import os
import sys
import time
import traceback
from dataclasses import asdict, dataclass, field
from pathlib import Path

from mcfx.workspace import atomic_write_json

DONE, REFUSED, FAILED = "done", "refused", "failed"


@dataclass
class ClipJob:
    name: str
    source: str
    clip_dir: str
    workspace: str
    steps: list[list[str]]   # the full argv (after `mcfx`) of each step
    step_texts: list[str]    # the --do texts, which identify the steps in result.json
    threads: int = 1

    @property
    def folder(self) -> Path:
        return Path(self.clip_dir)

    def save(self) -> Path:
        path = self.folder / "job.json"
        atomic_write_json(path, asdict(self))
        return path

    @classmethod
    def load(cls, path: str | os.PathLike) -> "ClipJob":
        return cls(**json.loads(Path(path).read_text()))


@dataclass
class StepResult:
    text: str
    status: str
    seconds: float
    reason: str = ""
    exit_code: int = 0
    summary: dict | None = None


@dataclass
class ClipResult:
    name: str
    source: str
    status: str               # done | refused | failed
    reason: str = ""
    exit_code: int = 0
    frames: int | None = None
    seconds: float = 0.0
    steps: list[StepResult] = field(default_factory=list)
    pid: int = 0              # the worker process that wrote this
    attempt: int = 1          # 2, 3, ...: the clip's earlier worker died before it finished
    finished: bool = False    # False while the worker runs (or when it died)
    peak_rss_mb: float | None = None  # the worker process's peak resident memory (a Ray worker: over its tasks)

    def as_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, doc: dict) -> "ClipResult":
        return cls(**{**doc, "steps": [StepResult(**s) for s in doc.get("steps", [])]})


def result_path(clip_dir: str | os.PathLike) -> Path:
    return Path(clip_dir) / "result.json"


def load_result(clip_dir: str | os.PathLike) -> ClipResult | None:
    path = result_path(clip_dir)
    try:
        return ClipResult.from_dict(json.loads(path.read_text()))
    except (OSError, ValueError, TypeError):
        return None


def read_status(clip_dir: str | os.PathLike) -> dict:
    """The worker's current step and stage ({} when it has written none)."""
    try:
        return json.loads((Path(clip_dir) / "status.json").read_text())
    except (OSError, ValueError):
        return {}


class _StatusWriter:
    """Progress listener: status.json for the batch's progress line (at most every 0.5 s), and a line in
    the log at each stage's start and end."""

    def __init__(self, folder: Path, step: str):
        self.folder, self.step, self._last = folder, step, 0.0
        self.write("starting", 0, 0, force=True)

    def write(self, stage: str, done: int, total: int, force: bool = False) -> None:
        now = time.monotonic()
        if force or now - self._last >= 0.5:
            self._last = now
            atomic_write_json(self.folder / "status.json", {"pid": os.getpid(), "step": self.step, "stage": stage,
                                                          "done": done, "total": total, "time": time.time()})

    def __call__(self, event: str, name: str, done: int, total: int) -> None:
        if event == "message":
            print(name, file=sys.stderr, flush=True)
            return
        if event == "stage":
            print(f"[{time.strftime('%H:%M:%S')}] {self.step}: {name} ({total})", file=sys.stderr, flush=True)
        elif event == "end":
            print(f"[{time.strftime('%H:%M:%S')}] {self.step}: {name} {done}/{total} done", file=sys.stderr, flush=True)
        self.write(name, done, total, force=event != "advance")


def run_step(argv: list[str], listener=None) -> dict | None:
    """Run `mcfx ARGV` in this process through its click command; returns its --json summary.

    McfxError (a refusal with a one-line reason) and other exceptions propagate to the caller."""
    from mcfx.batch.steps import get_command, parse_args
    from mcfx.cli.common import PROGRESS_LISTENER

    name, args = argv[0], argv[1:]
    command = get_command(name)
    ctx = parse_args(command, name, args)
    if listener is not None:
        ctx.meta[PROGRESS_LISTENER] = listener
    import click

    from mcfx.errors import McfxError

    captured = io.StringIO()
    try:
        with ctx, contextlib.redirect_stdout(captured):
            command.invoke(ctx)
    except click.ClickException as err:  # e.g. a BadParameter raised while the command runs
        raise McfxError(f"mcfx {name}: {err.format_message()}", f"see `mcfx {name} --help`") from None
    text = captured.getvalue().strip()
    if not text:
        return None
    try:
        return json.loads(text)
    except ValueError:  # not JSON: keep what the command said, in the log
        print(text, file=sys.stderr)
        return None


def _peak_rss_mb() -> float | None:
    from mcfx.memory import process_peak_mb  # getrusage's maxrss restarts at each pipeline stage's reset

    peak = process_peak_mb()
    return None if peak is None else round(peak, 1)


def _frames_of(job: ClipJob) -> int | None:
    try:
        return int(json.loads((Path(job.workspace) / "manifest.json").read_text())["n_frames"])
    except (OSError, ValueError, KeyError):
        return None


def run_clip(job: ClipJob) -> ClipResult:
    """Every step of `job` not yet done, in order, stopping at the first that refuses or fails.

    Writes result.json after each step. KeyboardInterrupt propagates (the clip stays unfinished)."""
    from mcfx.errors import McfxError, from_os_error

    folder = job.folder
    folder.mkdir(parents=True, exist_ok=True)
    previous = load_result(folder)
    done_before = {s.text: s for s in (previous.steps if previous else []) if s.status == DONE}
    attempt = previous.attempt + 1 if previous is not None and not previous.finished else 1
    result = ClipResult(job.name, job.source, DONE, pid=os.getpid(), attempt=attempt)
    atomic_write_json(result_path(folder), {**result.as_dict(), "steps": [asdict(s) for s in done_before.values()]})
    start = time.perf_counter()
    print(f"[{time.strftime('%H:%M:%S')}] {job.name}: {job.source} (pid {os.getpid()}, {job.threads} threads, "
          f"attempt {attempt})",
          file=sys.stderr, flush=True)
    for text, argv in zip(job.step_texts, job.steps):
        if text in done_before:
            print(f"{text}: done in an earlier run", file=sys.stderr, flush=True)
            result.steps.append(done_before[text])
            continue
        print(f"$ mcfx {' '.join(argv)}", file=sys.stderr, flush=True)
        t0 = time.perf_counter()
        step = StepResult(text, DONE, 0.0)
        try:
            step.summary = run_step(argv, _StatusWriter(folder, text))
        except McfxError as err:
            step.status, step.reason, step.exit_code = REFUSED, err.one_line().removeprefix("error: "), err.exit_code
        except OSError as err:
            user = from_os_error(err)
            if user is None:
                traceback.print_exc(file=sys.stderr)
                step.status, step.reason, step.exit_code = FAILED, f"{type(err).__name__}: {err}", 1
            else:
                step.status, step.reason, step.exit_code = REFUSED, user.one_line().removeprefix("error: "), 2
        except Exception as err:  # a bug or an environment problem: the traceback goes to the log
            traceback.print_exc(file=sys.stderr)
            first = str(err).strip().splitlines()[0] if str(err).strip() else ""
            step.status, step.reason, step.exit_code = FAILED, f"{type(err).__name__}: {first}".rstrip(": "), 1
        step.seconds = round(time.perf_counter() - t0, 2)
        print(f"{text}: {step.status}" + (f" ({step.reason})" if step.reason else "") + f" in {step.seconds} s",
              file=sys.stderr, flush=True)
        result.steps.append(step)
        if step.status != DONE:
            result.status, result.reason, result.exit_code = step.status, f"{text}: {step.reason}", step.exit_code
        result.frames = _frames_of(job)
        result.seconds = round(time.perf_counter() - start, 2)
        atomic_write_json(result_path(folder), result.as_dict())
        if step.status != DONE:
            break
    result.frames = _frames_of(job)
    result.seconds = round(time.perf_counter() - start, 2)
    result.peak_rss_mb = _peak_rss_mb()
    result.finished = True
    atomic_write_json(result_path(folder), result.as_dict())
    return result


@contextlib.contextmanager
def output_to_log(path: str | os.PathLike):
    """Send this process's stdout and stderr (file descriptors 1 and 2, so native libraries' output too)
    to the log file `path` for the duration (a Ray task: its clip's log, not the Ray worker's)."""
    sys.stdout.flush()
    sys.stderr.flush()
    saved = os.dup(1), os.dup(2)
    with open(path, "ab", buffering=0) as log:
        os.dup2(log.fileno(), 1)
        os.dup2(log.fileno(), 2)
        old = sys.stdout, sys.stderr
        sys.stdout = io.TextIOWrapper(os.fdopen(os.dup(1), "wb"), line_buffering=True)
        sys.stderr = io.TextIOWrapper(os.fdopen(os.dup(2), "wb"), line_buffering=True)
        try:
            yield
        finally:
            for stream in (sys.stdout, sys.stderr):
                stream.flush()
                stream.close()
            sys.stdout, sys.stderr = old
            os.dup2(saved[0], 1)
            os.dup2(saved[1], 2)
            os.close(saved[0])
            os.close(saved[1])


def _die_with_parent(parent: int) -> None:
    """Linux: this worker gets SIGKILL when the batch process that started it dies (e.g. is SIGKILLed), so
    no orphan keeps a workspace locked; the resumed batch redoes only what was unfinished."""
    import ctypes
    import signal

    try:
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):  # pragma: no cover - not Linux
        return
    if os.getppid() != parent:  # the batch died before prctl took effect
        os._exit(137)


def main(argv: list[str] | None = None) -> int:
    """`python -m mcfx.batch JOB.json [--parent PID]`: run one clip; exit 0 done, else the
    refusing command's exit code (2, 3, ...) or 1 for a failure. The result is in result.json either way."""
    import signal

    from mcfx.parallel import limit_threads

    args = list(sys.argv[1:] if argv is None else argv)
    if "--parent" in args:
        i = args.index("--parent")
        _die_with_parent(int(args[i + 1]))
        del args[i:i + 2]
    job = ClipJob.load(args[0])
    limit_threads(job.threads)

    def terminated(signum, frame):
        raise KeyboardInterrupt

    signal.signal(signal.SIGTERM, terminated)
    try:
        result = run_clip(job)
    except KeyboardInterrupt:
        print("interrupted: finished stages are kept", file=sys.stderr, flush=True)
        return 130
    return 0 if result.status == DONE else (result.exit_code or 1)
