"""`mcfx depth` as a library call: every stage in order, each cached in the clip's workspace.

    decode -> people (learned + mattes) -> cameras -> pairs -> parallax -> people (+ motion) -> engine
           -> exports

Each stage is a small function here that asks the workspace whether its cached result is still valid
(same parameters, same upstream), otherwise calls the stage's library module and stores the result.
The stage modules themselves never touch the workspace.
"""

from __future__ import annotations

import json
import math
import shutil
import time
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Sequence

import numpy as np

from mcfx.errors import McfxError, NoParallaxError
from mcfx.memory import process_peak_mb
from mcfx.geometry import Camera
from mcfx.parallel import resolve_threads
from mcfx.progress import Progress
from mcfx.workspace import FrameSequence, Workspace, atomic_save_npy, atomic_write_json

EXPORT_KINDS = ("png16", "exr", "preview", "fullres")
ENGINES = ("auto", "geometric", "mannequin")


@dataclass(frozen=True)
class DepthOptions:
    """Options of `mcfx depth` (and of every effect that runs it first)."""

    engine: str = "auto"  # auto: the network when a matching checkpoint is installed, else geometric
    weights: str | None = None  # a checkpoint file; default: the installed official ones
    long_side: int = 512  # working resolution
    fps: float | None = None  # for image folders
    mattes: str | None = None  # user-supplied person mattes (folder of images or a matte video)
    learned_people: bool = True  # use the learned person detector when installed
    n_sources: int = 3  # source frames fused per reference frame
    # static depth averaged over frames i +- 1, 2, 4, ... this (0: the engine's depth as it is), in
    # `temporal_passes` passes, each over the one before (`mcfx.engines.temporal.fuse_static_depth`)
    temporal_window: int = 16
    temporal_passes: int = 2
    exports: tuple[str, ...] = ()
    max_frames: int | None = None
    force: bool = False
    focal_px: float | None = None  # known focal length in the source's pixels (held fixed by the camera solve)
    fov_deg: float | None = None   # ... or the lens's horizontal field of view
    threads: int | None = None  # cores to use (None: $MCFX_THREADS, else all of them; see mcfx.parallel)

    def __post_init__(self) -> None:
        if self.focal_px is not None and self.fov_deg is not None:
            raise McfxError("both a focal length and a field of view were given", "pass only one of --focal / --fov")
        if self.focal_px is not None and not self.focal_px > 0:
            raise McfxError(f"--focal must be a positive number of pixels, got {self.focal_px}",
                            "pass the focal length in pixels of the source video, e.g. --focal 1450")
        if self.fov_deg is not None and not 1.0 <= self.fov_deg <= 170.0:
            raise McfxError(f"--fov must be a horizontal field of view between 1 and 170 degrees, got {self.fov_deg}",
                            "e.g. --fov 65 for a typical phone's main camera")
        if self.engine not in ENGINES:
            raise McfxError(f"unknown engine {self.engine!r}", f"choose one of {', '.join(ENGINES)}")
        bad = [e for e in self.exports if e not in EXPORT_KINDS]
        if bad:
            raise McfxError(f"unknown export {bad[0]!r}", f"choose from {', '.join(EXPORT_KINDS)}")


@dataclass
class DepthSummary:
    """What `mcfx depth --json` prints."""

    workspace: str
    frames: int
    working_size: tuple[int, int]
    engine: str
    verdict: str
    frames_by_engine: dict[str, int] = field(default_factory=dict)
    camera_warnings: list[str] = field(default_factory=list)
    registered: int = 0
    focal_px: float | None = None
    parallax_coverage: float | None = None
    temporal_consistency: float | None = None
    timings_s: dict[str, float] = field(default_factory=dict)
    # per pipeline stage, the process's peak resident MB while it ran; "total": the process's peak so far
    peak_rss_mb: dict[str, float] = field(default_factory=dict)
    exports: dict[str, str] = field(default_factory=dict)

    def as_dict(self) -> dict:
        return asdict(self)


# ------------------------------------------------------------------------------------------ stages


