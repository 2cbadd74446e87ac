"""Options shared by the commands, declared once so every command spells them the same way."""

from __future__ import annotations

import json
import sys

import click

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


def make_progress(quiet: bool, as_json: bool) -> Progress:
    """Progress goes to stderr, so it never mixes with --json on stdout; --quiet silences it."""
    return Progress(quiet=quiet)


def emit(summary: dict, as_json: bool, human_lines: list[str]) -> None:
    """The command's result: JSON on stdout for scripts, or short human-readable lines."""
    if as_json:
        json.dump(summary, sys.stdout, indent=1, default=str)
        sys.stdout.write("\n")
    else:
        for line in human_lines:
            click.echo(line)
