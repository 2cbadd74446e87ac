"""`mcfx batch` as a library call: plan the clips, run them (locally or on Ray), keep a resumable state.

Output folder layout (`out/`)::

    batch.json           the batch's state: its steps and every clip's status (rewritten atomically
                         after every change, so a killed batch resumes where it stopped)
    batch.csv            the summary table of the last run
    index.html           every clip's status, linking its `mcfx report` page (written with --reports)
    <name>/              one folder per clip: its workspace <name>.mcfx/, the effects' videos
                         (<step>.mp4), log.txt, result.json, status.json (see mcfx.batch.worker)

Statuses: `done` (every step finished in this run), `skipped` (finished in an earlier run: not run
again), `refused` (a step gave a one-line reason: a corrupt file, a clip the camera solve refuses, ...),
`failed` (a crash: the reason names the exception or the signal; the traceback is in the clip's log).
A refused or failed clip never stops the others, and runs again when the batch is re-run.
"""

from __future__ import annotations

import csv
import io
import json
import os
import time
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

from mcfx.batch.inputs import ClipInput, collect_clips
from mcfx.batch.steps import Step, parse_steps
from mcfx.batch.worker import DONE, FAILED, REFUSED, ClipJob, ClipResult, load_result
from mcfx.errors import McfxError
from mcfx.progress import Progress
from mcfx.workspace import atomic_write_bytes, atomic_write_json, folder_lock

STATE = "batch.json"
TABLE = "batch.csv"
INDEX = "index.html"
SKIPPED, PENDING, RUNNING = "skipped", "pending", "running"
# exit codes of `mcfx batch` (2: bad usage or input, 4: the output folder is in use, 130/143: interrupted)
EXIT_OK, EXIT_SOME_REFUSED, EXIT_SOME_FAILED = 0, 5, 6


@dataclass(frozen=True)
class BatchOptions:
    jobs: int = 1                 # clips run at the same time (local worker processes)
    threads: int | None = None    # threads per clip (default: cores // jobs locally, 2 per Ray task)
    retries: int = 1              # a worker that dies (killed, out of memory, node lost) is started again
    overwrite: bool = False       # the output folder holds a batch with other steps: redo it with these
    ray: str | None = None        # a Ray cluster's address, or "auto"; None: run on this machine
    reports: bool = False         # also write `mcfx report` of every finished clip (linked from index.html)

    def __post_init__(self) -> None:
        if self.jobs < 1:
            raise McfxError(f"--jobs {self.jobs}: at least one worker is needed", "pass --jobs 1 or more")
        if self.threads is not None and self.threads < 1:
            raise McfxError(f"--threads {self.threads}: at least one thread is needed", "pass --threads 1 or more")
        if self.retries < 0:
            raise McfxError(f"--retries {self.retries} is negative", "pass --retries 0 or more")


@dataclass
class ClipRow:
    """One clip's line in batch.json, batch.csv and the summary."""

    name: str
    source: str
    status: str = PENDING
    reason: str = ""
    seconds: float = 0.0
    frames: int | None = None
    attempts: int = 0
    exit_code: int = 0
    peak_rss_mb: float | None = None
    log: str = ""

    @classmethod
    def from_dict(cls, doc: dict) -> "ClipRow":
        known = {f for f in cls.__dataclass_fields__}
        return cls(**{k: v for k, v in doc.items() if k in known})

    def finish(self, result: ClipResult) -> None:
        self.status = result.status
        self.reason = result.reason
        self.seconds = result.seconds
        self.frames = result.frames if result.frames is not None else self.frames
        self.exit_code = result.exit_code
        self.peak_rss_mb = result.peak_rss_mb


@dataclass
class BatchReport:
    out: str
    steps: list[str]
    clips: list[ClipRow]
    jobs: int
    threads: int
    runner: str
    seconds: float = 0.0
    counts: dict[str, int] = field(default_factory=dict)

    @property
    def exit_code(self) -> int:
        statuses = {c.status for c in self.clips}
        if FAILED in statuses or PENDING in statuses or RUNNING in statuses:
            return EXIT_SOME_FAILED
        return EXIT_SOME_REFUSED if REFUSED in statuses else EXIT_OK

    def as_dict(self) -> dict:
        return {**asdict(self), "exit_code": self.exit_code}

    def table(self) -> str:
        """The summary as aligned text: clip, status, time, frames, reason."""
        rows = [("clip", "status", "time", "frames", "reason")]
        for c in self.clips:
            rows.append((c.name, c.status, f"{c.seconds:.1f} s", "" if c.frames is None else str(c.frames), c.reason))
        widths = [max(len(r[i]) for r in rows) for i in range(4)]
        lines = ["  ".join(r[i].ljust(widths[i]) for i in range(4)) + "  " + r[4] for r in rows]
        counts = ", ".join(f"{n} {s}" for s, n in self.counts.items() if n)
        lines.append(f"{len(self.clips)} clips: {counts}; {self.seconds:.1f} s with {self.jobs} x {self.threads} "
                     f"threads ({self.runner})")
        return "\n".join(line.rstrip() for line in lines)


