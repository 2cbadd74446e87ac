"""User-facing depth exports: 16-bit PNG, 32-bit EXR, colourised preview, and edge-aware upsampling.

Depth inside mcfx is float32 camera z in scene units at working resolution. Editors want it at the
source resolution and in their usual formats; everything here reads plain arrays.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from mcfx.workspace import atomic_write_bytes, atomic_write_image


@dataclass(frozen=True)
class InverseDepthRange:
    """The clip-wide range of inverse depth: normalised value = (1/z - min_inverse) / (max_inverse - min_inverse)."""

    min_inverse: float
    max_inverse: float

    def normalise(self, depth: np.ndarray) -> np.ndarray:
        inv = 1.0 / np.maximum(depth, 1e-9)
        return np.clip((inv - self.min_inverse) / max(self.max_inverse - self.min_inverse, 1e-12), 0.0, 1.0)


def clip_inverse_depth_range(depths: Sequence[np.ndarray], low: float = 0.5, high: float = 99.5) -> InverseDepthRange:
    """One range for the whole clip (robust percentiles), so exported frames do not flicker. depths: any
    sequence of (H, W) maps, read once each (a `FrameSequence` keeps a long clip out of memory); the
    percentiles come from every 4th pixel of a long clip, the 0th and 100th from every pixel."""
    stride = 4 if depths[0].size * len(depths) > 4_000_000 else 1
    samples, lowest, highest = [], np.inf, -np.inf
    for d in depths:
        inverse = 1.0 / np.maximum(d, 1e-9)
        lowest, highest = min(lowest, float(inverse.min())), max(highest, float(inverse.max()))
        samples.append(inverse[::stride, ::stride].ravel())
    lo, hi = np.percentile(np.concatenate(samples), [low, high])
    lo, hi = (lowest if low <= 0 else float(lo)), (highest if high >= 100 else float(hi))
    return InverseDepthRange(float(lo), float(max(hi, lo * 1.0001 + 1e-12)))


def upsample_depth(depth: np.ndarray, guide_rgb: np.ndarray, size: tuple[int, int] | None = None,
                   sigma_color: float = 10.0, radius: int = 2, flat_log_range: float = 0.01) -> np.ndarray:
    """Depth (h, w) upsampled to `size` = (W, H) (default: the guide's size), edges snapped to the guide.

    Joint bilateral upsampling (Kopf et al. 2007) in log depth: each output pixel averages the nearby
    working-resolution depths, weighted by distance and by how similar the full-resolution pixel's colour
    is to each low-resolution sample's colour, so depth edges follow image edges instead of the
    working-resolution pixel grid. Where the low-resolution neighbourhood is flat (log-depth range below
    `flat_log_range`) the result equals bilinear interpolation, so only pixels near depth edges pay for
    the filter. `radius`: taps per side in low-resolution pixels; `sigma_color`: in 8-bit colour units.
    Returns float32 > 0.
    """
    if size is None:
        size = (guide_rgb.shape[1], guide_rgb.shape[0])
    h, w = depth.shape
    if tuple(size) == (w, h):
        return depth.astype(np.float32)
    big_w, big_h = size
    log_depth = np.log(np.maximum(depth, 1e-9)).astype(np.float32)
    out = cv2.resize(log_depth, size, interpolation=cv2.INTER_LINEAR)
    kernel = np.ones((2 * radius, 2 * radius), np.uint8)
    spread = cv2.dilate(log_depth, kernel) - cv2.erode(log_depth, kernel)
    near_edge = cv2.resize((spread > flat_log_range).astype(np.uint8), size, interpolation=cv2.INTER_NEAREST)
    rows, cols = np.nonzero(near_edge)
    if len(rows):
        guide = guide_rgb if guide_rgb.shape[:2] == (big_h, big_w) else cv2.resize(guide_rgb, size)
        pix = guide[rows, cols].astype(np.float32)
        low_guide = cv2.resize(guide, (w, h), interpolation=cv2.INTER_AREA).astype(np.float32)
        # output pixel centres in low-resolution pixel coordinates
        x = ((cols + 0.5) * w / big_w - 0.5).astype(np.float32)
        y = ((rows + 0.5) * h / big_h - 0.5).astype(np.float32)
        x0, y0 = np.floor(x).astype(int), np.floor(y).astype(int)
        inv_two_sc2 = 1.0 / (2.0 * sigma_color**2)
        acc = np.zeros(len(rows), np.float32)
        wsum = np.zeros(len(rows), np.float32)
        for dy in range(1 - radius, radius + 1):
            yi = np.clip(y0 + dy, 0, h - 1)
            for dx in range(1 - radius, radius + 1):
                xi = np.clip(x0 + dx, 0, w - 1)
                diff = pix - low_guide[yi, xi]
                # spatial sigma = 1 low-resolution pixel
                weight = np.exp(-0.5 * ((x - xi) ** 2 + (y - yi) ** 2)
                                - np.einsum("ij,ij->i", diff, diff) * inv_two_sc2)
                acc += weight * log_depth[yi, xi]
                wsum += weight
        good = wsum > 1e-6
        out[rows[good], cols[good]] = acc[good] / wsum[good]
    return np.exp(out).astype(np.float32)


def write_png16(path: str | Path, depth: np.ndarray, depth_range: InverseDepthRange) -> None:
    """16-bit PNG of normalised inverse depth (near = bright), range recorded by the caller."""
    atomic_write_image(path, np.round(depth_range.normalise(depth) * 65535).astype(np.uint16))


def write_exr(path: str | Path, depth: np.ndarray) -> None:
    """32-bit float EXR with one channel Z holding depth in scene units."""
    import tempfile

    import OpenEXR

    header = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}
    with tempfile.NamedTemporaryFile(suffix=".exr") as tmp:
        OpenEXR.File(header, {"Z": np.ascontiguousarray(depth, np.float32)}).write(tmp.name)
        atomic_write_bytes(path, Path(tmp.name).read_bytes())


def colourise(depth: np.ndarray, depth_range: InverseDepthRange) -> np.ndarray:
    """RGB uint8 turbo colouring of inverse depth (near = warm)."""
    grey = np.round(depth_range.normalise(depth) * 255).astype(np.uint8)
    return cv2.cvtColor(cv2.applyColorMap(grey, cv2.COLORMAP_TURBO), cv2.COLOR_BGR2RGB)
