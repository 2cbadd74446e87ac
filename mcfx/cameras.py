"""Camera solve: per-frame intrinsics and poses from pycolmap SfM, with acceptance checks and a verdict.

Strategy (why, in short): consecutive video frames have too little baseline for a stable incremental
solve, and real hand-held footage often barely translates. So we

1. extract SIFT features of every frame once (``first_octave=0``: 3-4x faster than -1 at similar
   accuracy) and match consecutive frames plus a few wide gaps;
2. refuse static cameras *before* any mapping: the median displacement of verified matches across wide
   frame gaps is ~0.2 px for a tripod shot and several px for anything that moves;
3. per attempt (feature setting, keyframe spacing, focal initialisation), map a motion-based keyframe
   subset (explicit pairs to the next few keyframes; one shared SIMPLE_RADIAL camera; largest model),
   refit it as a pinhole camera (downstream uses pinhole K only), then place every other frame by
   absolute pose from its 2-D matches to the nearest keyframes' 3-D points; a long clip's keyframes
   are mapped in overlapping windows chained onto each other, so memory stays bounded;
4. score each attempt by acceptance checks (coverage, triangulation angle, |k1|, points per frame) and
   accept only when two attempts with different settings pass and agree on focal length and path.

Anything else raises `NoParallaxError` (static camera / near-pure rotation) or `McfxError` naming the
frames that did not register — never a silently wrong solve.
"""

from __future__ import annotations

import copy
import dataclasses
import json
import logging
import math
import os
import shutil
import sys
import tempfile
import time
from contextlib import contextmanager
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path

import cv2
import numpy as np

from mcfx.errors import McfxError, NoParallaxError
from mcfx.geometry import Camera, umeyama_similarity
from mcfx.memory import release_freed_memory
from mcfx.parallel import available_cores, configured_threads, map_ordered
from mcfx.progress import Progress
from mcfx.workspace import frame_stack

log = logging.getLogger(__name__)

INVALID_ID = np.iinfo(np.uint64).max  # pycolmap's INVALID_POINT3D_ID
FOCAL_PROFILE_FACTORS = (0.7, 1.4)  # focal held at these multiples of the refit one ...
FOCAL_PROFILE_MARGIN = 1.03         # ... must fit this much worse for the focal to count as determined
FOCAL_FLAT_PROFILE = 1.015          # below this the footage says nothing about the focal: held at the prior
FOCAL_PROFILE_MAX_IMAGES = 40       # a larger keyframe model's profile is measured on its middle 40 keyframes
PRIOR_FOV_DEG = 60.0                # the paper's prior for a lens nothing else pins (horizontal field of view)
# Chosen on the generated family (docs/cameras.md): refits whose profile rose >= 2.7 % were within 9 % of the
# true focal (most within 3 %); profiles flatter than 0.6 % (pure sideways travel without rotation) had drifted
# 22-62 % away, where the 60 deg prior was 22-31 % off.
MATCH_PAIRS_PER_CALL = 64  # frame pairs per COLMAP matching call (its memory grows with the pairs of a call)
MIN_ROTATION_MATCHES = 30          # matches a wide-gap pair needs to count in the rotation test
SOLVER_VERSION = 10  # bump when the solve changes its results (invalidates cached cameras)
CAMERAS_JSON, SPARSE_NPZ = "cameras.json", "sparse.npz"
# Grades of a delivered solve, best first. "focal uncertain": the poses are consistent but the footage does
# not pin the focal length (depth relief scales with it); "low parallax": the camera translates little
# against the scene's depth (depth from parallax is noisier; C_pa says so per pixel). A clip that gets
# none of them is refused (NoParallaxError for a static or rotating camera, McfxError otherwise).
VERDICTS = ("trusted", "focal uncertain", "low parallax")


# ---------------------------------------------------------------- plain data

@dataclass(frozen=True)
class Attempt:
    """One setting of the solve. Attempts differ so that agreement between two of them means something."""

    name: str
    first_octave: int = 0          # SIFT: 0 = native resolution (fast), -1 = upsampled (more features)
    keyframe_motion_px: float = 15.0  # accumulated median feature motion between keyframes
    max_keyframe_gap: int = 4
    keyframe_neighbours: int = 5   # each keyframe is matched with this many following keyframes
    focal_factor: float = 1.2      # initial focal = factor * max(W, H) (1.2 is COLMAP's; 0.87 = 60 deg FOV)
    use_masks: bool = True         # leave person pixels out of the features (when masks are given)
    refine_k1: bool = False        # let the mapper refine SIMPLE_RADIAL's k1 (else held at 0: pinhole)
    map_focal: bool = False        # refine the focal length during mapping (else fixed until the final refit)
    quadratic_pairs: bool = True   # also match keyframes 2, 4, 8, ... keyframes apart (long tracks, wide angles)


# Cheap, different settings first: two that pass and agree end the search. The mapper works with a
# pinhole camera of *fixed* focal length (the initial guess); the final refit then estimates the focal.
# Letting the mapper refine focal (and k1) on real pans drifted to a degenerate narrow-angle solution
# whose points were all filtered away (lucia: focal ~1050 px, |k1| up to 21, "no model"); with the
# focal fixed during mapping, starts of 445 and 614 px both refit to 698-707 px there. So agreement
# between attempts with different initial focals says the data, not the prior, set the focal length.
# One attempt self-calibrates focal and k1 (SIMPLE_RADIAL) as a different kind of evidence.
# first_octave=-1 (more features) was tried: ~4x the extraction time, and it rescued no clip here.
DEFAULT_ATTEMPTS: tuple[Attempt, ...] = (
    Attempt("base"),
    Attempt("fov60-dense", keyframe_motion_px=10.0, max_keyframe_gap=3, keyframe_neighbours=6, focal_factor=0.87),
    Attempt("fov60-wide", keyframe_motion_px=20.0, max_keyframe_gap=5, keyframe_neighbours=5, focal_factor=0.87),
    Attempt("no-masks", keyframe_motion_px=12.0, max_keyframe_gap=4, keyframe_neighbours=6, use_masks=False),
    Attempt("radial", keyframe_motion_px=12.0, max_keyframe_gap=4, keyframe_neighbours=6, map_focal=True,
            refine_k1=True),
    # Wide-angle lenses (action cameras, phones' 0.5x): the refit recovers only part of the way from a
    # start far above the true focal (davis2016/parkour, ~260 px: starts of 614 / 445 px refit to
    # 480-530 / 320-350 px with broken paths), so one attempt starts below.
    Attempt("wide-angle", keyframe_motion_px=20.0, max_keyframe_gap=5, keyframe_neighbours=6, focal_factor=0.45),
)
# When no two attempts agree, two more map from the best attempt's refit focal (`_settled_attempts`):
# at the clip's true focal the refit stays put and the path repeats; at a start-biased one it does not.


@dataclass(frozen=True)
class SolveOptions:
    """Thresholds of the solve. Pixel values are at working resolution (long side ~512)."""

    attempts: tuple[Attempt, ...] = DEFAULT_ATTEMPTS
    min_coverage: float = 0.9             # fraction of frames one solve must register
    min_tri_angle_deg: float = 1.5        # median triangulation angle of the sparse points (largest ray angle
                                          # per track) below which an attempt fails: no usable parallax
    low_parallax_tri_angle_deg: float = 3.5  # below this the verdict is "low parallax" (depth noisier)
    low_parallax_init_angle_deg: float = 4.0  # when COLMAP's initial pair (>= 16 deg) fails, map again from >= this
    max_abs_k1: float = 0.3               # radial distortion beyond this means nonsense intrinsics
    min_focal_factor: float = 0.3         # a pinhole focal below 0.3 x the long side (> ~118 deg across) is
                                          # a degenerate solve, not a lens a pinhole model describes
    min_points_per_frame: int = 10        # 2-D/3-D inliers for a frame to count as registered
    focal_agreement: float = 0.10         # two attempts must agree on focal within this fraction
    path_agreement: float = 0.03          # ... and on camera centres within this fraction of the path
    weak_parallax_path_agreement: float = 0.01  # ... within this when the rotation ratio is below
    strong_parallax_ratio: float = 10.0         # ... this: on the generated family, solves of pans that turn
                                          # about the body (ratio 4-8) agreeing within 1-1.5 % were 0.7-2.4 % off
                                          # and pure rotations agreed within 1.5-2.9 %; with ratio >= 10 every
                                          # agreeing solve was within 0.5 % (hike: ratio 12, paths 1.7 % apart)
    focal_uncertain_spread: float = 0.30  # paths agree, focals differ by up to this: verdict "focal uncertain";
                                          # beyond it the focal is re-mapped at the 60 deg prior
    static_displacement_px: float = 1.5   # median motion of verified matches across wide gaps
    rotation_ratio: float = 3.0           # rotation-only residual / epipolar noise below this = the camera only
                                          # rotates (ParallaxCheck.rotation_ratio; chosen on the generated family)
    low_parallax_ratio: float = 5.0       # ... below this (and above rotation_ratio): verdict "low parallax"
    focal_px: float | None = None         # a known focal length (working-resolution px): held fixed, not solved
    mask_dilate_px: int = 4               # grow person masks so features on their outline are dropped
    abs_pose_max_error_px: float = 4.0
    max_window_keyframes: int = 128       # a longer keyframe list is mapped in windows of this many keyframes
    window_overlap_keyframes: int = 32    # ... each continuing from the previous window's last 32 (docs/cameras.md:
                                          # 64/16 cost accuracy on 300-frame clips; 128/32 matched one model)
    num_threads: int = field(default_factory=configured_threads)  # -1: all cores (MCFX_THREADS limits it)
    seed: int = 0


@dataclass(frozen=True)
class ParallaxCheck:
    """Pre-check numbers measured from verified matches across wide frame gaps (`measure_parallax`).

    rotation_ratio: 90th-percentile residual of the best pure-rotation model / 90th-percentile epipolar
    noise, at the gap where it is largest (rotation_gap frames); ~2 for a pan or a static camera."""

    median_displacement_px: float
    homography_residual_px: float
    gaps: tuple[int, ...]
    n_pairs: int
    n_matches: int
    rotation_ratio: float = float("nan")
    rotation_residual_px: float = float("nan")
    epipolar_noise_px: float = float("nan")
    rotation_gap: int = 0
    rotation_focal_px: float = float("nan")


