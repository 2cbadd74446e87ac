"""`mcfx insert CLIP --mesh object.glb -o out.mp4`: a 3-D object placed in the scene, occluded by what is in front."""

from __future__ import annotations

import click
import numpy as np

from mcfx.cli.common import check_output_video, emit, fps_option, make_progress, parse_at
from mcfx.cli.remove_people import open_effect_workspace, workspace_sequences
from mcfx.errors import McfxError


def parse_rotation(text: str) -> tuple[float, float, float]:
    parts = [p for p in text.split(",") if p.strip()]
    try:
        vals = [float(p) for p in parts]
    except ValueError:
        vals = []
    if not 1 <= len(vals) <= 3:
        raise McfxError(f"--rotate {text!r} is not YAW[,PITCH[,ROLL]] in degrees", "e.g. --rotate 30 or --rotate 30,0,10")
    return tuple(vals + [0.0] * (3 - len(vals)))


MIN_GROUND_SUPPORT = 0.2  # synthetic rooms: ~0.46 of the lower-frame points lie on the floor


def sparse_points(ws) -> np.ndarray:
    """The camera solve's sparse 3-D points (M, 3) from sparse.npz, or none."""
    path = ws.path / "sparse.npz"
    if not path.exists():
        return np.zeros((0, 3))
    try:
        with np.load(path, allow_pickle=False) as z:
            pts = np.asarray(z["points3d"], dtype=np.float64).reshape(-1, 3)
    except (OSError, KeyError, ValueError):
        return np.zeros((0, 3))
    return pts[np.isfinite(pts).all(1)]


@click.command("insert")
@click.argument("clip", type=click.Path(path_type=str))
@click.option("--mesh", "mesh_path", required=True, type=click.Path(path_type=str),
              help="Object to insert: .glb, .gltf, .obj, .ply (examples/meshes/ has a few).")
@click.option("-o", "--output", required=True, type=click.Path(path_type=str), help="Output video (.mp4).")
@click.option("--workspace", default=None, type=click.Path(path_type=str),
              help="Workspace folder (default: <clip stem>.mcfx/ beside the clip).")
@fps_option
@click.option("--at", "at", default=None,
              help="Anchor pixel FRAME:X,Y (source resolution). Default: frame 0, centre, 80% down, on the ground.")
@click.option("--anchor", type=click.Choice(["depth", "ground"]), default=None,
              help="Anchor at the pixel's depth, or where its ray meets the ground plane (fitted to the depth maps "
                   "and the solve's sparse points) "
                   "(default: depth with --at, ground without).")
@click.option("--scale", type=float, default=0.15, show_default=True, help="Object size (its longest side).")
@click.option("--scale-mode", type=click.Choice(["depth", "scene"]), default="depth", show_default=True,
              help="depth: --scale times the anchor's distance from the camera; scene: in scene units.")
@click.option("--rotate", default="0", show_default=True, help="YAW[,PITCH[,ROLL]] in degrees (yaw about up).")
@click.option("--mesh-up", type=click.Choice(["y", "z"]), default="y", show_default=True,
              help="The mesh file's up axis (glTF: y).")
