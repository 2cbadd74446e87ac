"""`mcfx stereo CLIP -o out.mp4`: mono-to-stereo from depth and cameras, disocclusions filled over time."""

from __future__ import annotations

import click

from mcfx.cli.common import emit, fps_option, make_progress
from mcfx.cli.common import refuse_overwrite
from mcfx.cli.defocus import output_path
from mcfx.effects.stereo import LAYOUTS


def _layout_help() -> str:
    return "; ".join(f"{k}: {v[1]}" for k, v in LAYOUTS.items())


@click.command("stereo")
@click.argument("clip", type=click.Path(path_type=str))
@click.option("-o", "--output", "out", type=click.Path(path_type=str), default=None,
              help="Output video; the layout tag (e.g. _SBS) is added to its name. Default: beside the clip.")
@click.option("--workspace", type=click.Path(path_type=str), default=None,
              help="Workspace folder of the clip (default: <clip stem>.mcfx/).")
@fps_option
@click.option("--layout", type=click.Choice(list(LAYOUTS)), default="sbs", show_default=True, help=_layout_help())
@click.option("--baseline", type=float, default=None,
              help="Interaxial distance in scene units (default: the clip's median depth / 30).")
@click.option("--baseline-fraction", type=float, default=None,
              help="Interaxial distance as a fraction of the clip's median depth (instead of --baseline).")
@click.option("--divergence", type=float, default=None,
              help="Instead of --baseline: parallax of the far background in % of the width (iw3-style, e.g. 2).")
@click.option("--convergence", type=float, default=None,
              help="Depth of zero parallax (the screen plane) in scene units; default: the median depth; "
                   "'inf' for parallel cameras.")
@click.option("--eyes", type=click.Choice(["right", "both"]), default="right", show_default=True,
              help="right: the source is the left eye; both: render both eyes half a baseline either side.")
@click.option("--fill-frames", type=int, default=15, show_default=True,
              help="Fill disocclusions from frames up to this far away (0 = inpaint only).")
@click.option("--overwrite", is_flag=True, help="Replace an existing output file.")
@click.option("-q", "--quiet", is_flag=True, help="No progress on stderr.")
@click.option("--json", "as_json", is_flag=True, help="Print a machine-readable summary on stdout.")
def stereo_command(clip, out, workspace, fps, layout, baseline, baseline_fraction, divergence, convergence, eyes,
                   fill_frames, overwrite, quiet, as_json):
    """Render a stereo video (SBS, top-bottom or anaglyph) from the clip's depth and cameras."""
    import numpy as np

    from mcfx.effects.clip_view import open_workspace_clip
    from mcfx.effects.stereo import (
        StereoParams, baseline_for_divergence, clip_depth_stats, fill_offsets, layout_size, stereo_frames, tagged_path,
    )
    from mcfx.errors import McfxError
    from mcfx.video import VideoWriter

    if sum(x is not None for x in (baseline, baseline_fraction, divergence)) > 1:
        raise McfxError("more than one of --baseline, --baseline-fraction, --divergence given", "pass only one")
    if any(x is not None and x <= 0 for x in (baseline, baseline_fraction, divergence)):
        raise McfxError("the baseline must be positive", "pass --baseline / --baseline-fraction / --divergence > 0")
    if convergence is not None and not convergence > 0:
        raise McfxError(f"--convergence {convergence} must be a positive depth", "pass e.g. --convergence 3 or inf")
    if fill_frames < 0:
        raise McfxError("--fill-frames must be >= 0", "pass 0 to inpaint only")
    out_path = tagged_path(output_path(clip, out, "_stereo"), layout)
    refuse_overwrite([out_path], overwrite)

    progress = make_progress(quiet, as_json)
    view = open_workspace_clip(clip, workspace, fps, window=fill_frames + 1, progress=progress)
    ws = view.ws
    median = clip_depth_stats(view.depth(i) for i in range(0, ws.n_frames, max(1, ws.n_frames // 30)))
    if convergence is None:
        convergence = median
    if divergence is not None:
        if not np.isfinite(convergence):
            raise McfxError("--divergence needs a finite --convergence", "drop --convergence inf or pass --baseline")
        work_w = view.depth(0).shape[1]
        baseline = baseline_for_divergence(divergence, view.camera(0).K[0, 0], work_w, convergence)
    elif baseline is None:
        baseline = (baseline_fraction if baseline_fraction is not None else 1.0 / 30.0) * median
    params = StereoParams(baseline=baseline, convergence=convergence, eyes=eyes, fill_offsets=fill_offsets(fill_frames))
    size = ws.source_size
    audio = None if ws.manifest.get("source", {}).get("is_image_folder") else ws.source_path
    stats: list = []
    try:
        with VideoWriter(out_path, ws.fps, layout_size(size, layout), audio_from=audio) as writer:
            for frame in stereo_frames(view, size, params, layout, progress=progress, stats=stats):
                writer.write(frame)
    finally:
        view.close()
    summary = {
        "output": str(out_path), "layout": layout, "frames": ws.n_frames, "eye_size": list(size), "fps": ws.fps,
        "baseline": baseline, "convergence": convergence, "median_depth": median, "eyes": eyes,
        "own_fraction": float(np.mean([s.own for s in stats])),
        "filled_from_other_frames": float(np.mean([s.filled for s in stats])),
        "inpainted": float(np.mean([s.inpainted for s in stats])),
    }
    emit(summary, as_json, [
        f"stereo ({layout}): {ws.n_frames} frames, {size[0]}x{size[1]} per eye -> {out_path}",
        f"baseline {baseline:.3g}, convergence {convergence:.3g} (median depth {median:.3g}); eye pixels: "
        f"{summary['own_fraction']:.1%} seen by the frame, {summary['filled_from_other_frames']:.2%} from other "
        f"frames, {summary['inpainted']:.2%} inpainted",
    ])