def stage_cameras(ws: Workspace, frames, masks: Sequence[np.ndarray] | None, options: DepthOptions,
                  progress: Progress):
    """Camera solve -> cameras.json + sparse.npz. Returns the CameraSolve (or raises NoParallaxError)."""
    from mcfx import cameras

    focal = known_focal(options, ws.source_size, ws.working_size)
    params = {"version": cameras.SOLVER_VERSION, "masks": masks is not None}
    if focal is not None:
        params["focal_px"] = round(focal, 3)
    stage = ws.stage("cameras", params, depends_on=["people_initial"] if masks is not None else [],
                     outputs=["cameras.json", "sparse.npz"])
    if stage.done and not options.force:
        progress.message("cameras: cached")
        return cameras.load_solve(ws.path)
    record = ws.manifest["stages"].get("cameras", {})
    if record.get("key") == stage.key and "refusal" in record and not options.force:
        progress.message("cameras: refused before (cached)")
        raise NoParallaxError(record["refusal"]["problem"], record["refusal"]["hint"])
    stage.begin(force=options.force)
    try:
        solve = cameras.solve_cameras(frames, fps=ws.fps, masks=masks, progress=progress,
                                      options=cameras.SolveOptions(focal_px=focal,
                                                                   num_threads=resolve_threads(options.threads)))
    except NoParallaxError as err:
        ws.manifest["stages"]["cameras"].update(verdict=err.problem, refusal={"problem": err.problem,
                                                                               "hint": err.hint})
        ws.save_manifest()
        raise
    cameras.save_solve(ws.path, solve)
    stage.finish(solve.summary())
    return solve


def stage_still_cameras(ws: Workspace, frames: np.ndarray, options: DepthOptions, progress: Progress):
    """Cameras of a clip the parallax solve refused (a pan or a tripod shot) -> cameras.json with the verdict
    `rotation only` or `static` (`rotation_solve.solve_still_camera`). Returns the RotationSolve."""
    from mcfx import rotation_solve

    focal = known_focal(options, ws.source_size, ws.working_size)
    params = {"version": 1, "focal_px": None if focal is None else round(focal, 3)}
    depends = ["people_initial"] if "people_initial" in ws.manifest["stages"] else []
    stage = ws.stage("cameras_still", params, depends_on=depends, outputs=["cameras.json"])
    if stage.done and not options.force and (ws.path / "cameras.json").exists():
        progress.message("cameras (rotation only): cached")
        return rotation_solve_from_json(ws.load_camera_json())
    stage.begin(force=options.force)
    masks = np.stack([ws.load_people_mask(i) for i in range(ws.n_frames)])
    with progress.stage("cameras: rotation solve", total=1) as tick:
        solve = rotation_solve.solve_still_camera(frames, masks if masks.any() else None, focal=focal)
        tick.advance()
    atomic_write_json(ws.path / "cameras.json", solve.to_json(ws.fps))
    stage.finish({"verdict": solve.verdict, "focal_px": solve.focal, "focal_source": solve.focal_source,
                  "rotation_span_deg": round(solve.span_deg, 3), "warnings": list(solve.warnings)})
    return solve


def rotation_solve_from_json(doc: dict):
    """The RotationSolve written by `stage_still_cameras` (cameras.json of a pan or tripod shot)."""
    from mcfx.rotation_solve import RotationSolve

    solve = doc.get("solve", {})
    frames = sorted(doc["frames"], key=lambda f: int(f["index"]))
    rotations = np.array([np.asarray(f["world_to_cam"], float)[:3, :3] for f in frames])
    return RotationSolve(float(solve["focal"]), rotations, float(solve.get("median_residual_px", 0.0)),
                         int(doc["width"]), int(doc["height"]), solve.get("verdict", "rotation only"),
                         solve.get("focal_source", "solved"), tuple(solve.get("warnings", ())))


def still_verdict(doc: dict) -> bool:
    """Does this cameras.json come from the rotation solve (a pan or a tripod shot, no translation)?"""
    return doc.get("solve", {}).get("kind") == "rotation"


def known_focal(options: DepthOptions, source_size: tuple[int, int], working_size: tuple[int, int]) -> float | None:
    """The user's focal length (--focal in source pixels, or --fov across the width) at working resolution."""
    if options.focal_px is not None:
        return float(options.focal_px) * working_size[0] / source_size[0]
    if options.fov_deg is not None:
        return working_size[0] / 2.0 / math.tan(math.radians(options.fov_deg) / 2.0)
    return None


def stage_pairs(ws: Workspace, solve, options: DepthOptions, progress: Progress) -> list:
    """Keyframe pairs -> pairs.json; returns the FramePairs (best first per reference frame)."""
    from mcfx import pairs

    stage = ws.stage("pairs", {"n_sources": options.n_sources}, depends_on=["cameras"], outputs=["pairs.json"])
    if stage.done and not options.force:
        return pairs.load_pairs(ws.path / "pairs.json")
    stage.begin(force=options.force)
    chosen = pairs.select_pairs(solve, n_candidates=options.n_sources)
    pairs.save_pairs(ws.path / "pairs.json", chosen)
    stage.finish({"pairs": len(chosen), "frames_with_pairs": len({p.ref for p in chosen})})
    return chosen


