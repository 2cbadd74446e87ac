"""People found as what the static scene seen from other frames does not explain.

The frames 10, 20 and 30 before and after frame t, each moved into t's view with the solved cameras and its
static depth (the parallax stage's confident D_pp, holes filled from the nearest known depth), show the
static scene as t should see it. Where three or more of them agree on a colour and frame t shows another,
something in t is not static scene: a person walking, one the detector and the epipolar test missed (small,
far, side-on, or walking along the epipolar lines, where C_ep cannot see them). Ten frames and more apart a
walker has moved off their place, so the others show the background there; their own people are left out
of what they show, and a person they missed lands somewhere else in each of them and is outvoted.

The same test fills remove-people's holes (`mcfx.effects.remove_people`: `unexplained_by_views` on its
GPU renders); here the frames are splatted on the CPU at `scale` of the working resolution, so the people
stage needs no OpenGL context.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache
from typing import Sequence

import cv2
import numpy as np

from mcfx.engines.baselines import nearest_valid_fill
from mcfx.engines.temporal import median_of_valid, static_points
from mcfx.geometry import Camera, relative_pose, scale_intrinsics
from mcfx.parallel import map_ordered
from mcfx.people.base import Person


def unexplained_by_views(frame: np.ndarray, colors: list[np.ndarray], valid: list[np.ndarray], where: np.ndarray,
                         threshold: float) -> np.ndarray:
    """(h, w) bool: pixels of `where` seen by >= 3 views of the static scene (`colors` (h, w, 3), `valid`
    (h, w) bool) that agree among themselves (median deviation under threshold / 2) while the frame differs
    from their median by more than `threshold` (mean over the channels, 8-bit levels)."""
    out = np.zeros(where.shape, bool)
    ok = np.stack(valid) & where[None]
    counted = ok.sum(0) >= 3
    if not counted.any():
        return out
    sel = np.stack(colors).astype(np.float32)[:, counted]  # (S, M, 3)
    v = ok[:, counted]
    med = median_of_valid(sel, v)  # (M, 3)
    spread = median_of_valid(np.abs(sel - med[None]).mean(-1), v)
    differs = np.abs(frame[counted].astype(np.float32) - med).mean(-1) > threshold
    out[counted] = differs & (spread < threshold / 2)
    return out


def filled_depth(depth: np.ndarray) -> np.ndarray | None:
    """(H, W) z-depth with its holes (<= 0) taken from the nearest known pixel; None when nothing is known."""
    known = depth > 0
    return nearest_valid_fill(depth, known) if known.any() else None


def splat_view(image: np.ndarray, depth: np.ndarray, cam_from: Camera, cam_to: Camera,
               exclude: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Frame `image` (H, W, 3) with z-depth `depth` (H, W, > 0) seen from cam_to (same size and intrinsics
    scale): (colour (H, W, 3) uint8, valid (H, W) bool). Each pixel lands on the 2x2 pixels around its
    projection (no cracks where the surface comes nearer) and the nearest one wins; `exclude` (H, W) bool
    pixels are not moved (people: what is behind them stays unseen)."""
    h, w = depth.shape
    keep = (depth > 0) & np.isfinite(depth) if exclude is None else (depth > 0) & np.isfinite(depth) & ~exclude
    ys, xs = np.nonzero(keep)  # the order `static_points` unprojects them in
    pts = static_points(depth, cam_from, keep).xyz  # float32 all through: np.minimum.at takes a slow path
    # when the buffer's and the values' types differ
    T = relative_pose(cam_from, cam_to).astype(np.float32)
    X, Y, Z = T[:3, :3] @ pts + T[:3, 3:]
    ahead = Z > 1e-6
    X, Y, Z, ys, xs = X[ahead], Y[ahead], Z[ahead], ys[ahead], xs[ahead]
    Kt = cam_to.K.astype(np.float32)
    u, v = Kt[0, 0] * X / Z + Kt[0, 2], Kt[1, 1] * Y / Z + Kt[1, 2]
    u0, v0 = np.floor(u).astype(np.int32), np.floor(v).astype(np.int32)
    uu = (u0[:, None] + np.array([0, 1, 0, 1], np.int32)).ravel()  # the 2x2 pixels around each projection
    vv = (v0[:, None] + np.array([0, 0, 1, 1], np.int32)).ravel()
    inside = (uu >= 0) & (uu < w) & (vv >= 0) & (vv < h)
    cells = vv[inside] * w + uu[inside]
    src = np.flatnonzero(inside) // 4
    # nearest surface first; on one surface (depths within a fraction of a percent) the nearest projection
    off = (uu[inside] - u[src]) ** 2 + (vv[inside] - v[src]) ** 2
    depths = (Z[src] * (1 + 1e-3 * off)).astype(np.float32)
    zbuf = np.full(h * w, np.inf, np.float32)
    np.minimum.at(zbuf, cells, depths)
    win = depths <= zbuf[cells]
    color = np.zeros((h * w, 3), np.uint8)
    color[cells[win]] = image[ys[src[win]], xs[src[win]]]
    return color.reshape(h, w, 3), np.isfinite(zbuf).reshape(h, w)


