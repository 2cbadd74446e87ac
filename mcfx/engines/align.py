"""Scale alignment of a network's per-frame log depth to the camera solve's units, and over time.

The network predicts log depth up to a per-frame offset (depth up to a global scale). Two ways to fix
that offset:

* ``align_to_parallax``: to the frame's confident parallax depth D_pp (static, non-human pixels), by the
  C-weighted median of log(D_pp) - log_pred. Robust to the outliers D_pp has at depth edges.
* ``align_sequence`` / ``temporal_log_scale``: when a frame has no usable D_pp (the solve refused the
  clip, the inc_3 fallback), chain each frame to its already-aligned predecessors over static pixels,
  either pixel-to-pixel (median log-depth matching) or, when cameras are known, by reprojecting this
  frame's static pixels into the neighbour and comparing depths there.

All offsets are additive in log space: ``aligned = log_pred + log_scale``; depth = exp(aligned).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal, Sequence

import numpy as np

from mcfx.geometry import Camera, backproject, project, relative_pose, transform_points

Method = Literal["parallax", "temporal", "temporal-reprojected", "reference"]


@dataclass(frozen=True)
class Alignment:
    """Additive log-depth offset for one frame, how it was found, and on how many pixels."""

    log_scale: float
    method: Method
    n_pixels: int

    @property
    def scale(self) -> float:
        return float(np.exp(self.log_scale))


def weighted_median(values: np.ndarray, weights: np.ndarray) -> float:
    """Value v minimising sum w_i |x_i - v| (lower weighted median). values, weights: (N,), weights >= 0.

    Example:
        >>> weighted_median(np.array([1.0, 2.0, 10.0]), np.array([1.0, 1.0, 0.1]))
        2.0
    """
    values = np.asarray(values, np.float64).ravel()
    weights = np.asarray(weights, np.float64).ravel()
    keep = weights > 0
    values, weights = values[keep], weights[keep]
    if values.size == 0:
        raise ValueError("weighted_median needs at least one positive weight")
    order = np.argsort(values, kind="stable")
    cumulative = np.cumsum(weights[order])
    return float(values[order][np.searchsorted(cumulative, 0.5 * cumulative[-1])])


def align_to_parallax(
    log_depth: np.ndarray,
    parallax_depth: np.ndarray,
    confidence: np.ndarray,
    human_mask: np.ndarray | None = None,
    *,
    min_confidence: float = 0.1,
    min_pixels: int = 64,
) -> Alignment | None:
    """Offset that best maps ``log_depth`` (H, W) onto D_pp (H, W, 0 = invalid) with weights C (H, W).

    Uses pixels with D_pp > 0, C >= min_confidence and not human. Returns None when fewer than
    ``min_pixels`` such pixels exist (caller falls back to temporal alignment).
    """
    valid = (parallax_depth > 0) & (confidence >= min_confidence) & np.isfinite(log_depth)
    if human_mask is not None:
        valid &= ~human_mask.astype(bool)
    n = int(valid.sum())
    if n < min_pixels:
        return None
    ratio = np.log(parallax_depth[valid].astype(np.float64)) - log_depth[valid].astype(np.float64)
    return Alignment(weighted_median(ratio, confidence[valid]), "parallax", n)


def _sample_nearest(image: np.ndarray, uv: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Values of image (H, W) at pixels uv (N, 2) rounded to the nearest centre; also an inside mask (N,)."""
    h, w = image.shape
    col = np.rint(uv[:, 0]).astype(np.int64)
    row = np.rint(uv[:, 1]).astype(np.int64)
    inside = (col >= 0) & (col < w) & (row >= 0) & (row < h)
    out = np.zeros(len(uv), dtype=image.dtype)
    out[inside] = image[row[inside], col[inside]]
    return out, inside


