"""Insert a 3-D mesh into a video: placed once in world coordinates, rendered from every frame's camera and
composited with a depth test against the predicted depth, so people in front occlude it (paper Fig. 9c).

Placement: an anchor point (a pixel's depth in one frame, or that pixel's ray hitting the ground plane),
an up direction (the ground plane's normal, else the anchor camera's up), a size (scene units or relative
to the anchor's depth) and a yaw. Lighting is Lambert + ambient from a fixed direction in world space; a
soft contact shadow is a blurred footprint on the ground plane, occluded like the object.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import Iterable, Iterator, Sequence

import cv2
import numpy as np

from mcfx.errors import McfxError
from mcfx.geometry import Camera, backproject, scale_intrinsics, transform_points
from mcfx.progress import Progress
from mcfx.render import MeshData, Renderer, mesh_data_from_trimesh

MESH_SUFFIXES = (".glb", ".gltf", ".obj", ".ply", ".stl", ".off")


# -- mesh loading ------------------------------------------------------------------------------------

def load_mesh(path: str | os.PathLike, up: str = "y") -> MeshData:
    """Read a mesh file (glb, gltf, obj, ply, stl, off) with trimesh; scenes are flattened into one mesh.

    `up`: the file's up axis ("y" for glTF and most exporters, "z" for CAD/trimesh-style files); the result
    is Y-up. Raises McfxError for a missing, unreadable or empty file.
    """
    import trimesh

    path = Path(path)
    if not path.is_file():
        raise McfxError(f"mesh {path} does not exist", "pass a .glb, .gltf, .obj or .ply file")
    if path.suffix.lower() not in MESH_SUFFIXES:
        raise McfxError(f"mesh {path} has an unsupported type {path.suffix!r}",
                        f"convert it to one of {', '.join(MESH_SUFFIXES)}")
    try:
        # trimesh only parses geometry and images (no code); resolver limited to the file's folder for gltf
        loaded = trimesh.load(str(path), force="scene", process=False)
    except Exception as err:  # trimesh raises many exception types for malformed files
        raise McfxError(f"cannot read mesh {path}: {type(err).__name__}: {str(err).splitlines()[0] if str(err) else ''}",
                        "check that the file is a valid mesh (open it in a viewer)") from None
    meshes = [g for g in loaded.dump() if isinstance(g, trimesh.Trimesh) and len(g.faces) > 0] \
        if isinstance(loaded, trimesh.Scene) else ([loaded] if len(getattr(loaded, "faces", [])) else [])
    if not meshes:
        raise McfxError(f"mesh {path} has no triangles", "pass a file that contains a surface mesh")
    parts = [mesh_data_from_trimesh(m) for m in meshes]
    offset = np.cumsum([0] + [len(p.vertices) for p in parts[:-1]])
    data = MeshData(
        np.concatenate([p.vertices for p in parts]),
        np.concatenate([p.faces + o for p, o in zip(parts, offset)]),
        np.concatenate([p.colors for p in parts]),
        np.concatenate([p.normals for p in parts]),
    )
    if not np.isfinite(data.vertices).all() or np.ptp(data.vertices, axis=0).max() <= 0:
        raise McfxError(f"mesh {path} is degenerate (non-finite or zero-size)", "pass a valid mesh")
    if up == "z":  # Z-up -> Y-up: (x, y, z) -> (x, z, -y)
        R = np.array([[1.0, 0, 0], [0, 0, 1], [0, -1, 0]])
        data = MeshData(data.vertices @ R.T, data.faces, data.colors, data.normals @ R.T)
    elif up != "y":
        raise ValueError(f"up must be 'y' or 'z', got {up!r}")
    return data


# -- the ground plane --------------------------------------------------------------------------------

@dataclass(frozen=True)
class Plane:
    """The plane normal . X = offset in world coordinates; normal (3,) unit, pointing up (towards the cameras)."""

    normal: np.ndarray
    offset: float
    support: float = 1.0  # fraction of the fitted points within the inlier tolerance (fit_ground_plane)

    def distance(self, points: np.ndarray) -> np.ndarray:
        """Signed height (..., ) of points (..., 3) above the plane."""
        return points @ self.normal - self.offset


def camera_up(camera: Camera) -> np.ndarray:
    """World direction (3,) of the camera's up (-y in OpenCV camera axes)."""
    return -camera.world_to_cam[1, :3]


