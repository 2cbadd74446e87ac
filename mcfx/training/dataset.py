"""The training/evaluation dataset format, its writer (from an mcfx workspace plus a target depth) and reader.

One folder per clip::

    <dataset>/<clip>/
      clip.json          {"format": "mcfx-depth-clip-1", "width", "height", "frames": [kept indices],
                          "target": {"source", "scale"}, "cleaning": {rules, per-frame report}, "origin"}
      cameras.json       {"width", "height", "frames": [{"index", "K", "world_to_cam", "k1"}]} (OpenCV, the
                         workspace's convention, kept frames only)
      frames/%05d.npz    per kept frame, all (H, W):
                           image          uint8 (H, W, 3) RGB
                           parallax_depth float32 D_pp, people and C < 0.25 zeroed (0 = none): the network input
                           confidence     float32 C of that D_pp (0 where it is 0)
                           human_mask     bool, True on people (the network's mask input)
                           keypoints      int32 official keypoint labels 0..17
                           target_depth   float32 cleaned target depth (0 = invalid), in D_pp's units
                         optional: epipolar_confidence float32; human_mask_true bool (exact people mask for
                         evaluation, e.g. from the synthetic generator)

A dataset is a folder of such clip folders (or one clip folder). Files are read with allow_pickle=False and
every array is checked for shape and dtype; a bad file is a McfxError naming it.
"""

from __future__ import annotations

import json
import os
import shutil
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Iterator, Sequence

import cv2
import numpy as np

from mcfx.engines.base import FrameInputs
from mcfx.errors import McfxError
from mcfx.geometry import Camera
from mcfx.progress import Progress
from mcfx.training.cleaning import CleaningRules, clean_target, clip_kept, frame_kept

CLIP_FORMAT = "mcfx-depth-clip-1"
REQUIRED = ("image", "parallax_depth", "confidence", "human_mask", "keypoints", "target_depth")
OPTIONAL = ("epipolar_confidence", "human_mask_true")


@dataclass(frozen=True)
class TrainFrame:
    """One frame of a dataset clip (arrays as in the module doc) and its camera."""

    clip: str
    index: int
    image: np.ndarray
    parallax_depth: np.ndarray
    confidence: np.ndarray
    human_mask: np.ndarray
    keypoints: np.ndarray
    target_depth: np.ndarray
    camera: Camera
    epipolar_confidence: np.ndarray | None = None
    human_mask_true: np.ndarray | None = None

    @property
    def target_valid(self) -> np.ndarray:
        return self.target_depth > 1e-8

    @property
    def eval_human_mask(self) -> np.ndarray:
        """The people mask metrics use: the exact one when the dataset has it, else the input mask."""
        return self.human_mask_true if self.human_mask_true is not None else self.human_mask

    def inputs(self) -> FrameInputs:
        """The frame as a depth engine's input."""
        return FrameInputs(image=self.image, parallax_depth=self.parallax_depth, confidence=self.confidence,
                           human_mask=self.human_mask, keypoints_img=self.keypoints, camera=self.camera,
                           epipolar_confidence=self.epipolar_confidence, index=self.index)


@dataclass(frozen=True)
class ClipReport:
    """What the writer did with one clip."""

    name: str
    path: str | None  # None when the clip was dropped
    frames_in: int
    frames_kept: int
    kept: bool
    target_scale: float
    rejected_pixel_fraction: float
    dropped_frames: dict[int, str]


# ------------------------------------------------------------------------------------------ reading


def clip_dirs(root: str | os.PathLike) -> list[Path]:
    """The clip folders of a dataset: ``root`` itself when it holds clip.json, else its sub-folders that do."""
    root = Path(root)
    if not root.is_dir():
        raise McfxError(f"dataset {root} is not a folder", "pass a folder written by `mcfx dataset`")
    if (root / "clip.json").is_file():
        return [root]
    found = sorted(p for p in root.iterdir() if (p / "clip.json").is_file())
    if not found:
        raise McfxError(f"{root} holds no dataset clips (no */clip.json)", "write clips with `mcfx dataset`")
    return found


