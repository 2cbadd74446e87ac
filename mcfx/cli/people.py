"""`mcfx people CLIP`: per-frame person masks and keypoints -> <workspace>/people/."""

from __future__ import annotations

import click

from mcfx.cli.common import clip_argument, emit, fps_option, make_progress, output_options, workspace_option
from mcfx.people.combine import CombineParams
from mcfx.people.learned import INSTALL_HINT, learned_available

_LEARNED_STATE = "installed" if learned_available() else f"NOT INSTALLED; install: {INSTALL_HINT}"


@click.command("people")
@clip_argument
@workspace_option
@fps_option
@click.option("--mattes", type=click.Path(path_type=str), default=None,
              help="Your own person mattes: a folder of mask images (one per frame, name order) or a matte video; "
                   "white = person. They replace the automatic masks.")
@click.option("--sources", default="learned,motion", show_default=True,
              help="Automatic sources, comma-separated: learned (mediapipe BlazePose, optional install), selfie "
                   "(mediapipe selfie matte), motion (epipolar violations: the parallax stage's C_ep when "
                   "`mcfx parallax` has run, else the flow's dominant motion). "
                   f"mediapipe: {_LEARNED_STATE}.")
@click.option("--dilate", "dilate_px", type=click.IntRange(0, 50), default=CombineParams().dilate_px, show_default=True,
              help="Grow the final masks by this many pixels (at working resolution).")
@click.option("--max-gap", type=click.IntRange(0, 100), default=5, show_default=True,
              help="Fill a person missing for up to this many frames by carrying the mask with optical flow.")
@click.option("--long-side", type=int, default=512, show_default=True, help="Working resolution (long side, px).")
@click.option("--max-frames", type=int, default=None, help="Only the first N frames.")
@click.option("--preview", is_flag=True, help="Also write people_preview.mp4: masks and skeletons overlaid.")
@output_options
def people_command(clip, workspace, fps, mattes, sources, dilate_px, max_gap, long_side, max_frames, preview, quiet,
                   as_json, force):
    """Person masks (people/%05d.png, 255 = person) and keypoints (people/keypoints.json)."""
    from dataclasses import replace

    from mcfx.people.stage import run_workspace_stage
    from mcfx.people.tracking import TrackingParams
    from mcfx.workspace import Workspace

    progress = make_progress(quiet, as_json)
    names = [s.strip() for s in sources.split(",") if s.strip()]
    params = replace(CombineParams(), dilate_px=dilate_px, tracking=replace(TrackingParams(), max_gap=max_gap))
    ws = Workspace.open(clip, workspace, fps=fps, long_side=long_side, max_frames=max_frames)
    with ws.lock():
        summary = run_workspace_stage(ws, mattes=mattes, sources=names, params=params, force=force,
                                      preview=preview, progress=progress)
    lines = [
        f"people: {summary['frames']} frames in {summary['people_dir']} (sources: {', '.join(summary['sources'])})",
        f"people found in {summary['frames_with_people']} frames, {summary['tracks']} tracks, "
        f"{summary['mean_mask_fraction']:.1%} of pixels",
    ]
    if summary.get("preview"):
        lines.append(f"preview: {summary['preview']}")
    emit(summary, as_json, lines)