def fit_ground_plane(points: np.ndarray, up_hint: np.ndarray, max_tilt_deg: float = 35.0,
                     iterations: int = 400, seed: int = 0) -> Plane | None:
    """RANSAC plane through world points (N, 3) whose normal is within `max_tilt_deg` of `up_hint`, preferring
    the lowest such plane with many inliers (floors, not table tops or walls). None if there is none."""
    pts = np.asarray(points, dtype=np.float64)
    pts = pts[np.isfinite(pts).all(1)]
    if len(pts) < 50:
        return None
    up = np.asarray(up_hint, dtype=np.float64)
    up = up / np.linalg.norm(up)
    extent = np.linalg.norm(np.percentile(pts, 95, axis=0) - np.percentile(pts, 5, axis=0))
    tol = 0.01 * max(extent, 1e-9)
    rng = np.random.default_rng(seed)
    cos_max = np.cos(np.deg2rad(max_tilt_deg))
    best, best_score = None, 0.0
    for _ in range(iterations):
        a, b, c = pts[rng.choice(len(pts), 3, replace=False)]
        n = np.cross(b - a, c - a)
        norm = np.linalg.norm(n)
        if norm < 1e-12:
            continue
        n /= norm
        if n @ up < 0:
            n = -n
        if n @ up < cos_max:
            continue
        d = n @ a
        inl = np.abs(pts @ n - d) < tol
        count = inl.sum()
        if count < max(30, 0.05 * len(pts)):
            continue
        # few points should lie clearly below a floor; favour planes with little beneath them
        below = (pts @ n - d < -3 * tol).mean()
        score = count * (1.0 - below) ** 2
        if score > best_score:
            best, best_score = (n, d, inl), score
    if best is None:
        return None
    n, d, _ = best
    for shrink in (1.0, 0.5, 0.5):  # refine by least squares on ever tighter inliers
        q = pts[np.abs(pts @ n - d) < tol * shrink]
        if len(q) < 3:
            break
        centre = q.mean(0)
        n = np.linalg.svd(q - centre, full_matrices=False)[2][2]
        n = n if n @ up > 0 else -n
        d = float(n @ centre)
    return Plane(n, float(d), float((np.abs(pts @ n - d) < tol).mean()))