def _read_json(path: Path) -> dict:
    try:
        doc = json.loads(path.read_text())
    except (OSError, ValueError) as err:
        raise McfxError(f"{path} is unreadable ({err})", "rewrite the clip with `mcfx dataset`") from None
    if not isinstance(doc, dict):
        raise McfxError(f"{path} is not a JSON object", "rewrite the clip with `mcfx dataset`")
    return doc


def read_clip_info(path: str | os.PathLike) -> dict:
    """clip.json of a clip folder, checked."""
    doc = _read_json(Path(path) / "clip.json")
    if doc.get("format") != CLIP_FORMAT:
        raise McfxError(f"{path}/clip.json is not in the {CLIP_FORMAT} format", "rewrite it with `mcfx dataset`")
    return doc


def _check_frame(arrays: dict[str, np.ndarray], h: int, w: int, where: str) -> None:
    for key in REQUIRED:
        if key not in arrays:
            raise McfxError(f"{where} has no {key!r} array", "rewrite the clip with `mcfx dataset`")
    for key, value in arrays.items():
        want = (h, w, 3) if key == "image" else (h, w)
        if value.shape != want:
            raise McfxError(f"{where}: {key} has shape {value.shape}, expected {want}", "the file is corrupt")
        if value.dtype.kind not in "biuf":
            raise McfxError(f"{where}: {key} has dtype {value.dtype}", "the file is corrupt")
        if value.dtype.kind == "f" and not np.all(np.isfinite(value)):
            raise McfxError(f"{where}: {key} has NaN or infinite values", "the file is corrupt")


def iter_clip(path: str | os.PathLike) -> Iterator[TrainFrame]:
    """The frames of one clip folder, in order."""
    path = Path(path)
    info = read_clip_info(path)
    cams = {int(f["index"]): f for f in _read_json(path / "cameras.json").get("frames", [])}
    h, w = int(info["height"]), int(info["width"])
    for index in info["frames"]:
        index = int(index)
        file = path / "frames" / f"{index:05d}.npz"
        try:
            with np.load(file, allow_pickle=False) as z:
                arrays = {k: z[k] for k in z.files if k in REQUIRED + OPTIONAL}
        except (OSError, ValueError, EOFError) as err:
            raise McfxError(f"{file} is unreadable ({type(err).__name__})", "rewrite the clip with `mcfx dataset`") from None
        _check_frame(arrays, h, w, str(file))
        if index not in cams:
            raise McfxError(f"{path}/cameras.json has no camera for frame {index}", "rewrite the clip")
        cam = Camera(np.asarray(cams[index]["K"], float), np.asarray(cams[index]["world_to_cam"], float))
        yield TrainFrame(
            clip=path.name, index=index, image=arrays["image"].astype(np.uint8),
            parallax_depth=arrays["parallax_depth"].astype(np.float32),
            confidence=arrays["confidence"].astype(np.float32), human_mask=arrays["human_mask"].astype(bool),
            keypoints=arrays["keypoints"].astype(np.int32), target_depth=arrays["target_depth"].astype(np.float32),
            camera=cam,
            epipolar_confidence=arrays["epipolar_confidence"].astype(np.float32) if "epipolar_confidence" in arrays else None,
            human_mask_true=arrays["human_mask_true"].astype(bool) if "human_mask_true" in arrays else None)


def load_dataset(root: str | os.PathLike) -> dict[str, list[TrainFrame]]:
    """Every clip of a dataset folder: {clip name: frames}."""
    return {p.name: list(iter_clip(p)) for p in clip_dirs(root)}


# ------------------------------------------------------------------------------------------ writing