def shadow_like(frame: np.ndarray, background: np.ndarray, darkest: float = 0.25, lightest: float = 0.9,
                spread: float = 0.12) -> np.ndarray:
    """(h, w) bool: pixels where the frame looks like the background (h, w, 3) in shadow: every channel scaled
    by about the same factor in [darkest, lightest] (a cast shadow dims the light, not the colour). A walker's
    contact shadow moves with them and differs from the background, but is floor, not person."""
    ratio = (frame.astype(np.float32) + 1.0) / (background.astype(np.float32) + 1.0)
    lo, hi = ratio.min(-1), ratio.max(-1)
    return (lo >= darkest) & (hi <= lightest) & (hi - lo <= spread)


@dataclass(frozen=True)
class ViewsParams:
    """offsets: frames this far before and after t are moved into it (the nearest `sources` of them that have
    a camera); at least three are needed. threshold: colour difference (8-bit levels) from which the frame
    disagrees with their consensus, as remove-people's `grow_threshold` (chosen there on
    `synth.people_family`). scale: resolution of the test relative to the working frames. min_area: least
    region apart from the people found, as a fraction of the frame (a person 40 px tall at 512x288 covers
    about 0.4 %). grow_px: how far from a person found their mask grows onto what is unexplained (their
    missed limbs and outline), at the working resolution; 0 = no growing."""

    offsets: tuple[int, ...] = (10, 20, 30)
    sources: int = 4
    threshold: float = 20.0
    scale: float = 0.5
    min_area: float = 0.002
    grow_px: int = 32  # 16 / 32 / 64 on the tune half: mask IoU 0.8492 / 0.8504 / 0.8506 (docs/people.md)


def unexplained_maps(frames: Sequence[np.ndarray], depths: Sequence[np.ndarray | None], cameras: Sequence,
                     people: Sequence[np.ndarray], params: ViewsParams = ViewsParams(), threads: int = 1,
                     on_frame=None) -> list[np.ndarray | None]:
    """Per frame, (h, w) bool at `scale` of the frames: the pixels outside the people found that the static
    scene of other frames does not explain (shadows left out, specks opened away); None where fewer than
    three other frames can be moved into it.

    frames: (H, W, 3) uint8; depths: static z-depth per frame (0 = unknown) or None; cameras: Camera or None
    per frame; people: (H, W) bool per frame, the people found so far (left out of every view)."""
    n = len(frames)
    H, W = np.asarray(frames[0]).shape[:2]
    w, h = max(1, int(round(W * params.scale))), max(1, int(round(H * params.scale)))

    @lru_cache(maxsize=2 * max(params.offsets, default=0) + 4 * max(threads, 1) + 1)  # each frame prepared once
    def small(t: int):
        d = depths[t]
        if d is None or cameras[t] is None:
            return None
        d = filled_depth(cv2.resize(np.asarray(d, np.float32), (w, h), interpolation=cv2.INTER_NEAREST))
        if d is None:
            return None
        img = cv2.resize(np.asarray(frames[t]), (w, h), interpolation=cv2.INTER_AREA)
        person = cv2.resize(np.asarray(people[t], np.uint8), (w, h), interpolation=cv2.INTER_AREA) > 0
        margin = cv2.dilate(person.astype(np.uint8), np.ones((5, 5), np.uint8)) > 0  # what it shows of others
        cam = cameras[t]
        return img, d, person, margin, Camera(scale_intrinsics(cam.K, w / W, h / H), cam.world_to_cam)

    def one(t: int) -> np.ndarray | None:
        me = small(t)
        if me is None:
            return None
        others = [s for d in params.offsets for s in (t - d, t + d) if 0 <= s < n and cameras[s] is not None
                  and depths[s] is not None][:params.sources]
        views = [v for v in (small(s) for s in others) if v is not None]
        if len(views) < 3:
            return None
        img, _, person, _, cam = me
        colors, valid = [], []
        for s_img, s_depth, _, s_margin, s_cam in views:
            c, ok = splat_view(s_img, s_depth, s_cam, cam, exclude=s_margin)
            colors.append(c)
            valid.append(ok)
        found = unexplained_by_views(img, colors, valid, ~person, params.threshold)
        if found.any():
            ok = np.stack(valid)
            med = median_of_valid(np.stack(colors).astype(np.float32)[:, found], ok[:, found])
            found[found] = ~shadow_like(img[found], med)
        return cv2.morphologyEx(found.astype(np.uint8), cv2.MORPH_OPEN, np.ones((3, 3), np.uint8)) > 0

    out = []
    for m in map_ordered(one, range(n), threads):
        out.append(m)
        if on_frame is not None:
            on_frame()
    return out


