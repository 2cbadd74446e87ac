"""`mcfx cameras CLIP`: decode, camera solve and keyframe pairs -> cameras.json, sparse.npz, pairs.json."""

from __future__ import annotations

import time

import click

from mcfx.cli.common import (clip_argument, emit, fps_option, lens_options, make_progress, output_options,
                              threads_option, workspace_option)


@click.command("cameras")
@clip_argument
@workspace_option
@fps_option
@lens_options
@threads_option
@click.option("--long-side", type=int, default=512, show_default=True, help="Working resolution (long side, px).")
@click.option("--max-frames", type=int, default=None, help="Only the first N frames.")
@click.option("--sources", "n_candidates", type=click.IntRange(1, 8), default=3, show_default=True,
              help="Source-frame candidates kept per reference frame in pairs.json.")
@output_options
def cameras_command(clip, workspace, fps, long_side, max_frames, n_candidates, focal_px, fov_deg, threads, quiet,
                    as_json, force):
    """Camera solve (pycolmap SfM) and keyframe pairs; says plainly when the camera does not move enough.

    The verdict is "trusted", "focal uncertain" (consistent poses, focal not pinned by the footage: pass
    --focal or --fov if you know the lens) or "low parallax" (little translation: noisier depth); a static
    or only rotating camera is refused (exit 3) with the measured numbers.
    """
    from mcfx import cameras, pairs
    from mcfx.pipeline import DepthOptions, run_cameras

    start = time.perf_counter()
    progress = make_progress(quiet, as_json)
    options = DepthOptions(fps=fps, long_side=long_side, max_frames=max_frames, n_sources=n_candidates,
                           force=force, focal_px=focal_px, fov_deg=fov_deg, threads=threads)
    ws, solve, chosen = run_cameras(clip, workspace, options, progress)
    unpaired = pairs.frames_without_pair(chosen, solve.n_frames)
    summary = {**solve.summary(), "workspace": str(ws.path), "pairs": len(chosen),
               "frames_without_pair": unpaired, "seconds_total": time.perf_counter() - start}
    d = solve.diagnostics
    lines = [
        f"cameras: {d.verdict if d else 'loaded'} solve, {summary['registered']}/{solve.n_frames} frames registered",
        f"focal length {summary['focal_px']:.1f} px at {solve.width}x{solve.height}"
        + (" (given)" if d is not None and d.focal_source == "given" else "")
        + (f", mean reprojection error {d.mean_reprojection_error_px:.2f} px, "
           f"median triangulation angle {d.median_tri_angle_deg:.1f} deg" if d else ""),
        *[f"warning: {w}" for w in (d.warnings if d is not None else ())],
        f"pairs: {len(chosen)} in {ws.path / 'pairs.json'}"
        + (f"; frames without a valid pair: {cameras.format_frame_ranges(unpaired)}" if unpaired else ""),
        f"time {summary['seconds_total']:.1f} s"
        + (f" (solve cached from an earlier run of {d.seconds:.0f} s)" if d and d.seconds > summary["seconds_total"] else ""),
    ]
    emit(summary, as_json, lines)
