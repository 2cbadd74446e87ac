"""COLMAP hand-off, written by pycolmap's own writer: ``sparse/0/{cameras,images,points3D,rigs,frames}.bin``
plus the working-resolution frames in ``images/`` (the names the model refers to).

COLMAP keeps OpenCV camera axes (x right, y down, z forward) and ``cam_from_world`` poses; its pixel
centres sit at +0.5, so the principal point is mcfx's plus 0.5 px. One shared PINHOLE camera; registered
frames only (mcfx interpolates the poses of unregistered ones, COLMAP would take them as measured); every
sparse point with its track (the observations of sparse.npz).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from mcfx.handoff.scene import HandoffScene
from mcfx.workspace import atomic_write_image


def image_name(i: int) -> str:
    return f"{i:05d}.jpg"


def build_reconstruction(scene: HandoffScene):
    """A pycolmap.Reconstruction of the scene (image_id = frame index + 1, camera_id = 1)."""
    import pycolmap

    rec = pycolmap.Reconstruction()
    K = scene.K[0]
    camera = pycolmap.Camera(model="PINHOLE", width=scene.width, height=scene.height,
                             params=[K[0, 0], K[1, 1], K[0, 2] + 0.5, K[1, 2] + 0.5], camera_id=1)
    rec.add_camera_with_trivial_rig(camera)
    frames = [i for i in range(scene.n_frames) if scene.registered[i]]
    point_of = {}  # point index -> list of (image_id, point2D index)
    for i in frames:
        a, b = scene.obs_offsets[i], scene.obs_offsets[i + 1]
        xy = scene.obs_xy[a:b].astype(np.float64) + 0.5
        image = pycolmap.Image(name=image_name(i), keypoints=xy.reshape(-1, 2), camera_id=1, image_id=i + 1)
        rec.add_image_with_trivial_frame(image, pycolmap.Rigid3d(scene.world_to_cam[i, :3, :4]))
        for j, pid in enumerate(scene.obs_point_ids[a:b]):
            point_of.setdefault(int(pid), []).append((i + 1, j))
    for pid in range(len(scene.points)):
        track = pycolmap.Track()
        for image_id, j in point_of.get(pid, []):
            track.add_element(image_id, j)
        rec.add_point3D(scene.points[pid].astype(np.float64), track, scene.colors[pid].astype(np.uint8))
    return rec


def write_colmap(scene: HandoffScene, folder: str | Path, frames: np.ndarray | None = None) -> dict:
    """Write the model to `folder`/sparse/0 and the frames (N, H, W, 3) RGB, if given, to `folder`/images."""
    folder = Path(folder)
    model = folder / "sparse" / "0"
    model.mkdir(parents=True, exist_ok=True)
    rec = build_reconstruction(scene)
    rec.update_point_3d_errors()
    rec.write(str(model))
    if frames is not None:
        for i in range(scene.n_frames):
            if scene.registered[i]:
                atomic_write_image(folder / "images" / image_name(i), np.asarray(frames[i]))
    return {"images": int(rec.num_reg_images()), "points": int(rec.num_points3D()),
            "mean_reprojection_error_px": float(rec.compute_mean_reprojection_error()) if rec.num_points3D() else None}