@click.option("--no-shadow", is_flag=True, help="No contact shadow.")
@click.option("--overwrite", is_flag=True, help="Replace an existing output.")
@click.option("-q", "--quiet", is_flag=True, help="No progress on stderr.")
@click.option("--json", "as_json", is_flag=True, help="Print a machine-readable summary on stdout.")
def insert_command(clip, mesh_path, output, workspace, fps, at, anchor, scale, scale_mode, rotate, mesh_up, no_shadow,
                   overwrite, quiet, as_json):
    """Insert a mesh into CLIP; people and objects in front of it occlude it."""
    from mcfx.effects.insert import (
        InsertParams, anchor_from_depth, anchor_on_plane, camera_up, fit_ground_plane, ground_points_from_depth,
        insert_object, load_mesh, place_object,
    )
    from mcfx.export import upsample_depth
    from mcfx.render import Renderer, create_context
    from mcfx.video import VideoWriter

    progress = make_progress(quiet, as_json)
    out = check_output_video(output, overwrite)
    if not scale > 0:
        raise McfxError(f"--scale must be positive, got {scale}", "e.g. --scale 0.15")
    mesh = load_mesh(mesh_path, up=mesh_up)  # fail on a bad mesh before any depth work
    rotation = parse_rotation(rotate)
    anchor_at = parse_at(at)
    ws = open_effect_workspace(clip, workspace, fps, progress)
    cams, depths, masks = workspace_sequences(ws)
    W, H = ws.source_size
    w, h = ws.working_size
    frame_i, x, y = anchor_at if anchor_at else (0, 0.5 * (W - 1), 0.8 * (H - 1))
    mode = anchor or ("depth" if anchor_at else "ground")
    if not 0 <= frame_i < ws.n_frames:
        raise McfxError(f"--at frame {frame_i} is outside the clip (0..{ws.n_frames - 1})", "pass a valid frame index")
    if not (0 <= x <= W - 1 and 0 <= y <= H - 1):
        raise McfxError(f"--at pixel ({x:g}, {y:g}) is outside the {W}x{H} frame", "pass X < width and Y < height")
    # source pixel -> working-resolution pixel (pixel centres at integer coordinates)
    xw, yw = (x + 0.5) * w / W - 0.5, (y + 0.5) * h / H - 0.5
    xw, yw = float(np.clip(xw, 0, w - 1)), float(np.clip(yw, 0, h - 1))
    cam = cams[frame_i]
    up_hint = np.mean([camera_up(c) for c in cams], axis=0)
    ground = fit_ground_plane(np.concatenate([ground_points_from_depth(depths, cams, masks), sparse_points(ws)]),
                              up_hint)
    if ground is not None and ground.support < MIN_GROUND_SUPPORT:
        progress.message(f"insert: no reliable ground plane (the best plane explains {ground.support:.0%} of the "
                         f"depth and sparse points); no ground anchoring, the camera's up is used")
        ground_fit, ground = ground, None
    else:
        ground_fit = ground
    if mode == "ground" and ground is None and anchor is None:
        mode = "depth"  # the default placement falls back to the pixel's depth
    if mode == "ground":
        if ground is None:
            found = "" if ground_fit is None else f" (the best plane explains only {ground_fit.support:.0%} of the points)"
            raise McfxError(f"no reliable ground plane in the depth maps{found}",
                            "anchor on a pixel's depth with --at F:X,Y --anchor depth")
        point = anchor_on_plane(cam, xw, yw, ground)
    else:
        point = anchor_from_depth(depths[frame_i], cam, xw, yw)
    up = ground.normal if ground is not None else camera_up(cam)
    distance = float(np.linalg.norm(point - cam.center))
    size = scale * distance if scale_mode == "depth" else scale
    placement = place_object(mesh, point, up, cam.center - point, size, *rotation)
    # the shadow goes on the ground plane, or on a plane through the anchor when there is no ground
    from mcfx.effects.insert import Plane

    shadow_plane = None if no_shadow else (ground if ground is not None and mode == "ground"
                                           else Plane(up, float(up @ point)))
    renderer = Renderer(create_context())
    try:
        with VideoWriter(out, ws.fps, ws.source_size, audio_from=ws.source_path) as writer:
            for image in insert_object(renderer, ws.source_frames(), depths, cams, mesh, placement, shadow_plane,
                                       InsertParams(), depth_upsample=upsample_depth, progress=progress):
                writer.write(image)
    finally:
        renderer.release()
    summary = {"output": str(out), "frames": ws.n_frames, "anchor_world": point.tolist(), "size": size,
               "anchor": mode, "ground_plane": None if ground is None else
               {"normal": ground.normal.tolist(), "offset": ground.offset, "support": ground.support}}
    emit(summary, as_json, [f"insert: {ws.n_frames} frames -> {out}",
                            f"object of size {size:.3g} (scene units) at {np.round(point, 3).tolist()} ({mode})"])
