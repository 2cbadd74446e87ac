"""Learned, fully offline people source: MediaPipe BlazePose (multi-person) with per-person segmentation.

Uses only the model files inside the `mediapipe==0.10.21` wheel (Apache-2.0): `pose_detection.tflite` and
`pose_landmark_full.tflite` are bundled in memory into a Tasks `PoseLandmarker` (which, unlike the legacy Pose
solution, tracks several people and returns one segmentation mask per person). Nothing is downloaded.
The wheel's .tflite files carry no input-normalisation metadata, which Tasks requires, so it is added here
(the values are BlazePose's: detector input in [-1, 1], landmark model input in [0, 1]).

mediapipe is optional. Install it with (it declares numpy<2 but works with numpy 2):

    pip install --no-deps mediapipe==0.10.21
    pip install absl-py attrs flatbuffers 'protobuf>=4.25.3,<5' matplotlib
"""

from __future__ import annotations

import importlib.util
import io
import os
import queue
import sys
import zipfile
from contextlib import ExitStack, contextmanager
from dataclasses import dataclass, replace
from functools import lru_cache
from pathlib import Path
from typing import Sequence

import cv2
import numpy as np

from mcfx.errors import McfxError
from mcfx.parallel import map_ordered
from mcfx.people.base import BoxMask, PeopleContext, Person, SourceResult
from mcfx.people.keypoints import from_blazepose

INSTALL_HINT = ("pip install --no-deps mediapipe==0.10.21 && "
                "pip install absl-py attrs flatbuffers 'protobuf>=4.25.3,<5' matplotlib")


def learned_available() -> bool:
    """True when the optional mediapipe package is importable."""
    return importlib.util.find_spec("mediapipe") is not None


def _import_mediapipe():
    if not learned_available():
        raise McfxError("the learned people source needs the optional package mediapipe, which is not installed",
                        f"install it with: {INSTALL_HINT}; or pass --mattes, or use --sources motion")
    os.environ.setdefault("GLOG_minloglevel", "2")  # silence the C++ INFO lines
    import mediapipe

    return mediapipe


@contextmanager
def _native_stderr_silenced():
    """Silence fd 2 while MediaPipe's C++ side starts up: it prints INFO/WARNING lines (no GPU, XNNPACK, feedback
    tensors) that say nothing to a user. Python exceptions still carry MediaPipe's error text."""
    sys.stderr.flush()
    saved = os.dup(2)
    devnull = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(devnull, 2)
        yield
    finally:
        os.dup2(saved, 2)
        os.close(devnull)
        os.close(saved)


def _with_image_metadata(model: bytes, mean: float, std: float) -> bytes:
    from mediapipe.tasks.python.metadata.metadata_writers import metadata_writer, writer_utils

    writer = metadata_writer.MetadataWriter.create(bytearray(model))
    writer.add_general_info("mcfx", "BlazePose from the mediapipe wheel").add_image_input([mean], [std])
    for _ in writer_utils.get_output_tensor_types(bytearray(model)):
        writer.add_feature_output()
    return bytes(writer.populate()[0])


@lru_cache(maxsize=1)
def pose_bundle() -> bytes:
    """The PoseLandmarker .task bundle (a zip) built in memory from the wheel's own model files."""
    mp = _import_mediapipe()
    modules = Path(mp.__file__).parent / "modules"
    detector = modules / "pose_detection" / "pose_detection.tflite"
    landmarks = modules / "pose_landmark" / "pose_landmark_full.tflite"
    for path in (detector, landmarks):
        if not path.is_file():
            raise McfxError(f"the installed mediapipe has no {path.name} (only 0.10.21 ships its models)",
                            f"reinstall: {INSTALL_HINT}")
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w") as z:
        z.writestr("pose_detector.tflite", _with_image_metadata(detector.read_bytes(), 127.5, 127.5))
        z.writestr("pose_landmarks_detector.tflite", _with_image_metadata(landmarks.read_bytes(), 0.0, 255.0))
    return buf.getvalue()