def memory_estimate_bytes(n_frames: int, width: int, height: int) -> int:
    """Peak memory of one clip's `mcfx depth` at working size (W, H), for a Ray task's resource request:
    a fixed 650 MB (libraries, models, a few frames' maps in flight) plus 3 bytes per working pixel and frame
    (mostly COLMAP's working set, which grows with the keyframes). Measured at 512x288: 638 MB for 60
    frames, 837 MB for 600 (benchmarks/bench_scaling.py); 256x144, 24 frames: 642 MB."""
    return int(650e6 + 3 * n_frames * width * height)


class BatchState:
    """batch.json: the steps and a ClipRow per clip, saved atomically on every change."""

    def __init__(self, out: Path, steps: list[str]):
        self.path = out / STATE
        self.steps = steps
        self.rows: dict[str, ClipRow] = {}
        self.created = time.strftime("%Y-%m-%dT%H:%M:%S")

    @classmethod
    def load(cls, out: Path, steps: list[str], overwrite: bool) -> "BatchState":
        state = cls(out, steps)
        if not state.path.exists():
            return state
        try:
            doc = json.loads(state.path.read_text())
            rows = {name: ClipRow.from_dict(r) for name, r in doc["clips"].items()}
        except (OSError, ValueError, KeyError, TypeError) as err:
            raise McfxError(f"{state.path} is not a batch state file ({err})",
                            "choose another -o folder, or remove that file to start the batch afresh") from None
        state.created = doc.get("created", state.created)
        if doc.get("steps") != steps:
            if not overwrite:
                raise McfxError(f"{out} holds a batch with other steps ({'; '.join(doc.get('steps', []))})",
                                "pass --overwrite to redo its clips with these steps, or choose another -o")
            for row in rows.values():
                row.status, row.reason = PENDING, ""
        state.rows = rows
        return state

    def save(self) -> None:
        atomic_write_json(self.path, {"version": 1, "steps": self.steps, "created": self.created,
                                      "updated": time.strftime("%Y-%m-%dT%H:%M:%S"),
                                      "clips": {n: asdict(r) for n, r in self.rows.items()}})


def write_table(path: Path, rows: list[ClipRow]) -> None:
    buf = io.StringIO()
    writer = csv.writer(buf)
    names = list(ClipRow.__dataclass_fields__)
    writer.writerow(names)
    for row in rows:
        writer.writerow([getattr(row, n) if getattr(row, n) is not None else "" for n in names])
    atomic_write_bytes(path, buf.getvalue().encode())


def write_index(out: Path, rows: list[ClipRow], build_reports: bool, progress: Progress) -> Path:
    """out/index.html: every clip with its status and reason, linking its `mcfx report` page where there is
    one (<name>/<name>.mcfx/report.html). build_reports: write the missing pages of finished clips first."""
    from mcfx.report import BatchEntry, write_batch_index

    entries = []
    for row in rows:
        workspace = out / row.name / f"{row.name}.mcfx"
        page = workspace / "report.html"
        if build_reports and row.status in (DONE, SKIPPED) and workspace.is_dir() and not page.exists():
            try:
                from mcfx.report import build_report

                build_report(workspace)
            except McfxError as err:  # e.g. matplotlib missing: the index still lists the clip
                progress.message(f"batch: no report for {row.name}: {err.problem}")
        entries.append(BatchEntry(row.name, row.status, page if page.exists() else None, row.reason))
    return write_batch_index(entries, out / INDEX)


def _check_writable(out: Path) -> None:
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise McfxError(f"cannot create the output folder {out}: {err.strerror}", "choose another -o") from None
    if not out.is_dir():
        raise McfxError(f"{out} is not a folder", "choose another -o")
    if not os.access(out, os.W_OK | os.X_OK):
        raise McfxError(f"the output folder {out} is not writable", "choose another -o or fix its permissions")