def read_depth_folder(folder: str | os.PathLike, n_frames: int) -> list[np.ndarray]:
    """Per-frame target depth from a folder: ``*.npy`` (any per-frame source: RGB-D, rendered, ...) or COLMAP
    dense ``*.bin`` maps (``patch_match_stereo``), one file per frame in name order."""
    from mcfx.training.readers import read_colmap_depth

    folder = Path(folder)
    if not folder.is_dir():
        raise McfxError(f"target depth folder {folder} does not exist", "pass a folder of .npy or COLMAP .bin maps")
    files = sorted(folder.glob("*.npy")) or sorted(folder.glob("*.geometric.bin")) or sorted(folder.glob("*.bin"))
    if len(files) != n_frames:
        raise McfxError(f"{folder} holds {len(files)} depth maps, the workspace has {n_frames} frames",
                        "give one .npy or COLMAP .bin depth map per frame, named in frame order")
    out = []
    for f in files:
        if f.suffix == ".npy":
            try:
                d = np.load(f, allow_pickle=False)
            except (OSError, ValueError) as err:
                raise McfxError(f"{f} is not a readable .npy array ({err})", "write depth with numpy.save") from None
            if d.ndim != 2 or d.dtype.kind != "f":
                raise McfxError(f"{f} is {d.dtype} {d.shape}, not a 2-D float depth map", "save (H, W) float depth")
        else:
            d = read_colmap_depth(f)
        out.append(np.nan_to_num(d.astype(np.float32), nan=0.0, posinf=0.0, neginf=0.0))
    return out


def multiview_targets(workspace: str | os.PathLike, n_sources: int = 8, max_interval: int = 20,
                      progress: Progress | None = None, threads: int | None = None) -> list[np.ndarray]:
    """Target depth without CUDA for a frozen ("mannequin") clip: mcfx's depth from parallax fused over
    `n_sources` source frames up to `max_interval` frames away (the depth stage uses 3 within 10), people
    left in (they stand still in such clips), 0 where no confident depth. On a frozen scene this is a
    multi-view stereo: each pixel the confidence-weighted median of up to n_sources triangulations.

    Cleaning it against the workspace's own D_pp (Eq. 1) is a real check, not a circular one: the 3-source
    D_pp comes from other, narrower pairs. (H, W) float32 per frame, in the camera solve's units."""
    from mcfx.cameras import load_solve
    from mcfx.pairs import select_pairs
    from mcfx.parallax import clip_parallax
    from mcfx.parallel import resolve_threads
    from mcfx.workspace import Workspace

    if n_sources < 2:
        raise McfxError(f"a multi-view target needs at least 2 source frames, got {n_sources}", "use --target mvs:8")
    ws = Workspace.existing(workspace)
    if not (ws.path / "cameras.json").exists():
        raise McfxError(f"{ws.path} has no camera solve", "run `mcfx depth CLIP` on it first")
    solve = load_solve(ws.path)
    sources_of: dict[int, list[int]] = {}
    for pair in select_pairs(solve, max_interval=max_interval, n_candidates=n_sources):  # best first per frame
        sources_of.setdefault(pair.ref, []).append(pair.src)
    cameras = [c if ok else None for c, ok in zip(solve.cameras, solve.registered)]
    w, h = ws.working_size
    out = [np.zeros((h, w), np.float32) for _ in range(ws.n_frames)]
    for i, result in clip_parallax(ws.frames(), cameras, sources_of, None, progress=progress,
                                   threads=resolve_threads(threads)):
        out[i] = result.depth.astype(np.float32)
    return out


def _resize_depth(depth: np.ndarray, w: int, h: int) -> np.ndarray:
    if depth.shape == (h, w):
        return depth.astype(np.float32)
    # nearest: averaging across a depth edge would invent depths that exist nowhere
    return cv2.resize(depth.astype(np.float32), (w, h), interpolation=cv2.INTER_NEAREST)


def target_scale(targets: Sequence[np.ndarray], parallaxes: Sequence[np.ndarray], confidences: Sequence[np.ndarray],
                 humans: Sequence[np.ndarray], min_confidence: float = 0.5) -> float:
    """One factor s for a clip so that s * target is in the parallax depth's units: exp of the median of
    log(D_pp / target) over confident non-human pixels of all frames (1.0 when there are none)."""
    logs = []
    for t, p, c, hm in zip(targets, parallaxes, confidences, humans):
        ok = (t > 1e-8) & (p > 1e-8) & (c > min_confidence) & ~hm
        logs.append(np.log(p[ok].astype(np.float64)) - np.log(t[ok].astype(np.float64)))
    logs = np.concatenate(logs) if logs else np.zeros(0)
    return float(np.exp(np.median(logs))) if logs.size else 1.0