def ground_points_from_depth(depths: Sequence[np.ndarray], cameras: Sequence[Camera],
                             masks: Sequence[np.ndarray] | None = None, frames: Sequence[int] | None = None,
                             stride: int = 8) -> np.ndarray:
    """World points (N, 3) from the lower half of some frames' depth maps (people excluded), subsampled,
    for `fit_ground_plane` when no sparse SfM points are available."""
    idx = list(frames) if frames is not None else list(np.linspace(0, len(depths) - 1, min(5, len(depths))).astype(int))
    out = []
    for i in idx:
        depth = np.asarray(depths[i], dtype=np.float64)
        h, w = depth.shape
        pts = backproject(depth, cameras[i].K)
        keep = np.zeros((h, w), bool)
        keep[h // 3 :: stride, ::stride] = True
        if masks is not None:
            m = np.asarray(masks[i])
            if m.shape != depth.shape:
                m = cv2.resize(m.astype(np.uint8), (w, h), interpolation=cv2.INTER_NEAREST)
            keep &= ~(m > 0)
        keep &= depth > 0
        out.append(transform_points(cameras[i].cam_to_world, pts[keep]))
    return np.concatenate(out) if out else np.zeros((0, 3))


# -- anchoring and placement -------------------------------------------------------------------------

def pixel_ray(camera: Camera, x: float, y: float) -> tuple[np.ndarray, np.ndarray]:
    """World origin (3,) and unit direction (3,) of the ray through pixel (x, y) of `camera`."""
    d_cam = np.linalg.solve(camera.K, np.array([x, y, 1.0]))
    R = camera.world_to_cam[:3, :3]
    d = R.T @ d_cam
    return camera.center, d / np.linalg.norm(d)


def anchor_from_depth(depth: np.ndarray, camera: Camera, x: float, y: float) -> np.ndarray:
    """World point (3,) of pixel (x, y) (camera's pixel units) at its depth (bilinear). McfxError if outside
    the frame or the depth there is invalid."""
    h, w = depth.shape
    if not (0 <= x <= w - 1 and 0 <= y <= h - 1):
        raise McfxError(f"anchor pixel ({x:g}, {y:g}) is outside the {w}x{h} frame",
                        "pass --at FRAME:X,Y with 0 <= X < width and 0 <= Y < height")
    x0, y0 = int(min(np.floor(x), w - 2)), int(min(np.floor(y), h - 2))
    fx, fy = x - x0, y - y0
    patch = depth[y0 : y0 + 2, x0 : x0 + 2].astype(np.float64)
    if patch.shape != (2, 2):
        patch = np.broadcast_to(depth[int(round(y)), int(round(x))], (2, 2))
    if not (np.isfinite(patch).all() and (patch > 0).all()):
        raise McfxError(f"the depth at anchor pixel ({x:g}, {y:g}) is invalid", "choose another pixel for --at")
    z = (patch[0, 0] * (1 - fx) * (1 - fy) + patch[0, 1] * fx * (1 - fy)
         + patch[1, 0] * (1 - fx) * fy + patch[1, 1] * fx * fy)
    p_cam = np.linalg.solve(camera.K, np.array([x, y, 1.0])) * z
    return transform_points(camera.cam_to_world, p_cam)


def anchor_on_plane(camera: Camera, x: float, y: float, plane: Plane) -> np.ndarray:
    """World point (3,) where pixel (x, y)'s ray meets the plane. McfxError if it does not (above the horizon)."""
    o, d = pixel_ray(camera, x, y)
    denom = d @ plane.normal
    t = (plane.offset - o @ plane.normal) / denom if abs(denom) > 1e-12 else -1.0
    if t <= 0:
        raise McfxError(f"pixel ({x:g}, {y:g}) does not look at the ground plane", "pick a pixel below the horizon")
    return o + t * d


@dataclass(frozen=True)
class Placement:
    """Where the object sits: object_to_world (4, 4) similarity (scale included) taking the Y-up mesh's
    coordinates to world; anchor (3,) world point under the object's base; up (3,) unit world up."""

    object_to_world: np.ndarray
    anchor: np.ndarray
    up: np.ndarray
    size: float  # longest side of the placed object in scene units


def place_object(mesh: MeshData, anchor: np.ndarray, up: np.ndarray, facing: np.ndarray, size: float,
                 yaw_deg: float = 0.0, pitch_deg: float = 0.0, roll_deg: float = 0.0) -> Placement:
    """Put the mesh's base centre at `anchor` with its +Y along `up`, its +Z towards `facing` (a world
    direction, e.g. back towards the camera), scaled so its longest side is `size`, then rotated by yaw
    (about up), pitch and roll (degrees)."""
    v = mesh.vertices
    lo, hi = v.min(0), v.max(0)
    extent = float((hi - lo).max())
    base = np.array([(lo[0] + hi[0]) / 2, lo[1], (lo[2] + hi[2]) / 2])
    up = np.asarray(up, float) / np.linalg.norm(up)
    f = np.asarray(facing, float) - (np.asarray(facing, float) @ up) * up
    if np.linalg.norm(f) < 1e-9:
        f = np.cross(up, [1.0, 0, 0]) if abs(up[0]) < 0.9 else np.cross(up, [0, 1.0, 0])
    z_ax = f / np.linalg.norm(f)
    x_ax = np.cross(up, z_ax)
    basis = np.stack([x_ax, up, z_ax], 1)  # columns: object x, y, z in world
    def rot(axis, deg):
        a = np.deg2rad(deg)
        c, s = np.cos(a), np.sin(a)
        i, j = [(1, 2), (2, 0), (0, 1)][axis]
        R = np.eye(3)
        R[i, i] = R[j, j] = c
        R[i, j], R[j, i] = -s, s
        return R
    R = basis @ rot(1, yaw_deg) @ rot(0, pitch_deg) @ rot(2, roll_deg)
    scale = size / extent
    T = np.eye(4)
    T[:3, :3] = R * scale
    T[:3, 3] = np.asarray(anchor, float) - R @ (base * scale)
    return Placement(T, np.asarray(anchor, float), up, float(size))


def transform_mesh(mesh: MeshData, T: np.ndarray) -> MeshData:
    """The mesh with vertices (and normals) taken through a similarity T (4, 4)."""
    A = T[:3, :3]
    n = mesh.normals @ np.linalg.inv(A)  # inverse-transpose for normals
    n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)
    return MeshData(mesh.vertices @ A.T + T[:3, 3], mesh.faces, mesh.colors, n)


