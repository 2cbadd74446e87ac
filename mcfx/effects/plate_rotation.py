"""Clean plates for a camera that only rotates or stands still: other frames map onto the target frame
exactly by homographies, so no depth is needed.

A pan's frames s and t are related by x_t ~ K R_t R_s^T K^-1 x_s (`mcfx.rotation_solve`); a static camera
is the identity. For every hole pixel (the target's dilated person mask) the samples of the other frames
that see the background there (inside the source image and outside its own dilated person mask) are
collected, nearest in time first, and their per-pixel median fills the hole: the median rejects what one
source gets wrong (a shadow, a missed limb). Only pixels no frame saw free are inpainted.
`mcfx remove-people` uses it when `mcfx depth` refuses a clip for lack of parallax.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Iterator, Sequence

import cv2
import numpy as np

from mcfx.effects.remove_people import INPAINTED, NOT_HOLE, RemovedFrame, _as_mask, _dilate, _resize_mask


@dataclass(frozen=True)
class RotationPlateParams:
    dilate: int = 3          # grow the target's person mask (masks miss hair and edges)
    source_dilate: int = 5   # ... and each source's, so no edge of a person is copied in
    max_samples: int = 9     # background samples per hole pixel whose median fills it
    window: int = 300        # sources at most this many frames away
    # the first max_samples sources spread evenly over the window, not the nearest: a walker the masks miss
    # in a few frames is then a minority of a pixel's samples and the median rejects them (the nearest
    # frames show them at nearly the same place). With true masks it changes nothing (generated pans and a
    # tripod shot: 29.5 / 33.9 / 54.3 dB -> 29.5 / 34.0 / 53.7). It cannot help a person who stays on one
    # spot and whom the masks miss in most frames (davis2016/breakdance's dancer is copied back as a smear).
    spread: bool = True
    inpaint_radius: int = 5


def source_order(t: int, n: int, window: int, spread: int) -> list[int]:
    """Source frames for target t, within `window` frames: first `spread` of them evenly over the window (so
    each pixel's median sees the clip's whole span), then the rest nearest first."""
    near = sorted((s for s in range(n) if s != t and abs(s - t) <= window), key=lambda s: abs(s - t))
    if spread <= 0 or len(near) <= spread:
        return near
    by_time = sorted(near)
    picks = [by_time[i] for i in np.unique(np.linspace(0, len(by_time) - 1, spread).round().astype(int))]
    return picks + [s for s in near if s not in set(picks)]


def homography(K: np.ndarray, R_target: np.ndarray, R_source: np.ndarray) -> np.ndarray:
    """(3, 3) map of source pixels onto target pixels for a camera that rotated from R_source to R_target
    (world-to-camera rotations, one K)."""
    return K @ R_target @ R_source.T @ np.linalg.inv(K)


def remove_people_rotation(frames: Sequence[np.ndarray], masks: Sequence[np.ndarray], K: np.ndarray,
                           rotations: np.ndarray, params: RotationPlateParams | None = None,
                           indices: Sequence[int] | None = None,
                           holes: Sequence[np.ndarray] | None = None) -> Iterator[RemovedFrame]:
    """Yield a `RemovedFrame` per target index. frames (N, H, W, 3) uint8 at the resolution K describes;
    masks: person masks (any one resolution, True / 255 = person), everyone, so no person is copied from a
    source; holes: the people to remove (default: masks); rotations (N, 3, 3) world-to-camera (all
    identity for a static camera). fill_source holds the nearest source that contributed a sample.

    Only the hole's bounding box is warped, and the sources' "background" masks are kept at the masks'
    own resolution (warped up with the frame's homography), so memory and time do not grow with the
    frame size beyond the hole."""
    params = params or RotationPlateParams()
    n = len(frames)
    H, W = np.asarray(frames[0]).shape[:2]
    mh, mw = _as_mask(masks[0]).shape
    sx, sy = W / mw, H / mh
    up = np.array([[sx, 0, 0.5 * sx - 0.5], [0, sy, 0.5 * sy - 0.5], [0, 0, 1.0]])  # mask pixel -> frame pixel
    radius = max(1, int(round(params.source_dilate / min(sx, sy)))) if params.source_dilate > 0 else 0
    free = [~_dilate(_as_mask(masks[i]), radius) for i in range(n)]  # at mask resolution
    for t in (range(n) if indices is None else indices):
        target = np.asarray(frames[t])
        hole = _dilate(_resize_mask(_as_mask((masks if holes is None else holes)[t]), (W, H)), params.dilate)
        fill_source = np.full((H, W), NOT_HOLE, np.int32)
        if not hole.any():
            yield RemovedFrame(t, target.copy(), hole, fill_source, ())
            continue
        ys, xs = np.nonzero(hole)
        x0, y0 = int(xs.min()), int(ys.min())
        box = (int(xs.max()) - x0 + 1, int(ys.max()) - y0 + 1)
        shift = np.array([[1.0, 0, -x0], [0, 1.0, -y0], [0, 0, 1.0]])  # frame pixel -> box pixel
        by, bx = ys - y0, xs - x0
        samples = np.zeros((params.max_samples, len(ys), 3), np.float32)
        count = np.zeros(len(ys), np.int32)
        fill_source[hole] = INPAINTED
        used = []
        order = source_order(t, n, params.window, params.max_samples if params.spread else 0)
        for s in order:
            if (count >= params.max_samples).all():
                break
            Hs = shift @ homography(K, rotations[t], rotations[s])
            ok = cv2.warpPerspective(free[s].astype(np.uint8), Hs @ up, box, flags=cv2.INTER_NEAREST,
                                     borderValue=0)[by, bx] > 0
            ok &= count < params.max_samples
            if not ok.any():
                continue
            warped = cv2.warpPerspective(np.asarray(frames[s]), Hs, box, flags=cv2.INTER_LINEAR)
            used.append(s)
            samples[count[ok], np.flatnonzero(ok)] = warped[by[ok], bx[ok]]
            first = ok & (count == 0)
            fill_source[ys[first], xs[first]] = s
            count[ok] += 1
        image = target.copy()
        seen = count > 0
        if seen.any():
            stack = np.where(np.arange(params.max_samples)[:, None, None] < count[None, :, None], samples, np.nan)
            image[ys[seen], xs[seen]] = np.clip(np.nanmedian(stack[:, seen], axis=0) + 0.5, 0, 255).astype(np.uint8)
        unseen = np.zeros((H, W), np.uint8)
        unseen[ys[~seen], xs[~seen]] = 1
        if unseen.any():
            image = cv2.inpaint(image, unseen, params.inpaint_radius, cv2.INPAINT_TELEA)
        yield RemovedFrame(t, image, hole, fill_source, tuple(used))