def regions_apart(unexplained: np.ndarray | None, people: np.ndarray, params: ViewsParams = ViewsParams()
                  ) -> tuple[Person, ...]:
    """The connected parts of one frame's unexplained map (h, w) that stay apart from the people found
    (H, W) bool (beyond 2 px of the map's grid) and cover `min_area` of the frame, as `Person`s (source
    "views") at the people's resolution: people nobody found. (Parts touching someone are their limbs and
    outline, `grown_onto_unexplained`; looking there again with the detector found no one more on
    `people_family` member 1, where walkers pass each other.)"""
    if unexplained is None or not unexplained.any():
        return ()
    H, W = people.shape
    h, w = unexplained.shape
    near = cv2.resize(people.astype(np.uint8), (w, h), interpolation=cv2.INTER_AREA) > 0
    near = cv2.dilate(near.astype(np.uint8), np.ones((5, 5), np.uint8)) > 0
    closed = cv2.morphologyEx(unexplained.astype(np.uint8), cv2.MORPH_CLOSE, np.ones((5, 5), np.uint8))
    count, parts, stats, _ = cv2.connectedComponentsWithStats(closed, connectivity=8)
    touching = np.zeros(count, bool)
    touching[np.unique(parts[near & (closed > 0)])] = True
    out = []
    for k in range(1, count):
        if not touching[k] and stats[k, cv2.CC_STAT_AREA] >= params.min_area * h * w:
            part = cv2.resize((parts == k).astype(np.uint8), (W, H), interpolation=cv2.INTER_NEAREST) > 0
            out.append(Person(mask=part, score=1.0, source="views"))
    return tuple(out)


def grown_onto_unexplained(mask: np.ndarray, unexplained: np.ndarray | None, radius: int) -> np.ndarray:
    """The people mask (H, W) bool grown onto the unexplained pixels (map (h, w), upsampled) that lie within
    `radius` px of it and connect to it: the limbs, feet and outline a detector's mask left out."""
    if unexplained is None or radius <= 0 or not mask.any() or not unexplained.any():
        return mask
    H, W = mask.shape
    up = cv2.resize(unexplained.astype(np.uint8), (W, H), interpolation=cv2.INTER_NEAREST) > 0
    disk = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * radius + 1,) * 2)
    reach = cv2.dilate(mask.astype(np.uint8), disk) > 0
    candidates = (up & reach & ~mask).astype(np.uint8)
    count, parts = cv2.connectedComponents(candidates | mask.astype(np.uint8), connectivity=8)
    joined = np.zeros(count, bool)
    joined[np.unique(parts[mask])] = True
    joined[0] = False
    return mask | (joined[parts] & (candidates > 0))