def stage_people(ws: Workspace, options: DepthOptions, progress: Progress, with_motion: bool,
                 stage_name: str) -> FrameSequence | None:
    """People masks from the sources available -> people/; per frame an (H, W) bool mask read from there, or
    None when no source can run.

    The first pass (before the camera solve, so person pixels give no SfM features) uses the learned
    detector and user mattes; the final pass adds the motion source, which reads the parallax stage's C_ep.
    """
    from mcfx.people.learned import learned_available
    from mcfx.people.stage import run_workspace_stage

    sources = ("learned",) if options.learned_people and learned_available() else ()
    if with_motion:
        sources += ("motion",)
    if not sources and options.mattes is None:
        if options.learned_people:
            progress.message("people: no person detector installed (install mediapipe, see docs/people.md) "
                             "and no --mattes: people get no special treatment")
        return None
    with progress.timed(stage_name):
        run_workspace_stage(ws, mattes=options.mattes, sources=sources, force=options.force, progress=progress,
                            stage_name=stage_name, threads=resolve_threads(options.threads), extras=with_motion)
    return FrameSequence(ws.n_frames, ws.load_people_mask)  # read per frame: a stack is 88 MB per 600 frames


def solve_and_pair(ws: Workspace, options: DepthOptions, progress: Progress):
    """decode -> people (first pass) -> cameras -> pairs. Returns (CameraSolve, [FramePair]).

    Raises NoParallaxError / McfxError when the camera cannot be solved (the cameras module's verdict).
    """
    frames = ws.frames()  # decoded once (run_depth decodes first, inside its own timing)
    masks = stage_people(ws, options, progress, with_motion=False, stage_name="people_initial")
    with progress.timed("cameras"):
        solve = stage_cameras(ws, frames, masks, options, progress)
    return solve, stage_pairs(ws, solve, options, progress)


def with_fallback_hint(err: NoParallaxError) -> NoParallaxError:
    """The camera solve's refusal plus what still works on such a clip (one place for both commands)."""
    return NoParallaxError(err.problem, (err.hint + "; " if err.hint else "") +
                           "`mcfx depth` without --engine geometric gives such clips approximate layered depth "
                           "(or the single-view network's, once its checkpoint is installed: "
                           "mcfx weights install best_depth_Ours_Bilinear_inc_3_net_G.pth), and every effect "
                           "works on them")


def run_cameras(clip: str | Path, out: str | Path | None = None, options: DepthOptions = DepthOptions(),
                progress: Progress | None = None):
    """`mcfx cameras`: the workspace, its CameraSolve and keyframe pairs (each stage cached)."""
    progress = progress or Progress(quiet=True)
    ws = Workspace.open(clip, out, fps=options.fps, long_side=options.long_side, max_frames=options.max_frames)
    with ws.lock():
        try:
            solve, chosen = solve_and_pair(ws, options, progress)
        except NoParallaxError as err:
            raise with_fallback_hint(err) from None
    return ws, solve, chosen


def parallax_inputs(pp: dict[str, np.ndarray], human: np.ndarray, grow_px: int):
    """An engine's parallax inputs from one `parallax/%05d.npz` (as loaded) and the frame's final person mask:
    (D_pp with people (grown by grow_px) and C < 0.25 zeroed, its C, C_ep or None, D_pp on people or 0),
    float32 (H, W) each. The people mask of the depth stage can differ from the one parallax was masked with."""
    from mcfx.parallax import grow_person_mask

    unmasked = pp.get("depth_unmasked", pp["depth"])
    conf_unmasked = pp.get("confidence_unmasked", pp["confidence"])
    valid = (unmasked > 0) & (conf_unmasked >= 0.25)
    depth_pp = np.where(valid & ~grow_person_mask(human, grow_px), unmasked, 0).astype(np.float32)
    conf = np.where(depth_pp > 0, conf_unmasked, 0).astype(np.float32)
    human_pp = np.where(valid & human, unmasked, 0).astype(np.float32)
    return depth_pp, conf, pp.get("epipolar_confidence"), human_pp