def write_clip(workspace: str | os.PathLike, out: str | os.PathLike, targets: Sequence[np.ndarray], *,
               target_source: str, align_scale: bool = False, human_masks_true: Sequence[np.ndarray] | None = None,
               frame_indices: Sequence[int] | None = None, k1: Sequence[float] | None = None,
               rules: CleaningRules = CleaningRules(), overwrite: bool = False,
               progress: Progress | None = None) -> ClipReport:
    """Write one dataset clip folder ``out`` from an mcfx workspace (after `mcfx depth`) and a target depth.

    targets: one (H, W) depth per workspace frame (any size; resized nearest to the working size), <= 0 or
        NaN = missing: MVS depth (COLMAP), sensor depth, rendered depth.
    target_source: a label for clip.json ("colmap", "sensor", "rendered", ...).
    align_scale: multiply the target by :func:`target_scale` first (for a target not in the camera solve's
        units, e.g. metres); MVS from the same solve is already in them.
    human_masks_true: exact person masks per frame (stored for evaluation) or None.
    frame_indices: the workspace frames to consider (default all). k1: radial distortion per frame (default 0).
    The paper's cleaning and frame filters apply (``rules``); a clip with fewer than ``rules.min_clip_frames``
    frames left is not written (``kept`` False). The folder appears atomically; an existing one is kept
    unless ``overwrite``.
    """
    from mcfx.parallax import ParallaxParams
    from mcfx.people.stage import load_keypoint_maps
    from mcfx.pipeline import parallax_inputs
    from mcfx.workspace import Workspace, atomic_write_json

    progress = progress or Progress(quiet=True)
    ws = Workspace.existing(workspace)
    out = Path(out)
    if out.exists() and not overwrite:
        raise McfxError(f"{out} already exists", "pass --overwrite to replace it, or choose another -o")
    n = ws.n_frames
    if len(targets) != n:
        raise McfxError(f"{len(targets)} target depth maps for {n} workspace frames", "give one per frame")
    indices = list(range(n)) if frame_indices is None else [int(i) for i in frame_indices]
    if any(i < 0 or i >= n for i in indices):
        raise ValueError(f"frame indices must lie in 0..{n - 1}")
    w, h = ws.working_size
    if not all(ws.parallax_path(i).exists() for i in indices):
        raise McfxError(f"{ws.path} has no parallax depth for every frame", "run `mcfx depth CLIP` on it first")
    frames = ws.frames()
    cam_doc = ws.load_camera_json()
    cams = {int(f["index"]): f for f in cam_doc["frames"]}
    keypoints = load_keypoint_maps(ws)
    grow = ParallaxParams().human_dilate_px

    rows = []
    for i in indices:
        pp = ws.load_parallax(i)
        human = ws.load_people_mask(i)
        depth_in, conf_in, c_ep, _ = parallax_inputs(pp, human, grow)
        unmasked = pp.get("depth_unmasked", pp["depth"])
        conf_unmasked = pp.get("confidence_unmasked", pp["confidence"])
        rows.append((i, human, depth_in, conf_in, c_ep, unmasked, conf_unmasked,
                     _resize_depth(np.asarray(targets[i]), w, h)))
    scale = 1.0
    if align_scale:
        scale = target_scale([r[7] for r in rows], [r[5] for r in rows], [r[6] for r in rows], [r[1] for r in rows])

    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.", dir=out.parent))
    kept, dropped, rejected, considered = [], {}, 0, 0
    try:
        with progress.stage(f"dataset {out.name}", total=len(rows)) as tick:
            for i, human, depth_in, conf_in, c_ep, unmasked, conf_unmasked, target in rows:
                target = np.where(np.isfinite(target) & (target > 1e-8), target * scale, 0.0)
                depth_t, valid = clean_target(target, unmasked, confidence=conf_unmasked, epipolar_confidence=c_ep,
                                              keypoints=keypoints[i], rules=rules)
                rejected += int(((target > 1e-8) & ~valid).sum())
                considered += int((target > 1e-8).sum())
                K = np.asarray(cams[i]["K"], float)
                ok, why = frame_kept(valid, K, w, float(k1[i]) if k1 is not None else 0.0, rules)
                if not ok:
                    dropped[i] = why
                    tick.advance()
                    continue
                arrays = {"image": np.asarray(frames[i], np.uint8), "parallax_depth": depth_in,
                          "confidence": conf_in, "human_mask": human, "keypoints": keypoints[i].astype(np.int32),
                          "target_depth": depth_t}
                if c_ep is not None:
                    arrays["epipolar_confidence"] = c_ep.astype(np.float32)
                if human_masks_true is not None:
                    arrays["human_mask_true"] = _resize_mask(np.asarray(human_masks_true[i]), w, h)
                (tmp / "frames").mkdir(exist_ok=True)
                np.savez_compressed(tmp / "frames" / f"{i:05d}.npz", **arrays)
                kept.append(i)
                tick.advance()
        keep_clip = clip_kept(len(kept), rules)
        report = ClipReport(name=out.name, path=str(out) if keep_clip else None, frames_in=len(rows),
                            frames_kept=len(kept), kept=keep_clip, target_scale=scale,
                            rejected_pixel_fraction=rejected / max(considered, 1), dropped_frames=dropped)
        if not keep_clip:
            shutil.rmtree(tmp)
            return report
        atomic_write_json(tmp / "cameras.json", {
            "width": w, "height": h,
            "frames": [{"index": i, "K": cams[i]["K"], "world_to_cam": cams[i]["world_to_cam"],
                        "k1": float(k1[i]) if k1 is not None else 0.0} for i in kept]})
        atomic_write_json(tmp / "clip.json", {
            "format": CLIP_FORMAT, "width": w, "height": h, "frames": kept,
            "target": {"source": target_source, "scale": scale, "aligned": align_scale},
            "cleaning": {"rules": rules.as_dict(), "rejected_pixel_fraction": report.rejected_pixel_fraction,
                         "dropped_frames": {str(k): v for k, v in dropped.items()}},
            "origin": {"workspace": str(Path(ws.path).resolve()), "source": str(ws.source_path)}})
        if out.exists():
            shutil.rmtree(out)
        os.replace(tmp, out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return report


def _resize_mask(mask: np.ndarray, w: int, h: int) -> np.ndarray:
    mask = mask.astype(bool)
    if mask.shape == (h, w):
        return mask
    return cv2.resize(mask.astype(np.uint8), (w, h), interpolation=cv2.INTER_NEAREST) > 0


def write_synthetic_clip(clip, out: str | os.PathLike, workspace: str | os.PathLike, *,
                         rules: CleaningRules = CleaningRules(), frame_indices: Sequence[int] | None = None,
                         long_side: int | None = None, overwrite: bool = False,
                         progress: Progress | None = None) -> ClipReport:
    """A dataset clip from a generated clip (mcfx.synth.SynthClip): its video goes through `mcfx depth`
    (camera solve, parallax, people; the weight-free engine) into ``workspace``, and the generator's exact
    depth, scaled into the solve's units (:func:`target_scale`), is the target; the exact people masks are
    kept for evaluation."""
    from mcfx.pipeline import DepthOptions, run_depth

    workspace = Path(workspace)
    workspace.mkdir(parents=True, exist_ok=True)
    video = clip.write_video(workspace.parent / f"{workspace.name}.mp4")
    run_depth(video, workspace, DepthOptions(engine="geometric", long_side=long_side or max(clip.width, clip.height),
                                             learned_people=False, temporal_window=0), progress)
    return write_clip(workspace, out, list(clip.depth), target_source="rendered", align_scale=True,
                      human_masks_true=list(clip.person_ids > 0), frame_indices=frame_indices, rules=rules,
                      overwrite=overwrite, progress=progress)
