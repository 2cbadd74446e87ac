"""Optical flow behind one small interface, plus the forward-backward consistency check.

A flow field is (H, W, 2) float32 (dx, dy): pixel (u, v) of image a moves to (u + dx, v + dy) in image b.
The default backend is OpenCV's DIS on grey images. A learned model can be added later by implementing
`FlowBackend.flow`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import cv2
import numpy as np

from mcfx.geometry import pixel_grid

# OpenCV 5 ships ULTRAFAST / FAST / MEDIUM only. "fine" is configured by hand: full-resolution finest scale,
# denser patches and more descent iterations (slower, sharper on small structures).
_PRESETS = {
    "ultrafast": cv2.DISOPTICAL_FLOW_PRESET_ULTRAFAST,
    "fast": cv2.DISOPTICAL_FLOW_PRESET_FAST,
    "medium": cv2.DISOPTICAL_FLOW_PRESET_MEDIUM,
}
PRESETS = (*_PRESETS, "fine")


@runtime_checkable
class FlowBackend(Protocol):
    """Anything that computes dense flow from image a to image b."""

    def flow(self, rgb_a: np.ndarray, rgb_b: np.ndarray) -> np.ndarray:
        """rgb_a, rgb_b: (H, W, 3) uint8 RGB (or (H, W) grey). Returns (H, W, 2) float32 (dx, dy) a -> b."""
        ...


def to_grey(image: np.ndarray) -> np.ndarray:
    """(H, W) uint8 grey from (H, W, 3) uint8 RGB, (H, W) uint8, or float images in [0, 1]."""
    img = np.asarray(image)
    if img.dtype != np.uint8:
        img = np.clip(np.rint(img.astype(np.float32) * 255.0), 0, 255).astype(np.uint8)
    if img.ndim == 3:
        img = cv2.cvtColor(np.ascontiguousarray(img[..., :3]), cv2.COLOR_RGB2GRAY)
    if img.ndim != 2:
        raise ValueError(f"expected an (H, W, 3) or (H, W) image, got shape {image.shape}")
    return np.ascontiguousarray(img)


@dataclass(frozen=True)
class DISFlow:
    """OpenCV DIS optical flow on grey images.

    preset: "ultrafast", "fast", "medium" (OpenCV presets) or "fine" (hand-configured, see `_create`).
    """

    preset: str = "medium"

    def __post_init__(self) -> None:
        if self.preset not in PRESETS:
            raise ValueError(f"unknown DIS preset {self.preset!r}; choose one of {PRESETS}")

    def _create(self) -> cv2.DISOpticalFlow:
        if self.preset in _PRESETS:
            return cv2.DISOpticalFlow_create(_PRESETS[self.preset])
        dis = cv2.DISOpticalFlow_create(cv2.DISOPTICAL_FLOW_PRESET_MEDIUM)
        dis.setFinestScale(0)
        dis.setPatchSize(8)
        dis.setPatchStride(3)
        dis.setGradientDescentIterations(25)
        dis.setVariationalRefinementIterations(10)
        return dis

    def flow(self, rgb_a: np.ndarray, rgb_b: np.ndarray) -> np.ndarray:
        a, b = to_grey(rgb_a), to_grey(rgb_b)
        if a.shape != b.shape:
            raise ValueError(f"flow images differ in size: {a.shape} vs {b.shape}")
        # A fresh instance per call: cv2 objects are not thread-safe and this keeps the backend stateless.
        out = self._create().calc(a, b, None)
        return np.ascontiguousarray(out, dtype=np.float32)


def warp_sample(field: np.ndarray, coords: np.ndarray) -> np.ndarray:
    """Bilinearly sample field (H, W, C) at pixel coords (H', W', 2) (u, v); outside -> NaN. Returns (H', W', C)."""
    h, w = field.shape[:2]
    mx = coords[..., 0].astype(np.float32)
    my = coords[..., 1].astype(np.float32)
    out = cv2.remap(field.astype(np.float32), mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    if out.ndim == 2:
        out = out[..., None]
    inside = (mx >= 0) & (mx <= w - 1) & (my >= 0) & (my <= h - 1)
    out[~inside] = np.nan
    return out


def forward_backward_error(flow_fw: np.ndarray, flow_bw: np.ndarray) -> np.ndarray:
    """Forward-backward warping error r (H, W) float32 in pixels.

    flow_fw: (H, W, 2) a -> b; flow_bw: (H, W, 2) b -> a. r(p) = |f(p) + b(p + f(p))|; pixels that flow
    outside image b get +inf (no consistency can be checked, so C_lr = 0 there).
    """
    h, w = flow_fw.shape[:2]
    grid = pixel_grid(h, w)
    fu, fv = flow_fw[..., 0].astype(np.float32), flow_fw[..., 1].astype(np.float32)
    mx, my = grid[..., 0].astype(np.float32) + fu, grid[..., 1].astype(np.float32) + fv
    back = cv2.remap(np.ascontiguousarray(flow_bw, np.float32), mx, my, cv2.INTER_LINEAR,
                     borderMode=cv2.BORDER_REPLICATE)
    r = np.hypot(fu + back[..., 0], fv + back[..., 1])
    inside = (mx >= 0) & (mx <= w - 1) & (my >= 0) & (my <= h - 1) & np.isfinite(r)
    return np.where(inside, r, np.float32(np.inf)).astype(np.float32)


def flow_pair(backend: FlowBackend, rgb_a: np.ndarray, rgb_b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Forward (a -> b) and backward (b -> a) flow, each (H, W, 2) float32."""
    return backend.flow(rgb_a, rgb_b), backend.flow(rgb_b, rgb_a)
