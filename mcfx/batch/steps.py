"""The `--do` steps of a batch: each one a single-clip command and its options, parsed by that command.

A step is the text after `mcfx` minus the clip and the output paths, e.g. "defocus --focus-person
--f-stop 2". It is split like a shell line and parsed by the command's own click definition
(`Command.make_context`), so a batch accepts exactly the options the single-clip command accepts and
says the same thing about a wrong one. The batch supplies, per clip, what the step must not choose:
the clip, its workspace, an effect's output file, --json and --quiet.
"""

from __future__ import annotations

import shlex
from dataclasses import dataclass
from pathlib import Path

import click

from mcfx.errors import McfxError

# commands that work on one clip; `weights` and `batch` itself are not steps
NOT_STEPS = ("weights", "batch")
RESERVED = ("clip", "workspace", "out", "output", "as_json", "quiet")


@dataclass(frozen=True)
class Step:
    """One parsed `--do` step. kind: "workspace" (depth, cameras, people, parallax: -o is the workspace) or
    "effect" (defocus, stereo, remove-people, insert: -o is a video, --workspace the workspace)."""

    text: str
    command: str
    args: tuple[str, ...]
    kind: str
    output_name: str | None = None  # an effect's output file in the clip's folder, e.g. "defocus.mp4"

    def argv(self, clip: str, workspace: str, out_dir: str, overwrite: bool = False) -> list[str]:
        """The full command line (after `mcfx`) for one clip."""
        if self.kind == "workspace":
            paths = ["-o", workspace]
        else:
            paths = ["--workspace", workspace, "-o", str(Path(out_dir) / self.output_name)]
            if overwrite and "--overwrite" not in self.args:
                paths.append("--overwrite")
        return [self.command, clip, *paths, *self.args, "--json", "--quiet"]


def get_command(name: str) -> click.Command:
    """The click command `mcfx NAME` (the same object the CLI runs)."""
    from mcfx.cli import COMMANDS, main

    if name not in COMMANDS or name in NOT_STEPS:
        choices = ", ".join(sorted(n for n in COMMANDS if n not in NOT_STEPS))
        raise McfxError(f"--do {name!r} is not a per-clip command", f"choose one of {choices}")
    return main.get_command(None, name)


def parse_steps(texts: list[str] | tuple[str, ...]) -> list[Step]:
    """Parse every `--do` text with its command's own options; a wrong option fails here, before any clip runs."""
    if not texts:
        raise McfxError("no steps given", 'pass one or more --do, e.g. --do depth --do "stereo --layout hsbs"')
    steps: list[Step] = []
    used: dict[str, int] = {}
    for text in texts:
        try:
            words = shlex.split(text)
        except ValueError as err:
            raise McfxError(f"--do {text!r}: {err}", "quote the step like a shell command line") from None
        if not words:
            raise McfxError("an empty --do step", "pass a command, e.g. --do depth")
        name, args = words[0], tuple(words[1:])
        command = get_command(name)
        params = {p.name: p for p in command.params}
        ws_param = params.get("workspace")
        kind = "workspace" if ws_param is not None and "-o" in ws_param.opts else "effect"
        if kind == "effect" and (ws_param is None or not any("-o" in p.opts for p in command.params)):
            raise McfxError(f"--do {text!r}: `mcfx {name}` does not take a workspace and an output",
                            "use a per-clip command")
        ctx = parse_args(command, name, ["clip.mp4", *args], text)
        given = [p for p in RESERVED if p != "clip" and ctx.params.get(p) not in (None, False)]
        if given:
            opts = params[given[0]].opts
            raise McfxError(f"--do {text!r} sets {'/'.join(opts)}",
                            "leave it out: the batch chooses each clip's workspace, outputs and output format")
        output_name = None
        if kind == "effect":
            used[name] = used.get(name, 0) + 1
            output_name = f"{name}.mp4" if used[name] == 1 else f"{name}-{used[name]}.mp4"
        steps.append(Step(text, name, args, kind, output_name))
    return steps


def parse_args(command: click.Command, name: str, argv: list[str], text: str | None = None) -> click.Context:
    """`command`'s click context for `argv`; click's usage errors become one-line McfxErrors."""
    try:
        return command.make_context(name, list(argv))
    except click.exceptions.Exit as err:  # --help inside a step
        raise McfxError(f"--do {text or name!r}: asks for help", f"see `mcfx {name} --help`") from err
    except click.ClickException as err:
        raise McfxError(f"--do {text or name!r}: {err.format_message()}", f"see `mcfx {name} --help`") from None