@dataclass(frozen=True)
class AttemptReport:
    """What one attempt achieved and which checks it failed (empty `failed` = passed)."""

    name: str
    n_keyframes: int
    n_models: int
    n_registered: int
    focal: float
    focal_radial: float  # focal of the SIMPLE_RADIAL solve, before the pinhole refit
    k1: float
    median_tri_angle_deg: float
    mean_reprojection_error_px: float
    min_points_per_frame: int
    seconds: float
    failed: tuple[str, ...]
    # keyframe model's median point reprojection error at the refit focal, and re-adjusted with the focal held at
    # 0.7 x and 1.4 x of it (`_focal_profile`): nearly equal errors = the footage does not pin the focal
    model_error_px: float = float("nan")
    focal_profile_px: tuple[float, float] = (float("nan"), float("nan"))
    n_windows: int = 1  # keyframe windows mapped one after the other (`keyframe_windows`; 1 = one model)

    @property
    def passed(self) -> bool:
        return not self.failed

    @property
    def focal_profile_rise(self) -> float:
        """How much worse (ratio) the better of the two held-focal fits is than the refit; NaN when not measured."""
        if not np.isfinite(self.model_error_px) or all(np.isnan(e) for e in self.focal_profile_px):
            return float("nan")
        return min(e if np.isfinite(e) else np.inf for e in self.focal_profile_px) / max(self.model_error_px, 1e-12)

    @property
    def focal_determined(self) -> bool | None:
        """Whether a focal 30-40 % off fits the keyframe model clearly (10 %) worse; None when not measured."""
        if not np.isfinite(self.model_error_px) or all(np.isnan(e) for e in self.focal_profile_px):
            return None  # not measured (or the focal was given)
        worse = [e if np.isfinite(e) else np.inf for e in self.focal_profile_px]
        return bool(min(worse) > FOCAL_PROFILE_MARGIN * self.model_error_px)


@dataclass(frozen=True)
class SolveDiagnostics:
    verdict: str                      # one of VERDICTS (the worst grade that applies)
    focal: float
    k1: float                         # of the SIMPLE_RADIAL solve before the pinhole refit
    mean_reprojection_error_px: float  # pinhole model, over all observations
    median_tri_angle_deg: float
    parallax: ParallaxCheck
    attempts: tuple[AttemptReport, ...]
    chosen_attempt: str
    agreement: dict                   # {"with", "focal_rel", "path_rel"}
    seconds: float
    focal_determined: bool | None = None  # False: the footage does not pin the focal (see AttemptReport)
    warnings: tuple[str, ...] = ()        # why the verdict is not "trusted", one sentence each
    focal_source: str = "solved"          # "solved" or "given" (SolveOptions.focal_px)

    def to_dict(self) -> dict:
        """JSON-safe dict (NaN -> None, so the file stays strict JSON)."""
        return _json_safe(asdict(self))


