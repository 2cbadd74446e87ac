"""Temporal consistency of a depth sequence: measuring it, and enforcing it on the static scene.

Measuring (`temporal_consistency`): do static points keep their 3-D position from frame to frame? For
each frame pair (i, i + gap), frame i's depth on static pixels is unprojected, moved into frame j's
camera with the poses, and its z compared with frame j's depth at the pixel it projects to. The figure is
the median of ``|z_i->j - D_j| / D_j`` over all such points (0 = perfectly consistent). Depth must be in the
cameras' units (as every engine's output is); a per-frame scale flicker shows up directly.

Enforcing (`fuse_static_depth`): each frame's static pixels take the mean log depth of the neighbouring
frames' static points that land on them with the poses and agree with the frame's own depth within a
tolerance (occlusions, depth edges and moving people disagree and are left out). Why: per-frame
depth from parallax and its completion are noisy in ways that differ from frame to frame (flow on
repetitive texture, the ring around people), and averaging what several views say about the same
static point removes that noise where it matters to editors: flicker.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Mapping, Sequence

import numpy as np

from mcfx.geometry import Camera, relative_pose, reproject_pixels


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
    u, v, z = reproject_pixels(depth_i, ys, xs, camera_i, camera_j)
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


@dataclass(frozen=True)
class StaticPoints:
    """A frame's static pixels as points in its own camera: xyz (3, M) float32, made once per frame and
    splatted into every frame of the fusion window it belongs to (float32: a window of 33 frames holds
    them all, and one single-precision matrix product moves them)."""

    xyz: np.ndarray


def static_points(depth: np.ndarray, camera: Camera, static: np.ndarray) -> StaticPoints:
    """Frame's static pixels with a positive finite depth, unprojected: `StaticPoints`."""
    ys, xs = np.nonzero(static & np.isfinite(depth) & (depth > 0))
    d = depth[ys, xs].astype(np.float64)
    K = camera.K
    return StaticPoints(np.stack([(xs - K[0, 2]) / K[0, 0] * d, (ys - K[1, 2]) / K[1, 1] * d, d]).astype(np.float32))


def fusion_offsets(window: int) -> tuple[int, ...]:
    """The neighbours a frame is fused with: frames 1, 2, 4, ... and `window` frames away on either side.
    Spread like this, ten neighbours reach 16 frames: depth agrees with frames well beyond the next few,
    which eight consecutive neighbours (+-4) did not give (`fuse_static_depth`)."""
    steps = sorted({2 ** k for k in range(max(window, 1).bit_length()) if 2 ** k <= window} | {window}) \
        if window > 0 else []
    return tuple(sorted([-d for d in steps] + steps))


