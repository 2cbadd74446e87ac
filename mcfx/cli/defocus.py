"""`mcfx defocus CLIP -o out.mp4`: synthetic depth of field (thin lens, layered bokeh) at the source resolution."""

from __future__ import annotations

from pathlib import Path

import click

from mcfx.cli.common import emit, fps_option, make_progress, refuse_overwrite


def parse_xy(value: str | None) -> tuple[float, float] | None:
    """'X,Y' -> (x, y)."""
    if value is None:
        return None
    try:
        x, y = (float(p) for p in value.split(","))
    except ValueError:
        raise click.BadParameter(f"expected X,Y in pixels, got {value!r}") from None
    return x, y


def output_path(clip: str, out: str | None, suffix: str) -> Path:
    """The output video: -o, or `<clip stem><suffix>.mp4` beside the clip (or the workspace's clip)."""
    if out:
        return Path(out)
    p = Path(clip)
    stem = p.name[: -len(".mcfx")] if p.name.endswith(".mcfx") else p.stem
    return p.parent / f"{stem}{suffix}.mp4"


@click.command("defocus")
@click.argument("clip", type=click.Path(path_type=str))
@click.option("-o", "--output", "out", type=click.Path(path_type=str), default=None,
              help="Output video (default: <clip>_defocus.mp4 beside the clip).")
@click.option("--workspace", type=click.Path(path_type=str), default=None,
              help="Workspace folder of the clip (default: <clip stem>.mcfx/).")
@fps_option
@click.option("--focus-depth", type=float, default=None, help="Focus distance in scene units (the depth maps' units).")
@click.option("--focus-point", default=None, metavar="X,Y",
              help="Focus on this source pixel at --focus-frame, followed through the clip in 3-D.")
@click.option("--focus-frame", type=int, default=0, show_default=True, help="Frame of --focus-point.")
@click.option("--focus-person", is_flag=True, help="Rack focus that follows a person. With no focus option: a person if the clip has one, else the centre.")
@click.option("--person", "pick", type=click.Choice(["largest", "nearest"]), default="largest", show_default=True,
              help="Which person --focus-person follows (chosen where people first appear, then tracked).")
@click.option("--focus-smooth", type=float, default=0.2, show_default=True,
              help="Temporal smoothing of the focus distance (seconds).")
@click.option("--f-stop", type=float, default=2.8, show_default=True,
              help="Aperture: f/2.8 blurs infinity to 1.2% of the width; f/5.6 to half that.")
@click.option("--max-blur", type=float, default=None,
              help="Instead of --f-stop: blur radius (px, source resolution) at infinity, and the cap for all radii.")
@click.option("--blades", type=int, default=0, show_default=True, help="Aperture blades (0 = round disk bokeh, >= 3 polygon).")
@click.option("--blade-rotation", type=float, default=0.0, show_default=True, help="Polygon rotation (degrees).")
@click.option("--highlight-boost", type=float, default=0.0, show_default=True,
              help="Extra gain for near-white out-of-focus highlights (bright bokeh), e.g. 2.")
@click.option("--highlight-threshold", type=float, default=0.85, show_default=True,
              help="sRGB luma where the highlight boost starts.")
@click.option("--preview-focus", is_flag=True, help="Also write <output>_focus.mp4: the focus (CoC) map.")
@click.option("--overwrite", is_flag=True, help="Replace existing output files.")
@click.option("-q", "--quiet", is_flag=True, help="No progress on stderr.")
@click.option("--json", "as_json", is_flag=True, help="Print a machine-readable summary on stdout.")
def defocus_command(clip, out, workspace, fps, focus_depth, focus_point, focus_frame, focus_person, pick, focus_smooth,
                    f_stop, max_blur, blades, blade_rotation, highlight_boost, highlight_threshold, preview_focus,
                    overwrite, quiet, as_json):
    """Synthetic depth of field from the clip's depth: thin-lens blur, occlusion-correct bokeh, rack focus."""
    import numpy as np

    from mcfx.effects.clip_view import open_workspace_clip
    from mcfx.effects.defocus import DefocusParams, FocusSpec, defocus_clip, focus_track
    from mcfx.errors import McfxError
    from mcfx.video import VideoWriter

    if sum(x is not None and x is not False for x in (focus_depth, focus_point, focus_person or None)) > 1:
        raise McfxError("more than one focus given", "use one of --focus-depth, --focus-point, --focus-person")
    if f_stop <= 0 or (max_blur is not None and max_blur <= 0):
        raise McfxError("aperture must be positive", "pass --f-stop > 0 or --max-blur > 0")
    if blades not in (0,) and blades < 3:
        raise McfxError(f"--blades {blades}: a polygon needs at least 3 blades", "pass 0 for a disk or 3..16")
    out_path = output_path(clip, out, "_defocus")
    focus_path = out_path.with_name(f"{out_path.stem}_focus{out_path.suffix}")
    refuse_overwrite([out_path] + ([focus_path] if preview_focus else []), overwrite)

    progress = make_progress(quiet, as_json)
    view = open_workspace_clip(clip, workspace, fps, window=2, progress=progress)
    ws = view.ws
    spec = FocusSpec(depth=focus_depth, point=parse_xy(focus_point), frame=focus_frame,
                     person=focus_person, pick=pick,
                     smooth_seconds=focus_smooth)
    track = focus_track(view, spec, ws.fps)
    params = DefocusParams(f_stop=f_stop, max_blur=max_blur, blades=blades, blade_rotation=blade_rotation,
                           highlight_boost=highlight_boost, highlight_threshold=highlight_threshold)
    size = ws.source_size
    audio = None if ws.manifest.get("source", {}).get("is_image_folder") else ws.source_path
    try:
        with VideoWriter(out_path, ws.fps, size, audio_from=audio) as writer:
            fwriter = VideoWriter(focus_path, ws.fps, size) if preview_focus else None
            try:
                for frame, fmap in defocus_clip(view, track, params, focus_map=preview_focus, progress=progress):
                    writer.write(frame)
                    if fwriter is not None:
                        fwriter.write(fmap)
            except BaseException:
                if fwriter is not None:
                    fwriter.close(keep=False)
                raise
            if fwriter is not None:
                fwriter.close()
    finally:
        view.close()
    summary = {
        "output": str(out_path), "focus_map": str(focus_path) if preview_focus else None, "frames": ws.n_frames,
        "size": list(size), "fps": ws.fps, "focus_depth": {"min": float(np.min(track)), "median": float(np.median(track)),
                                                          "max": float(np.max(track))},
        "radius_at_infinity_px": params.radius_at_infinity(size[0]),
    }
    lines = [f"defocus: {ws.n_frames} frames at {size[0]}x{size[1]} -> {out_path}",
             f"focus distance {summary['focus_depth']['min']:.3g}..{summary['focus_depth']['max']:.3g} "
             f"(median {summary['focus_depth']['median']:.3g}); blur radius at infinity "
             f"{summary['radius_at_infinity_px']:.1f} px"]
    if preview_focus:
        lines.append(f"focus map: {focus_path}")
    emit(summary, as_json, lines)
