"""Two simple depth engines that only fill the holes of D_pp: the baselines the weight-free engine must beat.

Both keep every valid parallax pixel as it is and fill the rest (people included, since D_pp is zeroed on
them), so a person takes the depth of whatever surrounds them, usually the wall behind.
"""

from __future__ import annotations

from typing import Sequence

import cv2
import numpy as np
from scipy import ndimage

from mcfx.engines.base import FrameInputs
from mcfx.geometry import transform_points


def fallback_depth(frame: FrameInputs) -> float:
    """A positive depth for frames without any parallax: median sparse-point depth, else 1."""
    if len(frame.sparse_points):
        z = transform_points(frame.camera.world_to_cam, np.asarray(frame.sparse_points, np.float64))[:, 2]
        z = z[z > 0]
        if z.size:
            return float(np.median(z))
    return 1.0


def nearest_valid_fill(depth: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """Each invalid pixel takes the value of the nearest valid pixel (Euclidean). (H, W) -> (H, W)."""
    if valid.all():
        return depth.copy()
    _, (iy, ix) = ndimage.distance_transform_edt(~valid, return_indices=True)
    return depth[iy, ix]


def inpaint_log_depth(depth: np.ndarray, valid: np.ndarray, radius: int = 5) -> np.ndarray:
    """cv2.inpaint (Telea) of log depth, quantised to uint16 over the valid range. (H, W) -> (H, W) float32.

    Quantised because cv2.inpaint on float32 returns garbage in the OpenCV 5 build we use; uint16 over the
    clip's log range keeps steps below 1e-4 in log depth.
    """
    if valid.all():
        return depth.astype(np.float32)
    log_d = np.log(np.where(valid, depth, 1.0))
    lo, hi = float(log_d[valid].min()), float(log_d[valid].max())
    span = max(hi - lo, 1e-6)
    q = np.zeros(depth.shape, np.uint16)
    q[valid] = np.round((log_d[valid] - lo) / span * 65535.0).astype(np.uint16)
    filled = cv2.inpaint(q, (~valid).astype(np.uint8), radius, cv2.INPAINT_TELEA)
    out = np.exp(lo + filled.astype(np.float64) / 65535.0 * span)
    out[valid] = depth[valid]
    return out.astype(np.float32)


def _valid_parallax(frame: FrameInputs) -> np.ndarray:
    d = frame.parallax_depth
    return np.isfinite(d) & (d > 0) & ~frame.human_mask


def _fill(frame: FrameInputs, fill) -> np.ndarray:
    """`fill(frame, valid)` where the frame has some D_pp, else one constant depth."""
    valid = _valid_parallax(frame)
    if not valid.any():
        return np.full(frame.parallax_depth.shape, fallback_depth(frame), np.float32)
    return fill(frame, valid)


class NearestFillEngine:
    """Baseline: nearest valid D_pp pixel everywhere D_pp is missing."""

    name = "nearest"

    def prepare(self, frames: Sequence[FrameInputs]) -> None:
        """Nothing is estimated per clip."""

    def predict(self, frames: Sequence[FrameInputs]) -> list[np.ndarray]:
        return [_fill(f, lambda f, valid: nearest_valid_fill(f.parallax_depth.astype(np.float32), valid))
                for f in frames]


class InpaintEngine:
    """Baseline: plain (Telea) inpainting of log D_pp."""

    name = "inpaint"

    def __init__(self, radius: int = 5) -> None:
        self.radius = radius

    def prepare(self, frames: Sequence[FrameInputs]) -> None:
        """Nothing is estimated per clip."""

    def predict(self, frames: Sequence[FrameInputs]) -> list[np.ndarray]:
        return [_fill(f, lambda f, valid: inpaint_log_depth(f.parallax_depth, valid, self.radius)) for f in frames]