def median_of_valid(values: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """Per column, the median over the first axis of `values` (S, M, ...) where `valid` (S, M) holds (at
    least one per column); a sort with the invalid ones last, faster than numpy's masked nanmedian."""
    v = np.where(valid.reshape(valid.shape + (1,) * (values.ndim - 2)), values, np.inf)
    v = np.sort(v, axis=0)
    k = valid.sum(0).reshape((1, -1) + (1,) * (values.ndim - 2))
    lo = np.take_along_axis(v, np.broadcast_to((k - 1) // 2, (1,) + v.shape[1:]), axis=0)[0]
    hi = np.take_along_axis(v, np.broadcast_to(k // 2, (1,) + v.shape[1:]), axis=0)[0]
    return 0.5 * (lo + hi)


def splat_points(points: StaticPoints, camera_j: Camera, camera_i: Camera, shape: tuple[int, int]) -> np.ndarray:
    """Frame j's static points seen from camera i: (H, W) float32 z-depth in i (nearest point per pixel), inf
    where no point lands."""
    h, w = shape
    T = relative_pose(camera_j, camera_i)
    X, Y, Z = T[:3, :3].astype(np.float32) @ points.xyz + T[:3, 3:].astype(np.float32)
    K = camera_i.K
    ok = Z > 1e-9
    X, Y, Z = X[ok], Y[ok], Z[ok]
    u = np.rint(K[0, 0] * X / Z + K[0, 2]).astype(np.int64)
    v = np.rint(K[1, 1] * Y / Z + K[1, 2]).astype(np.int64)
    inside = (u >= 0) & (u < w) & (v >= 0) & (v < h)
    out = np.full(h * w, np.inf, np.float32)
    np.minimum.at(out, v[inside] * w + u[inside], Z[inside])  # the nearest point per pixel is what camera i sees
    return out.reshape(h, w)


def fuse_static_depth(
    index: int,
    depths: Mapping[int, np.ndarray],
    cameras: Sequence[Camera],
    static_masks: Mapping[int, np.ndarray],
    window: int = 16,
    tolerance: float = 0.15,
    points: Mapping[int, StaticPoints] | None = None,
) -> np.ndarray:
    """Frame `index`'s depth (H, W) float32 with its static pixels averaged over its neighbours
    index + `fusion_offsets(window)`.

    depths, static_masks: frame -> (H, W) array for (at least) those frames (missing ones are skipped);
    cameras: every frame's camera. A neighbour's point counts where its log depth is within `tolerance` of
    the frame's own; the frame's own value always counts, so a pixel no neighbour confirms keeps it. Pixels
    outside static_masks[index] (people) are returned unchanged. points: frame -> its `static_points`, where
    the caller keeps them for the frames of several windows (else they are made here for each use).
    A second pass over the first pass's output (`DepthOptions.temporal_passes`) spreads agreement further.
    """
    own = depths[index].astype(np.float32)
    log_own = np.log(own)
    total, count = log_own.copy(), np.ones(own.shape, np.float32)
    for j in (index + d for d in fusion_offsets(window)):
        if j not in depths:
            continue
        pts = points[j] if points is not None and j in points else \
            static_points(depths[j], cameras[j], static_masks[j])
        z = splat_points(pts, cameras[j], cameras[index], own.shape)
        seen = np.flatnonzero(np.isfinite(z))  # the pixels a point landed on
        log_z = np.log(z.ravel()[seen])
        agree = np.abs(log_z - log_own.ravel()[seen]) <= tolerance
        at = seen[agree]
        total.ravel()[at] += log_z[agree]
        count.ravel()[at] += 1
    fused = np.where(static_masks[index], np.exp(total / count), own)
    return fused.astype(np.float32)


def borrowed_depth(
    index: int,
    points: Mapping[int, StaticPoints],
    cameras: Sequence[Camera],
    shape: tuple[int, int],
    agree: float = 0.1,
    min_views: int = 2,
    where: np.ndarray | None = None,
) -> np.ndarray:
    """What other frames measured of frame `index`'s static scene: (H, W) float32 z-depth, 0 = none (and 0
    outside `where`, the pixels asked for, when given: the vote is most of the cost).

    points: frame -> the `static_points` of its trusted depth (e.g. D_pp away from people); each is
    splatted into frame `index` with the poses. A pixel gets the mean log depth of the views within `agree`
    (log) of their median, where at least `min_views` views agree: one view alone may be a point of a far
    surface that shows through a gap between the splatted points of a nearer one.
    Why: the parallax stage cannot measure the background right next to a walker (flow halos, the
    background the walker covers in the source frames), but frames in which the walker was elsewhere did.
    """
    views = [splat_points(pts, cameras[j], cameras[index], shape) for j, pts in points.items()
             if j != index and cameras[j] is not None]
    if len(views) < min_views:
        return np.zeros(shape, np.float32)
    stack = np.stack(views)  # inf where no point landed
    landed = np.isfinite(stack)
    out = np.zeros(shape, np.float32)
    enough = landed.sum(axis=0) >= min_views
    if where is not None:
        enough &= where
    if not enough.any():
        return out
    sub, valid = np.log(stack[:, enough]), landed[:, enough]
    centre = median_of_valid(sub, valid)
    close = valid & (np.abs(sub - centre) <= agree)
    n_close = close.sum(axis=0)
    mean = np.where(close, sub, 0.0).sum(axis=0) / np.maximum(n_close, 1)
    out[enough] = np.where(n_close >= min_views, np.exp(mean), 0.0)
    return out


def track_log_depths(depth: np.ndarray, tracks: np.ndarray) -> dict[int, float]:
    """Per person track in one frame (`tracks` (H, W) int, 0 = nobody): the median log depth of its pixels."""
    ids = tracks.ravel()
    on = ids > 0
    if not on.any():
        return {}
    logs = np.log(depth.ravel()[on].astype(np.float64))
    order = np.argsort(ids[on], kind="stable")
    keys, starts = np.unique(ids[on][order], return_index=True)
    return {int(k): float(np.median(part)) for k, part in zip(keys, np.split(logs[order], starts[1:]))}


def along_tracks(per_frame: Sequence[Mapping[int, float]], reach: int) -> list[dict[int, float]]:
    """Each track's log depth per frame (`track_log_depths` of every frame) replaced by its median over the
    frames within `reach` of it where the track is seen. Why: a person's depth comes from one ground contact
    per frame, and a frame whose mask lost the legs (the lowest pixel a knee) puts them far off for that
    frame only; their neighbours in time outvote it (people_family(10): per person, the RMS of the
    depth's log scale error 0.05-0.28 -> 0.03-0.22 with reach 3)."""
    out: list[dict[int, float]] = [{} for _ in per_frame]
    seen: dict[int, list[int]] = {}
    for t, tracks in enumerate(per_frame):
        for k in tracks:
            seen.setdefault(k, []).append(t)
    for k, frames in seen.items():
        times = np.array(frames)
        values = np.array([per_frame[t][k] for t in frames])
        for t in frames:
            near = np.abs(times - t) <= reach
            out[t][k] = float(np.median(values[near]))
    return out


def rescale_people(depth: np.ndarray, tracks: np.ndarray, people: np.ndarray, own: Mapping[int, float],
                   target: Mapping[int, float]) -> np.ndarray:
    """depth (H, W) with each track's pixels scaled from its log depth `own` to `target`; the people pixels
    without a track (`people` (H, W) bool, the outline the people stage snapped after tracking) take the
    nearest track's scale."""
    from mcfx.engines.baselines import nearest_valid_fill

    known = (tracks > 0) & people
    if not known.any():
        return depth
    ids = np.where(people, nearest_valid_fill(tracks, known), 0)
    shift = np.zeros(int(ids.max()) + 1)
    for k in own.keys() & target.keys():
        if k < len(shift):
            shift[k] = target[k] - own[k]
    return np.where(ids > 0, depth * np.exp(shift[ids]), depth).astype(np.float32)
