"""User-facing depth exports: 16-bit PNG, 32-bit EXR, colourised preview, and edge-aware upsampling.

Depth inside mcfx is float32 camera z in scene units at working resolution. Editors want it at the
source resolution and in their usual formats; everything here reads plain arrays.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from mcfx.workspace import atomic_write_bytes, atomic_write_image


@dataclass(frozen=True)
class InverseDepthRange:
    """The clip-wide range used to normalise inverse depth: value = (1/z - near_inv) / (far_inv... )."""

    min_inverse: float
    max_inverse: float

    def normalise(self, depth: np.ndarray) -> np.ndarray:
        inv = 1.0 / np.maximum(depth, 1e-9)
        return np.clip((inv - self.min_inverse) / max(self.max_inverse - self.min_inverse, 1e-12), 0.0, 1.0)


def clip_inverse_depth_range(depths: list[np.ndarray], low: float = 0.5, high: float = 99.5) -> InverseDepthRange:
    """One range for the whole clip (robust percentiles), so exported frames do not flicker."""
    sample = np.concatenate([(1.0 / np.maximum(d, 1e-9))[::4, ::4].ravel() for d in depths])
    lo, hi = np.percentile(sample, [low, high])
    return InverseDepthRange(float(lo), float(max(hi, lo * 1.0001 + 1e-12)))


def guided_filter(guide: np.ndarray, src: np.ndarray, radius: int, eps: float) -> np.ndarray:
    """He et al.'s guided filter with a grey guide (H, W) float32 in [0, 1] and source (H, W) float32."""
    ksize = (2 * radius + 1, 2 * radius + 1)

    def box(x: np.ndarray) -> np.ndarray:
        return cv2.boxFilter(x, -1, ksize, borderType=cv2.BORDER_REFLECT)

    mean_i, mean_p = box(guide), box(src)
    cov_ip = box(guide * src) - mean_i * mean_p
    var_i = box(guide * guide) - mean_i * mean_i
    a = cov_ip / (var_i + eps)
    b = mean_p - a * mean_i
    return box(a) * guide + box(b)


def upsample_depth(depth: np.ndarray, guide_rgb: np.ndarray, size: tuple[int, int] | None = None) -> np.ndarray:
    """Depth (h, w) upsampled to `size` = (W, H) (default: the guide's size), edges snapped to the guide.

    Bilinear upsampling of log depth, then a guided filter steered by the full-resolution image, so depth
    edges follow image edges instead of the working-resolution pixel grid. Returns float32 > 0.
    """
    if size is None:
        size = (guide_rgb.shape[1], guide_rgb.shape[0])
    log_depth = np.log(np.maximum(depth, 1e-9)).astype(np.float32)
    up = cv2.resize(log_depth, size, interpolation=cv2.INTER_LINEAR)
    if size == (depth.shape[1], depth.shape[0]):
        return depth.astype(np.float32)
    guide = guide_rgb if guide_rgb.shape[:2] == (size[1], size[0]) else cv2.resize(guide_rgb, size)
    grey = cv2.cvtColor(guide, cv2.COLOR_RGB2GRAY).astype(np.float32) / 255.0
    scale = size[0] / depth.shape[1]
    radius = max(1, int(round(scale * 1.5)))
    # eps in guide units squared: small enough to follow real edges, large enough to ignore texture
    refined = guided_filter(grey, up, radius, eps=1e-3)
    return np.exp(refined).astype(np.float32)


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