def temporal_log_scale(
    log_depth: np.ndarray,
    static_mask: np.ndarray,
    neighbour_log_depth: np.ndarray,
    neighbour_static_mask: np.ndarray,
    *,
    camera: Camera | None = None,
    neighbour_camera: Camera | None = None,
    stride: int = 2,
    iterations: int = 3,
) -> tuple[float, int] | None:
    """Offset bringing ``log_depth`` (H, W) into agreement with an already-aligned neighbour (H, W).

    Without cameras: median over pixels static in both frames of (neighbour - this), which assumes
    small motion between the frames. With both cameras: this frame's static pixels (every ``stride``-th)
    are back-projected with the current offset, moved into the neighbour camera and compared with the
    neighbour's depth where they land; the offset is refined ``iterations`` times because translation
    makes the comparison depend on it. Returns (offset, pixels used) or None if too few overlap.
    """
    if camera is None or neighbour_camera is None:
        both = static_mask & neighbour_static_mask & np.isfinite(log_depth) & np.isfinite(neighbour_log_depth)
        n = int(both.sum())
        if n < 16:
            return None
        return float(np.median(neighbour_log_depth[both] - log_depth[both])), n

    sub = (slice(None, None, stride), slice(None, None, stride))
    mask = np.zeros_like(static_mask, dtype=bool)
    mask[sub] = static_mask[sub]
    mask &= np.isfinite(log_depth)
    if mask.sum() < 16:
        return None
    to_neighbour = relative_pose(camera, neighbour_camera)
    offset = 0.0
    # start from pixel-wise matching: exact for pure rotation about a distant scene, close otherwise
    first = temporal_log_scale(log_depth, static_mask, neighbour_log_depth, neighbour_static_mask)
    if first is not None:
        offset = first[0]
    n_used = 0
    for _ in range(iterations):
        depth = np.exp(log_depth + offset)
        points = backproject(np.where(mask, depth, 1.0), camera.K)[mask]
        moved = transform_points(to_neighbour, points)
        uv, z = project(moved, neighbour_camera.K)
        neighbour_log, inside = _sample_nearest(neighbour_log_depth, uv)
        static_there, _ = _sample_nearest(neighbour_static_mask.astype(np.uint8), uv)
        good = inside & (z > 1e-6) & (static_there > 0) & np.isfinite(neighbour_log)
        n_used = int(good.sum())
        if n_used < 16:
            return None
        offset += float(np.median(neighbour_log[good] - np.log(z[good])))
    return offset, n_used


def align_sequence(
    log_depths: Sequence[np.ndarray],
    static_masks: Sequence[np.ndarray],
    anchors: Sequence[Alignment | None] | None = None,
    *,
    cameras: Sequence[Camera] | None = None,
    window: int = 3,
    reference_log_depth: float = 0.0,
    history: Sequence[tuple[np.ndarray, np.ndarray, Camera | None]] = (),
) -> list[Alignment]:
    """Per-frame offsets for a sequence, in order, so that it does not flicker.

    log_depths: N arrays (H, W) of raw network log depth. static_masks: N bool arrays (H, W), True on
    pixels believed static (not people). anchors: per frame an Alignment from ``align_to_parallax`` or
    None; an anchored frame keeps its offset. Every other frame takes the median of the offsets that
    match it to each of the last ``window`` aligned frames (``history`` supplies aligned frames from
    an earlier batch as (aligned_log_depth, static_mask, camera)). A frame with nothing before it is
    put at median log depth ``reference_log_depth`` over its static pixels (method "reference").
    """
    n = len(log_depths)
    anchors = list(anchors) if anchors is not None else [None] * n
    done: list[tuple[np.ndarray, np.ndarray, Camera | None]] = list(history)[-window:]
    out: list[Alignment] = []
    for i in range(n):
        log_i, mask_i = log_depths[i], static_masks[i]
        cam_i = cameras[i] if cameras is not None else None
        alignment = anchors[i]
        if alignment is None and done:
            estimates, counts = [], []
            for prev_log, prev_mask, prev_cam in done[-window:]:
                found = temporal_log_scale(
                    log_i, mask_i, prev_log, prev_mask, camera=cam_i, neighbour_camera=prev_cam
                )
                if found is not None:
                    estimates.append(found[0])
                    counts.append(found[1])
            if estimates:
                method: Method = "temporal-reprojected" if cam_i is not None and done[-1][2] is not None else "temporal"
                alignment = Alignment(float(np.median(estimates)), method, int(sum(counts)))
        if alignment is None:
            pixels = mask_i & np.isfinite(log_i)
            if not pixels.any():
                pixels = np.isfinite(log_i)
            alignment = Alignment(reference_log_depth - float(np.median(log_i[pixels])), "reference", int(pixels.sum()))
        out.append(alignment)
        done.append((log_i + alignment.log_scale, mask_i, cam_i))
        done = done[-window:]
    return out

