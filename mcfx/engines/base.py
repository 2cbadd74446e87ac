"""The one interface every depth engine implements."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol, Sequence

import numpy as np

from mcfx.geometry import Camera


@dataclass(frozen=True)
class FrameInputs:
    """Everything an engine may use for one frame, all at working resolution (H, W).

    image: (H, W, 3) uint8 RGB.
    parallax_depth: (H, W) float32 fused D_pp in scene units, 0 = invalid (humans already zeroed).
    confidence: (H, W) float32 C in [0, 1], 0 where parallax_depth is invalid.
    human_mask: (H, W) bool, True on people.
    keypoints_img: (H, W) int32 official keypoint labels 0..17 (0 = none).
    camera: this frame's camera (K at working resolution).
    sparse_points: (M, 3) float64 world points of the SfM model seen in this frame (may be empty).
    epipolar_confidence: (H, W) float32 C_ep before masking (high on people who are in fact static),
        or None when unknown.
    human_parallax_depth: (H, W) float32 D_pp on human pixels before the human mask zeroed it (0 elsewhere
        and where invalid): usable depth for people who stand still (high epipolar_confidence), or None.
    index: 0-based frame number.
    borrowed_depth: (H, W) float32 z-depth of the static scene as other frames' D_pp measured it, moved
        into this frame with the poses (`temporal.borrowed_depth`), 0 = none; or None when not made.
    """

    image: np.ndarray
    parallax_depth: np.ndarray
    confidence: np.ndarray
    human_mask: np.ndarray
    keypoints_img: np.ndarray
    camera: Camera
    sparse_points: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    epipolar_confidence: np.ndarray | None = None
    human_parallax_depth: np.ndarray | None = None
    index: int = 0
    borrowed_depth: np.ndarray | None = None


class DepthEngine(Protocol):
    """Full-frame depth: (H, W) float32 camera z in the solve's scene units, every pixel > 0."""

    name: str

    def prepare(self, frames: Sequence[FrameInputs]) -> None:
        """Fix whatever the engine estimates for the whole clip (e.g. the floor) from a sample of its
        frames, so that every later `predict` batch uses the same values (no jumps between batches)."""
        ...

    def predict(self, frames: Sequence[FrameInputs]) -> list[np.ndarray]:
        """Depth for a batch of frames (engines may batch internally)."""
        ...
