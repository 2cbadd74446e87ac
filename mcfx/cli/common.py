"""Options shared by the commands, declared once so every command spells them the same way."""

from __future__ import annotations

import json
import re
import sys
from pathlib import Path

import click

from mcfx.errors import McfxError
from mcfx.progress import Progress


def clip_argument(func):
    return click.argument("clip", type=click.Path(path_type=str))(func)


def workspace_option(func):
    return click.option("-o", "--out", "workspace", type=click.Path(path_type=str), default=None,
                        help="Workspace folder (default: <clip stem>.mcfx/ beside the clip).")(func)


def output_options(func):
    """--quiet / --json / --force."""
    func = click.option("--force", is_flag=True, help="Recompute cached stages.")(func)
    func = click.option("--json", "as_json", is_flag=True, help="Print a machine-readable summary on stdout.")(func)
    func = click.option("-q", "--quiet", is_flag=True, help="No progress on stderr.")(func)
    return func


def fps_option(func):
    return click.option("--fps", type=float, default=None,
                        help="Frame rate of an image-sequence folder (default 24).")(func)


def threads_option(func):
    return click.option("--threads", type=click.IntRange(1), default=None, metavar="N",
                        help="Cores to use (default: $MCFX_THREADS, else all); results do not depend on it.")(func)


def lens_options(func):
    """--focal / --fov: a known lens, so the camera solve holds the focal length instead of estimating it."""
    func = click.option("--fov", "fov_deg", type=float, default=None, metavar="DEG",
                        help="Known horizontal field of view of the lens (degrees); the solve keeps it fixed.")(func)
    func = click.option("--focal", "focal_px", type=float, default=None, metavar="PX",
                        help="Known focal length in pixels of the source video; the solve keeps it fixed.")(func)
    return func


PROGRESS_LISTENER = "mcfx.progress_listener"  # click Context.meta key: who else hears the progress (mcfx batch)


def make_progress(quiet: bool, as_json: bool) -> Progress:
    """Progress goes to stderr, so it never mixes with --json on stdout; --quiet silences it. A caller that
    runs the command (`mcfx batch`'s worker) may put a listener in the click context's meta."""
    if as_json:
        native_stdout_to_stderr()
    ctx = click.get_current_context(silent=True)
    listener = ctx.meta.get(PROGRESS_LISTENER) if ctx is not None else None
    return Progress(quiet=quiet, listener=listener)


def native_stdout_to_stderr() -> None:
    """Keep stdout for the JSON alone: what native libraries print on file descriptor 1 (OpenBLAS's
    "Bad memory unallocation!", ffmpeg, COLMAP) goes to stderr from now on, while Python's sys.stdout keeps
    writing to the real stdout. A no-op when stdout is not the process's descriptor 1 (tests, a batch worker
    that captures the JSON)."""
    import io
    import os

    try:
        if sys.stdout.fileno() != 1 or os.path.sameopenfile(1, 2):
            return
    except (AttributeError, ValueError, OSError, io.UnsupportedOperation):
        return
    sys.stdout.flush()
    real_stdout = os.dup(1)
    os.dup2(2, 1)
    sys.stdout = io.TextIOWrapper(os.fdopen(real_stdout, "wb"), encoding="utf-8", line_buffering=True)


def emit(summary: dict, as_json: bool, human_lines: list[str]) -> None:
    """The command's result: JSON on stdout for scripts, or short human-readable lines."""
    if as_json:
        json.dump(summary, sys.stdout, indent=1, default=str)
        sys.stdout.write("\n")
    else:
        for line in human_lines:
            click.echo(line)


VIDEO_SUFFIXES = (".mp4", ".mov", ".mkv")


def refuse_overwrite(paths: list[Path], overwrite: bool) -> None:
    """An existing output is never replaced silently."""
    from mcfx.errors import McfxError

    for p in paths:
        if Path(p).exists() and not overwrite:
            raise McfxError(f"{p} already exists", "pass --overwrite to replace it, or choose another -o")


def check_output_video(path: str, overwrite: bool) -> Path:
    """The -o path of an effect: a video file that does not exist yet (unless --overwrite)."""
    from mcfx.errors import McfxError

    out = Path(path)
    if out.suffix.lower() not in VIDEO_SUFFIXES:
        raise McfxError(f"output {out} must be a video file ({', '.join(VIDEO_SUFFIXES)})", "pass -o out.mp4")
    refuse_overwrite([out], overwrite)
    return out


def parse_at(text: str | None) -> tuple[int, float, float] | None:
    """'FRAME:X,Y' -> (frame, x, y) in source-resolution pixels."""
    if text is None:
        return None
    m = re.fullmatch(r"\s*(\d+)\s*:\s*(-?[\d.]+)\s*,\s*(-?[\d.]+)\s*", text)
    if m is None:
        raise McfxError(f"--at {text!r} is not FRAME:X,Y", "e.g. --at 0:420,380 (pixel of frame 0, source resolution)")
    return int(m.group(1)), float(m.group(2)), float(m.group(3))
