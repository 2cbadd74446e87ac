"""`mcfx weights install PATH|URL` and `mcfx weights list`: the paper's checkpoints in the user cache."""

from __future__ import annotations

import click

from mcfx.cli.common import emit, make_progress


def _dir_option(func):
    return click.option(
        "--dir", "weights_dir", type=click.Path(path_type=str), default=None,
        help="Weights folder (default: $MCFX_HOME/weights or ~/.cache/mcfx/weights).",
    )(func)


@click.group("weights")
def weights_command():
    """Install and list checkpoints of the paper's network (no weights ship with mcfx)."""


@weights_command.command("install")
@click.argument("source")
@_dir_option
@click.option("--force", is_flag=True, help="Replace a different installed file of the same name.")
@click.option("--json", "as_json", is_flag=True, help="Print the installed entry as JSON.")
@click.option("-q", "--quiet", is_flag=True, help="No progress on stderr.")
def install_command(source: str, weights_dir: str | None, force: bool, as_json: bool, quiet: bool):
    """Verify a checkpoint (file path or http(s) URL) and store it under its official name."""
    from dataclasses import asdict

    from mcfx.engines.checkpoints import install

    progress = make_progress(quiet or as_json, as_json)
    item = install(source, weights_dir, force=force, progress=progress)
    emit(asdict(item), as_json, [f"{item.name}: {item.num_input} input channels, sha256 {item.sha256}", item.path])


@weights_command.command("list")
@_dir_option
@click.option("--json", "as_json", is_flag=True, help="Print the installed checkpoints as JSON.")
def list_command(weights_dir: str | None, as_json: bool):
    """Show installed checkpoints."""
    from mcfx.engines.checkpoints import installed_as_dicts, list_installed, load_manifest, resolve_weights_dir

    items = list_installed(weights_dir)
    where = str(resolve_weights_dir(weights_dir))
    lines = [f"{i.name}  inc_{i.num_input}  {i.size_bytes / 2**20:.1f} MiB  sha256 {i.sha256[:16]}  from {i.source}"
             for i in items]
    if not items:
        lines = [f"no checkpoints installed in {where}; install one with `mcfx weights install PATH|URL`"]
        try:  # the public sources named by the official fetch script (not re-checked by mcfx)
            lines += ["official sources:"] + [f"  {e['url']}" for e in load_manifest()["checkpoints"]]
        except (OSError, ValueError, KeyError):
            pass
    emit({"weights_dir": where, "installed": installed_as_dicts(items)}, as_json, lines)
