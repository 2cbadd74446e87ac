"""`mcfx dataset WORKSPACE --target DIR -o CLIP_DIR`: one training/evaluation clip from a workspace and a depth."""

from __future__ import annotations

import click

from mcfx.cli.common import emit, make_progress


@click.command("dataset")
@click.argument("workspace", type=click.Path(exists=True, file_okay=False))
@click.option("--target", "target_dir", required=True, metavar="DIR|mvs[:N]",
              help="Target depth per frame: a folder of .npy maps (sensor, rendered, ...) or COLMAP dense .bin maps; "
                   "or mvs[:N] (no CUDA needed): mcfx's parallax fused over N source frames (default 8), for "
                   "frozen-people clips.")
@click.option("-o", "--out", required=True, type=click.Path(), help="The clip folder to write (inside a dataset folder).")
@click.option("--source", "target_source", default="colmap", show_default=True,
              help="What the target is (recorded in clip.json), e.g. colmap, sensor, rendered.")
@click.option("--align-scale", is_flag=True,
              help="Scale the target into the camera solve's units first (for depth not from the same solve).")
@click.option("--min-clip-frames", type=click.IntRange(1), default=30, show_default=True,
              help="Clips with fewer frames left after cleaning are not written (the paper: 30).")
@click.option("--overwrite", is_flag=True, help="Replace an existing clip folder.")
@click.option("--json", "as_json", is_flag=True, help="Print the report as JSON.")
@click.option("-q", "--quiet", is_flag=True, help="No progress on stderr.")
def dataset_command(workspace, target_dir, out, target_source, align_scale, min_clip_frames, overwrite, as_json, quiet):
    """Write a dataset clip: frames, cameras, D_pp + C, masks, keypoints and the cleaned target depth.

    WORKSPACE is an mcfx workspace after `mcfx depth`. The target is cleaned as the paper does (pixels that
    disagree with a reliable parallax depth by Delta > 0.2, frames under 20 % valid, |k1| > 0.1 or focal out
    of (0.6, 1.2) W, clips under 30 frames).
    """
    from dataclasses import asdict

    from mcfx.training.cleaning import CleaningRules
    from mcfx.errors import McfxError
    from mcfx.training.dataset import multiview_targets, read_depth_folder, write_clip
    from mcfx.workspace import Workspace

    ws = Workspace.existing(workspace)
    progress = make_progress(quiet, as_json)
    if target_dir == "mvs" or target_dir.startswith("mvs:"):
        count = target_dir.partition(":")[2] or "8"
        if not count.isdigit():
            raise McfxError(f"--target {target_dir}: the number of source frames must be a whole number",
                            "e.g. --target mvs:8")
        targets = multiview_targets(ws.path, n_sources=int(count), progress=progress)
        if target_source == "colmap":  # the default names COLMAP's maps; say what this target is
            target_source = f"mcfx-multiview-{count}"
    else:
        targets = read_depth_folder(target_dir, ws.n_frames)
    report = write_clip(ws.path, out, targets, target_source=target_source, align_scale=align_scale,
                        rules=CleaningRules(min_clip_frames=min_clip_frames), overwrite=overwrite,
                        progress=progress)
    lines = [f"{report.name}: {report.frames_kept} of {report.frames_in} frames kept, "
             f"{report.rejected_pixel_fraction:.1%} of target pixels removed by cleaning"]
    lines += [f"  frame {i} dropped: {why}" for i, why in report.dropped_frames.items()]
    lines.append(f"-> {report.path}" if report.kept else
                 f"clip not written: fewer than {min_clip_frames} frames left")
    emit(asdict(report), as_json, lines)
    if not report.kept:
        raise SystemExit(1)
