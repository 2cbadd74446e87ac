"""A soft matte of the people masks for compositors (`people/alpha/%05d.png`).

A colour guided filter (He, Sun and Tang, "Guided Image Filtering") of the binary mask, guided by the
frame: its output is locally an affine function of the colours, so where the mask's boundary lies on a
colour edge the matte stays hard (a sharp step on the edge), and where it crosses uniform colour (where
the detector's outline is a guess) the matte ramps smoothly across the window. The matte is clipped to
[0, 1]; only a band around the boundary changes. matte >= 0.5 is returned too, but it is not used as the
mask: on a generated pan's pipeline masks it moved IoU by +0.01-0.02 only (radius 3-8), less than not
dilating the masks at all (+0.07) — snapping masks to edges needs a colour model (issue 12).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np


@dataclass(frozen=True)
class RefineParams:
    """radius: guided-filter window radius (px at working resolution), also how far a boundary may move.
    eps: regularisation (colours in [0, 1]): larger = smoother, less edge-following."""

    radius: int = 4
    eps: float = 1e-3


def _box(x: np.ndarray, r: int) -> np.ndarray:
    return cv2.boxFilter(x, -1, (2 * r + 1, 2 * r + 1), normalize=True, borderType=cv2.BORDER_REFLECT)


def _solve_symmetric3(v: dict, rhs: np.ndarray) -> np.ndarray:
    """Per-pixel solution of S x = rhs for symmetric 3x3 S given by its upper entries v[a, b] (H, W) and
    rhs (H, W, 3), by the adjugate: ~10x faster than batched np.linalg.solve on millions of tiny systems."""
    a, b, c, d, e, f = v[0, 0], v[0, 1], v[0, 2], v[1, 1], v[1, 2], v[2, 2]
    c00, c01, c02 = d * f - e * e, c * e - b * f, b * e - c * d
    c11, c12, c22 = a * f - c * c, b * c - a * e, a * d - b * b
    det = a * c00 + b * c01 + c * c02
    r0, r1, r2 = rhs[..., 0], rhs[..., 1], rhs[..., 2]
    return np.stack([c00 * r0 + c01 * r1 + c02 * r2, c01 * r0 + c11 * r1 + c12 * r2,
                     c02 * r0 + c12 * r1 + c22 * r2], axis=-1) / det[..., None]


def guided_filter(guide: np.ndarray, src: np.ndarray, radius: int, eps: float) -> np.ndarray:
    """Colour guided filter: guide (H, W, 3) uint8 RGB, src (H, W) float -> (H, W) float32."""
    I = guide.astype(np.float32) / 255.0
    p = src.astype(np.float32)
    mean_I = np.stack([_box(I[..., c], radius) for c in range(3)], axis=-1)
    mean_p = _box(p, radius)
    cov_Ip = np.stack([_box(I[..., c] * p, radius) for c in range(3)], axis=-1) - mean_I * mean_p[..., None]
    v = {}
    for a in range(3):
        for b in range(a, 3):
            v[a, b] = _box(I[..., a] * I[..., b], radius) - mean_I[..., a] * mean_I[..., b] + (eps if a == b else 0.0)
    coef = _solve_symmetric3(v, cov_Ip)  # (H, W, 3)
    offset = mean_p - np.einsum("hwc,hwc->hw", coef, mean_I)
    mean_coef = np.stack([_box(coef[..., c], radius) for c in range(3)], axis=-1)
    return np.einsum("hwc,hwc->hw", mean_coef, I) + _box(offset, radius)


def refine_mask(image: np.ndarray, mask: np.ndarray, params: RefineParams = RefineParams()
                ) -> tuple[np.ndarray, np.ndarray]:
    """(soft matte (H, W) float32 in [0, 1], refined mask (H, W) bool) of one frame's person mask.

    Outside a band of `radius + 1` px around the mask's boundary the matte is the mask itself."""
    m = mask.astype(bool)
    if not m.any():
        return np.zeros(m.shape, np.float32), m.copy()
    k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * params.radius + 3,) * 2)
    band = cv2.dilate(m.astype(np.uint8), k).astype(bool) & ~cv2.erode(m.astype(np.uint8), k).astype(bool)
    ys, xs = np.nonzero(band)
    pad = 2 * params.radius + 2
    y0, y1 = max(0, ys.min() - pad), min(m.shape[0], ys.max() + pad + 1)
    x0, x1 = max(0, xs.min() - pad), min(m.shape[1], xs.max() + pad + 1)
    alpha = m.astype(np.float32)
    filtered = np.clip(guided_filter(image[y0:y1, x0:x1], m[y0:y1, x0:x1].astype(np.float32),
                                     params.radius, params.eps), 0.0, 1.0)
    sub = band[y0:y1, x0:x1]
    alpha[y0:y1, x0:x1][sub] = filtered[sub]
    return alpha, alpha >= 0.5