def stage_depth(ws: Workspace, frames, cameras_: Sequence[Camera], people_masks: Sequence[np.ndarray],
                keypoint_maps: Sequence[np.ndarray], sparse_points_of, engine, engine_params: dict, options: DepthOptions,
                progress: Progress, batch: int = 4, prepare_frames: int = 24, temporal_window: int = 16,
                temporal_tolerance: float = 0.15, temporal_passes: int = 2, threads: int = 1,
                borrow_offsets: Sequence[int] = (4, 8, 16, 24, 32), people_reach: int = 3) -> None:
    """The depth engine over every frame -> depth_engine/%05d.npy, then temporal fusion of the static scene
    with the poses (`fuse_static_depth`: frames i +- 1, 2, 4, ..., temporal_window; `temporal_passes`
    passes, each reading the one before) -> depth/%05d.npy (window 0: depth/ = the engine's depth).
    The engine resumes frame by frame. Fusion (a few seconds a minute of footage) rewrites every frame when
    an engine frame was (re)computed, else only the missing frames of depth/ (the passes before the last
    are recomputed for them). The engine first sees `prepare_frames`
    frames spread over the clip to fix its clip-wide estimates. threads: frames fused side by side (the
    engine has its own `threads`). An engine that borrows other frames' D_pp (`borrow_exclusion_px`) gets,
    per frame, that of the frames `borrow_offsets` before and after it, away from their people, moved into
    the frame where it asks for it (`borrow_wanted`; `FrameInputs.borrowed_depth`). Each person's depth
    (their track in people/tracks/) then takes the median of their own over the frames within
    `people_reach` (`temporal.along_tracks`; 0 = off)."""
    from mcfx.engines.base import FrameInputs
    from mcfx.engines.temporal import StaticPoints, borrowed_depth, static_points
    from mcfx.parallax import ParallaxParams, grow_person_mask

    depends = ["parallax", "people"] if ws.manifest["stages"].get("parallax") else ["people"]
    passes = temporal_passes if temporal_window > 0 else 0
    params = {**engine_params, "temporal": {"window": temporal_window, "tolerance": temporal_tolerance,
                                            "passes": passes, "spread": "powers of two"}}
    h, w = frames.shape[1:3]
    exclusion = getattr(engine, "borrow_exclusion_px", lambda shape: None)((h, w))
    if exclusion is not None:
        params["borrow"] = {"offsets": list(borrow_offsets), "exclusion_px": exclusion}
    if people_reach > 0:
        params["people_along_tracks"] = {"reach": people_reach}
    scratch = [f"depth_fusion_pass{k}" for k in range(1, passes)]  # the passes before the last
    stage = ws.stage("depth", params, depends_on=depends, outputs=["depth_engine", "depth", *scratch])
    if stage.done and not options.force:
        progress.message("depth: cached")
        return
    stage.begin(force=options.force)
    offsets = sorted({s * d for d in borrow_offsets for s in (-1, 1)})
    lent: dict[int, StaticPoints] = {}  # frame -> its D_pp away from people, unprojected (frames near the last)

    def lent_points(j: int) -> StaticPoints:
        if j not in lent:
            depth_pp, _, _, _ = parallax_inputs(ws.load_parallax(j, ("depth", "confidence", "depth_unmasked",
                                                                        "confidence_unmasked")),
                                                people_masks[j], grow_px)
            lent[j] = static_points(depth_pp, cameras_[j], ~grow_person_mask(people_masks[j], exclusion))
        return lent[j]

    def borrowed_of(i: int, wanted: np.ndarray) -> np.ndarray:
        for j in [j for j in lent if abs(j - i) > max(offsets)]:
            del lent[j]
        near = [i + d for d in offsets if 0 <= i + d < ws.n_frames and cameras_[i + d] is not None
                and ws.parallax_path(i + d).exists()]
        return borrowed_depth(i, {j: lent_points(j) for j in near}, cameras_, (h, w), where=wanted)

    def inputs_of(i: int, borrow: bool = True) -> FrameInputs:
        human = people_masks[i]
        borrow = borrow and exclusion is not None and ws.parallax_path(i).exists()
        if ws.parallax_path(i).exists():
            depth_pp, conf, c_ep, human_pp = parallax_inputs(ws.load_parallax(i), human, grow_px)
        else:
            depth_pp = np.zeros((h, w), np.float32)
            conf = np.zeros((h, w), np.float32)
            c_ep, human_pp = None, None
        f = FrameInputs(
            image=np.asarray(frames[i]), parallax_depth=depth_pp, confidence=conf, human_mask=human,
            keypoints_img=keypoint_maps[i], camera=cameras_[i], sparse_points=sparse_points_of(i),
            epipolar_confidence=c_ep, human_parallax_depth=human_pp, index=i)
        if borrow:  # only where the engine has no data of the frame's own (`borrow_wanted`)
            f = replace(f, borrowed_depth=borrowed_of(i, engine.borrow_wanted(f)))
        return f

    grow_px = ParallaxParams().human_dilate_px  # the same ring the parallax stage drops around people
    todo = [i for i in range(ws.n_frames) if not ws.engine_depth_path(i).exists()]
    if todo:
        # Clip-wide estimates (the geometric engine's floor and person height) from frames spread over the
        # whole clip, the same ones on a resumed run, so depth does not jump between batches.
        sample = np.unique(np.linspace(0, ws.n_frames - 1, min(ws.n_frames, prepare_frames)).round().astype(int))
        engine.prepare([inputs_of(int(i), borrow=False) for i in sample])
    with progress.stage(f"depth: {engine.name}", total=len(todo)) as tick:
        step = batch * max(1, getattr(engine, "threads", 1))  # a batch per worker thread
        for start in range(0, len(todo), step):
            inputs = [inputs_of(i) for i in todo[start:start + step]]
            for frame_inputs, depth in zip(inputs, engine.predict(inputs)):
                if depth.shape != (h, w) or not np.all(np.isfinite(depth)) or depth.min() <= 0:
                    raise RuntimeError(f"engine {engine.name} returned invalid depth for frame {frame_inputs.index}")
                atomic_save_npy(ws.engine_depth_path(frame_inputs.index), depth.astype(np.float32))
                tick.advance()
    # what fusion must write: every frame when any engine frame was (re)computed just now, else the missing
    # ones (fusion is deterministic, so the frames kept are what it would give again)
    write = list(range(ws.n_frames)) if todo else [i for i in range(ws.n_frames) if not ws.depth_path(i).exists()]
    if write:
        # each person's depth along their track: decided from the engine's depth, applied as each final frame is
        # written (so a resumed run finds no frame of depth/ without it)
        finish = people_along_tracks(ws, people_masks, people_reach) if people_reach > 0 else (lambda i, d: d)
        source = ws.engine_depth_path
        for k in range(1, passes + 1):
            last = k == passes
            target = ws.depth_path if last else (lambda i, d=ws.path / scratch[k - 1]: d / f"{i:05d}.npy")
            label = "depth: temporal fusion" + ("" if passes == 1 else f" {k}/{passes}")
            fusion_pass(ws.n_frames, source, target, cameras_, people_masks, grow_px, temporal_window,
                        temporal_tolerance, progress, label, threads, only=write if last else None,
                        finish=finish if last else None)
            source = target
        if passes == 0:
            for i in write:
                atomic_save_npy(ws.depth_path(i), finish(i, np.load(ws.engine_depth_path(i), allow_pickle=False)))
    for folder in scratch:
        shutil.rmtree(ws.path / folder, ignore_errors=True)
    stage.finish({"engine": engine.name})


