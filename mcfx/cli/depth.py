"""`mcfx depth CLIP`: dense depth for every frame (the main job)."""

from __future__ import annotations

import click

from mcfx.cli.common import (clip_argument, emit, fps_option, lens_options, make_progress, output_options,
                              threads_option, workspace_option)


@click.command("depth")
@clip_argument
@workspace_option
@click.option("--engine", type=click.Choice(["auto", "geometric", "mannequin"]), default="auto", show_default=True,
              help="auto: the paper's network when a checkpoint is installed, else the weight-free geometric engine.")
@click.option("--weights", type=click.Path(exists=True, dir_okay=False), default=None,
              help="Checkpoint of the paper's network to use (default: the installed one).")
@click.option("--export", "exports", default="", metavar="KINDS",
              help="Comma-separated exports: png16 (16-bit inverse depth), exr (float depth), preview (depth.mp4), "
                   "fullres (EXR at the source resolution, edge-aware upsampled).")
@click.option("--mattes", type=click.Path(exists=True), default=None,
              help="Person mattes: a folder of mask images (one per frame) or a matte video.")
@click.option("--no-learned-people", is_flag=True, help="Do not run the learned person detector.")
@click.option("--sources", "n_sources", type=click.IntRange(1, 10), default=3, show_default=True,
              help="Source frames fused per frame for depth from parallax.")
@click.option("--temporal-window", type=click.IntRange(0, 64), default=16, show_default=True,
              help="Average the static scene's depth with frames 1, 2, 4, ..., N before and after, with the "
                   "camera poses, in two passes (0: off).")
@click.option("--long-side", type=click.IntRange(64, 4096), default=512, show_default=True,
              help="Working resolution (long side, rounded to multiples of 16).")
@click.option("--max-frames", type=click.IntRange(2), default=None, help="Only the first N frames.")
@fps_option
@lens_options
@threads_option
@output_options
def depth_command(clip, workspace, engine, weights, exports, mattes, no_learned_people, n_sources, temporal_window,
                  long_side, max_frames, fps, focal_px, fov_deg, threads, quiet, as_json, force):
    """Dense depth for every frame of CLIP (a video file or a folder of images), people included.

    Writes depth/%05d.npy (float32 z-depth in the camera solve's units) into the workspace and the
    requested exports. Finished stages are cached: a re-run resumes, a changed option recomputes only
    what depends on it.
    """
    from mcfx.pipeline import DepthOptions, run_depth

    options = DepthOptions(engine=engine, weights=weights, long_side=long_side, fps=fps, mattes=mattes,
                           learned_people=not no_learned_people, n_sources=n_sources,
                           temporal_window=temporal_window, exports=tuple(e.strip() for e in exports.split(",") if e.strip()),
                           max_frames=max_frames, force=force, focal_px=focal_px, fov_deg=fov_deg,
                           threads=threads)
    summary = run_depth(clip, workspace, options, make_progress(quiet, as_json))
    lines = [f"depth: {summary.frames} frames at {summary.working_size[0]}x{summary.working_size[1]} "
             f"({summary.engine}) -> {summary.workspace}/depth/",
             f"camera: {summary.verdict}; {summary.registered} frames registered; focal {summary.focal_px:.1f} px",
             *[f"camera warning: {w}" for w in summary.camera_warnings]]
    if summary.parallax_coverage is not None:
        lines.append(f"parallax coverage {summary.parallax_coverage:.1%} of static pixels")
    if summary.temporal_consistency is not None:
        lines.append(f"temporal consistency: static points agree within {summary.temporal_consistency:.2%} "
                     "(median, frame to frame)")
    lines += [f"{kind}: {path}" for kind, path in summary.exports.items()]
    lines.append(f"time: {summary.timings_s.get('total', 0):.1f} s")
    emit(summary.as_dict(), as_json, lines)
