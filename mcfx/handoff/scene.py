"""The solved scene as the hand-off formats see it: one y-up world, one scale, per-frame OpenCV cameras.

The camera solve's world is COLMAP's arbitrary frame in arbitrary units. Every hand-off format gets the
same *export world* instead, built once here:

* origin at frame 0's camera centre;
* +Y up: the mean "up" of the clip's cameras (hand-held footage is held roughly level), so imported
  cameras stand upright in Blender / Houdini / Nuke / Maya;
* -Z the horizontal direction frame 0 looks along, +X to its right (right-handed);
* scaled by `scale` (export units per solve unit): metres when the scale came from a known person height,
  a known median depth or ``--scale``.

Cameras stay in OpenCV axes here (x right, y down, z forward, ``world_to_cam``); each writer converts to
its own camera axes. A point X of the solve maps to ``scale * A @ (X - origin)``; a camera's
``world_to_cam`` becomes ``[R A^T | scale * (R origin + t)]``, which projects every point to the same pixel.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from mcfx.errors import McfxError
from mcfx.workspace import Workspace

DEFAULT_PERSON_HEIGHT_M = 1.70  # assumed height of the people in the clip when nothing else sets the scale
MIN_HEIGHT_SAMPLES = 5           # full-body views needed before a person height can set the scale


@dataclass(frozen=True)
class ExportScale:
    """scale: export units per solve unit; metres: whether export units are metres; source: how it was set."""

    scale: float
    metres: bool
    source: str


@dataclass(frozen=True)
class HandoffScene:
    """What every hand-off writer reads. Arrays are in the export world (module docstring).

    K: (N, 3, 3) working-resolution intrinsics (mcfx pixel convention: pixel centres at integers);
    world_to_cam: (N, 4, 4) OpenCV axes; registered: (N,) bool; points: (M, 3) float64; colors: (M, 3)
    uint8; observations in CSR form as in sparse.npz (obs_offsets (N+1,), obs_point_ids, obs_xy (K, 2)).
    world_from_solve: (4, 4) similarity taking solve-world points to export-world points.
    """

    name: str
    workspace: Path
    width: int
    height: int
    fps: float
    kind: str                  # "parallax" (a full solve) or "rotation" (centres at the origin)
    verdict: str
    K: np.ndarray
    world_to_cam: np.ndarray
    registered: np.ndarray
    points: np.ndarray
    colors: np.ndarray
    obs_offsets: np.ndarray
    obs_point_ids: np.ndarray
    obs_xy: np.ndarray
    scale: ExportScale
    world_from_solve: np.ndarray
    warnings: tuple[str, ...] = field(default=())

    @property
    def n_frames(self) -> int:
        return len(self.K)

    def cam_to_world(self, i: int) -> np.ndarray:
        """(4, 4) OpenCV-axes camera-to-world of frame i."""
        T = self.world_to_cam[i]
        out = np.eye(4)
        out[:3, :3] = T[:3, :3].T
        out[:3, 3] = -T[:3, :3].T @ T[:3, 3]
        return out


def clip_name(workspace: Path) -> str:
    """`shot12.mcfx` -> `shot12`."""
    name = Path(workspace).resolve().name
    return name[: -len(".mcfx")] if name.endswith(".mcfx") and len(name) > 5 else name


def export_axes(world_to_cam: np.ndarray) -> np.ndarray:
    """(3, 3) rotation A whose rows are the export world's X, Y (up), Z axes in solve-world coordinates."""
    R = world_to_cam[:, :3, :3]
    up = -R[:, 1, :].mean(axis=0)  # camera y points down; row 1 of R is that axis in world coordinates
    up /= max(np.linalg.norm(up), 1e-12)
    forward = R[0, 2, :] - (R[0, 2, :] @ up) * up
    if np.linalg.norm(forward) < 1e-6:  # frame 0 looks straight up or down: use its x axis instead
        forward = np.cross(up, R[0, 0, :])
    forward /= np.linalg.norm(forward)
    z = -forward
    x = np.cross(up, z)
    return np.stack([x / np.linalg.norm(x), up, z])


