"""Motion source: people found as person-sized regions that violate the epipolar constraint.

A static scene point seen by a moving camera flows along its epipolar line; a moving person does not. The
parallax stage measures this as C_ep = max(0, 1 - (d_ep / e_t)^2), e_t = 2 px (official spec 3.2), where d_ep
is the distance of the flowed point to its epipolar line. Connected regions of low C_ep that are the size and
shape of a person are returned as people. This catches moving people a detector misses; it cannot see people
who stand still (they obey the constraint). Flow also fails on static surfaces (repetitive stripes, plain
walls), which then break the constraint too and persist like a person; with cameras and depth at hand, a
region whose pixels reappear a few frames later where the static scene around it would put them is such a
failure, not a person, and is dropped (`explained_by_static_scene`). Without camera translation C_ep is undefined; `FlowMotionSource`
then explains the flow by one homography instead (static or panning camera).

Inputs are plain arrays: per-frame C_ep maps (H, W) float32 in [0, 1], NaN where unknown.
`epipolar_confidence_from_flow` computes C_ep from a flow field and a fundamental matrix; `fit_fundamental` estimates F
from the flow alone (RANSAC); `flow_confidence_maps` builds per-frame maps from these for clips without a camera
solve.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import cv2
import numpy as np

from mcfx.errors import McfxError
from mcfx.parallel import map_ordered
from mcfx.people.base import PeopleContext, Person, SourceResult

EPIPOLAR_T = 2.0  # e_t of the official code, px


def epipolar_confidence_from_flow(flow: np.ndarray, F: np.ndarray, e_t: float = EPIPOLAR_T) -> np.ndarray:
    """C_ep (H, W) float32 of a flow field (H, W, 2) ref -> src under F (3, 3) with x_src^T F x_ref = 0."""
    h, w = flow.shape[:2]
    v, u = np.mgrid[0:h, 0:w].astype(np.float64)
    p1 = np.stack([u, v, np.ones_like(u)], axis=-1)
    lines = p1 @ np.asarray(F, np.float64).T  # l2 = F p1 per pixel
    p2 = p1.copy()
    p2[..., 0] += flow[..., 0]
    p2[..., 1] += flow[..., 1]
    d = np.abs(np.sum(p2 * lines, axis=-1)) / (np.hypot(lines[..., 0], lines[..., 1]) + 1e-8)
    return np.maximum(0.0, 1.0 - (d / e_t) ** 2).astype(np.float32)


def fit_fundamental(flow: np.ndarray, step: int = 8, threshold: float = 1.0, seed: int = 0,
                    homography_share: float = 0.8) -> np.ndarray | None:
    """F (3, 3) of the dominant (background) motion in a flow field (H, W, 2), by RANSAC on a pixel grid.

    Returns None when the fit fails or the motion has too little parallax to define F: a share
    `homography_share` of the points fits one homography (static or purely rotating camera, distant or
    planar scene).
    """
    h, w = flow.shape[:2]
    v, u = np.mgrid[step // 2:h:step, step // 2:w:step]
    p1 = np.stack([u.ravel(), v.ravel()], axis=-1).astype(np.float64)
    p2 = p1 + flow[v.ravel(), u.ravel()].astype(np.float64)
    inside = (p2[:, 0] >= 0) & (p2[:, 0] < w) & (p2[:, 1] >= 0) & (p2[:, 1] < h)
    p1, p2 = p1[inside], p2[inside]
    if len(p1) < 50:
        return None
    cv2.setRNGSeed(seed)
    Hm, h_in = cv2.findHomography(p1, p2, cv2.RANSAC, threshold)
    F, f_in = cv2.findFundamentalMat(p1, p2, cv2.FM_RANSAC, threshold, 0.999)
    if F is None or F.shape != (3, 3):
        return None
    # When one homography explains most points, F is undetermined (no parallax, or a planar scene): any
    # epipole fits, and RANSAC would pick one that also explains the moving people.
    if Hm is not None and h_in.sum() >= homography_share * len(p1):
        return None
    return F


def homography_confidence(flow: np.ndarray, step: int = 8, threshold: float = 1.0, e_t: float = EPIPOLAR_T,
                          seed: int = 0) -> np.ndarray | None:
    """The no-parallax analogue of C_ep: max(0, 1 - (d_H / e_t)^2), d_H = |p + flow - H p| for the dominant
    homography H of the flow (static or rotating camera, or a planar scene). (H, W) float32, or None."""
    h, w = flow.shape[:2]
    v, u = np.mgrid[step // 2:h:step, step // 2:w:step]
    p1 = np.stack([u.ravel(), v.ravel()], axis=-1).astype(np.float64)
    p2 = p1 + flow[v.ravel(), u.ravel()].astype(np.float64)
    cv2.setRNGSeed(seed)
    Hm, _ = cv2.findHomography(p1, p2, cv2.RANSAC, threshold)
    if Hm is None:
        return None
    vv, uu = np.mgrid[0:h, 0:w].astype(np.float64)
    q = np.stack([uu, vv, np.ones_like(uu)], axis=-1) @ Hm.T
    pred = q[..., :2] / q[..., 2:3]
    d = np.hypot(uu + flow[..., 0] - pred[..., 0], vv + flow[..., 1] - pred[..., 1])
    return np.maximum(0.0, 1.0 - (d / e_t) ** 2).astype(np.float32)


@dataclass(frozen=True)
class MotionSource:
    """Person-sized connected regions of low epipolar confidence.

    threshold: C_ep below this is a violation (0.5 <=> d_ep > 1.4 px).
    min_area, max_area: region area limits as fractions of the frame.
    min_fill: region area / bounding-box area (rejects thin flow-failure streaks along edges).
    max_border_span: regions lying along an image border for more than this fraction of its length are
        dropped (the strip that leaves the view as the camera pans has no flow and so no C_ep).
    smooth_px: radius of the open/close that removes speckle and fills holes.
    """

    threshold: float = 0.5
    min_area: float = 0.004
    max_area: float = 0.5
    min_fill: float = 0.25
    max_border_span: float = 0.8
    smooth_px: int = 3
    scene_gap: int = 3            # frames between the two views of the static-scene test
    scene_ratio: float = 3.0      # region explained when its warp error <= this x the ring's + 2 ...
    scene_max_error: float = 8.0  # ... and <= this (grey levels)
    name: str = "motion"

    def detect(self, frames: Sequence[np.ndarray], context: PeopleContext) -> SourceResult:
        maps = context.epipolar_confidence
        if maps is None:
            raise McfxError("the motion people source needs epipolar confidence maps",
                            "run the parallax stage first, or leave the motion source out")
        if len(maps) != len(frames):
            raise ValueError(f"{len(maps)} C_ep maps for {len(frames)} frames")
        h, w = frames[0].shape[:2]
        check = context.cameras is not None and context.scene_depth is not None
        grey = grey_frames(frames) if check else None

        def one(t: int) -> tuple[Person, ...]:
            regions = motion_regions(maps[t], self) if maps[t] is not None else []
            if check:
                regions = [(m, s) for m, s in regions if not explained_by_static_scene(
                    m, t, grey, context.cameras, context.scene_depth, self.scene_gap, self.scene_ratio,
                    self.scene_max_error)]
            return tuple(Person(mask=m, score=s, source=self.name) for m, s in regions)

        people = list(map_ordered(one, range(len(maps)), context.threads))
        return SourceResult(self.name, tuple(people), h, w, scene_checked=check)


def motion_regions(c_ep: np.ndarray, params: MotionSource = MotionSource()) -> list[tuple[np.ndarray, float]]:
    """Person-sized regions of one C_ep map (H, W) float32 (NaN = unknown).

    Returns [(mask (H, W) bool, score in [0, 1])], score = mean violation 1 - C_ep inside the region.
    """
    c = np.asarray(c_ep, np.float32)
    h, w = c.shape
    known = np.isfinite(c)
    low = known & (np.nan_to_num(c, nan=1.0) < params.threshold)
    r = params.smooth_px
    if r > 0:
        disk = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1))
        low8 = cv2.morphologyEx(low.astype(np.uint8), cv2.MORPH_OPEN, disk)
        low8 = cv2.morphologyEx(low8, cv2.MORPH_CLOSE, disk)
    else:
        low8 = low.astype(np.uint8)
    n, comp, stats, _ = cv2.connectedComponentsWithStats(low8, connectivity=8)
    out = []
    for k in range(1, n):
        area = stats[k, cv2.CC_STAT_AREA]
        bw, bh = stats[k, cv2.CC_STAT_WIDTH], stats[k, cv2.CC_STAT_HEIGHT]
        if not (params.min_area * h * w <= area <= params.max_area * h * w):
            continue
        if area < params.min_fill * bw * bh:
            continue
        mask = comp == k
        if max(mask[:, 0].sum(), mask[:, -1].sum()) > params.max_border_span * h or \
                max(mask[0].sum(), mask[-1].sum()) > params.max_border_span * w:
            continue
        inside = np.nan_to_num(c[mask], nan=1.0)
        out.append((mask, float(np.clip(1.0 - inside.mean(), 0.0, 1.0))))
    return out


def grey_frames(frames: Sequence[np.ndarray]) -> Sequence[np.ndarray]:
    """(H, W) uint8 grey versions of RGB frames, for `explained_by_static_scene`, each converted when asked for
    (a list for a long clip would hold 0.15 MB a frame)."""
    from mcfx.workspace import FrameSequence

    return FrameSequence(len(frames), lambda i: cv2.cvtColor(np.asarray(frames[i]), cv2.COLOR_RGB2GRAY))


def explained_by_static_scene(mask: np.ndarray, t: int, grey: Sequence[np.ndarray], cameras: Sequence,
                              scene_depth: Sequence[np.ndarray | None], gap: int = 3, ratio: float = 3.0,
                              max_error: float = 8.0, ring_px: int = 8) -> bool:
    """Whether region `mask` (H, W) bool of frame t is static scene whose flow failed, not a moving person.

    The region is moved `gap` frames on (back, at the clip's end) as if it were the surface around it (a
    plane fitted to the confident D_pp in a ring around it), and the ring by its own D_pp. A static surface lands
    where the scene around it does: its mean absolute grey error is at most `ratio` x the ring's + 2 grey
    levels, and never above `max_error`. A person has moved. Measured: moving people
    (generated walkers, the bedroom children) 9.5-82 grey levels, flow-failure regions on the bedroom's
    striped wall 0.6-4.4, while rings around walkers (occlusions at their edges) reached 44, hence the
    cap. False when the test cannot be made (no depth around the region, no second frame).
    """
    n = len(grey)
    s = t + gap if t + gap < n else t - gap
    depth = scene_depth[t]
    if s < 0 or depth is None or cameras[t] is None or cameras[s] is None:
        return False
    kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * ring_px + 1, 2 * ring_px + 1))
    ring = cv2.dilate(mask.astype(np.uint8), kernel).astype(bool) & ~mask & (depth > 0)
    if ring.sum() < 50:
        return False
    grey_t, grey_s = grey[t].astype(np.float32), grey[s].astype(np.float32)
    e_region = _warp_error(mask, _surface_depth(ring, depth), grey_t, grey_s, cameras[t], cameras[s])
    e_ring = _warp_error(ring, depth, grey_t, grey_s, cameras[t], cameras[s])
    if not (np.isfinite(e_region) and np.isfinite(e_ring)):
        return False
    return e_region <= min(ratio * e_ring + 2.0, max_error)


def _surface_depth(ring: np.ndarray, depth: np.ndarray) -> np.ndarray:
    """(H, W) depth of the plane through the ring's D_pp: inverse depth is affine in the pixel coordinates
    for a plane, so fit 1/z = a u + b v + c (least squares, refit on the better half of the residuals)."""
    h, w = depth.shape
    ys, xs = np.nonzero(ring)
    A = np.stack([xs / w, ys / h, np.ones(len(xs))], axis=1)
    inv = 1.0 / depth[ys, xs].astype(np.float64)
    coef = np.linalg.lstsq(A, inv, rcond=None)[0]
    res = np.abs(A @ coef - inv)
    keep = res <= np.median(res)
    if keep.sum() >= 3:
        coef = np.linalg.lstsq(A[keep], inv[keep], rcond=None)[0]
    v, u = np.mgrid[0:h, 0:w]
    plane = coef[0] * u / w + coef[1] * v / h + coef[2]
    fallback = 1.0 / float(np.median(depth[ring]))
    return 1.0 / np.where(plane > 1e-6, plane, fallback)


def _warp_error(pixels: np.ndarray, depth: np.ndarray, grey_t: np.ndarray, grey_s: np.ndarray, cam_t, cam_s) -> float:
    """Mean |grey_t - grey_s| over `pixels` of frame t moved into frame s at `depth` (NaN when fewer than 20
    land inside frame s)."""
    from mcfx.geometry import backproject, project, relative_pose, transform_points

    h, w = grey_t.shape
    ys, xs = np.nonzero(pixels)
    pts = backproject(depth, cam_t.K)[ys, xs]
    uv, z = project(transform_points(relative_pose(cam_t, cam_s), pts), cam_s.K)
    ok = (z > 1e-9) & (uv[:, 0] >= 0) & (uv[:, 0] <= w - 1) & (uv[:, 1] >= 0) & (uv[:, 1] <= h - 1)
    if ok.sum() < 20:
        return float("nan")
    u, v = uv[ok, 0], uv[ok, 1]
    x0, y0 = np.minimum(u.astype(int), w - 2), np.minimum(v.astype(int), h - 2)
    fx, fy = u - x0, v - y0  # bilinear sampling (cv2.remap limits maps to < 32767 rows)
    sampled = ((1 - fy) * ((1 - fx) * grey_s[y0, x0] + fx * grey_s[y0, x0 + 1])
               + fy * ((1 - fx) * grey_s[y0 + 1, x0] + fx * grey_s[y0 + 1, x0 + 1]))
    return float(np.mean(np.abs(sampled - grey_t[ys[ok], xs[ok]])))


def flow_confidence_maps(frames: Sequence[np.ndarray], backend=None, gap: int = 2,
                         on_frame=None) -> list[np.ndarray]:
    """C_ep-like maps (H, W) float32 for clips without a camera solve, one per frame.

    Each frame's flow to the frame `gap` ahead (behind, at the end) is explained by the dominant motion: F
    fitted by RANSAC when the flow has parallax (`fit_fundamental`), else one homography (static or panning
    camera, `homography_confidence`). Pixels the model does not explain get low values, as with C_ep.
    backend: a FlowBackend (default DISFlow("medium")); on_frame: called once per frame (progress).
    """
    from mcfx.flow import DISFlow

    backend = backend or DISFlow("medium")
    n = len(frames)
    maps = []
    for t in range(n):
        s = t + gap if t + gap < n else max(0, t - gap)
        if s == t:
            maps.append(np.ones(frames[t].shape[:2], np.float32))
            continue
        flow = backend.flow(frames[t], frames[s])
        F = fit_fundamental(flow)
        c = epipolar_confidence_from_flow(flow, F) if F is not None else homography_confidence(flow)
        maps.append(c if c is not None else np.ones(flow.shape[:2], np.float32))
        if on_frame is not None:
            on_frame()
    return maps


@dataclass(frozen=True)
class FlowMotionSource:
    """The motion source for clips without cameras (no parallax stage): regions the flow's dominant motion
    does not explain (`flow_confidence_maps`), found as in `MotionSource`. Its maps are single-pair, so the
    default threshold 0.5 applies. Combined like the motion source (same name)."""

    regions: MotionSource = MotionSource()
    gap: int = 2
    name: str = "motion"

    def detect(self, frames: Sequence[np.ndarray], context: PeopleContext) -> SourceResult:
        maps = flow_confidence_maps(frames, gap=self.gap, on_frame=context.on_frame)
        return self.regions.detect(frames, PeopleContext(epipolar_confidence=maps, fps=context.fps))
