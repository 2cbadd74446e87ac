"""The `mcfx` command. Thin: each command lives in its own module and calls the library.

Commands are imported only when run, so `mcfx --version` and `mcfx --help` answer instantly.
To add a command, add one line to COMMANDS: name -> "module:function".
"""

from __future__ import annotations

import importlib
import signal
import sys
import threading

import click

from mcfx import __version__

COMMANDS: dict[str, tuple[str, str]] = {
    # name: (module:function, one-line help shown by `mcfx --help`)
    "depth": ("mcfx.cli.depth:depth_command", "Dense depth for every frame (camera solve, parallax, people, engine)."),
    "cameras": ("mcfx.cli.cameras:cameras_command", "Camera solve (SfM) and keyframe pairs; refuses clips without parallax."),
    "defocus": ("mcfx.cli.defocus:defocus_command", "Synthetic depth of field: thin-lens bokeh, rack focus on a person or point."),
    "remove-people": ("mcfx.cli.remove_people:remove_people_command", "Remove people; fill with what other frames saw behind them."),
    "insert": ("mcfx.cli.insert:insert_command", "Insert a 3-D mesh into the scene, occluded by people in front."),
    "stereo": ("mcfx.cli.stereo:stereo_command", "Mono-to-stereo (SBS, top-bottom, anaglyph) from depth and cameras."),
    "people": ("mcfx.cli.people:people_command", "Person masks and keypoints per frame (learned, mattes, motion)."),
    "parallax": ("mcfx.cli.parallax:parallax_command", "Depth from motion parallax (D_pp) and confidence per frame."),
    "export": ("mcfx.cli.handoff:export_command", "Hand the camera solve to USD, glTF, Nuke .chan, COLMAP, nerfstudio."),
    "report": ("mcfx.cli.report:report_command", "One self-contained HTML page to check a run at a glance."),
    "dataset": ("mcfx.cli.dataset:dataset_command", "Write a training/evaluation clip: workspace inputs + cleaned target depth."),
    "train": ("mcfx.cli.train:train_command", "Train or fine-tune the paper's network (losses, augmentation, resumable)."),
    "eval": ("mcfx.cli.eval:eval_command", "The paper's metrics (si-full ... Rel) over a dataset or TUM hdf5 files."),
    "weights": ("mcfx.cli.weights:weights_command", "Install / list checkpoints of the paper's network (verified, user cache)."),
    "batch": ("mcfx.cli.batch:batch_command", "Run a chain of commands over many clips (folders, globs, lists); resumable."),
}


class LazyGroup(click.Group):
    def list_commands(self, ctx):
        return sorted(COMMANDS)

    def get_command(self, ctx, name):
        if name not in COMMANDS:
            return None
        module_name, func_name = COMMANDS[name][0].split(":")
        return getattr(importlib.import_module(module_name), func_name)

    def format_commands(self, ctx, formatter):
        rows = [(name, COMMANDS[name][1]) for name in self.list_commands(ctx)]
        if rows:
            with formatter.section("Commands"):
                formatter.write_dl(rows)

    def invoke(self, ctx):
        from mcfx.errors import McfxError, from_os_error

        previous = _terminate_as_interrupt()
        try:
            return super().invoke(ctx)
        except McfxError as err:
            click.echo(err.one_line(), err=True)
            ctx.exit(err.exit_code)
        except OSError as err:  # a full disk, a read-only folder: say so in one line
            user = from_os_error(err)
            if user is None:
                raise
            click.echo(user.one_line(), err=True)
            ctx.exit(user.exit_code)
        except KeyboardInterrupt as err:
            click.echo("interrupted: finished stages are kept; run the same command again to resume", err=True)
            ctx.exit(143 if isinstance(err, Terminated) else 130)
        finally:
            if previous is not None:
                signal.signal(signal.SIGTERM, previous)


class Terminated(KeyboardInterrupt):
    """SIGTERM (a scheduler or `kill` stopping the command): handled like Ctrl-C, exit 143."""


def _terminate_as_interrupt():
    """SIGTERM raises Terminated in the main thread, so a stopped command ends as cleanly as on Ctrl-C
    (every write is atomic either way); returns the previous handler (None off the main thread)."""
    if threading.current_thread() is not threading.main_thread():
        return None

    def handler(signum, frame):
        raise Terminated()

    return signal.signal(signal.SIGTERM, handler)


@click.group(cls=LazyGroup, context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(__version__, prog_name="mcfx")
def main():
    """Depth for hand-held video with moving people, and effects built on it."""


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
