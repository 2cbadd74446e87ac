"""`mcfx parallax CLIP`: depth from motion parallax (D_pp) and its confidence per frame, plus a preview."""

from __future__ import annotations

import click

from mcfx.cli.common import clip_argument, emit, fps_option, make_progress, output_options, workspace_option
from mcfx.flow import PRESETS


@click.command("parallax")
@clip_argument
@workspace_option
@fps_option
@click.option("--sources", "n_sources", type=click.IntRange(1, 8), default=3, show_default=True,
              help="Source frames fused per reference frame.")
@click.option("--flow", "flow_preset", type=click.Choice(PRESETS), default="medium", show_default=True,
              help="DIS optical-flow preset ('fine' is slower and sharper).")
@click.option("--long-side", type=int, default=512, show_default=True, help="Working resolution (long side, px).")
@click.option("--max-frames", type=int, default=None, help="Only the first N frames.")
@click.option("--preview", is_flag=True, help="Also write parallax_preview.mp4: frame | D_pp | C.")
@output_options
def parallax_command(clip, workspace, fps, n_sources, flow_preset, long_side, max_frames, preview, quiet, as_json,
                     force):
    """Depth from motion parallax and confidence -> <workspace>/parallax/%05d.npz."""
    from mcfx.parallax import ParallaxParams, run_workspace_stage
    from mcfx.workspace import Workspace

    progress = make_progress(quiet, as_json)
    ws = Workspace.open(clip, workspace, fps=fps, long_side=long_side, max_frames=max_frames)
    with ws.lock():
        summary = run_workspace_stage(ws, ParallaxParams(flow_preset=flow_preset), n_sources=n_sources,
                                      force=force, preview=preview, progress=progress)
    lines = [
        f"parallax: {summary['frames']} frames in {ws.path / 'parallax'}",
        f"coverage of non-person pixels: {summary['coverage']:.1%} fused "
        f"({summary['coverage_single']:.1%} with the best single source)",
    ]
    if summary.get("preview"):
        lines.append(f"preview: {summary['preview']}")
    emit(summary, as_json, lines)