def _json_safe(obj):
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    if isinstance(obj, dict):
        return {k: _json_safe(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_json_safe(v) for v in obj]
    return obj


@dataclass(frozen=True)
class CameraSolve:
    """Result of the camera solve at working resolution.

    cameras: N pinhole cameras (unregistered frames get poses interpolated from their neighbours);
    registered: (N,) bool; points3d: (M, 3) float64 sparse SfM points in the solve's world frame;
    point_colors: (M, 3) uint8; observations in CSR form: frame i sees points
    ``obs_point_ids[obs_offsets[i]:obs_offsets[i+1]]`` (indices into points3d) at pixels
    ``obs_xy[...]`` (K, 2) float32.
    """

    width: int
    height: int
    fps: float
    cameras: list[Camera]
    registered: np.ndarray
    points3d: np.ndarray
    point_colors: np.ndarray
    obs_offsets: np.ndarray
    obs_point_ids: np.ndarray
    obs_xy: np.ndarray
    diagnostics: SolveDiagnostics | None = None

    @property
    def n_frames(self) -> int:
        return len(self.cameras)

    def observed(self, i: int) -> np.ndarray:
        """Point ids (K_i,) int64 seen in frame i."""
        return self.obs_point_ids[self.obs_offsets[i]:self.obs_offsets[i + 1]]

    def observed_xy(self, i: int) -> np.ndarray:
        """Pixels (K_i, 2) float32 of the points seen in frame i (same order as `observed`)."""
        return self.obs_xy[self.obs_offsets[i]:self.obs_offsets[i + 1]]

    def sparse_depth(self, i: int) -> tuple[np.ndarray, np.ndarray]:
        """Sparse anchors of frame i: pixels (K, 2) float32 and camera z-depth (K,) float32 (z > 0 only)."""
        pts = self.points3d[self.observed(i)]
        cam = self.cameras[i].world_to_cam
        z = pts @ cam[2, :3] + cam[2, 3]
        keep = z > 0
        return self.obs_xy[self.obs_offsets[i]:self.obs_offsets[i + 1]][keep], z[keep].astype(np.float32)

    # ------------------------------------------------------------ public file formats

    def to_json(self) -> dict:
        """The public ``cameras.json`` document (diagnostics ride along under "solve")."""
        doc = {
            "width": int(self.width),
            "height": int(self.height),
            "fps": float(self.fps),
            "frames": [
                {"index": i, "K": cam.K.tolist(), "world_to_cam": cam.world_to_cam.tolist(),
                 "registered": bool(self.registered[i])}
                for i, cam in enumerate(self.cameras)
            ],
        }
        if self.diagnostics is not None:
            doc["solve"] = self.diagnostics.to_dict()
        return doc

    def sparse_arrays(self) -> dict[str, np.ndarray]:
        """Arrays of ``sparse.npz``: points3d, point_colors, obs_offsets, obs_point_ids, obs_xy."""
        return {
            "points3d": self.points3d.astype(np.float64),
            "point_colors": self.point_colors.astype(np.uint8),
            "obs_offsets": self.obs_offsets.astype(np.int64),
            "obs_point_ids": self.obs_point_ids.astype(np.int64),
            "obs_xy": self.obs_xy.astype(np.float32),
        }

    def save(self, cameras_json: str | Path, sparse_npz: str | Path) -> None:
        """Write both files atomically."""
        from mcfx.workspace import atomic_save_npz, atomic_write_json

        atomic_write_json(cameras_json, self.to_json())
        atomic_save_npz(sparse_npz, **self.sparse_arrays())

    @classmethod
    def from_json(cls, doc: dict, sparse: dict[str, np.ndarray] | None = None) -> "CameraSolve":
        """Parse a ``cameras.json`` document (+ optional ``sparse.npz`` arrays); validates shapes."""
        try:
            frames = sorted(doc["frames"], key=lambda f: int(f["index"]))
            cams = []
            for f in frames:
                K = np.asarray(f["K"], dtype=np.float64)
                T = np.asarray(f["world_to_cam"], dtype=np.float64)
                if K.shape != (3, 3) or T.shape != (4, 4) or not (np.isfinite(K).all() and np.isfinite(T).all()):
                    raise ValueError(f"frame {f['index']}: bad K or world_to_cam")
                cams.append(Camera(K, T))
            registered = np.array([bool(f.get("registered", True)) for f in frames])
            width, height, fps = int(doc["width"]), int(doc["height"]), float(doc["fps"])
        except (KeyError, TypeError, ValueError) as err:
            raise McfxError(f"cameras.json is malformed: {err}", "re-run `mcfx cameras --force`") from err
        n = len(cams)
        if sparse is None:
            sparse = {"points3d": np.zeros((0, 3)), "point_colors": np.zeros((0, 3), np.uint8),
                      "obs_offsets": np.zeros(n + 1, np.int64), "obs_point_ids": np.zeros(0, np.int64),
                      "obs_xy": np.zeros((0, 2), np.float32)}
        offsets = np.asarray(sparse["obs_offsets"], dtype=np.int64)
        if offsets.shape != (n + 1,):
            raise McfxError("sparse.npz does not match cameras.json", "re-run `mcfx cameras --force`")
        diag = None
        if "solve" in doc:
            diag = _diagnostics_from_dict(doc["solve"])
        return cls(width, height, fps, cams, registered,
                   np.asarray(sparse["points3d"], np.float64), np.asarray(sparse["point_colors"], np.uint8),
                   offsets, np.asarray(sparse["obs_point_ids"], np.int64), np.asarray(sparse["obs_xy"], np.float32),
                   diag)

    def summary(self) -> dict:
        """Short JSON-able summary (verdict, frames registered, focal, reprojection error, time)."""
        d = self.diagnostics
        out = {"frames": self.n_frames, "registered": int(self.registered.sum()),
               "focal_px": float(self.cameras[0].K[0, 0]), "points": int(len(self.points3d))}
        if d is not None:
            out.update({"verdict": d.verdict, "mean_reprojection_error_px": d.mean_reprojection_error_px,
                        "median_triangulation_angle_deg": d.median_tri_angle_deg, "k1": d.k1,
                        "attempt": d.chosen_attempt, "agreement": d.agreement, "seconds": d.seconds,
                        "focal_determined": d.focal_determined, "focal_source": d.focal_source,
                        "warnings": list(d.warnings), "rotation_ratio": d.parallax.rotation_ratio})
        return out

    @classmethod
    def load(cls, cameras_json: str | Path, sparse_npz: str | Path | None = None) -> "CameraSolve":
        doc = json.loads(Path(cameras_json).read_text())
        sparse = None
        if sparse_npz is not None and Path(sparse_npz).exists():
            with np.load(sparse_npz, allow_pickle=False) as z:
                sparse = {k: z[k] for k in z.files}
        return cls.from_json(doc, sparse)


def save_solve(folder: str | Path, solve: CameraSolve) -> None:
    """Write ``cameras.json`` and ``sparse.npz`` into a workspace folder (atomically)."""
    solve.save(Path(folder) / CAMERAS_JSON, Path(folder) / SPARSE_NPZ)


def load_solve(folder: str | Path) -> CameraSolve:
    """Read a workspace folder's ``cameras.json`` (+ ``sparse.npz`` when present)."""
    path = Path(folder) / CAMERAS_JSON
    if not path.exists():
        raise McfxError(f"{folder} has no {CAMERAS_JSON}", "run `mcfx cameras CLIP` first")
    return CameraSolve.load(path, Path(folder) / SPARSE_NPZ)


def _diagnostics_from_dict(d: dict) -> SolveDiagnostics | None:
    try:
        nan = float("nan")
        p = {k: (nan if v is None else v) for k, v in d["parallax"].items()}
        names = {f.name for f in fields(ParallaxCheck)}
        parallax = ParallaxCheck(**{**{k: v for k, v in p.items() if k in names}, "gaps": tuple(p["gaps"])})
        attempts = tuple(AttemptReport(**{**{k: (nan if v is None else v) for k, v in a.items()},
                                          "failed": tuple(a["failed"]),
                                          "focal_profile_px": tuple(nan if v is None else v for v in
                                                                    a.get("focal_profile_px", (nan, nan)))})
                         for a in d["attempts"])
        return SolveDiagnostics(d["verdict"], d["focal"], d["k1"], d["mean_reprojection_error_px"],
                                d["median_tri_angle_deg"], parallax, attempts, d["chosen_attempt"],
                                d["agreement"], d["seconds"], d.get("focal_determined"),
                                tuple(d.get("warnings", ())), d.get("focal_source", "solved"))
    except (KeyError, TypeError):
        return None  # diagnostics are informative only


# ---------------------------------------------------------------- COLMAP scratch space

def _name(i: int) -> str:
    return f"{i:05d}.png"


class _Scratch:
    """Temp folder with the frames as PNG, person masks in COLMAP's mask layout, and one DB per feature setting."""

    def __init__(self, frames: np.ndarray, masks: np.ndarray | None, options: SolveOptions, root: Path):
        pycolmap = import_pycolmap()

        self.pycolmap = pycolmap
        self.root = root
        self.n, self.h, self.w = frames.shape[:3]
        self.options = options
        self.images = root / "images"
        self.images.mkdir()
        self.mask_dir: Path | None = None
        if masks is not None:
            # COLMAP ignores features where the mask image is 0; person pixels (+ a margin) -> 0.
            self.mask_dir = root / "masks"
            self.mask_dir.mkdir()
        r = options.mask_dilate_px
        kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1))

        def write(i: int) -> None:  # PNG encoding is most of this stage's own time on a long clip
            cv2.imwrite(str(self.images / _name(i)), cv2.cvtColor(frames[i], cv2.COLOR_RGB2BGR))
            if self.mask_dir is not None:
                m = np.asarray(masks[i]).astype(np.uint8)  # bool or 0/255
                person = cv2.dilate(m, kernel) if r > 0 else m
                cv2.imwrite(str(self.mask_dir / (_name(i) + ".png")), np.where(person > 0, 0, 255).astype(np.uint8))

        threads = options.num_threads if options.num_threads > 0 else available_cores()
        for _ in map_ordered(write, range(self.n), threads):
            pass
        self._extracted: dict[tuple[int, bool], set[int]] = {}
        self._image_ids: dict[tuple[int, bool], dict[str, int]] = {}
        self._keypoints: dict[tuple[int, int], np.ndarray] = {}
        self._matched: dict[int, set[tuple[int, int]]] = {}
        self._matches: dict[tuple[int, int, int], np.ndarray] = {}

    @contextmanager
    def quiet(self):
        """COLMAP logs every step through glog on fd 2 and resets the log level inside its calls, so
        send fd 2 to a log file in the scratch folder for the duration of a call."""
        sys.stderr.flush()
        saved = os.dup(2)
        try:
            with open(self.root / "colmap.log", "ab") as f:
                os.dup2(f.fileno(), 2)
                try:
                    yield
                finally:
                    os.dup2(saved, 2)
        finally:
            os.close(saved)

    def device(self):
        return self.pycolmap.Device.cpu

    def db(self, feat: tuple[int, bool], frames: list[int] | None = None) -> Path:
        """Database of this feature setting holding the features of `frames` (default: every frame);
        extracts only what is missing, so a quick pre-check on a few frames costs no extra work later."""
        want = set(range(self.n)) if frames is None else set(frames)
        have = self._extracted.setdefault(feat, set())
        path = self.root / f"db_oct{feat[0]}_mask{int(feat[1])}.db"
        missing = sorted(want - have)
        if not missing:
            return path
        pc = self.pycolmap
        ext = pc.FeatureExtractionOptions()
        ext.sift.first_octave = feat[0]
        ext.num_threads = self.options.num_threads
        ext.use_gpu = False
        reader = pc.ImageReaderOptions()
        reader.camera_model = "SIMPLE_RADIAL"
        if feat[1] and self.mask_dir is not None:
            reader.mask_path = self.mask_dir
        if have:  # later batches must share the first batch's camera (one camera for the clip)
            db = pc.Database.open(path)
            try:
                reader.existing_camera_id = db.read_all_cameras()[0].camera_id
            finally:
                db.close()
        with self.quiet():
            pc.extract_features(path, self.images, image_names=[_name(i) for i in missing],
                                camera_mode=pc.CameraMode.SINGLE, reader_options=reader,
                                extraction_options=ext, device=self.device())
        db = pc.Database.open(path)
        try:
            ids = {im.name: im.image_id for im in db.read_all_images()}  # ids differ between databases
            self._image_ids[feat] = ids
            for i in missing:
                self._keypoints[(feat, i)] = db.read_keypoints(ids[_name(i)])[:, :2].astype(np.float32)
        finally:
            db.close()
        have.update(missing)
        self._matched.setdefault(feat, set())
        return path

    def keypoints(self, feat: tuple[int, bool], i: int) -> np.ndarray:
        """(K, 2) keypoint pixel positions of frame i (COLMAP: pixel centre at +0.5)."""
        self.db(feat, [i])
        return self._keypoints[(feat, i)].astype(np.float64)  # held as COLMAP stores them (float32)

    def match(self, feat: tuple[int, bool], pairs: list[tuple[int, int]]) -> None:
        """Match and geometrically verify the given frame pairs (skips pairs already matched)."""
        pc = self.pycolmap
        path = self.db(feat, sorted({i for pair in pairs for i in pair}))
        todo = sorted({(min(a, b), max(a, b)) for a, b in pairs if a != b} - self._matched[feat])
        if not todo:
            return
        pair_file = self.root / "pairs.txt"
        mo = pc.FeatureMatchingOptions()
        mo.num_threads = self.options.num_threads
        mo.use_gpu = False
        po = pc.ImportedPairingOptions()
        po.match_list_path = pair_file
        vo = pc.TwoViewGeometryOptions()
        vo.ransac.random_seed = self.options.seed  # reproducible verification (default: random)
        # COLMAP holds the features of every image of one call until it returns (+165 MB for the 599
        # consecutive pairs of a 600-frame clip): a few dozen pairs per call keep that bounded
        for start in range(0, len(todo), MATCH_PAIRS_PER_CALL):
            pair_file.write_text("".join(f"{_name(a)} {_name(b)}\n" for a, b in todo[start:start + MATCH_PAIRS_PER_CALL]))
            with self.quiet():
                pc.match_image_pairs(path, matching_options=mo, pairing_options=po, verification_options=vo,
                                     device=self.device())
            release_freed_memory()
        self._matched[feat].update(todo)
        self._read_verified(feat, todo)  # one database session for all of them (an open costs ~1 ms)

    def _read_verified(self, feat: tuple[int, bool], pairs: list[tuple[int, int]]) -> None:
        db = self.pycolmap.Database.open(self.db(feat, sorted({i for pair in pairs for i in pair})))
        try:
            ids = self._image_ids[feat]
            for a, b in pairs:
                lo, hi = min(a, b), max(a, b)
                try:
                    geom = db.read_two_view_geometry(ids[_name(lo)], ids[_name(hi)])
                    m = np.asarray(geom.inlier_matches, dtype=np.int32).reshape(-1, 2)
                except Exception:  # pair without a verified geometry
                    m = np.zeros((0, 2), np.int32)
                self._matches[(feat, lo, hi)] = m
                self._matches[(feat, hi, lo)] = m[:, ::-1]
        finally:
            db.close()

    def verified(self, feat: tuple[int, bool], a: int, b: int) -> np.ndarray:
        """(M, 2) int keypoint indices (in a, in b) of the verified matches of an already matched pair."""
        key = (feat, a, b)
        if key not in self._matches:
            self._read_verified(feat, [(a, b)])
        return self._matches[key]

    def set_focal(self, feat: tuple[int, bool], focal: float, known: bool = False) -> None:
        """Initial focal length of the shared camera before mapping (k1 back to 0). known: a focal the user
        gave, marked as a prior so that the mapper does not re-estimate it while registering images."""
        db = self.pycolmap.Database.open(self.db(feat))
        try:
            cam = db.read_all_cameras()[0]
            cam.params = np.array([focal, (self.w) / 2.0, (self.h) / 2.0, 0.0])
            cam.has_prior_focal_length = bool(known)
            db.update_camera(cam)
        finally:
            db.close()


# ---------------------------------------------------------------- parallax pre-check

def _wide_gap_pairs(n: int, max_pairs_per_gap: int = 4) -> tuple[list[tuple[int, int]], tuple[int, ...]]:
    """Frame pairs 8, 16, 32, 64 and 128 frames apart, plus one gap of ~80 % of the clip: parallax grows with
    the baseline, so the widest gaps that still match carry the evidence (lucia: 2.9x the noise at 32 frames,
    5.4x at 64)."""
    gaps = {g for g in (8, 16, 32, 64, 128) if g < n} | ({int(0.8 * (n - 1))} if n >= 12 else set())
    gaps = tuple(sorted(g for g in gaps if g >= 1) or (n - 1,))
    pairs = []
    for g in gaps:
        starts = np.unique(np.linspace(0, n - 1 - g, min(max_pairs_per_gap, n - g)).round().astype(int))
        pairs += [(int(s), int(s) + g) for s in starts]
    return pairs, gaps


