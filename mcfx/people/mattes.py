"""User-supplied people mattes: a folder of mask images or a matte video (e.g. roto mattes from an editor).

A pixel is a person where the matte is brighter than `threshold` (0..255). For images with an alpha channel
that is not fully opaque, the alpha channel is the matte; otherwise the brightest colour channel. Files of a
folder are taken in name order, one per frame. Mattes of another size are resized to the working resolution.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import cv2
import numpy as np

from mcfx.errors import McfxError
from mcfx.people.base import PeopleContext, Person, SourceResult

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".tif", ".tiff", ".bmp", ".exr", ".webp")


def matte_to_mask(matte: np.ndarray, size: tuple[int, int], threshold: int = 127) -> np.ndarray:
    """One matte image (H', W'[, C]) of any integer/float type -> (H, W) bool at size = (W, H)."""
    m = np.asarray(matte)
    if m.ndim == 3:
        if m.shape[2] == 4 and np.any(m[..., 3] < m[..., 3].max()):
            m = m[..., 3]
        else:
            m = m[..., :3].max(axis=2)
    if m.dtype == np.uint16:
        m = (m // 257).astype(np.uint8)
    elif m.dtype.kind == "f":
        m = np.clip(m * 255.0, 0, 255).astype(np.uint8)
    m = m.astype(np.uint8)
    if (m.shape[1], m.shape[0]) != tuple(size):
        m = cv2.resize(m, tuple(size), interpolation=cv2.INTER_AREA)
    return m > threshold


def read_mattes(path: str | Path, n_frames: int, size: tuple[int, int], threshold: int = 127) -> np.ndarray:
    """All mattes of a clip as (N, H, W) bool at size = (W, H).

    Raises McfxError when the path is missing, holds no images, an image is unreadable, or there are fewer
    mattes than frames (extra mattes are ignored, with the count checked so off-by-one exports are caught).
    """
    path = Path(path)
    if not path.exists():
        raise McfxError(f"matte path {path} does not exist", "pass a folder of mask images or a matte video")
    if path.is_dir():
        files = sorted(p for p in path.iterdir() if p.is_file() and p.suffix.lower() in IMAGE_SUFFIXES)
        if not files:
            raise McfxError(f"{path} holds no mask images", f"put one image per frame ({', '.join(IMAGE_SUFFIXES)})")
        if len(files) < n_frames:
            raise McfxError(f"{path} has {len(files)} mattes but the clip has {n_frames} frames",
                            "export one matte per frame")
        out = np.zeros((n_frames, size[1], size[0]), bool)
        for i, file in enumerate(files[:n_frames]):
            img = cv2.imread(str(file), cv2.IMREAD_UNCHANGED)
            if img is None:
                raise McfxError(f"{file} is not a readable image", "re-export that matte")
            if img.ndim == 3 and img.shape[2] >= 3:  # BGR(A) -> RGB(A); order matters only for alpha detection
                img = img[..., [2, 1, 0] + ([3] if img.shape[2] == 4 else [])]
            out[i] = matte_to_mask(img, size, threshold)
        return out
    from mcfx.video import read_frames

    out = np.zeros((n_frames, size[1], size[0]), bool)
    count = 0
    for i, frame in enumerate(read_frames(path, size=size)):
        if i >= n_frames:
            break
        out[i] = matte_to_mask(frame, size, threshold)
        count += 1
    if count < n_frames:
        raise McfxError(f"matte video {path} has {count} frames but the clip has {n_frames}",
                        "export the matte with the clip's frame count")
    return out


@dataclass(frozen=True)
class MatteSource:
    """People from user mattes; each connected region of a matte becomes one person (no joints)."""

    path: Path
    threshold: int = 127
    name: str = "mattes"

    def detect(self, frames: Sequence[np.ndarray], context: PeopleContext) -> SourceResult:
        h, w = frames[0].shape[:2]
        masks = read_mattes(self.path, len(frames), (w, h), self.threshold)
        return result_from_masks(self.name, masks)


def result_from_masks(name: str, masks: np.ndarray, min_area: int = 1) -> SourceResult:
    """A SourceResult with one Person per 8-connected region of each (N, H, W) bool mask."""
    people = []
    for m in masks:
        n, comp, stats, _ = cv2.connectedComponentsWithStats(m.astype(np.uint8), connectivity=8)
        people.append(tuple(Person(mask=comp == c, source=name)
                            for c in range(1, n) if stats[c, cv2.CC_STAT_AREA] >= min_area))
    return SourceResult(name, tuple(people), masks.shape[1], masks.shape[2])