def people_along_tracks(ws: Workspace, people_masks: Sequence[np.ndarray], reach: int):
    """finish(i, depth) -> depth: frame i's depth with each person's scaled to the median of their own (as the
    engine gave it, depth_engine/) over the frames within `reach` where their track is seen
    (`temporal.along_tracks`). Workspaces without track maps are left as they are."""
    from mcfx.engines.temporal import along_tracks, rescale_people, track_log_depths

    tracks_of = ws.load_people_tracks
    own = []
    for i in range(ws.n_frames):  # one pass over the engine's frames, a few numbers per frame kept
        tracks = tracks_of(i)
        own.append(track_log_depths(np.load(ws.engine_depth_path(i), allow_pickle=False), tracks)
                   if tracks is not None else {})
    target = along_tracks(own, reach)

    def finish(i: int, depth: np.ndarray) -> np.ndarray:
        tracks = tracks_of(i) if own[i] else None
        if tracks is None:
            return depth
        return rescale_people(depth, tracks, np.asarray(people_masks[i], bool), own[i], target[i])
    return finish


def fusion_pass(n: int, source, target, cameras_: Sequence[Camera], people_masks: Sequence[np.ndarray],
                grow_px: int, window: int, tolerance: float, progress: Progress, label: str,
                threads: int = 1, only: Sequence[int] | None = None, finish=None) -> None:
    """One temporal fusion pass over frames 0..n-1 (or the frames `only`): source(i) -> target(i) (paths of
    .npy depth maps), frames in order, only the frames of the windows in flight held (with their
    unprojected static points). finish(i, depth) -> depth: applied to each fused frame before it is written."""
    from mcfx.engines.temporal import StaticPoints, fuse_static_depth, fusion_offsets, static_points
    from mcfx.parallax import grow_person_mask
    from mcfx.parallel import map_ordered

    reach = max((abs(d) for d in fusion_offsets(window)), default=0)
    depths: dict[int, np.ndarray] = {}
    static: dict[int, np.ndarray] = {}
    points: dict[int, StaticPoints] = {}  # each frame unprojected once for all the windows it is in

    def load_window(i: int) -> int:  # in the caller's thread, in frame order: only the windows in flight stay
        for j in [i + d for d in (0, *fusion_offsets(window))]:
            if 0 <= j < n and j not in depths:
                depths[j] = np.load(source(j), allow_pickle=False)
                static[j] = ~grow_person_mask(people_masks[j], grow_px)
                points[j] = static_points(depths[j], cameras_[j], static[j])
        return i

    def fuse_one(i: int) -> np.ndarray:
        return fuse_static_depth(i, depths, cameras_, static, window, tolerance, points)

    frames = sorted(only) if only is not None else range(n)
    Path(target(0)).parent.mkdir(parents=True, exist_ok=True)
    with progress.stage(label, total=len(frames)) as tick:
        for i, fused in zip(frames, map_ordered(fuse_one, (load_window(i) for i in frames), threads)):
            atomic_save_npy(target(i), fused if finish is None else finish(i, fused))
            # frames before this window are needed by no later frame (frames go in order)
            for j in [j for j in depths if j < i - reach]:
                del depths[j], static[j], points[j]
            tick.advance()