def _sampson_distance(F: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(M,) first-order geometric distance (px) of matches a -> b (M, 2) to the epipolar geometry F."""
    ah, bh = np.c_[a, np.ones(len(a))], np.c_[b, np.ones(len(b))]
    Fa, Ftb = ah @ F.T, bh @ F
    den = Fa[:, 0] ** 2 + Fa[:, 1] ** 2 + Ftb[:, 0] ** 2 + Ftb[:, 1] ** 2
    return np.abs(np.sum(bh * Fa, axis=1)) / np.sqrt(np.maximum(den, 1e-18))


def measure_parallax(scratch: _Scratch, feat: tuple[int, bool], pairs: list[tuple[int, int]],
                     gaps: tuple[int, ...], focal: float | None = None) -> ParallaxCheck:
    """Evidence of camera translation from verified matches across wide frame gaps.

    Static: the median displacement of the matches. Rotation: a camera that only rotates maps every match
    by x_b ~ K R K^-1 x_a (whatever the scene's depth or shape), so the residual of the best such model
    (`mcfx.geometry.fit_rotation_only`, one focal for all pairs, or the given one) is pure measurement noise
    for a pan and grows with parallax for a translating camera. The noise is measured on the same matches
    as their distance to a general two-view (fundamental-matrix) fit, which parallax does not affect.
    Their ratio (90th percentiles, median over a gap's pairs, widest informative gap) is ~1.5-2.5 for pans
    and static cameras and grows with translation / depth; a homography residual, which a dominant plane
    keeps small for any camera motion, is kept for information only."""
    from mcfx.geometry import fit_rotation_only

    disps, h_res, n_matches = [], [], 0
    usable: list[tuple[int, np.ndarray, np.ndarray]] = []
    for a, b in pairs:
        m = scratch.verified(feat, a, b)
        if len(m) < 8:
            continue
        pa = scratch.keypoints(feat, a)[m[:, 0]]
        pb = scratch.keypoints(feat, b)[m[:, 1]]
        n_matches += len(m)
        disps.append(float(np.median(np.linalg.norm(pa - pb, axis=1))))
        if len(m) >= MIN_ROTATION_MATCHES:
            usable.append((b - a, pa, pb))
    rot = dict(rotation_ratio=float("nan"), rotation_residual_px=float("nan"), epipolar_noise_px=float("nan"),
               rotation_gap=0, rotation_focal_px=float("nan"))
    if usable:
        fit = fit_rotation_only([(pa, pb) for _, pa, pb in usable], scratch.w, scratch.h, focal=focal)
        per_gap: dict[int, list[tuple[float, float, float]]] = {}
        for (gap, pa, pb), e in zip(usable, fit.residuals):
            F, _ = cv2.findFundamentalMat(pa, pb, cv2.FM_RANSAC, 1.0, 0.999)
            if F is None or F.shape[0] < 3:
                continue
            noise = float(np.quantile(_sampson_distance(F[:3], pa, pb), 0.9))
            res = float(np.quantile(e, 0.9))
            per_gap.setdefault(gap, []).append((res / max(noise, 1e-3), res, noise))
            H, _ = cv2.findHomography(pa, pb, cv2.RANSAC, 3.0)
            if H is not None:
                proj = cv2.perspectiveTransform(pa.reshape(-1, 1, 2), H).reshape(-1, 2)
                h_res.append(float(np.median(np.linalg.norm(proj - pb, axis=1))))
        if per_gap:
            summary = {g: np.median(np.array(v), axis=0) for g, v in per_gap.items()}
            gap = max(summary, key=lambda g: summary[g][0])
            ratio, res, noise = (float(x) for x in summary[gap])
            rot = dict(rotation_ratio=ratio, rotation_residual_px=res, epipolar_noise_px=noise, rotation_gap=int(gap),
                       rotation_focal_px=fit.focal)
    return ParallaxCheck(
        median_displacement_px=float(np.median(disps)) if disps else float("nan"),
        homography_residual_px=float(np.median(h_res)) if h_res else float("nan"),
        gaps=gaps, n_pairs=len(disps), n_matches=n_matches, **rot)


def verified_matches(frames: np.ndarray, masks: np.ndarray | None, pairs: list[tuple[int, int]],
                     options: SolveOptions | None = None) -> dict[tuple[int, int], tuple[np.ndarray, np.ndarray]]:
    """SIFT matches of the given frame pairs, geometrically verified by COLMAP (the solve's own features:
    first_octave 0, person pixels masked). Returns {(a, b): (xy_a (M, 2), xy_b (M, 2))} in COLMAP's pixel
    convention (pixel centres at +0.5, so the image centre is (W/2, H/2)); pairs without a verified
    geometry are left out."""
    options = options or SolveOptions()
    root = Path(tempfile.mkdtemp(prefix="mcfx_colmap_"))
    try:
        _quiet_colmap()
        scratch = _Scratch(frame_stack(frames), masks, options, root)
        feat = (0, scratch.mask_dir is not None)
        scratch.match(feat, pairs)
        out = {}
        for a, b in pairs:
            m = scratch.verified(feat, a, b)
            if len(m):
                out[(a, b)] = (scratch.keypoints(feat, a)[m[:, 0]], scratch.keypoints(feat, b)[m[:, 1]])
        return out
    finally:
        shutil.rmtree(root, ignore_errors=True)


# ---------------------------------------------------------------- one attempt

def select_keyframes(motion_px: np.ndarray, target_px: float, max_gap: int) -> list[int]:
    """Keyframe indices from per-step motion (N-1,) (median displacement between frames i and i+1):
    a new keyframe when the accumulated motion reaches `target_px` or after `max_gap` frames.
    Always includes the first and last frame."""
    n = len(motion_px) + 1
    keys, acc = [0], 0.0
    for i in range(1, n):
        acc += float(motion_px[i - 1])
        if acc >= target_px or i - keys[-1] >= max_gap:
            keys.append(i)
            acc = 0.0
    if keys[-1] != n - 1:
        keys.append(n - 1)
    return keys


def keyframe_pairs(keys: list[int], neighbours: int, quadratic: bool) -> list[tuple[int, int]]:
    """Frame pairs to match among keyframes: each with its next `neighbours` keyframes, plus (quadratic)
    keyframes 2^k apart, like COLMAP's sequential matcher; long gaps give long tracks and wide angles."""
    out = set()
    for a in range(len(keys)):
        for b in range(a + 1, min(len(keys), a + 1 + neighbours)):
            out.add((keys[a], keys[b]))
        step = 1
        while quadratic and a + step < len(keys):
            out.add((keys[a], keys[a + step]))
            step *= 2
    return sorted(out)


@dataclass
class _Result:
    """Mutable working result of one attempt (internal)."""

    report: AttemptReport
    K: np.ndarray | None = None
    poses: dict[int, np.ndarray] = field(default_factory=dict)       # frame -> world_to_cam (4,4)
    obs: dict[int, tuple[np.ndarray, np.ndarray]] = field(default_factory=dict)  # frame -> (pid, xy)
    # points indexed by pid (rows of ids no model used are NaN): arrays, not a dict of 100k small arrays
    points: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    colors: np.ndarray = field(default_factory=lambda: np.zeros((0, 3), np.uint8))


def _mapper_options(attempt: Attempt, options: SolveOptions, n_keyframes: int):
    pycolmap = import_pycolmap()

    opts = pycolmap.IncrementalPipelineOptions()
    opts.num_threads = options.num_threads
    opts.random_seed = options.seed
    opts.mapper.random_seed = options.seed
    opts.triangulation.random_seed = options.seed
    opts.min_model_size = max(3, min(10, n_keyframes // 3))
    opts.multiple_models = False  # extra models are not used, and discarding failed ones stripped the kept one's points (pycolmap 4.2.1)
    opts.extract_colors = True
    opts.image_names = []  # set by caller
    opts.ba_refine_extra_params = attempt.refine_k1
    opts.ba_refine_focal_length = attempt.map_focal
    opts.mapper.abs_pose_refine_focal_length = attempt.map_focal
    opts.mapper.abs_pose_refine_extra_params = attempt.refine_k1
    return opts


def keyframe_windows(keys: list[int], max_keyframes: int, overlap: int) -> list[list[int]]:
    """Keyframes split into windows of at most `max_keyframes`, each sharing its first `overlap` keyframes
    with the window before (one window when they all fit). Each window is mapped as its own model, so
    the solve's memory and its time per keyframe stay bounded however long the clip is."""
    k = len(keys)
    if k <= max_keyframes:
        return [list(keys)]
    m = math.ceil((k - overlap) / (max_keyframes - overlap))
    starts = [round(j * (k - overlap) / m) for j in range(m)]
    ends = [starts[j + 1] + overlap for j in range(m - 1)] + [k]
    return [list(keys[a:b]) for a, b in zip(starts, ends)]


def _map_keyframes(scratch: _Scratch, oc: tuple[int, bool], keys: list[int], opts, options: SolveOptions,
                   out: Path, carried: Path | None = None) -> tuple[object | None, int]:
    """Incremental mapping of these keyframes (continuing the model in `carried`, when given). Returns the
    largest usable model (or None) and the number of models COLMAP made."""
    pycolmap = import_pycolmap()

    opts.image_names = [_name(k) for k in keys]
    extra = {} if carried is None else {"input_path": carried}

    def run():
        shutil.rmtree(out, ignore_errors=True)
        out.mkdir(parents=True)
        pycolmap.set_random_seed(options.seed)
        with scratch.quiet():
            return pycolmap.incremental_mapping(scratch.db(oc), scratch.images, out, options=opts, **extra)

    def usable(ms: dict) -> dict:
        return {k: r for k, r in ms.items() if r.num_reg_images() >= 2 and r.num_points3D() >= 10}

    models = run()
    if carried is None and not usable(models) and options.low_parallax_init_angle_deg < opts.mapper.init_min_tri_angle:
        # COLMAP starts a model only from two views whose rays meet at >= 16 deg (halved once when that
        # fails); a camera that travels 0.3 m past a room 4-7 m deep never gets there.
        opts.mapper.init_min_tri_angle = options.low_parallax_init_angle_deg
        models = run()
    n_models = len(models)
    models = usable(models)
    return (max(models.values(), key=lambda r: r.num_reg_images()) if models else None), n_models


def _carry_overlap(rec, overlap: list[int], folder: Path) -> Path:
    """The model with only the overlap keyframes still posed, written to `folder` for the next window's
    mapping to continue from (points seen only by the dropped keyframes go with them)."""
    carry = import_pycolmap().Reconstruction(rec)
    keep = {_name(k) for k in overlap}
    for image in list(carry.images.values()):
        if image.has_pose and image.name not in keep:
            carry.deregister_frame(image.frame_id)
    shutil.rmtree(folder, ignore_errors=True)
    folder.mkdir(parents=True)
    carry.write(folder)
    return folder


def _pose_matrix(cam_from_world) -> np.ndarray:
    """A pycolmap Rigid3d (camera from world) as a (4, 4) world_to_cam matrix."""
    T = np.eye(4)
    T[:3, :4] = cam_from_world.matrix()
    return T


def _model_poses(rec) -> dict[int, np.ndarray]:
    """frame -> world_to_cam (4, 4) of the model's posed images."""
    poses = {}
    for image in rec.images.values():
        if image.has_pose:
            poses[int(image.name.split(".")[0])] = _pose_matrix(image.cam_from_world())
    return poses


def _overlap_similarity(chain: dict[int, np.ndarray], local: dict[int, np.ndarray],
                        frames: list[int]) -> tuple[float, np.ndarray, np.ndarray] | None:
    """Similarity (s, R, t), X_chain = s R X_local + t, that puts a window's model onto the poses already
    solved, from the keyframes both hold: R from their camera rotations (a camera path is nearly a line,
    whose roll about itself its centres alone leave loose), s and t from their centres given R."""
    common = [i for i in frames if i in chain and i in local]
    if len(common) < 3:
        return None
    U, _, Vt = np.linalg.svd(sum(chain[i][:3, :3].T @ local[i][:3, :3] for i in common))
    R = U @ np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt))]) @ Vt
    cc = np.array([_center(chain[i]) for i in common])
    cl = np.array([_center(local[i]) for i in common]) @ R.T
    dc, dl = cc - cc.mean(axis=0), cl - cl.mean(axis=0)
    spread = float((dl ** 2).sum())
    if spread <= 0:
        return None
    s = float((dc * dl).sum()) / spread
    if not s > 0:
        return None
    return s, R, cc.mean(axis=0) - s * cl.mean(axis=0)


def _collect_model(rec, res: _Result, model_frames: dict[int, np.ndarray], options: SolveOptions,
                   errors: list[np.ndarray], sim: tuple[float, np.ndarray, np.ndarray] | None = None) -> None:
    """Add a (window's) model to the attempt's result: the poses of keyframes not posed yet, its points
    under ids of their own (each frame's observations refer to the points of the model that posed it),
    and each new frame's per-keypoint point id for registering the frames around it. `sim` moves the
    model onto the poses already solved (`_overlap_similarity`)."""
    offset = len(res.points)
    s, R, t = sim if sim is not None else (1.0, np.eye(3), np.zeros(3))
    K = res.K
    ids = np.fromiter(rec.points3D.keys(), dtype=np.int64, count=rec.num_points3D())
    xyz = np.full((int(ids.max(initial=-1)) + 1, 3), np.nan)
    rgb = np.zeros((len(xyz), 3), np.uint8)
    for pid, p in rec.points3D.items():
        xyz[pid] = p.xyz
        rgb[pid] = p.color
    res.points = np.concatenate([res.points, s * xyz @ R.T + t])
    res.colors = np.concatenate([res.colors, rgb])
    for image in rec.images.values():
        i = int(image.name.split(".")[0])
        if not image.has_pose or i in res.poses:
            continue
        pids = np.array([p.point3D_id for p in image.points2D], dtype=np.uint64)
        have = pids != INVALID_ID
        pids[have] += np.uint64(offset)
        model_frames[i] = pids
        T = _pose_matrix(image.cam_from_world())
        if sim is not None:
            Rc = T[:3, :3] @ R.T
            T[:3, :3], T[:3, 3] = Rc, s * T[:3, 3] - Rc @ t
        idx = np.flatnonzero(have)
        xy = np.array([image.points2D[j].xy for j in idx], dtype=np.float64).reshape(-1, 2) - 0.5
        pid = pids[have].astype(np.int64)
        e = _reprojection_errors(K, T, res.points[pid], xy)
        keep = e <= options.abs_pose_max_error_px  # observations the pinhole refit cannot explain are outliers
        res.poses[i] = T
        res.obs[i] = (pid[keep], xy[keep])
        errors.append(e[keep])


def _run_attempt(scratch: _Scratch, attempt: Attempt, motion_px: np.ndarray, options: SolveOptions) -> _Result:
    pycolmap = import_pycolmap()

    t0 = time.perf_counter()
    n, w, h = scratch.n, scratch.w, scratch.h
    oc = (attempt.first_octave, attempt.use_masks and scratch.mask_dir is not None)
    keys = select_keyframes(motion_px, attempt.keyframe_motion_px, attempt.max_keyframe_gap)
    windows = keyframe_windows(keys, options.max_window_keyframes, options.window_overlap_keyframes)
    scratch.match(oc, sorted({pair for window in windows
                              for pair in keyframe_pairs(window, attempt.keyframe_neighbours, attempt.quadratic_pairs)}))
    known = options.focal_px is not None
    scratch.set_focal(oc, options.focal_px if known else attempt.focal_factor * max(w, h), known=known)

    opts = _mapper_options(attempt, options, len(windows[0]))
    work = scratch.root / f"sparse_{attempt.name}"
    rec, n_models = _map_keyframes(scratch, oc, windows[0], opts, options, work / "window0")

    def report(**kw) -> AttemptReport:
        base = dict(name=attempt.name, n_keyframes=len(keys), n_models=n_models, n_registered=0,
                    focal=float("nan"), focal_radial=float("nan"), k1=float("nan"), median_tri_angle_deg=float("nan"),
                    mean_reprojection_error_px=float("nan"), min_points_per_frame=0,
                    seconds=time.perf_counter() - t0, failed=("no model",), n_windows=len(windows))
        base.update(kw)
        return AttemptReport(**base)

    if rec is None:
        return _Result(report())
    cam = next(iter(rec.cameras.values()))
    focal_radial, k1 = float(cam.params[0]), float(cam.params[3])
    angles = [_triangulation_angles(rec)]

    # Downstream uses a pinhole K: refit the model with k1 fixed at 0 (focal and poses re-adjusted).
    cam.params = np.array([focal_radial, cam.params[1], cam.params[2], 0.0])
    rec.cameras[cam.camera_id] = cam
    ba = pycolmap.BundleAdjustmentOptions()
    ba.refine_focal_length = not known
    ba.refine_extra_params = False
    ba.refine_principal_point = False
    ba.print_summary = False
    ba.ceres.solver_options.num_threads = options.num_threads
    with scratch.quiet():
        pycolmap.bundle_adjustment(rec, ba)
    cam = copy.copy(rec.cameras[cam.camera_id])  # a copy: it outlives this window's model
    f = float(cam.params[0])
    model_error = _median_point_error(rec)
    profile = (float("nan"), float("nan"))
    if not known:
        profile, window_error = _focal_profile(rec, cam.camera_id, ba, scratch)
        model_error = model_error if window_error is None else window_error
    # COLMAP pixel centres sit at +0.5; ours at integer coordinates.
    K = np.array([[f, 0, cam.params[1] - 0.5], [0, f, cam.params[2] - 0.5], [0, 0, 1.0]])

    res = _Result(report(), K=K)
    errors: list[np.ndarray] = []
    model_frames: dict[int, np.ndarray] = {}  # frame -> per-keypoint point id (INVALID_ID if none)
    _collect_model(rec, res, model_frames, options, errors)
    # Later windows continue from the previous window's overlap keyframes with the pinhole camera the first
    # window fitted held fixed (one lens for the clip), and are put onto the poses already solved.
    cont = _mapper_options(dataclasses.replace(attempt, refine_k1=False, map_focal=False), options, 3)
    for j, (before, window) in enumerate(zip(windows, windows[1:]), start=1):
        overlap = sorted(set(window) & set(before))
        carried = _carry_overlap(rec, overlap, work / f"carry{j}")
        rec, _ = _map_keyframes(scratch, oc, window, cont, options, work / f"window{j}", carried=carried)
        sim = None if rec is None else _overlap_similarity(res.poses, _model_poses(rec), overlap)
        if sim is None:
            break  # the frames after this window stay unregistered: the coverage check says so
        angles.append(_triangulation_angles(rec))
        _collect_model(rec, res, model_frames, options, errors, sim)
        shutil.rmtree(work / f"window{j - 1}", ignore_errors=True)
        release_freed_memory()
    all_angles = np.concatenate(angles)
    tri = float(np.median(all_angles)) if len(all_angles) else 0.0
    del rec

    # Place every frame outside the model by absolute pose from matches to the nearest model frames.
    model_keys = sorted(model_frames)
    todo = [i for i in range(n) if i not in res.poses]
    neighbours = {i: _nearest(model_keys, i, 2) for i in todo}
    scratch.match(oc, [(i, k) for i in todo for k in neighbours[i]])
    est = pycolmap.AbsolutePoseEstimationOptions()
    est.ransac.max_error = options.abs_pose_max_error_px
    est.ransac.random_seed = options.seed
    refine = pycolmap.AbsolutePoseRefinementOptions()
    for i in todo:
        kp = scratch.keypoints(oc, i) + 0.5
        corr: dict[int, int] = {}
        for k in neighbours[i]:
            m = scratch.verified(oc, i, k)
            if len(m) == 0:
                continue
            pid = model_frames[k][m[:, 1]]
            for a, p in zip(m[:, 0], pid):
                if p != INVALID_ID and int(a) not in corr:
                    corr[int(a)] = int(p)
        if len(corr) < options.min_points_per_frame:
            continue
        idx = np.fromiter(corr.keys(), dtype=np.int64)
        pid = np.fromiter(corr.values(), dtype=np.int64)
        p3 = res.points[pid]
        out_pose = pycolmap.estimate_and_refine_absolute_pose(kp[idx], p3, cam, est, refine)
        if out_pose is None or int(out_pose["num_inliers"]) < options.min_points_per_frame:
            continue
        inl = np.asarray(out_pose["inlier_mask"], dtype=bool)
        T = _pose_matrix(out_pose["cam_from_world"])
        xy = kp[idx][inl] - 0.5
        e = _reprojection_errors(K, T, p3[inl], xy)
        keep = e <= options.abs_pose_max_error_px
        res.poses[i] = T
        res.obs[i] = (pid[inl][keep], xy[keep])
        errors.append(e[keep])

    counts = [len(res.obs[i][0]) for i in res.poses]
    weak = [i for i in res.poses if len(res.obs[i][0]) < options.min_points_per_frame]
    for i in weak:  # too few points to trust the pose
        del res.poses[i], res.obs[i]
    all_err = np.concatenate(errors) if errors else np.zeros(0)
    n_reg = len(res.poses)
    failed = []
    if n_reg < math.ceil(options.min_coverage * n):
        failed.append(f"registered {n_reg}/{n} frames (< {options.min_coverage:.0%})")
    if not tri >= options.min_tri_angle_deg:
        failed.append(f"median triangulation angle {tri:.1f} deg (< {options.min_tri_angle_deg:g})")
    if not abs(k1) < options.max_abs_k1:
        failed.append(f"|k1| = {abs(k1):.2f} (>= {options.max_abs_k1:g})")
    if not known and not (options.min_focal_factor * max(w, h) < f < 10 * max(w, h)):
        failed.append(f"focal {f:.0f} px is implausible")
    res.report = report(n_registered=n_reg, focal=f, focal_radial=focal_radial, k1=k1, median_tri_angle_deg=tri,
                        mean_reprojection_error_px=float(all_err.mean()) if len(all_err) else float("nan"),
                        min_points_per_frame=int(min(counts)) if counts else 0, failed=tuple(failed),
                        model_error_px=model_error, focal_profile_px=profile)
    return res


def _focal_profile(rec, camera_id: int, ba, scratch: "_Scratch") -> tuple[tuple[float, float], float | None]:
    """Mean reprojection errors of the keyframe model re-adjusted (poses and points) with the focal held at
    each of FOCAL_PROFILE_FACTORS x the refit focal (median over points of their reprojection error). Why:
    attempts from different starts can agree only because the refit drifts the same way; a flat profile
    says the footage does not pin the focal.

    A model of more than FOCAL_PROFILE_MAX_IMAGES keyframes (a long clip) is profiled on its middle ones
    only, re-adjusted at the refit focal too, whose error is returned as the reference for the profile
    (None for smaller models: their reference is the model's own error). The footage's evidence for the
    focal is local; adjusting 150-200 keyframes three times made a 600-frame solve superlinear."""
    pycolmap = import_pycolmap()

    f = float(rec.cameras[camera_id].params[0])
    held = pycolmap.BundleAdjustmentOptions()
    held.refine_focal_length = False
    held.refine_principal_point = False
    held.refine_extra_params = False
    held.print_summary = False
    held.ceres.solver_options.num_threads = ba.ceres.solver_options.num_threads
    base, factors, reference = rec, FOCAL_PROFILE_FACTORS, None
    posed = sorted((im.name, im.frame_id) for im in rec.images.values() if im.has_pose)
    if len(posed) > FOCAL_PROFILE_MAX_IMAGES:
        start = (len(posed) - FOCAL_PROFILE_MAX_IMAGES) // 2
        keep = {fid for _, fid in posed[start:start + FOCAL_PROFILE_MAX_IMAGES]}
        base = pycolmap.Reconstruction(rec)
        for _, fid in posed:
            if fid not in keep:
                base.deregister_frame(fid)  # drops its observations (and points left with one view)
        factors = (1.0, *FOCAL_PROFILE_FACTORS)
    out = []
    for factor in factors:
        trial = pycolmap.Reconstruction(base)
        cam = trial.cameras[camera_id]
        params = np.array(cam.params, dtype=np.float64)
        params[0] = factor * f
        cam.params = params
        trial.cameras[camera_id] = cam
        with scratch.quiet():
            pycolmap.bundle_adjustment(trial, held)
        e = _median_point_error(trial)
        out.append(e if np.isfinite(e) else float("inf"))
    if len(out) > len(FOCAL_PROFILE_FACTORS):
        reference, out = out[0], out[1:]
    return tuple(out), reference


def _median_point_error(rec) -> float:
    """Median over the model's points of their mean reprojection error (px): robust to the few points a
    held-focal re-adjustment can throw far off."""
    rec.update_point_3d_errors()
    errors = [p.error for p in rec.points3D.values()]
    return float(np.median(errors)) if errors else float("nan")


def _nearest(sorted_keys: list[int], i: int, per_side: int) -> list[int]:
    import bisect

    pos = bisect.bisect_left(sorted_keys, i)
    return sorted_keys[max(0, pos - per_side):pos] + sorted_keys[pos:pos + per_side]


def _reprojection_errors(K: np.ndarray, world_to_cam: np.ndarray, points: np.ndarray, xy: np.ndarray) -> np.ndarray:
    """(K,) pixel distances between projected points (K, 3) and observations (K, 2)."""
    pc = points @ world_to_cam[:3, :3].T + world_to_cam[:3, 3]
    z = np.where(np.abs(pc[:, 2]) > 1e-12, pc[:, 2], 1e-12)
    uv = np.stack([K[0, 0] * pc[:, 0] / z + K[0, 2], K[1, 1] * pc[:, 1] / z + K[1, 2]], axis=1)
    return np.linalg.norm(uv - xy, axis=1)


def _triangulation_angles(rec) -> np.ndarray:
    """Per point of the model, the largest angle between any two rays of its track (degrees)."""
    centers = {iid: np.asarray(im.projection_center()) for iid, im in rec.images.items() if im.has_pose}
    angles = []
    for p in rec.points3D.values():
        ids = [el.image_id for el in p.track.elements if el.image_id in centers]
        if len(ids) < 2:
            continue
        rays = np.array([centers[i] for i in ids]) - np.asarray(p.xyz)
        rays /= np.linalg.norm(rays, axis=1, keepdims=True) + 1e-12
        cos = np.clip((rays @ rays.T).min(), -1.0, 1.0)
        angles.append(math.degrees(math.acos(cos)))
    return np.array(angles, dtype=np.float64)


# ---------------------------------------------------------------- agreement and result

def _path_agreement(a: _Result, b: _Result) -> float:
    """Mean camera-centre distance after similarity alignment of b onto a, as a fraction of a's path."""
    common = sorted(set(a.poses) & set(b.poses))
    if len(common) < 3:
        return float("inf")
    ca = np.array([_center(a.poses[i]) for i in common])
    cb = np.array([_center(b.poses[i]) for i in common])
    path = float(np.linalg.norm(np.diff(ca, axis=0), axis=1).sum())
    if path <= 0:
        return float("inf")
    s, R, t = umeyama_similarity(cb, ca)
    aligned = s * cb @ R.T + t
    return float(np.linalg.norm(aligned - ca, axis=1).mean() / path)


def _center(T: np.ndarray) -> np.ndarray:
    return -T[:3, :3].T @ T[:3, 3]


def _interpolate_pose(poses: dict[int, np.ndarray], i: int) -> np.ndarray:
    """Pose for an unregistered frame: slerp/lerp between the nearest registered frames (or copy)."""
    from scipy.spatial.transform import Rotation, Slerp

    keys = sorted(poses)
    before = [k for k in keys if k < i]
    after = [k for k in keys if k > i]
    if not before or not after:
        return poses[before[-1] if before else after[0]].copy()
    a, b = before[-1], after[0]
    t = (i - a) / (b - a)
    rot = Slerp([0.0, 1.0], Rotation.from_matrix([poses[a][:3, :3], poses[b][:3, :3]]))([t]).as_matrix()[0]
    c = (1 - t) * _center(poses[a]) + t * _center(poses[b])
    T = np.eye(4)
    T[:3, :3] = rot
    T[:3, 3] = -rot @ c
    return T


def _to_solve(res: _Result, n: int, width: int, height: int, fps: float, diag: SolveDiagnostics) -> CameraSolve:
    used = np.unique(np.concatenate([pid for pid, _ in res.obs.values()] or [np.zeros(0, np.int64)]))
    points = res.points[used].reshape(-1, 3)
    colors = res.colors[used].reshape(-1, 3)
    offsets, ids, xys = [0], [], []
    for i in range(n):
        if i in res.obs:
            pid, xy = res.obs[i]
            ids.append(np.searchsorted(used, pid).astype(np.int64))
            xys.append(xy.astype(np.float32))
        offsets.append(offsets[-1] + (len(ids[-1]) if i in res.obs else 0))
    registered = np.array([i in res.poses for i in range(n)])
    cams = [Camera(res.K.copy(), res.poses[i] if i in res.poses else _interpolate_pose(res.poses, i))
            for i in range(n)]
    return CameraSolve(width, height, fps, cams, registered, points, colors, np.array(offsets, np.int64),
                       np.concatenate(ids) if ids else np.zeros(0, np.int64),
                       np.concatenate(xys) if xys else np.zeros((0, 2), np.float32), diag)


def format_frame_ranges(frames: list[int]) -> str:
    """'3-7, 12' style summary of frame indices."""
    out, start = [], None
    for k, i in enumerate(frames):
        if start is None:
            start = i
        if k + 1 == len(frames) or frames[k + 1] != i + 1:
            out.append(f"{start}" if start == i else f"{start}-{i}")
            start = None
    return ", ".join(out)


# ---------------------------------------------------------------- entry point

def solve_cameras(frames: np.ndarray, masks: np.ndarray | None = None, fps: float = 24.0,
                  options: SolveOptions | None = None, progress: Progress | None = None) -> CameraSolve:
    """Solve per-frame cameras of a clip.

    frames: (N, H, W, 3) uint8 RGB at working resolution; masks: optional (N, H, W) bool, True = person
    (its pixels give no features). Returns a `CameraSolve` whose diagnostics carry the verdict (one of
    VERDICTS); raises `NoParallaxError` for a static or purely rotating camera and `McfxError` when no
    consistent solve is found.
    """
    options = options or SolveOptions()
    progress = progress or Progress(quiet=True)
    frames = frame_stack(frames)
    if frames.ndim != 4 or frames.shape[-1] != 3 or frames.dtype != np.uint8:
        raise ValueError(f"frames must be (N, H, W, 3) uint8, got {frames.shape} {frames.dtype}")
    n, h, w = frames.shape[:3]
    if n < 8:
        raise McfxError(f"the clip has only {n} frames; the camera solve needs at least 8",
                        "use a longer clip (a few seconds of video)")
    if masks is not None and (len(masks) != n or np.asarray(masks[0]).shape != (h, w)):
        raise ValueError(f"masks must be N = {n} masks of (H, W) = {(h, w)}, got {len(masks)} of "
                         f"{np.asarray(masks[0]).shape}")
    if options.focal_px is not None and not options.focal_px > 0:
        raise McfxError(f"the focal length must be positive, got {options.focal_px}", "pass --focal PX or --fov DEG")
    t0 = time.perf_counter()
    root = Path(tempfile.mkdtemp(prefix="mcfx_colmap_"))
    try:
        _quiet_colmap()
        scratch = _Scratch(frames, masks, options, root)
        attempts = _attempts_for(options)
        oc0 = (attempts[0].first_octave, attempts[0].use_masks and scratch.mask_dir is not None)
        with progress.stage("cameras: parallax check", total=1) as tick:
            wide, gaps = _wide_gap_pairs(n)
            scratch.match(oc0, wide)  # features of these few frames only: a static or panning camera stops here
            parallax = measure_parallax(scratch, oc0, wide, gaps, focal=options.focal_px)
            tick.advance()
        progress.message(f"cameras: median motion across {'/'.join(map(str, gaps))}-frame gaps "
                         f"{parallax.median_displacement_px:.2f} px; a pure rotation leaves "
                         f"{parallax.rotation_ratio:.1f}x the epipolar noise across {parallax.rotation_gap} frames")
        _refuse_without_parallax(parallax, options)
        with progress.stage("cameras: features", total=1) as tick:
            scratch.match(oc0, [(i, i + 1) for i in range(n - 1)])
            tick.advance()
        motion = np.array([_median_motion(scratch, oc0, i, i + 1) for i in range(n - 1)])

        path_allowed = _path_allowed(parallax, options)
        results: list[_Result] = []
        comparisons: list[tuple[str, str, float, float]] = []
        accepted: tuple[_Result, _Result, float, float] | None = None
        consistent: list[tuple[_Result, _Result, float, float]] = []  # paths agree, focals within the spread
        tried: list[Attempt] = []
        with progress.stage("cameras: solve", total=len(attempts) + 2) as tick:
            queue = list(attempts)
            while queue and accepted is None:
                attempt = queue.pop(0)
                tick.note(attempt.name)
                res = _run_attempt(scratch, attempt, motion, options)
                if not res.report.passed:  # never delivered: keep its report and path, not its points
                    res.obs, res.points, res.colors = {}, res.points[:0], res.colors[:0]
                release_freed_memory()  # COLMAP's freed mapping memory back to the OS before the next attempt
                results.append(res)
                tried.append(attempt)
                tick.advance()
                log.info("attempt %s: %s", attempt.name, res.report)
                for other, other_attempt in zip(results[:-1], tried):
                    if not (res.report.passed and other.report.passed
                            and _independent(attempt, other_attempt, options.focal_px is not None)):
                        continue
                    frel = abs(res.report.focal - other.report.focal) / max(res.report.focal, other.report.focal)
                    prel = _path_agreement(other, res)
                    comparisons.append((other.report.name, res.report.name, frel, prel))
                    if prel <= path_allowed:
                        consistent.append((other, res, frel, prel))
                    if frel <= options.focal_agreement and prel <= path_allowed:
                        accepted = (other, res, frel, prel)
                        break
                if not queue and accepted is None and len(tried) == len(attempts) and options.focal_px is None:
                    queue += _settled_attempts(results, tried, max(w, h))
        if accepted is None and not consistent:
            raise _failure(results, parallax, options, n, comparisons)
        a, b, frel, prel = accepted or min(consistent, key=lambda c: (c[2], c[3]))
        best = max((a, b), key=lambda r: (r.report.n_registered, -r.report.mean_reprojection_error_px))
        other = b if best is a else a
        prior = None
        if options.focal_px is None and (best.report.focal_profile_rise < FOCAL_FLAT_PROFILE
                                         or frel > options.focal_uncertain_spread):
            # The footage says nothing about the focal (a flat profile, or solves that agree on the path with
            # focals far apart): where a refit stopped is arbitrary (generated pure sideways travel: 22-62 %
            # off). Map once more at the paper's prior, keep it if the path agrees.
            prior_focal = w / 2.0 / math.tan(math.radians(PRIOR_FOV_DEG) / 2.0)
            attempt = tried[results.index(best)]
            with progress.stage("cameras: focal prior", total=1) as tick:
                held = _run_attempt(scratch, dataclasses.replace(attempt, name=f"{attempt.name}-prior"), motion,
                                    dataclasses.replace(options, focal_px=prior_focal))
                tick.advance()
            results.append(held)
            if held.report.passed and _path_agreement(best, held) <= path_allowed:
                prior, solved_report, best = prior_focal, best.report, held
            elif frel > options.focal_uncertain_spread:
                raise _failure(results, parallax, options, n, comparisons)
        verdict, warnings = _grade(best.report, other.report, frel, parallax, options,
                                   prior_of=solved_report if prior is not None else None)
        reports = tuple(r.report for r in results)
        diag = SolveDiagnostics(
            verdict=verdict, focal=best.report.focal, k1=best.report.k1,
            mean_reprojection_error_px=best.report.mean_reprojection_error_px,
            median_tri_angle_deg=best.report.median_tri_angle_deg, parallax=parallax, attempts=reports,
            chosen_attempt=best.report.name,
            agreement={"with": other.report.name, "focal_rel": frel, "path_rel": prel},
            seconds=time.perf_counter() - t0,
            focal_determined=False if prior is not None else best.report.focal_determined,
            warnings=warnings,
            focal_source="given" if options.focal_px is not None else "prior" if prior is not None else "solved")
        progress.message(f"cameras: {verdict} solve ({best.report.name}, agrees with {other.report.name}: "
                         f"focal {frel:.1%}, path {prel:.2%}); {best.report.n_registered}/{n} frames registered")
        for warning in warnings:
            progress.message(f"cameras: warning: {warning}")
        return _to_solve(best, n, w, h, fps, diag)
    finally:
        shutil.rmtree(root, ignore_errors=True)


def _path_allowed(parallax: ParallaxCheck, options: SolveOptions) -> float:
    """How closely two attempts' camera paths must agree: tighter when the parallax evidence is weak."""
    return (options.weak_parallax_path_agreement if parallax.rotation_ratio < options.strong_parallax_ratio
            else options.path_agreement)


def _attempts_for(options: SolveOptions) -> tuple[Attempt, ...]:
    """The attempts to run: with a known focal, the self-calibrating one is pointless and the focal starts
    all equal (the keyframe settings and masks still differ between attempts)."""
    if options.focal_px is None:
        return options.attempts
    return tuple(a for a in options.attempts if not a.map_focal and a.name != "wide-angle")


def _refuse_without_parallax(parallax: ParallaxCheck, options: SolveOptions) -> None:
    """NoParallaxError before any mapping when the wide-gap matches say the camera is static or only rotates."""
    hint = ("depth from parallax needs a camera that moves through the scene (a hand-held or walking camera), "
            "not one on a tripod")
    if parallax.n_pairs == 0:
        raise McfxError("no frames of the clip could be matched to frames 8 or more apart "
                        "(too little texture, too much blur, or a cut)",
                        "the camera solve needs a continuous shot of a textured static scene")
    if parallax.median_displacement_px < options.static_displacement_px:
        raise NoParallaxError(
            f"the camera does not move: static scene points shift by a median of "
            f"{parallax.median_displacement_px:.2f} px across {max(parallax.gaps)} frames "
            f"(< {options.static_displacement_px:g} px)", hint)
    if parallax.rotation_ratio < options.rotation_ratio:
        raise NoParallaxError(
            f"the camera only rotates (a pan or tilt, no translation): a pure rotation about the camera centre "
            f"(focal {parallax.rotation_focal_px:.0f} px) explains the matches across {parallax.rotation_gap} frames "
            f"to {parallax.rotation_residual_px:.2f} px (90th percentile), {parallax.rotation_ratio:.1f}x their "
            f"epipolar noise of {parallax.epipolar_noise_px:.2f} px; parallax needs >= {options.rotation_ratio:g}x",
            hint)


def _px(error: float) -> str:
    """A held-focal fit's error for a message: a re-adjustment can throw points far off (1e152 px seen)."""
    return f"{error:.3f} px" if np.isfinite(error) and error < 1e3 else "diverged"


def _grade(best: AttemptReport, other: AttemptReport, focal_rel: float, parallax: ParallaxCheck,
           options: SolveOptions, prior_of: AttemptReport | None = None) -> tuple[str, tuple[str, ...]]:
    """Verdict (the worst grade that applies) and one warning per reason, for an accepted pair of attempts.
    prior_of: the solved attempt whose flat focal profile sent the delivered one (`best`) to the prior focal."""
    warnings, grades = [], ["trusted"]
    if prior_of is not None:
        grades.append("focal uncertain")
        lo, hi = prior_of.focal_profile_px
        why = (f"attempts agree on the camera path but their focals are {focal_rel:.0%} apart "
               f"({prior_of.focal:.0f} vs {other.focal:.0f} px)" if focal_rel > options.focal_uncertain_spread else
               f"the fit is as good with the focal held {FOCAL_PROFILE_FACTORS[0]:g}x / {FOCAL_PROFILE_FACTORS[1]:g}x "
               f"({_px(lo)} / {_px(hi)} vs {prior_of.model_error_px:.3f} px at {prior_of.focal:.0f} px)")
        warnings.append(f"the footage says nothing about the focal length ({why}), so it is held at the "
                        f"{PRIOR_FOV_DEG:g} deg prior ({best.focal:.0f} px): depth relief scales with it; pass "
                        "--focal PX or --fov DEG if you know the lens")
    elif focal_rel > options.focal_agreement:
        grades.append("focal uncertain")
        warnings.append(f"attempts from different starting focals agree on the camera path but not on the focal "
                        f"length ({best.focal:.0f} vs {other.focal:.0f} px, {focal_rel:.1%} apart): depth relief "
                        f"scales with a focal the clip cannot confirm; pass --focal PX or --fov DEG if you know "
                        "the lens")
    elif best.focal_determined is False:
        grades.append("focal uncertain")
        lo, hi = best.focal_profile_px
        warnings.append(
            f"the footage does not pin the focal length (reprojection error {best.model_error_px:.3f} px at "
            f"{best.focal:.0f} px, {_px(lo)} / {_px(hi)} with the focal held {FOCAL_PROFILE_FACTORS[0]:g}x / "
            f"{FOCAL_PROFILE_FACTORS[1]:g}x): poses are consistent, but the depth relief scales with a focal the "
            "clip cannot confirm; pass --focal PX or --fov DEG if you know the lens")
    low = []
    if best.median_tri_angle_deg < options.low_parallax_tri_angle_deg:
        low.append(f"median triangulation angle {best.median_tri_angle_deg:.1f} deg "
                   f"(< {options.low_parallax_tri_angle_deg:g})")
    if parallax.rotation_ratio < options.low_parallax_ratio:
        low.append(f"a pure rotation leaves only {parallax.rotation_ratio:.1f}x the epipolar noise "
                   f"(< {options.low_parallax_ratio:g}x)")
    if low:
        grades.append("low parallax")
        warnings.append("the camera translates little against the scene's depth (" + "; ".join(low) +
                        "): depth from parallax is noisier and covers less of the frame")
    return max(grades, key=VERDICTS.index), tuple(warnings)


def _settled_attempts(results: list[_Result], tried: list[Attempt], long_side: int) -> list[Attempt]:
    """Two more attempts (different keyframe spacings), mapping from the refit focal of the passing attempt that explains its
    observations best (lowest reprojection error), when no attempt started within 5 % of it. The refit
    moves only part of the way from a wrong start, so a solve at the clip's true focal is (nearly) a
    fixed point: mapped again from its own focal, it refits to the same focal and path. A start-biased
    solve is not, so its re-map disagrees with it."""
    passed = [(r, a) for r, a in zip(results, tried) if r.report.passed]
    if not passed:
        return []
    best, _ = min(passed, key=lambda ra: ra[0].report.mean_reprojection_error_px)
    focal = best.report.focal
    starts = [a.focal_factor * long_side for a in tried if not a.map_focal]
    if any(abs(s - focal) <= 0.05 * focal for s in starts):
        return []
    return [Attempt("settled", keyframe_motion_px=15.0, max_keyframe_gap=4, keyframe_neighbours=6,
                    focal_factor=focal / long_side),
            Attempt("settled-dense", keyframe_motion_px=10.0, max_keyframe_gap=3, keyframe_neighbours=6,
                    focal_factor=focal / long_side)]


def _independent(a: Attempt, b: Attempt, focal_known: bool = False) -> bool:
    """Whether agreement between two attempts is evidence: they must not share the focal length they
    map with (a focal the data does not determine stays near its starting value in both). With a known
    focal (held fixed) agreement on the path is what counts, so any two attempts qualify."""
    return focal_known or a.map_focal or b.map_focal or \
        abs(a.focal_factor - b.focal_factor) > 0.05 * max(a.focal_factor, b.focal_factor)


def _median_motion(scratch: _Scratch, oc: tuple[int, bool], a: int, b: int) -> float:
    m = scratch.verified(oc, a, b)
    if len(m) == 0:
        return 0.0
    d = scratch.keypoints(oc, a)[m[:, 0]] - scratch.keypoints(oc, b)[m[:, 1]]
    return float(np.median(np.linalg.norm(d, axis=1)))


def _failure(results: list[_Result], parallax: ParallaxCheck, options: SolveOptions, n: int,
             comparisons: list[tuple[str, str, float, float]] = ()) -> McfxError:
    """The honest error for a clip without a trusted solve, with the numbers that led to it.

    Low parallax (NoParallaxError) when the evidence says so: a plausible solve with too small a
    triangulation angle, or solves that register frames only with nonsense intrinsics (the classic symptom
    of too little translation). Otherwise an SfM failure (McfxError) naming the frames that did not
    register. (Static and rotating cameras are refused before any mapping: `_refuse_without_parallax`.)"""
    reports = [r.report for r in results]
    path_allowed = _path_allowed(parallax, options)
    best = max(results, key=lambda r: (r.report.passed, r.report.n_registered))
    summary = "; ".join(f"{r.name}: {r.n_registered}/{n} frames, {r.n_models} model(s)"
                        + (f", {', '.join(r.failed)}" if r.failed else ", passed") for r in reports)
    bad_intrinsics = [r for r in reports if any(f.startswith(("|k1|", "focal")) for f in r.failed)]
    plausible = [r for r in reports if r.n_registered > 0 and r not in bad_intrinsics]
    angle = max((r.median_tri_angle_deg for r in plausible), default=float("nan"))
    evidence = []
    if plausible and angle < options.min_tri_angle_deg:
        evidence.append(f"median triangulation angle {angle:.1f} deg (need >= {options.min_tri_angle_deg:g})")
    if not any(r.n_registered for r in reports) and parallax.rotation_ratio < options.low_parallax_ratio:
        evidence.append(f"no attempt could start a model, and a pure rotation leaves only "
                        f"{parallax.rotation_ratio:.1f}x the epipolar noise across {parallax.rotation_gap} frames "
                        f"(parallax is there but small: < {options.low_parallax_ratio:g}x)")
    if bad_intrinsics and not plausible:
        evidence.append("the solves that register frames need implausible lens parameters ("
                        + ", ".join(f"|k1| {abs(r.k1):.2f}, focal {r.focal:.0f} px" for r in bad_intrinsics) + ")")
    if evidence:
        err: McfxError = NoParallaxError(
            "the camera translates too little for a trustworthy solve and depth from parallax: "
            + "; ".join(evidence) + f" [{summary}]",
            "depth from parallax needs a camera that moves sideways through the scene; if you know the lens, "
            "--focal PX or --fov DEG removes the focal from what the clip must determine")
    else:
        missing = sorted(set(range(n)) - set(best.poses))
        passed = [r for r in reports if r.passed]
        if len(passed) >= 2 and not comparisons:
            why = (f"the attempts that passed ({', '.join(r.name for r in passed)}) all mapped with the same "
                   "starting focal length, so their agreement is no evidence, and the attempts from other "
                   "starts failed, so the focal length is unconfirmed")
        elif len(passed) >= 2:
            weak = ("" if path_allowed >= options.path_agreement else
                    f" at this weak parallax: a pure rotation leaves {parallax.rotation_ratio:.1f}x the noise, "
                    f"< {options.strong_parallax_ratio:g}x")
            why = ("attempts with different settings disagree ("
                   + ", ".join(f"{a} vs {b}: focal {fr:.1%}, path {pr:.1%}" for a, b, fr, pr in comparisons)
                   + f"; allowed {options.focal_agreement:.0%} / {path_allowed:.0%} of the path{weak}), so no single "
                   "solve can be trusted")
        elif passed:
            why = f"only one attempt ({passed[0].name}) passed its checks and no other setting confirmed it"
        else:
            why = "likely too little texture, strong motion blur, a cut, or moving objects dominating the view"
        where = (f"frames {format_frame_ranges(missing)} did not register in the best attempt "
                 f"({best.report.name}); " if missing else f"every frame registered in attempt {best.report.name}, but ")
        err = McfxError(
            f"camera solve failed: {where}{why} [{summary}]",
            "if you know the lens, pass --focal PX or --fov DEG (the solve then only needs consistent poses); "
            "otherwise try a steadier clip with more sideways camera motion, or pass person masks (--mattes)")
    err.attempts = tuple(reports)
    err.parallax = parallax
    return err


def import_pycolmap():
    """pycolmap, imported so that SIGTERM stays Python's: its import installs glog's failure handler, which
    turns SIGTERM into an abort with a stack trace instead of the clean stop the CLI gives (exit 143)."""
    import signal
    import sys

    first = "pycolmap" not in sys.modules
    before = signal.getsignal(signal.SIGTERM) if first else None
    import pycolmap

    if before is not None:
        try:
            signal.signal(signal.SIGTERM, before)
        except ValueError:  # not the main thread: nothing to restore from here
            pass
    return pycolmap


def _quiet_colmap() -> None:
    """COLMAP logs every step to stderr via glog; keep only warnings."""
    try:
        pycolmap = import_pycolmap()

        pycolmap.logging.minloglevel = 2
    except Exception:  # logging control is optional
        pass