def contact_shadow(mesh_world: MeshData, plane: Plane, strength: float = 0.55, resolution: int = 64) -> MeshData:
    """A soft contact shadow on `plane` under an object (world mesh): a grid of vertices coloured black with
    alpha from the blurred footprint of the object's parts near the ground (darker where they touch it)."""
    n = plane.normal
    a = np.cross(n, [1.0, 0, 0]) if abs(n[0]) < 0.9 else np.cross(n, [0, 1.0, 0])
    a /= np.linalg.norm(a)
    b = np.cross(n, a)
    v = mesh_world.vertices
    size = float(np.ptp(v @ a) + np.ptp(v @ b)) / 2 + 1e-9
    tall = float(np.ptp(plane.distance(v))) + 1e-9
    centre2 = np.array([(v @ a).mean(), (v @ b).mean()])
    half = 1.2 * size  # the shadow quad is larger than the object
    img = np.zeros((resolution, resolution), np.float32)
    tri = v[mesh_world.faces]  # (F, 3, 3)
    coords = np.stack([tri @ a, tri @ b], -1)
    px = ((coords - centre2) / (2 * half) + 0.5) * resolution - 0.5
    # weight each triangle by how close it is to the ground (a contact shadow, not a cast shadow)
    near = 1.0 - np.clip(plane.distance(tri.reshape(-1, 3)).reshape(-1, 3).min(1) / (0.5 * tall), 0, 1)
    # one triangle at a time (a multi-polygon fill would cancel overlaps, even-odd), nearest to the ground
    # last so it wins: the footprint keeps the strongest weight over each texel
    order = np.argsort(near)
    keep = order[near[order] > 0]
    fixed = np.round(px * 4).astype(np.int32)
    for f in keep:
        cv2.fillConvexPoly(img, fixed[f], float(near[f]), lineType=cv2.LINE_8, shift=2)
    img = cv2.GaussianBlur(img, (0, 0), resolution / 18)
    alpha = np.clip(img * strength, 0, 1)
    g = (np.arange(resolution) + 0.5) / resolution * 2 * half - half
    ga, gb = np.meshgrid(g + centre2[0], g + centre2[1])
    origin = plane.offset * n
    verts = origin + ga[..., None] * a + gb[..., None] * b
    verts = verts + n * (0.002 * tall)  # a hair above the ground
    from mcfx.render import grid_triangles

    faces = grid_triangles(resolution, resolution)
    colors = np.concatenate([np.zeros((resolution * resolution, 3)), alpha.reshape(-1, 1)], 1)
    normals = np.tile(n, (resolution * resolution, 1))
    return MeshData(verts.reshape(-1, 3), faces, colors, normals)


# -- per-frame compositing ---------------------------------------------------------------------------

@dataclass(frozen=True)
class InsertParams:
    supersample: int = 2  # render at this multiple of the output size, then area-average (anti-aliasing)
    depth_tolerance: float = 0.01  # the object shows where its depth < scene depth * (1 + tol)
    shadow_tolerance: float = 0.08  # the shadow shows where the scene depth is within 8 % of the ground's
    ambient: float = 0.4
    light_dir_world: tuple[float, float, float] | None = None  # default: from above, slightly in front


def screen_box(meshes: Sequence[MeshData], camera: Camera, size: tuple[int, int], margin: int = 2
               ) -> tuple[int, int, int, int] | None:
    """Pixel box (x0, y0, x1, y1) of the image (W, H) = size that the meshes' vertices project into (plus a
    margin); the whole image when a vertex is behind the camera; None when they are all out of view."""
    W, H = size
    pts = np.concatenate([transform_points(camera.world_to_cam, m.vertices) for m in meshes])
    if (pts[:, 2] <= 1e-6).all():
        return None
    if (pts[:, 2] <= 1e-6).any():
        return 0, 0, W, H
    uv = pts[:, :2] / pts[:, 2:] * [camera.K[0, 0], camera.K[1, 1]] + camera.K[:2, 2]
    uv[:, 0] += camera.K[0, 1] * pts[:, 1] / pts[:, 2]
    x0, y0 = np.floor(uv.min(0)).astype(int) - margin
    x1, y1 = np.ceil(uv.max(0)).astype(int) + margin + 1
    x0, y0, x1, y1 = max(x0, 0), max(y0, 0), min(x1, W), min(y1, H)
    if x0 >= x1 or y0 >= y1:
        return None
    return int(x0), int(y0), int(x1), int(y1)