def stage_exports(ws: Workspace, kinds: Sequence[str], progress: Progress) -> dict[str, str]:
    """User-facing exports of depth/: png16/, exr/, depth.mp4, fullres/ (source-resolution EXR)."""
    from mcfx import export
    from mcfx.video import VideoWriter

    written: dict[str, str] = {}
    if not kinds:
        return written
    depths = FrameSequence(ws.n_frames, ws.load_depth)  # read per frame: 354 MB per 600 frames as a list
    # PNG values cover the clip's whole range (nothing clipped); the preview's colours a robust 2-98 %
    # range, so a few outlier pixels do not flatten the picture
    depth_range = export.clip_inverse_depth_range(depths, 0.0, 100.0)
    preview_range = export.clip_inverse_depth_range(depths, 2.0, 98.0)
    ws.manifest["depth_range"] = {"min_inverse_depth": depth_range.min_inverse,
                                  "max_inverse_depth": depth_range.max_inverse,
                                  "png16": "value / 65535 = (1/z - min_inverse_depth) / "
                                           "(max_inverse_depth - min_inverse_depth)"}
    ws.save_manifest()
    stage = ws.stage("exports", {"kinds": sorted(kinds), "range": [depth_range.min_inverse,
                                                                  depth_range.max_inverse]},
                     depends_on=["depth"], outputs=["png16", "exr", "depth.mp4", "fullres"])
    if stage.done:
        progress.message("exports: cached")
        return dict(stage.summary.get("written", {}))
    stage.begin()
    if "png16" in kinds:
        with progress.stage("export png16", total=len(depths)) as tick:
            for i, d in enumerate(depths):
                export.write_png16(ws.path / "png16" / f"{i:05d}.png", d, depth_range)
                tick.advance()
        written["png16"] = str(ws.path / "png16")
    if "exr" in kinds:
        with progress.stage("export exr", total=len(depths)) as tick:
            for i, d in enumerate(depths):
                export.write_exr(ws.path / "exr" / f"{i:05d}.exr", d)
                tick.advance()
        written["exr"] = str(ws.path / "exr")
    if "preview" in kinds:
        frames = ws.frames()
        h, w = frames.shape[1:3]
        with progress.stage("export preview", total=len(depths)) as tick, \
                VideoWriter(ws.path / "depth.mp4", ws.fps, (2 * w, h)) as writer:
            for i, d in enumerate(depths):
                writer.write(np.concatenate([np.asarray(frames[i]), export.colourise(d, preview_range)], axis=1))
                tick.advance()
        written["preview"] = str(ws.path / "depth.mp4")
    if "fullres" in kinds:
        with progress.stage("export full resolution", total=len(depths)) as tick:
            for i, rgb in enumerate(ws.source_frames()):
                export.write_exr(ws.path / "fullres" / f"{i:05d}.exr", export.upsample_depth(depths[i], rgb))
                tick.advance()
        written["fullres"] = str(ws.path / "fullres")
    stage.finish({"written": written})
    return written


# ------------------------------------------------------------------------------------------ engines


