"""Round trip of the hand-offs: read each exported file back with its own library and project.

For each format the camera and the points the file holds are read with that format's library (pxr Usd's
GfFrustum, pygltflib, pycolmap's Image.project_point, json + trimesh for nerfstudio, plain text for .chan,
which holds no points: the export world's points are used) and projected with that format's conventions
(camera axes, film back, pixel origin). `round_trip_errors` compares that with mcfx's own projection of
the solve's sparse points through cameras.json (`geometry.project`): a conversion error in axes, units,
film back, principal point, time codes or frame order shows up as pixels.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Sequence

import numpy as np

from mcfx.geometry import project, transform_points

Projection = tuple[np.ndarray, np.ndarray]  # pixels (M, 2) in mcfx's convention, in front of the camera (M,) bool


def solve_projection(workspace: str | Path, i: int) -> Projection:
    """mcfx's own projection of sparse.npz's points into frame i through cameras.json."""
    workspace = Path(workspace)
    frame = sorted(json.loads((workspace / "cameras.json").read_text())["frames"], key=lambda f: f["index"])[i]
    with np.load(workspace / "sparse.npz", allow_pickle=False) as z:
        points = z["points3d"]
    uv, depth = project(transform_points(np.asarray(frame["world_to_cam"]), points), np.asarray(frame["K"]))
    return uv, depth > 0


def usd_projection(path: str | Path, frames: Sequence[int], width: int, height: int, first_frame: int = 1,
                   points: np.ndarray | None = None) -> dict[int, Projection]:
    from pxr import Gf, Usd, UsdGeom

    stage = Usd.Stage.Open(str(path))
    camera = UsdGeom.Camera(stage.GetPrimAtPath("/mcfx/camera"))
    if points is None:
        points = np.array(UsdGeom.Points(stage.GetPrimAtPath("/mcfx/points")).GetPointsAttr().Get(), float)
    out = {}
    for i in frames:
        frustum = camera.GetCamera(Usd.TimeCode(first_frame + i)).frustum
        view, proj = frustum.ComputeViewMatrix(), frustum.ComputeProjectionMatrix()
        m = view * proj  # Gf: row vectors, so world -> view -> clip reads left to right
        ndc = np.array([m.Transform(Gf.Vec3d(*p)) for p in points]).reshape(-1, 3)
        z = np.array([view.Transform(Gf.Vec3d(*p))[2] for p in points])
        uv = np.stack([(ndc[:, 0] + 1) / 2 * width - 0.5, (1 - ndc[:, 1]) / 2 * height - 0.5], axis=1)
        out[i] = (uv, z < 0)  # USD cameras look down -z
    return out


def _accessor(gltf, blob: bytes, index: int) -> np.ndarray:
    acc = gltf.accessors[index]
    view = gltf.bufferViews[acc.bufferView]
    dtype = {5126: np.float32, 5121: np.uint8}[acc.componentType]
    width = {"SCALAR": 1, "VEC3": 3, "VEC4": 4}[acc.type]
    start = (view.byteOffset or 0) + (acc.byteOffset or 0)
    return np.frombuffer(blob, dtype, acc.count * width, start).reshape(acc.count, width)


def gltf_projection(path: str | Path, frames: Sequence[int], width: int, height: int, fps: float,
                    points: np.ndarray | None = None) -> dict[int, Projection]:
    import pygltflib
    from scipy.spatial.transform import Rotation

    gltf = pygltflib.GLTF2().load(str(path))
    blob = gltf.binary_blob()
    lens = gltf.cameras[0].perspective
    if points is None:
        points = _accessor(gltf, blob, gltf.meshes[0].primitives[0].attributes.POSITION).astype(float)
    channels = {c.target.path: gltf.animations[0].samplers[c.sampler] for c in gltf.animations[0].channels}
    times = _accessor(gltf, blob, channels["translation"].input)[:, 0]
    translation = _accessor(gltf, blob, channels["translation"].output).astype(float)
    rotation = _accessor(gltf, blob, channels["rotation"].output).astype(float)
    sy = 1 / math.tan(lens.yfov / 2)
    out = {}
    for i in frames:
        k = int(np.argmin(np.abs(times - i / fps)))
        if abs(times[k] - i / fps) > 1e-4:
            raise ValueError(f"{path}: no key at frame {i}")
        c2w = np.eye(4)
        c2w[:3, :3] = Rotation.from_quat(rotation[k]).as_matrix()  # glTF quaternions are x, y, z, w
        c2w[:3, 3] = translation[k]
        cam = transform_points(np.linalg.inv(c2w), points)
        ndc = np.stack([sy / lens.aspectRatio * cam[:, 0] / -cam[:, 2], sy * cam[:, 1] / -cam[:, 2]], axis=1)
        out[i] = (np.stack([(ndc[:, 0] + 1) / 2 * width - 0.5, (1 - ndc[:, 1]) / 2 * height - 0.5], axis=1),
                  cam[:, 2] < 0)
    return out


def chan_projection(path: str | Path, frames: Sequence[int], width: int, height: int, points: np.ndarray,
                    first_frame: int = 1) -> dict[int, Projection]:
    """.chan rows (frame tx ty tz rx ry rz vfov; Nuke's ZXY order), principal point at the image centre."""
    from scipy.spatial.transform import Rotation

    rows = {int(r[0]): r for r in np.atleast_2d(np.loadtxt(path))}
    out = {}
    for i in frames:
        _, tx, ty, tz, rx, ry, rz, vfov = rows[first_frame + i]
        c2w = np.eye(4)
        c2w[:3, :3] = Rotation.from_euler("zxy", [rz, rx, ry], degrees=True).as_matrix()  # R = Ry Rx Rz
        c2w[:3, 3] = tx, ty, tz
        cam = transform_points(np.linalg.inv(c2w), points)
        f = (height / 2) / math.tan(math.radians(vfov) / 2)
        out[i] = (np.stack([f * cam[:, 0] / -cam[:, 2] + (width - 1) / 2, -f * cam[:, 1] / -cam[:, 2] + (height - 1) / 2],
                           axis=1), cam[:, 2] < 0)
    return out


def colmap_projection(folder: str | Path, frames: Sequence[int]) -> dict[int, Projection]:
    """Through pycolmap's own projection; points in the model's id order (the order they were written)."""
    import pycolmap

    rec = pycolmap.Reconstruction(str(Path(folder) / "sparse" / "0"))
    ids = sorted(rec.points3D)
    xyz = np.array([rec.points3D[p].xyz for p in ids]).reshape(-1, 3)
    by_name = {image.name: image for image in rec.images.values()}
    out = {}
    for i in frames:
        image = by_name[f"{i:05d}.jpg"]
        z = np.array([(image.cam_from_world() * p)[2] for p in xyz])
        uv = np.array([image.project_point(p) if zz > 0 else (np.nan, np.nan) for p, zz in zip(xyz, z)], float)
        out[i] = (uv.reshape(-1, 2) - 0.5, z > 0)  # COLMAP pixel centres at +0.5
    return out


def nerfstudio_projection(folder: str | Path, frames: Sequence[int]) -> dict[int, Projection]:
    import trimesh

    folder = Path(folder)
    doc = json.loads((folder / "transforms.json").read_text())
    points = np.asarray(trimesh.load(folder / doc["ply_file_path"]).vertices, float)
    by_name = {f["file_path"]: f for f in doc["frames"]}
    out = {}
    for i in frames:
        c2w = np.asarray(by_name[f"images/{i:05d}.jpg"]["transform_matrix"])
        cam = transform_points(np.linalg.inv(c2w), points) * [1, -1, -1]  # OpenGL -> OpenCV camera axes
        uv = np.stack([doc["fl_x"] * cam[:, 0] / cam[:, 2] + doc["cx"], doc["fl_y"] * cam[:, 1] / cam[:, 2] + doc["cy"]],
                      axis=1) - 0.5  # nerfstudio pixel centres at +0.5
        out[i] = (uv, cam[:, 2] > 0)
    return out


def round_trip_errors(workspace: str | Path, outputs: dict[str, str], scale: float, frames: Sequence[int] | None = None,
                      first_frame: int = 1) -> dict[str, dict]:
    """Per format: {"max_px", "median_px", "points", "frames"} over the sparse points in front of the camera
    at `frames` (default: 4 spread over the clip). outputs: format -> path as `export_handoffs` returns them;
    scale: the export's scale (the .chan check needs the export world's points at that scale)."""
    from mcfx.handoff.scene import load_scene
    from mcfx.workspace import Workspace

    ws = Workspace.existing(workspace)
    doc = ws.load_camera_json()
    width, height, fps, n = int(doc["width"]), int(doc["height"]), float(doc["fps"]), len(doc["frames"])
    if frames is None:
        frames = sorted({0, n // 3, (2 * n) // 3, n - 1})
    registered = {int(f["index"]) for f in doc["frames"] if f.get("registered", True)}
    results = {}
    for fmt, path in outputs.items():
        if fmt == "usd":
            got = usd_projection(path, frames, width, height, first_frame)
        elif fmt == "gltf":
            got = gltf_projection(path, frames, width, height, fps)
        elif fmt == "chan":
            got = chan_projection(path, frames, width, height, load_scene(ws.path, scale=scale).points, first_frame)
        elif fmt == "colmap":
            got = colmap_projection(path, [i for i in frames if i in registered])
        elif fmt == "nerfstudio":
            got = nerfstudio_projection(path, [i for i in frames if i in registered])
        else:
            continue
        errors, count = [], 0
        for i, (uv, front) in got.items():
            ref, ref_front = solve_projection(ws.path, i)
            keep = front & ref_front
            errors.append(np.linalg.norm(uv[keep] - ref[keep], axis=1))
            count += int(keep.sum())
        err = np.concatenate(errors) if errors else np.zeros(0)
        results[fmt] = {"max_px": float(err.max()) if err.size else None,
                        "median_px": float(np.median(err)) if err.size else None, "points": count,
                        "frames": sorted(got)}
    return results