def median_depth(ws: Workspace, max_frames: int = 30) -> float | None:
    """Median of the final depth over up to `max_frames` evenly spaced frames (solve units), None without depth."""
    step = max(1, ws.n_frames // max_frames)
    values = [np.median(np.load(ws.depth_path(i), allow_pickle=False)[::2, ::2])
              for i in range(0, ws.n_frames, step) if ws.depth_path(i).exists()]
    return float(np.median(values)) if values else None


def person_height_samples(ws: Workspace, K: np.ndarray, border_px: int = 2, min_pixels: int = 200,
                          max_frames: int = 60) -> dict[int, np.ndarray]:
    """Heights (solve units) of people seen head to feet: track id -> one sample per frame.

    For each track in `people/tracks/` whose outline touches neither the top nor the bottom of the frame,
    height = outline height in pixels x median depth of the person / f_y. Assumes people stand upright and
    the camera is roughly level (the error is the cosine of the tilt). Occlusions and missed limbs only
    ever shorten an outline, which is why `person_height` takes a high quantile per track.
    """
    samples: dict[int, list[float]] = {}
    step = max(1, ws.n_frames // max_frames)
    for i in range(0, ws.n_frames, step):
        tracks = ws.load_people_tracks(i)
        if tracks is None or not ws.depth_path(i).exists():
            continue
        depth = ws.load_depth(i)
        h = tracks.shape[0]
        for tid in np.unique(tracks[tracks > 0]):
            ys, xs = np.nonzero(tracks == tid)
            if len(ys) < min_pixels or ys.min() < border_px or ys.max() > h - 1 - border_px:
                continue
            z = float(np.median(depth[ys, xs]))
            samples.setdefault(int(tid), []).append((ys.max() - ys.min() + 1) * z / K[i][1, 1])
    return {tid: np.asarray(v, float) for tid, v in samples.items()}


def person_height(samples: dict[int, np.ndarray], quantile: float = 80.0, min_views: int = 3) -> tuple[float, int]:
    """(height in solve units, views used): the median over tracks of each track's `quantile`-th percentile
    outline height (tracks seen whole at least `min_views` times; all tracks when none is). NaN, 0 without any."""
    kept = [v for v in samples.values() if len(v) >= min_views] or list(samples.values())
    if not kept:
        return float("nan"), 0
    return float(np.median([np.percentile(v, quantile) for v in kept])), int(sum(len(v) for v in kept))


def choose_scale(ws: Workspace, K: np.ndarray, scale: float | None = None, median_depth_m: float | None = None,
                 person_height_m: float | None = None) -> tuple[ExportScale, list[str]]:
    """Export units per solve unit, from at most one of: ``scale`` (given), a known median depth of the clip
    in metres, a known height of its people in metres. With none given, people seen whole set it at
    DEFAULT_PERSON_HEIGHT_M; without them the solve's own units are kept (and a warning says so)."""
    given = [x for x in (scale, median_depth_m, person_height_m) if x is not None]
    if len(given) > 1:
        raise McfxError("more than one of --scale, --median-depth, --person-height given", "pass only one")
    if any(not (x > 0 and np.isfinite(x)) for x in given):
        raise McfxError("the scale must be a positive number", "e.g. --person-height 1.75 or --scale 0.5")
    if scale is not None:
        return ExportScale(float(scale), True, f"--scale {scale:g}"), []
    if median_depth_m is not None:
        med = median_depth(ws)
        if med is None:
            raise McfxError(f"{ws.path} has no depth, so --median-depth cannot set the scale",
                            "run `mcfx depth` first, or pass --scale")
        return ExportScale(median_depth_m / med, True, f"median depth {median_depth_m:g} m"), []
    height, views = person_height(person_height_samples(ws, K))
    if person_height_m is not None:
        if views < 1:
            raise McfxError("no person is seen whole (head to feet) with depth, so --person-height cannot set "
                            "the scale", "pass --scale or --median-depth instead")
        return ExportScale(person_height_m / height, True, f"person height {person_height_m:g} m ({views} views)"), []
    if views >= MIN_HEIGHT_SAMPLES:
        return ExportScale(DEFAULT_PERSON_HEIGHT_M / height, True,
                           f"assumed person height {DEFAULT_PERSON_HEIGHT_M:g} m ({views} views)"), []
    return ExportScale(1.0, False, "solve units"), [
        "no metric scale: nobody is seen whole; units are the solve's (pass --scale, --median-depth or --person-height)"]


def load_scene(workspace: str | Path, scale: float | None = None, median_depth_m: float | None = None,
               person_height_m: float | None = None) -> HandoffScene:
    """Read cameras.json (+ sparse.npz) of a workspace and express them in the export world."""
    ws = Workspace.existing(workspace)
    doc = ws.load_camera_json()
    solve = doc.get("solve", {}) or {}
    try:
        frames = sorted(doc["frames"], key=lambda f: int(f["index"]))
        K = np.array([f["K"] for f in frames], float)
        T = np.array([f["world_to_cam"] for f in frames], float)
        registered = np.array([bool(f.get("registered", True)) for f in frames])
        width, height, fps = int(doc["width"]), int(doc["height"]), float(doc["fps"])
    except (KeyError, TypeError, ValueError) as err:
        raise McfxError(f"{ws.path / 'cameras.json'} is malformed: {err}", "re-run `mcfx cameras --force`") from err
    if K.shape != (len(frames), 3, 3) or T.shape != (len(frames), 4, 4) or not len(frames) \
            or not (np.isfinite(K).all() and np.isfinite(T).all()):
        raise McfxError(f"{ws.path / 'cameras.json'} has malformed cameras", "re-run `mcfx cameras --force`")
    n = len(frames)
    sparse_path = ws.path / "sparse.npz"
    if sparse_path.exists():
        with np.load(sparse_path, allow_pickle=False) as z:
            points = np.asarray(z["points3d"], float).reshape(-1, 3)
            colors = np.asarray(z["point_colors"], np.uint8).reshape(-1, 3)
            offsets = np.asarray(z["obs_offsets"], np.int64)
            point_ids = np.asarray(z["obs_point_ids"], np.int64)
            obs_xy = np.asarray(z["obs_xy"], np.float32).reshape(-1, 2)
        if offsets.shape != (n + 1,) or (len(point_ids) and point_ids.max() >= len(points)):
            raise McfxError(f"{sparse_path} does not match cameras.json", "re-run `mcfx cameras --force`")
    else:
        points, colors = np.zeros((0, 3)), np.zeros((0, 3), np.uint8)
        offsets, point_ids, obs_xy = np.zeros(n + 1, np.int64), np.zeros(0, np.int64), np.zeros((0, 2), np.float32)
    kind = "rotation" if solve.get("kind") == "rotation" else "parallax"
    warnings = []
    if kind == "rotation":
        warnings.append("the camera only rotates: cameras at one point, no scene points" if not len(points)
                        else "the camera only rotates: cameras at one point")
    chosen, scale_warnings = choose_scale(ws, K, scale, median_depth_m, person_height_m)
    warnings += scale_warnings
    A = export_axes(T)
    origin = -T[0, :3, :3].T @ T[0, :3, 3]
    s = chosen.scale
    world_from_solve = np.eye(4)
    world_from_solve[:3, :3] = s * A
    world_from_solve[:3, 3] = -s * A @ origin
    T_out = np.empty_like(T)
    for i in range(n):
        R, t = T[i, :3, :3], T[i, :3, 3]
        T_out[i] = np.eye(4)
        T_out[i, :3, :3] = R @ A.T
        T_out[i, :3, 3] = s * (R @ origin + t)
    points_out = s * (points - origin) @ A.T
    off_centre = np.abs(K[:, 0, 2] - (width - 1) / 2).max(), np.abs(K[:, 1, 2] - (height - 1) / 2).max()
    if max(off_centre) > 0.05:
        warnings.append(f"principal point {max(off_centre):.2f} px off centre: glTF and .chan cannot carry that")
    return HandoffScene(clip_name(ws.path), ws.path, width, height, fps, kind, str(solve.get("verdict", "unknown")),
                        K, T_out, registered, points_out, colors, offsets, point_ids, obs_xy, chosen,
                        world_from_solve, tuple(warnings))


def frame_times(scene: HandoffScene, first_frame: int) -> np.ndarray:
    """Frame numbers the formats with a timeline use: first_frame, first_frame + 1, ..."""
    return np.arange(scene.n_frames) + int(first_frame)


# OpenCV camera axes (x right, y down, z forward) -> OpenGL / USD / glTF / Nuke camera axes (y up, looking down -z).
CV_TO_GL = np.diag([1.0, -1.0, -1.0, 1.0])


def gl_cam_to_world(scene: HandoffScene, i: int) -> np.ndarray:
    """(4, 4) camera-to-world of frame i with OpenGL camera axes (what USD, glTF, Nuke and nerfstudio store)."""
    return scene.cam_to_world(i) @ CV_TO_GL
