"""The interface every people source implements, and the plain data it returns.

A source looks at the clip (and optionally other stages' arrays in `PeopleContext`) and returns, per frame,
zero or more `Person` detections: an instance mask, and the 18 joints where it knows them. The combination
(`mcfx.people.combine`) merges sources, tracks people over time and produces the final `PeopleResult`.
"""

from __future__ import annotations

from collections.abc import Sequence as SequenceABC
from dataclasses import dataclass, field
from typing import Callable, Iterable, Protocol, Sequence

import numpy as np

from mcfx.people.keypoints import N_JOINTS, render_label_map


@dataclass(frozen=True)
class BoxMask:
    """A boolean image mask kept as its bounding box: `crop` (the box's pixels) at (top, left) in an image of
    `shape`. A person covers a few percent of a frame, so a clip's instance masks stay small (a full-frame
    bool mask per person and frame was 0.15 MB: hundreds of MB for a long clip's detections)."""

    shape: tuple[int, int]
    top: int = 0
    left: int = 0
    crop: np.ndarray = field(default_factory=lambda: np.zeros((0, 0), bool))

    @classmethod
    def of(cls, mask: np.ndarray) -> "BoxMask":
        mask = np.asarray(mask, bool)
        rows, cols = np.flatnonzero(mask.any(axis=1)), np.flatnonzero(mask.any(axis=0))
        if not len(rows):
            return cls(mask.shape)
        top, bottom, left, right = rows[0], rows[-1] + 1, cols[0], cols[-1] + 1
        return cls(mask.shape, int(top), int(left), mask[top:bottom, left:right].copy())

    def full(self) -> np.ndarray:
        """The (H, W) bool mask."""
        out = np.zeros(self.shape, bool)
        h, w = self.crop.shape
        out[self.top:self.top + h, self.left:self.left + w] = self.crop
        return out


@dataclass(frozen=True, init=False, repr=False, eq=False)
class Person:
    """One person in one frame.

    mask: (H, W) bool instance mask (may be all False when a source gives joints only); kept as a `BoxMask`
        (`region`) and made whole on each access, so read it once per use.
    joints: (18, 2) float32 pixel coords (u, v) in `keypoints.JOINT_NAMES` order, NaN where unknown.
    joint_conf: (18,) float32 in [0, 1].
    score: detection confidence in [0, 1].
    source: name of the source that produced it.
    track_id: identity over time (-1 until tracked).

    `dataclasses.replace(p, track_id=k)` and `replace(p, mask=m)` give changed copies.
    """

    region: BoxMask
    joints: np.ndarray
    joint_conf: np.ndarray
    score: float
    source: str
    track_id: int

    def __init__(self, mask: np.ndarray | None = None, joints: np.ndarray | None = None,
                 joint_conf: np.ndarray | None = None, score: float = 1.0, source: str = "", track_id: int = -1,
                 region: BoxMask | None = None):
        if mask is not None:  # a mask given (also through replace(p, mask=...)) wins over the old region
            region = BoxMask.of(mask)
        if region is None:
            raise TypeError("Person needs a mask")
        put = object.__setattr__  # frozen
        put(self, "region", region)
        put(self, "joints", np.full((N_JOINTS, 2), np.nan, np.float32) if joints is None else joints)
        put(self, "joint_conf", np.zeros(N_JOINTS, np.float32) if joint_conf is None else joint_conf)
        put(self, "score", score)
        put(self, "source", source)
        put(self, "track_id", track_id)

    def __repr__(self) -> str:
        r = self.region
        return (f"Person(track_id={self.track_id}, source={self.source!r}, score={self.score:.2f}, "
                f"box={r.crop.shape} at ({r.top}, {r.left}))")

    @property
    def mask(self) -> np.ndarray:
        return self.region.full()

    @property
    def has_joints(self) -> bool:
        return bool(np.any(self.joint_conf > 0))

    @property
    def box_aspect(self) -> float:
        """Height / width of the mask's bounding box (0 for an empty mask): a person standing or walking is
        taller than wide, one sitting about as tall; flow failures and finds lying on the floor are wide."""
        h, w = self.region.crop.shape
        return h / w if w else 0.0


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


class MaskStack(SequenceABC):
    """N (H, W) bool masks kept bit-packed (an eighth of a bool stack: 11 MB instead of 88 for 600 frames at
    512x288) and unpacked one at a time; `shape` is (N, H, W) and np.asarray(stack) gives the bool array."""

    def __init__(self, masks: Iterable[np.ndarray], shape: tuple[int, int]):
        self._hw = (int(shape[0]), int(shape[1]))
        self._packed = [np.packbits(np.asarray(m, bool).ravel()) for m in masks]

    @property
    def shape(self) -> tuple[int, int, int]:
        return (len(self._packed), *self._hw)

    def __len__(self) -> int:
        return len(self._packed)

    def __getitem__(self, i):
        if isinstance(i, slice):
            return [self[j] for j in range(*i.indices(len(self)))]
        return np.unpackbits(self._packed[i], count=self._hw[0] * self._hw[1]).reshape(self._hw).view(bool)

    def __array__(self, dtype=None, copy=None):
        out = np.stack([self[i] for i in range(len(self))]) if len(self) else np.zeros((0, *self._hw), bool)
        return out if dtype is None else out.astype(dtype)


@dataclass(frozen=True)
class PeopleResult:
    """The people stage's output for a clip.

    masks: the N final (tracked, dilated) (H, W) bool person masks: a `MaskStack` (or an (N, H, W) array).
    people: per frame, the tracked people (instance masks before dilation, joints, track ids).
    sources: names of the sources that contributed.
    still_tracks: the track ids of people who stand still (`frozen.still_people`; empty without cameras).
    """

    masks: "MaskStack | np.ndarray"
    people: tuple[tuple[Person, ...], ...]
    sources: tuple[str, ...]
    still_tracks: frozenset[int] = frozenset()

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