def make_job(clip: ClipInput, steps: list[Step], out: Path, threads: int) -> ClipJob:
    folder = out / clip.name
    workspace = folder / f"{clip.name}.mcfx"
    return ClipJob(clip.name, str(clip.source), str(folder), str(workspace),
                   [s.argv(str(clip.source), str(workspace), str(folder), overwrite=True) for s in steps],
                   [s.text for s in steps], threads)


def _probe_frames(row: ClipRow, clip: ClipInput) -> tuple[int, int, int] | None:
    """(frames, working W, working H) of a clip, or None with the row refused (the reason the single-clip
    commands give for that file)."""
    from mcfx.video import probe, working_size

    try:
        info = probe(clip.source)
    except McfxError as err:
        row.status, row.reason, row.exit_code = REFUSED, err.one_line().removeprefix("error: "), err.exit_code
        return None
    row.frames = info.n_frames
    return (info.n_frames, *working_size(info.width, info.height))


def run_batch(inputs: list[str] | tuple[str, ...], out: str | os.PathLike, steps: list[str] | tuple[str, ...] = ("depth",),
              options: BatchOptions = BatchOptions(), progress: Progress | None = None) -> BatchReport:
    """Run the chain of `steps` (texts like "defocus --focus-person") over every clip `inputs` name.

    Clips finished by an earlier run into the same `out` are skipped; unfinished ones resume (each
    workspace caches its finished stages). Raises McfxError for a bad step, input or output folder;
    per-clip problems end up in the clips' rows instead. KeyboardInterrupt leaves a resumable state."""
    from mcfx.parallel import available_cores, threads_per_worker

    progress = progress or Progress(quiet=True)
    started = time.perf_counter()
    parsed = parse_steps(list(steps))
    texts = [s.text for s in parsed]
    out = Path(out).resolve()
    _check_writable(out)
    with folder_lock(out, "batch output folder"):
        state = BatchState.load(out, texts, options.overwrite)
        clips = collect_clips(inputs, out, known={r.source: n for n, r in state.rows.items()})
        if options.ray is not None:
            threads = options.threads or 2
        else:
            threads = options.threads or threads_per_worker(options.jobs)
            if options.jobs * threads > available_cores():
                progress.message(f"note: {options.jobs} workers x {threads} threads is more than the "
                                 f"{available_cores()} cores here")
        rows: list[ClipRow] = []
        skipped: set[str] = set()
        todo: list[tuple[ClipJob, ClipRow, int]] = []
        for clip in clips:
            row = state.rows.get(clip.name) or ClipRow(clip.name, str(clip.source))
            state.rows[clip.name] = row
            row.log = str(out / clip.name / "log.txt")
            rows.append(row)
            earlier = load_result(out / clip.name)
            if row.status != DONE and earlier is not None and earlier.finished and earlier.status == DONE \
                    and [s.text for s in earlier.steps] == texts:
                row.finish(earlier)  # its worker finished just before the batch itself was stopped
            if row.status == DONE:  # finished by an earlier run (batch.json keeps "done")
                skipped.add(clip.name)
                continue
            row.status, row.reason, row.attempts = PENDING, "", 0
            size = _probe_frames(row, clip)
            if size is None:
                (out / clip.name).mkdir(exist_ok=True)
                atomic_write_bytes(out / clip.name / "log.txt", f"refused before any step ran: {row.reason}\n".encode())
                continue
            todo.append((make_job(clip, parsed, out, threads), row, memory_estimate_bytes(*size)))
        state.save()
        try:
            if todo:
                if options.ray is not None:
                    from mcfx.batch.ray_runner import run_on_ray

                    run_on_ray(todo, options, state, progress)
                else:
                    from mcfx.batch.local import run_local

                    run_local(todo, options, state, progress)
        finally:
            for row in rows:  # a batch stopped half-way: the clips that were running are pending again
                if row.status == RUNNING:
                    row.status = PENDING
            state.save()
        shown = [replace(r, status=SKIPPED) if r.name in skipped else r for r in rows]
        counts = {s: sum(r.status == s for r in shown) for s in (DONE, SKIPPED, REFUSED, FAILED, PENDING)}
        write_table(out / TABLE, shown)
        write_index(out, shown, options.reports, progress)
        return BatchReport(str(out), texts, shown, options.jobs, threads,
                           "local" if options.ray is None else f"ray {options.ray}",
                           round(time.perf_counter() - started, 2), counts)