def choose_engine(options: DepthOptions, threads: int = 1):
    """The depth engine of a clip with parallax and the parameters that identify its results (for the
    cache key); `still_engine` for the others.

    Engines get a silent progress reporter: the depth stage itself shows per-frame progress.
    """
    from mcfx.engines import weights_dir

    progress = Progress(quiet=True)
    wanted = options.engine
    path = options.weights
    if path is None and wanted in ("auto", "mannequin"):
        path = weights_dir.find_installed(7) or weights_dir.find_installed(6)
    if wanted == "mannequin" and path is None:
        raise McfxError("no checkpoint of the paper's network is installed",
                        "run `mcfx weights install PATH|URL` or pass --weights, or use --engine geometric")
    if path is not None and wanted != "geometric":
        from mcfx.engines.mannequin import MannequinEngine

        engine = MannequinEngine(path, progress=progress)
        return engine, {"engine": "mannequin", "channels": engine.num_input, "weights": _weights_id(path)}
    from mcfx.engines.weight_free import GeometricEngine, GeometricParams

    params = GeometricParams()
    return GeometricEngine(params, progress=progress, threads=threads), {"engine": "geometric", "params": asdict(params),
                                                          "floor": "per clip"}


def single_view_weights(options: DepthOptions):
    """The single-view (inc_3) checkpoint to use on a clip without parallax, or None (then: layered)."""
    from mcfx.engines import weights_dir

    if options.engine not in ("auto", "mannequin"):
        return None
    return options.weights or weights_dir.find_installed(3)


def still_engine(ws: Workspace, options: DepthOptions, people: np.ndarray, cams: Sequence[Camera]):
    """The engine for a clip without parallax: the paper's single-view network when its checkpoint is
    installed (its first choice), else the layered engine planned over the whole clip's people."""
    path = single_view_weights(options)
    if path is not None:
        from mcfx.engines.mannequin import MannequinEngine

        engine = MannequinEngine(path, num_input=3, poses_known=False, progress=Progress(quiet=True))
        return engine, {"engine": "mannequin", "channels": 3, "weights": _weights_id(path), "parallax": False}
    if options.engine == "mannequin":
        raise McfxError("the camera does not translate, and the single-view checkpoint of the paper's network "
                        "is not installed", "mcfx weights install best_depth_Ours_Bilinear_inc_3_net_G.pth, or "
                        "use --engine auto for the layered engine")
    from mcfx.engines.layered import LayeredEngine, LayeredParams, plan_layers
    from mcfx.people.stage import load_joints

    params = LayeredParams()
    plan = plan_layers(people, cams, load_joints(ws), params)
    return LayeredEngine(plan, params), {"engine": "layered", "params": asdict(params),
                                         "ground": plan.ground_source}


def _weights_id(path) -> dict:
    p = Path(path)
    st = p.stat()
    return {"path": str(p.resolve()), "bytes": st.st_size, "mtime": int(st.st_mtime)}


def assumed_static(ws: Workspace, options: DepthOptions, problem: str):
    """Cameras for a refused clip whose rotation cannot be solved either (e.g. frames that do not match):
    one fixed pose at the given focal or the 60 degree prior, written to cameras.json, said in a warning."""
    from mcfx.rotation_solve import RotationSolve, prior_focal

    w, h = ws.working_size
    given = known_focal(options, ws.source_size, ws.working_size)
    solve = RotationSolve(given or prior_focal(w), np.repeat(np.eye(3)[None], ws.n_frames, axis=0), 0.0, w, h,
                          "static", "given" if given else "prior",
                          (f"the rotation solve failed ({problem}): one fixed pose is assumed",))
    atomic_write_json(ws.path / "cameras.json", solve.to_json(ws.fps))
    return solve


# ------------------------------------------------------------------------------------------ the job


