"""nerfstudio hand-off: ``transforms.json`` + ``images/`` + ``masks/`` + ``sparse_pc.ply``.

nerfstudio's own data format: shared intrinsics (``fl_x, fl_y, cx, cy, w, h``; pixel centres at +0.5 as in
COLMAP), one ``transform_matrix`` per frame = camera-to-world with OpenGL camera axes (x right, y up,
looking down -z), registered frames only. ``mask_path`` marks the moving people (0 = ignore), so NeRF /
splatting training leaves them out; ``ply_file_path`` gives the sparse points (splatfacto starts from them).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from mcfx.handoff.scene import HandoffScene, gl_cam_to_world
from mcfx.workspace import atomic_write_bytes, atomic_write_image, atomic_write_json


def transforms_document(scene: HandoffScene, with_masks: bool, with_points: bool) -> dict:
    K = scene.K[0]
    doc = {
        "camera_model": "OPENCV", "w": scene.width, "h": scene.height,
        "fl_x": float(K[0, 0]), "fl_y": float(K[1, 1]), "cx": float(K[0, 2] + 0.5), "cy": float(K[1, 2] + 0.5),
        "k1": 0.0, "k2": 0.0, "p1": 0.0, "p2": 0.0,
        "frames": [],
        "mcfx": {"units": "metres" if scene.scale.metres else "solve units", "scale_source": scene.scale.source,
                 "fps": scene.fps, "verdict": scene.verdict},
    }
    for i in range(scene.n_frames):
        if not scene.registered[i]:
            continue
        frame = {"file_path": f"images/{i:05d}.jpg", "transform_matrix": gl_cam_to_world(scene, i).tolist(),
                 "colmap_im_id": i + 1}
        if with_masks:
            frame["mask_path"] = f"masks/{i:05d}.png"
        doc["frames"].append(frame)
    if with_points:
        doc["ply_file_path"] = "sparse_pc.ply"
    return doc


def ply_bytes(points: np.ndarray, colors: np.ndarray) -> bytes:
    """Binary little-endian PLY of coloured points (x, y, z float32; red, green, blue uint8)."""
    header = ("ply\nformat binary_little_endian 1.0\n"
              f"element vertex {len(points)}\n"
              "property float x\nproperty float y\nproperty float z\n"
              "property uchar red\nproperty uchar green\nproperty uchar blue\nend_header\n")
    rows = np.zeros(len(points), dtype=[("x", "<f4"), ("y", "<f4"), ("z", "<f4"),
                                        ("red", "u1"), ("green", "u1"), ("blue", "u1")])
    for k, name in enumerate("xyz"):
        rows[name] = points[:, k]
    for k, name in enumerate(("red", "green", "blue")):
        rows[name] = colors[:, k]
    return header.encode() + rows.tobytes()


def write_nerfstudio(scene: HandoffScene, folder: str | Path, frames: np.ndarray | None,
                     people_masks=None) -> dict:
    """Write the dataset to `folder`. frames: (N, H, W, 3) RGB at working resolution (needed by nerfstudio);
    people_masks: callable i -> (H, W) bool person mask, or None for no masks."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    kept = [i for i in range(scene.n_frames) if scene.registered[i]]
    if frames is not None:
        for i in kept:
            atomic_write_image(folder / "images" / f"{i:05d}.jpg", np.asarray(frames[i]))
    if people_masks is not None:
        for i in kept:
            atomic_write_image(folder / "masks" / f"{i:05d}.png", np.where(people_masks(i), 0, 255).astype(np.uint8))
    if len(scene.points):
        atomic_write_bytes(folder / "sparse_pc.ply", ply_bytes(scene.points, scene.colors))
    atomic_write_json(folder / "transforms.json",
                      transforms_document(scene, people_masks is not None, bool(len(scene.points))))
    return {"frames": len(kept), "points": int(len(scene.points)), "masks": people_masks is not None}
