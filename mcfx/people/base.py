"""The interface every people source implements, and the plain data it returns.

A source looks at the clip (and optionally other stages' arrays in `PeopleContext`) and returns, per frame,
zero or more `Person` detections: an instance mask, and the 18 joints where it knows them. The combination
(`mcfx.people.combine`) merges sources, tracks people over time and produces the final `PeopleResult`.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable, Protocol, Sequence

import numpy as np

from mcfx.people.keypoints import N_JOINTS, render_label_map


@dataclass(frozen=True)
class Person:
    """One person in one frame.

    mask: (H, W) bool instance mask (may be all False when a source gives joints only).
    joints: (18, 2) float32 pixel coords (u, v) in `keypoints.JOINT_NAMES` order, NaN where unknown.
    joint_conf: (18,) float32 in [0, 1].
    score: detection confidence in [0, 1].
    source: name of the source that produced it.
    track_id: identity over time (-1 until tracked).
    """

    mask: np.ndarray
    joints: np.ndarray = field(default_factory=lambda: np.full((N_JOINTS, 2), np.nan, np.float32))
    joint_conf: np.ndarray = field(default_factory=lambda: np.zeros(N_JOINTS, np.float32))
    score: float = 1.0
    source: str = ""
    track_id: int = -1

    @property
    def has_joints(self) -> bool:
        return bool(np.any(self.joint_conf > 0))


@dataclass(frozen=True)
class SourceResult:
    """What one source found in a clip: `people[i]` is the tuple of detections in frame i.

    scene_checked: the motion source's regions passed the static-scene test (cameras and depth were known).
    """

    name: str
    people: tuple[tuple[Person, ...], ...]
    height: int
    width: int
    scene_checked: bool = False

    def mask(self, i: int) -> np.ndarray:
        """Union of frame i's instance masks, (H, W) bool."""
        out = np.zeros((self.height, self.width), bool)
        for person in self.people[i]:
            out |= person.mask
        return out

    def masks(self) -> np.ndarray:
        """(N, H, W) bool union masks of all frames."""
        return np.stack([self.mask(i) for i in range(len(self.people))]) if self.people else np.zeros(
            (0, self.height, self.width), bool)


@dataclass(frozen=True)
class PeopleContext:
    """Arrays from other stages that some sources use; everything is optional.

    epipolar_confidence: per frame (H, W) float32 C_ep in [0, 1] (NaN = unknown), from the parallax stage.
    cameras: per frame the solved camera (mcfx.geometry.Camera), and scene_depth: per frame (H, W) float32
        confident D_pp (0 = none) — with both, the motion source drops regions that the static scene
        around them explains (see `motion.explained_by_static_scene`).
    fps: frame rate (timestamps for video-mode detectors).
    on_frame: called once per processed frame by slow sources (progress reporting); None = nothing.
    threads: worker threads a source may use for frame-by-frame work (`mcfx.parallel`); results must not
        depend on it.
    """

    epipolar_confidence: Sequence[np.ndarray | None] | None = None
    cameras: Sequence | None = None
    scene_depth: Sequence[np.ndarray | None] | None = None
    fps: float = 24.0
    on_frame: Callable[[], None] | None = None
    threads: int = 1

    def frame_done(self) -> None:
        if self.on_frame is not None:
            self.on_frame()


class MaskSource(Protocol):
    """A source of people masks (learned detector, user mattes, motion, ...)."""

    name: str

    def detect(self, frames: Sequence[np.ndarray], context: PeopleContext) -> SourceResult:
        """frames: N images (H, W, 3) uint8 RGB at working resolution. Returns one SourceResult."""
        ...


@dataclass(frozen=True)
class PeopleResult:
    """The people stage's output for a clip.

    masks: (N, H, W) bool final (tracked, dilated) person masks.
    people: per frame, the tracked people (instance masks before dilation, joints, track ids).
    sources: names of the sources that contributed.
    """

    masks: np.ndarray
    people: tuple[tuple[Person, ...], ...]
    sources: tuple[str, ...]

    @property
    def n_frames(self) -> int:
        return int(self.masks.shape[0])

    def keypoint_image(self, i: int, radius: float | None = None, min_conf: float = 0.5) -> np.ndarray:
        """The official keypoint label map of frame i, (H, W) int32 0..17 (see `keypoints.render_label_map`)."""
        h, w = self.masks.shape[1:]
        r = default_keypoint_radius(w) if radius is None else radius
        joints = [p.joints for p in self.people[i] if p.has_joints]
        conf = [p.joint_conf for p in self.people[i] if p.has_joints]
        return render_label_map(joints, conf, h, w, radius=r, min_conf=min_conf)


def default_keypoint_radius(width: int) -> float:
    """Disk radius for keypoints: 3 px at the network's 512-px width, scaled with the image."""
    return 3.0 * width / 512.0
