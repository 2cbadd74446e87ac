"""Temporal consistency of a depth sequence: do static points keep their 3-D position from frame to frame?

For each frame pair (i, i + gap), frame i's depth on static pixels is unprojected, moved into frame j's
camera with the poses, and its z compared with frame j's depth at the pixel it projects to. The figure is
the median of ``|z_i->j - D_j| / D_j`` over all such points (0 = perfectly consistent). Depth must be in the
cameras' units (as every engine's output is); a per-frame scale flicker shows up directly.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

from mcfx.geometry import Camera, backproject, project, relative_pose, transform_points


def reprojection_disagreement(
    depth_i: np.ndarray,
    depth_j: np.ndarray,
    camera_i: Camera,
    camera_j: Camera,
    static_i: np.ndarray,
    static_j: np.ndarray | None = None,
    max_points: int = 20000,
    seed: int = 0,
) -> np.ndarray:
    """Relative disagreements (M,) of frame i's static points seen in frame j.

    depth_i, depth_j: (H, W) z-depth > 0; static_i: (H, W) bool pixels of i to test; static_j: (H, W) bool,
    targets must land on static pixels of j (None = any). Points that leave frame j or fall behind it are
    dropped; at most max_points random pixels of i are used.
    """
    h, w = depth_i.shape
    ys, xs = np.nonzero(static_i & np.isfinite(depth_i) & (depth_i > 0))
    if len(ys) > max_points:
        pick = np.random.default_rng(seed).choice(len(ys), max_points, replace=False)
        ys, xs = ys[pick], xs[pick]
    if not len(ys):
        return np.zeros(0)
    pts = backproject(depth_i, camera_i.K)[ys, xs]
    pts_j = transform_points(relative_pose(camera_i, camera_j), pts)
    uv, z = project(pts_j, camera_j.K)
    u, v = np.round(uv[:, 0]).astype(int), np.round(uv[:, 1]).astype(int)
    ok = (z > 1e-9) & (u >= 0) & (u < w) & (v >= 0) & (v < h)
    u, v, z = u[ok], v[ok], z[ok]
    if static_j is not None:
        keep = static_j[v, u]
        u, v, z = u[keep], v[keep], z[keep]
    d_j = depth_j[v, u].astype(np.float64)
    good = np.isfinite(d_j) & (d_j > 0)
    return np.abs(z[good] - d_j[good]) / d_j[good]


def temporal_consistency(
    depths: Sequence[np.ndarray],
    cameras: Sequence[Camera | None],
    static_masks: Sequence[np.ndarray],
    gap: int = 1,
    max_points_per_pair: int = 20000,
) -> float:
    """Median relative reprojection disagreement of static points over all pairs (i, i + gap).

    depths: N arrays (H, W) > 0 in the cameras' units; cameras: N (None = unregistered, pairs skipped);
    static_masks: N (H, W) bool, True on static scene pixels (e.g. not people). Returns NaN if no pair
    had any point in common.
    """
    if not (len(depths) == len(cameras) == len(static_masks)):
        raise ValueError("depths, cameras and static_masks need one entry per frame")
    if gap < 1:
        raise ValueError("gap must be >= 1")
    all_d = []
    for i in range(len(depths) - gap):
        j = i + gap
        if cameras[i] is None or cameras[j] is None:
            continue
        all_d.append(
            reprojection_disagreement(
                depths[i], depths[j], cameras[i], cameras[j], static_masks[i], static_masks[j],
                max_points=max_points_per_pair, seed=i,
            )
        )
    pooled = np.concatenate(all_d) if all_d else np.zeros(0)
    return float(np.median(pooled)) if pooled.size else float("nan")