@dataclass(frozen=True)
class MediapipeSource:
    """BlazePose people: instance masks from the landmark model's segmentation, plus 18 joints.

    max_people: how many people the landmarker tracks at once.
    mask_threshold: segmentation probability above which a pixel is a person.
    min_detection: detector / presence / tracking confidence thresholds (low: recall matters more here;
        tracking and the combination remove one-frame false positives).
    second_pass: run the landmarker again on the frame with the people already found painted out. BlazePose's
        detector suppresses people who overlap another person (side by side, one behind the other); the
        second pass finds them (synthetic two-walker clip: IoU 0.50 -> 0.71).
    max_overlap: a second-pass person overlapping the painted-out area by more than this fraction of its
        mask is the same person again and is dropped.
    tiles: a third pass on overlapping square tiles of the frame (the frame's height on a side), people found
        so far painted out. BlazePose's detector sees the whole frame at 224 px, where a far or small person
        is a few dozen pixels and is missed; a tile shows them 1.5-2.5x larger. Generated clips (fraction of
        frames where a person is more than half found, per person): a 4-person pan 0.17/0.60/0.16/0.35 ->
        0.52/0.91/0.42/0.63 (mask IoU 0.34 -> 0.56), a 4-person tripod shot IoU 0.29 -> 0.54, two 2-person
        pans 0.46 -> 0.69 and 0.73 -> 0.79; about +0.1-0.2 s per frame.
    tile_min_score: a tile detection counts only from this mean landmark presence on. On real footage the
        tiles find "people" in rocks and bushes (davis2016/hike: 0.35 extra per frame, main-person IoU of the
        learned source 0.90 -> 0.83), all with presence <= 0.85 (most < 0.45), while the real people found
        in tiles of generated clips (tune members still02 and still08) score >= 0.93. Checked on clips it
        was not chosen on (people_family members 5, 7, 9, every 3rd frame): 44 of 46 real tile finds kept.
    crop_scale, min_crop_px, max_crops: `find_again`'s square crop around a region where something moves
        that no person explains (this x the region's longer side, at least min_crop_px), and how many such
        regions of one frame are looked at (the largest first).
    """

    max_people: int = 4
    mask_threshold: float = 0.5
    min_detection: float = 0.3
    second_pass: bool = True
    max_overlap: float = 0.3
    tiles: bool = True
    tile_min_score: float = 0.9
    crop_scale: float = 1.6
    min_crop_px: int = 96
    max_crops: int = 2
    name: str = "learned"

    def detect(self, frames: Sequence[np.ndarray], context: PeopleContext) -> SourceResult:
        mp = _import_mediapipe()
        from mediapipe.tasks.python import BaseOptions, vision

        if len(frames) == 0:
            raise ValueError("no frames")
        h, w = frames[0].shape[:2]
        options = vision.PoseLandmarkerOptions(
            base_options=BaseOptions(model_asset_buffer=pose_bundle()),
            running_mode=vision.RunningMode.VIDEO,
            num_poses=self.max_people,
            output_segmentation_masks=True,
            min_pose_detection_confidence=self.min_detection,
            min_pose_presence_confidence=self.min_detection,
            min_tracking_confidence=self.min_detection,
        )
        people: list[tuple[Person, ...]] = []
        step_ms = 1000.0 / max(context.fps, 1e-3)
        again = self._image_options()
        threads = max(1, context.threads)
        with ExitStack() as stack:
            with _native_stderr_silenced():
                landmarker = stack.enter_context(vision.PoseLandmarker.create_from_options(options))
                # One image-mode landmarker per worker thread (a landmarker is not to be shared between
                # threads); image mode keeps no state, so which worker runs a frame does not matter.
                idle: queue.SimpleQueue = queue.SimpleQueue()
                for _ in range(threads):
                    idle.put(stack.enter_context(vision.PoseLandmarker.create_from_options(again)))

            def tracked(i: int):
                """The video-mode tracking pass: in frame order, in the caller's thread."""
                rgb = np.ascontiguousarray(frames[i][..., :3])
                image = mp.Image(image_format=mp.ImageFormat.SRGB, data=rgb)
                return rgb, self._people(landmarker.detect_for_video(image, int(round(i * step_ms))), h, w)

            def completed(item) -> list[Person]:
                """The frame-by-frame passes (painted-out frame, tiles), on any worker thread."""
                rgb, found = item
                second = idle.get()
                try:
                    return self._more_people(second, rgb, found, h, w)
                finally:
                    idle.put(second)

            # The first inferences print more start-up lines: silence fd 2 (from this thread only, so that
            # no two threads swap it) until the first frames are done.
            quiet = stack.enter_context(ExitStack())
            quiet.enter_context(_native_stderr_silenced())
            for i, found in enumerate(map_ordered(completed, (tracked(i) for i in range(len(frames))), threads)):
                people.append(tuple(found))
                context.frame_done()
                if i == 2:
                    quiet.close()
            quiet.close()
        return SourceResult(self.name, tuple(people), h, w)

    def _image_options(self):
        from mediapipe.tasks.python import BaseOptions, vision

        return vision.PoseLandmarkerOptions(
            base_options=BaseOptions(model_asset_buffer=pose_bundle()), running_mode=vision.RunningMode.IMAGE,
            num_poses=self.max_people, output_segmentation_masks=True,
            min_pose_detection_confidence=self.min_detection, min_pose_presence_confidence=self.min_detection)

    def find_again(self, frames: Sequence[np.ndarray], found: SourceResult, regions: Sequence[Sequence[BoxMask]],
                   threads: int = 1) -> SourceResult:
        """`found` plus the people the detector sees in square crops around `regions` (per frame, masks of
        places where something moves that no person found explains: the motion source's regions minus the
        people, `combine.unexplained_motion`). Why: BlazePose misses small, far and
        side-on walkers for long stretches, while their motion shows in C_ep; a crop shows them 2-4x
        larger than the whole frame does. A crop's person counts only with the tiles' presence score
        (`tile_min_score`) and when it overlaps the region; people already found are painted out first."""
        mp = _import_mediapipe()
        from mediapipe.tasks.python import vision

        h, w = found.height, found.width
        todo = [t for t in range(len(frames)) if regions[t]]
        if not todo:
            return found
        people = list(found.people)
        with ExitStack() as stack:
            idle: queue.SimpleQueue = queue.SimpleQueue()
            with _native_stderr_silenced():
                for _ in range(max(1, threads)):
                    idle.put(stack.enter_context(vision.PoseLandmarker.create_from_options(self._image_options())))

            def one(t: int) -> list[Person]:
                detector = idle.get()
                try:
                    return self._crop_pass(detector, mp, np.ascontiguousarray(frames[t][..., :3]), people[t],
                                           regions[t])
                finally:
                    idle.put(detector)

            for t, more in zip(todo, map_ordered(one, todo, max(1, threads))):
                people[t] = tuple(people[t]) + tuple(more)
        return replace(found, people=tuple(people))

    def _crop_pass(self, detector, mp, rgb: np.ndarray, found: Sequence[Person], regions: Sequence[BoxMask]
                   ) -> list[Person]:
        """People in crops around the largest `max_crops` regions of one frame (see `find_again`)."""
        h, w = rgb.shape[:2]
        fill = np.median(rgb.reshape(-1, 3), axis=0).astype(np.uint8)
        hidden, painted = self._paint_out(rgb, found, fill)
        more: list[Person] = []
        for box in sorted(regions, key=lambda r: -int(np.count_nonzero(r.crop)))[:self.max_crops]:
            region = box.full()
            if np.count_nonzero(region & ~hidden) < 0.5 * np.count_nonzero(region):
                continue  # an earlier crop of this frame found whoever moves here
            rows, cols = np.flatnonzero(region.any(axis=1)), np.flatnonzero(region.any(axis=0))
            side = int(min(h, w, max(self.min_crop_px, self.crop_scale * max(rows[-1] - rows[0], cols[-1] - cols[0]))))
            cy, cx = (rows[0] + rows[-1]) // 2, (cols[0] + cols[-1]) // 2
            y0, x0 = int(np.clip(cy - side // 2, 0, h - side)), int(np.clip(cx - side // 2, 0, w - side))
            more += self._square_people(detector, mp, painted, y0, x0, side, hidden, region)
        return more

    def _more_people(self, second, rgb: np.ndarray, found: list[Person], h: int, w: int) -> list[Person]:
        """A frame's people after the tracking pass: the pass with them painted out (optional), then tiles."""
        import mediapipe as mp

        found = list(found)
        fill = np.median(rgb.reshape(-1, 3), axis=0).astype(np.uint8)  # the colour people are painted out with
        if self.second_pass and found:
            hidden, painted = self._paint_out(rgb, found, fill)
            more = self._people(second.detect(mp.Image(image_format=mp.ImageFormat.SRGB, data=painted)), h, w)
            found += [p for p in more if p.mask.any() and
                      np.count_nonzero(p.mask & hidden) <= self.max_overlap * np.count_nonzero(p.mask)]
        if self.tiles and w > h:
            found += self._tile_pass(second, rgb, found, fill)
        return found

    def _paint_out(self, rgb: np.ndarray, people: Sequence[Person], fill: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(the people's grown union mask, the frame with it painted `fill`, the frame's median colour)."""
        hidden = np.zeros(rgb.shape[:2], bool)
        for p in people:
            hidden |= p.mask
        hidden = cv2.dilate(hidden.astype(np.uint8), np.ones((9, 9), np.uint8)) > 0
        painted = rgb.copy()
        painted[hidden] = fill
        return hidden, painted

    def _tile_pass(self, detector, rgb: np.ndarray, found: Sequence[Person], fill: np.ndarray) -> list[Person]:
        """People in overlapping square tiles of the frame, the ones found so far painted out (see `tiles`)."""
        import mediapipe as mp

        h, w = rgb.shape[:2]
        hidden, painted = self._paint_out(rgb, found, fill)
        more: list[Person] = []
        for x in np.linspace(0, w - h, int(np.ceil(w / h)) + 1).round().astype(int):
            more += self._square_people(detector, mp, painted, 0, int(x), h, hidden)
        return more

    def _square_people(self, detector, mp, painted: np.ndarray, y0: int, x0: int, side: int, hidden: np.ndarray,
                       region: np.ndarray | None = None) -> list[Person]:
        """The people the detector finds in the square of `painted` at (y0, x0), in frame coordinates, that
        are sure (`tile_min_score`), not someone in `hidden` (the people found so far, grown; updated with
        each find) and, when `region` is given, overlap it by a quarter of the smaller of the two."""
        h, w = painted.shape[:2]
        square = np.ascontiguousarray(painted[y0:y0 + side, x0:x0 + side])
        more = []
        for p in self._people(detector.detect(mp.Image(image_format=mp.ImageFormat.SRGB, data=square)), side, side):
            mask = np.zeros((h, w), bool)
            mask[y0:y0 + side, x0:x0 + side] = p.mask
            area = np.count_nonzero(mask)
            if p.score < self.tile_min_score or not area or np.count_nonzero(mask & hidden) > self.max_overlap * area \
                    or (region is not None and
                        np.count_nonzero(mask & region) < 0.25 * min(area, np.count_nonzero(region))):
                continue  # unsure, someone already found, or not who moves in this region
            more.append(replace(p, mask=mask, joints=p.joints + np.array([x0, y0], np.float32)))
            hidden |= cv2.dilate(mask.astype(np.uint8), np.ones((9, 9), np.uint8)) > 0
        return more

    def _people(self, result, h: int, w: int) -> list[Person]:
        """Persons of one PoseLandmarker result (landmarks in normalised coords, masks at image size)."""
        masks = result.segmentation_masks or []
        found = []
        for k, marks in enumerate(result.pose_landmarks):
            pts = np.array([[m.x * w, m.y * h] for m in marks], np.float32)
            vis = np.array([m.visibility if m.visibility is not None else 0.0 for m in marks], np.float32)
            presence = np.array([m.presence or 0.0 for m in marks], np.float32)
            joints, conf = from_blazepose(pts, vis)
            mask = (masks[k].numpy_view() > self.mask_threshold) if k < len(masks) else np.zeros((h, w), bool)
            found.append(Person(mask=np.ascontiguousarray(mask.reshape(h, w)), joints=joints, joint_conf=conf,
                                score=float(presence.mean()), source=self.name))
        return found


@dataclass(frozen=True)
class SelfieSource:
    """MediaPipe selfie segmentation: one matte for all people (no instances, no joints).

    Made for near, upper-body subjects; weaker than `MediapipeSource` on full-body people, but it does not
    depend on a pose being found. landscape: use the 144x256 landscape model (else the 256x256 general one).
    """

    threshold: float = 0.5
    landscape: bool = True
    name: str = "selfie"

    def detect(self, frames: Sequence[np.ndarray], context: PeopleContext) -> SourceResult:
        mp = _import_mediapipe()

        h, w = frames[0].shape[:2]
        people = []
        with ExitStack() as stack:
            with _native_stderr_silenced():
                seg = stack.enter_context(
                    mp.solutions.selfie_segmentation.SelfieSegmentation(model_selection=int(self.landscape)))
            for rgb in frames:
                matte = seg.process(np.ascontiguousarray(rgb[..., :3])).segmentation_mask > self.threshold
                n, comp = cv2.connectedComponents(matte.astype(np.uint8), connectivity=8)
                people.append(tuple(Person(mask=comp == c, source=self.name) for c in range(1, n)))
                context.frame_done()
        return SourceResult(self.name, tuple(people), h, w)