def composite_frame(renderer: Renderer, frame: np.ndarray, scene_depth: np.ndarray, camera_out: Camera,
                    obj: MeshData, shadow: MeshData | None, light_world: np.ndarray, params: InsertParams
                    ) -> tuple[np.ndarray, np.ndarray]:
    """One output frame (H, W, 3) uint8 and the object's visible coverage (H, W) float in [0, 1].

    frame: (H, W, 3) uint8; scene_depth: (H, W) float z-depth at the output size; camera_out: the frame's
    camera with K for (W, H); obj/shadow: world meshes. Only the object's (and shadow's) screen box is
    rendered, at `params.supersample` x the output resolution."""
    H, W = frame.shape[:2]
    cov_full = np.zeros((H, W), np.float32)
    box = screen_box([obj] + ([shadow] if shadow is not None else []), camera_out, (W, H))
    if box is None:
        return frame.copy(), cov_full
    x0, y0, x1, y1 = box
    bw, bh = x1 - x0, y1 - y0
    ss = max(1, int(params.supersample))
    size = (bw * ss, bh * ss)
    K_box = camera_out.K.copy()
    K_box[0, 2] -= x0
    K_box[1, 2] -= y0
    K = scale_intrinsics(K_box, ss, ss)
    light_cam = camera_out.world_to_cam[:3, :3] @ light_world
    scene = scene_depth[y0:y1, x0:x1].astype(np.float32)
    if ss > 1:
        scene = cv2.resize(scene, size, interpolation=cv2.INTER_NEAREST)
    out = frame[y0:y1, x0:x1].astype(np.float32) / 255.0
    if shadow is not None:
        sh = renderer.render_mesh(shadow, camera_out.world_to_cam, K, size, lit=False)
        on_ground = sh.mask & (np.abs(sh.depth - scene) <= params.shadow_tolerance * scene)
        a = np.where(on_ground, sh.color[..., 3], 0.0).astype(np.float32)
        a = cv2.resize(a, (bw, bh), interpolation=cv2.INTER_AREA) if ss > 1 else a
        out = out * (1.0 - a[..., None])
    r = renderer.render_mesh(obj, camera_out.world_to_cam, K, size, light_dir=tuple(light_cam), ambient=params.ambient)
    vis = r.mask & (r.depth < scene * (1.0 + params.depth_tolerance))
    cov = vis.astype(np.float32)
    rgb = r.color[..., :3] * cov[..., None]
    if ss > 1:
        cov = cv2.resize(cov, (bw, bh), interpolation=cv2.INTER_AREA)
        rgb = cv2.resize(rgb, (bw, bh), interpolation=cv2.INTER_AREA)
    out = out * (1.0 - cov[..., None]) + rgb
    image = frame.copy()
    image[y0:y1, x0:x1] = np.clip(out * 255.0 + 0.5, 0, 255).astype(np.uint8)
    cov_full[y0:y1, x0:x1] = cov
    return image, cov_full


def default_light(up: np.ndarray, camera: Camera) -> np.ndarray:
    """Light travelling down and away from the camera (lit from above, slightly in front): (3,) world."""
    fwd = camera.world_to_cam[2, :3]
    d = -up + 0.5 * (fwd - (fwd @ up) * up)
    return d / np.linalg.norm(d)


def insert_object(
    renderer: Renderer,
    frames: Iterable[np.ndarray],
    depths: Sequence[np.ndarray],
    cameras: Sequence[Camera],
    mesh: MeshData,
    placement: Placement,
    ground: Plane | None = None,
    params: InsertParams | None = None,
    depth_upsample=None,
    progress: Progress | None = None,
) -> Iterator[np.ndarray]:
    """Yield each frame with the object composited, in order (frames streamed; memory stays flat).

    frames: iterable of (H, W, 3) uint8 at the output size; depths[i]: (h, w) z-depth at the cameras'
    resolution; cameras[i]: Camera for (h, w); mesh: Y-up object mesh; placement from `place_object`;
    ground: plane for the contact shadow (None: no shadow); depth_upsample(depth, frame, (W, H)) -> depth at
    the output size (default bilinear; pass `mcfx.export.upsample_depth` for edge-aware occlusion).
    """
    params = params or InsertParams()
    progress = progress or Progress(quiet=True)
    obj = transform_mesh(mesh, placement.object_to_world)
    shadow = contact_shadow(obj, ground) if ground is not None else None
    light = (np.asarray(params.light_dir_world, float) if params.light_dir_world is not None
             else default_light(placement.up, cameras[0]))
    with progress.stage("insert", total=len(cameras)) as tick:
        for i, frame in enumerate(frames):
            if i >= len(cameras):
                break
            frame = np.asarray(frame)
            H, W = frame.shape[:2]
            depth = np.asarray(depths[i], dtype=np.float32)
            h, w = depth.shape
            if depth_upsample is not None:
                big = depth_upsample(depth, frame, (W, H))
            else:
                big = depth if (w, h) == (W, H) else cv2.resize(depth, (W, H), interpolation=cv2.INTER_LINEAR)
            cam = Camera(scale_intrinsics(cameras[i].K, W / w, H / h), cameras[i].world_to_cam)
            image, _ = composite_frame(renderer, frame, big, cam, obj, shadow, light, params)
            tick.advance()
            yield image