def run_depth(clip: str | Path, out: str | Path | None = None, options: DepthOptions = DepthOptions(),
              progress: Progress | None = None) -> DepthSummary:
    """Dense depth for every frame of `clip` into its workspace (`depth/%05d.npy`); returns a summary.

    A clip the parallax solve refuses (a pan or a tripod shot) gets cameras from the rotation solve
    (verdict `rotation only` / `static`) and depth from the single-view network when its checkpoint is
    installed, else from the layered engine (approximate; labelled `layered-approximate`). With
    `engine="geometric"` (parallax depth only) such a clip raises NoParallaxError instead.
    """
    from mcfx import parallax
    from mcfx.engines.temporal import temporal_consistency
    from mcfx.people.stage import load_keypoint_maps

    progress = progress or Progress(quiet=True)
    started = time.perf_counter()
    threads = resolve_threads(options.threads)
    ws = Workspace.open(clip, out, fps=options.fps, long_side=options.long_side, max_frames=options.max_frames)
    with ws.lock():
        with progress.timed("decode"):
            frames = ws.frames()
        verdict = "solved"
        camera_warnings: list[str] = []
        have_parallax = True
        still = None
        try:
            solve, _ = solve_and_pair(ws, options, progress)
            if solve.diagnostics is not None:
                verdict, camera_warnings = solve.diagnostics.verdict, list(solve.diagnostics.warnings)
        except NoParallaxError as err:
            if options.engine == "geometric":  # parallax depth only, as asked
                raise with_fallback_hint(err) from None
            have_parallax = False
            solve = None
            try:
                still = stage_still_cameras(ws, frames, options, progress)
            except McfxError as still_err:  # e.g. frames that cannot be matched: one assumed fixed pose
                still = assumed_static(ws, options, still_err.problem)
            verdict, camera_warnings = still.verdict, list(still.warnings)
            progress.message(f"cameras: {err.problem}; solved as {verdict}, depth from "
                             + ("the single-view network" if single_view_weights(options) else
                                "the layered engine (approximate: people on a ground plane before a backdrop)"))
        if have_parallax:
            engine, engine_params = choose_engine(options, threads)
        # The geometric engine fits one floor for the clip from a sample of frames (SfM points seen there,
        # else D_pp; stage_depth). A floor from all SfM points at once (weight_free.floor_from_points) was
        # tried and made people's depth worse on the small synthetic clip (median error 22% -> 37%).
        if have_parallax:
            with progress.timed("parallax"):
                parallax.run_workspace_stage(ws, n_sources=options.n_sources, force=options.force,
                                             progress=progress, mask_stage="people_initial", threads=threads)
            cams = solve.cameras
            sparse_of = lambda i: solve.points3d[solve.observed(i)]  # noqa: E731
        else:
            cams = still.cameras()
            sparse_of = lambda i: np.zeros((0, 3))  # noqa: E731
        # a pan or a tripod shot has no C_ep: the motion source then follows the flow's dominant motion
        people = stage_people(ws, options, progress, with_motion=True, stage_name="people")
        if people is None:
            people = FrameSequence(ws.n_frames, ws.load_people_mask)  # all False: nobody was looked for
        keypoints = load_keypoint_maps(ws)
        if not have_parallax:
            engine, engine_params = still_engine(ws, options, np.stack(list(people)), cams)
        # without translation the static scene's depth is not measured: nothing to fuse over time
        with progress.timed("depth"):
            stage_depth(ws, frames, cams, people, keypoints, sparse_of, engine, engine_params, options, progress,
                        temporal_window=options.temporal_window if have_parallax else 0,
                        temporal_passes=options.temporal_passes, threads=threads)
        engine_name = engine_params["engine"] + (f"-inc{engine_params['channels']}"
                                                 if engine_params["engine"] == "mannequin" else "")
        if engine_name == "layered":
            engine_name = "layered-approximate"
        ws.manifest["frames_by_engine"] = {engine_name: list(range(ws.n_frames))}
        ws.save_manifest()
        written = stage_exports(ws, options.exports, progress)
        consistency = temporal_consistency(FrameSequence(ws.n_frames, ws.load_depth), cams,
                                           FrameSequence(ws.n_frames, lambda i: ~people[i]), gap=1)
        coverage = ws.manifest["stages"].get("parallax", {}).get("summary", {}).get("coverage")
        summary = DepthSummary(
            workspace=str(ws.path), frames=ws.n_frames, working_size=ws.working_size, engine=engine_name,
            verdict=verdict, frames_by_engine={engine_name: ws.n_frames}, camera_warnings=camera_warnings,
            registered=int(solve.registered.sum()) if solve is not None else ws.n_frames,
            focal_px=float(cams[0].K[0, 0]), parallax_coverage=coverage,
            temporal_consistency=consistency,
            timings_s={k: round(v, 2) for k, v in progress.timings.items()} | {
                "total": round(time.perf_counter() - started, 2)},
            # (the kernel updates its high-water mark lazily: a stage's reading can top a later one by a page)
            peak_rss_mb=dict(progress.peak_rss_mb) | {"total": max([round(process_peak_mb() or 0.0, 1),
                                                                   *progress.peak_rss_mb.values()])},
            exports=written)
        ws.manifest["summary"] = summary.as_dict()
        ws.save_manifest()
    return summary
