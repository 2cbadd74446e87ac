"""The people stage on a clip workspace, and the public files it writes.

    people/%05d.png       uint8, 255 = person (final, dilated mask)
    people/tracks.json    {"format": "mcfx-tracks-1", "tracks": [{"id", "first", "last", "frames", "still",
                           "sources"}]}: each track id of people/tracks/ and keypoints.json; still = stands still
    people/keypoints.json {"format": "mcfx-keypoints-1", "width", "height", "joint_names": [18 names],
                           "joint_labels": [18 official labels], "frames": [{"index", "people": [
                           {"track_id", "source", "score", "joints": [[u, v, conf] or null] * 18}]}]}

`keypoint_maps_from_json` turns keypoints.json back into the official label maps the network reads.
"""

from __future__ import annotations

import json
from dataclasses import asdict, replace
from pathlib import Path
from typing import Sequence

import cv2
import numpy as np

from mcfx.errors import McfxError
from mcfx.people.base import PeopleContext, PeopleResult, Person, SourceResult, default_keypoint_radius
from mcfx.people.combine import CombineParams, run_people
from mcfx.people.motion import FlowMotionSource, MotionSource
from mcfx.people.keypoints import JOINT_LABELS, JOINT_NAMES, N_JOINTS, SKELETON, render_label_map
from mcfx.progress import Progress
from mcfx.workspace import FrameSequence

SOURCES = ("learned", "selfie", "motion")
# The parallax stage's C_ep is a mean over several source frames, which dilutes a violation seen in only some
# of them; on its maps a higher threshold finds the moving people (synthetic workspace with true cameras:
# motion-only IoU 0.03 at 0.5, 0.36 at 0.8; single-pair maps are best at the default 0.5).
FUSED_C_EP_THRESHOLD = 0.8
KEYPOINTS_FORMAT = "mcfx-keypoints-1"


def keypoints_json(result: PeopleResult) -> dict:
    """The keypoints.json document of a PeopleResult."""
    h, w = result.masks.shape[1:]
    frames = []
    for i, people in enumerate(result.people):
        entries = []
        for p in people:
            if not p.has_joints:
                continue
            joints = [[round(float(u), 2), round(float(v), 2), round(float(c), 3)]
                      if np.isfinite(u) and np.isfinite(v) and c > 0 else None
                      for (u, v), c in zip(p.joints, p.joint_conf)]
            entries.append({"track_id": int(p.track_id), "source": p.source, "score": round(float(p.score), 3),
                            "joints": joints})
        frames.append({"index": i, "people": entries})
    return {"format": KEYPOINTS_FORMAT, "width": int(w), "height": int(h), "joint_names": list(JOINT_NAMES),
            "joint_labels": JOINT_LABELS.tolist(), "frames": frames}


def keypoint_maps_from_json(doc: dict, radius: float | None = None, min_conf: float = 0.5) -> FrameSequence:
    """Official keypoint label maps from a keypoints.json document (already parsed): a sequence of (H, W)
    int32 maps, each drawn when asked for (a stack for the whole clip would hold 0.6 MB a frame)."""
    if doc.get("format") != KEYPOINTS_FORMAT or list(doc.get("joint_names", [])) != list(JOINT_NAMES):
        raise McfxError("keypoints.json is not in the mcfx-keypoints-1 format", "re-run `mcfx people CLIP --force`")
    h, w = int(doc["height"]), int(doc["width"])
    r = default_keypoint_radius(w) if radius is None else radius

    def draw(t: int) -> np.ndarray:
        joints, confs = [], []
        for person in doc["frames"][t]["people"]:
            arr = np.full((N_JOINTS, 2), np.nan, np.float32)
            conf = np.zeros(N_JOINTS, np.float32)
            for j, entry in enumerate(person["joints"]):
                if entry is not None:
                    arr[j], conf[j] = entry[:2], entry[2]
            joints.append(arr)
            confs.append(conf)
        return render_label_map(joints, confs, h, w, radius=r, min_conf=min_conf).astype(np.int32)

    return FrameSequence(len(doc["frames"]), draw)


def draw_preview(rgb: np.ndarray, mask: np.ndarray, people) -> np.ndarray:
    """Frame (H, W, 3) uint8 with the mask tinted, its outline, each person's skeleton and track id."""
    out = rgb.astype(np.float32)
    tint = np.array([255, 60, 200], np.float32)
    out[mask] = 0.55 * out[mask] + 0.45 * tint
    out = out.astype(np.uint8)
    contours, _ = cv2.findContours(mask.astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
    cv2.drawContours(out, contours, -1, (255, 255, 255), 1)
    for p in people:
        if not p.has_joints:
            continue
        ok = np.isfinite(p.joints).all(axis=1) & (p.joint_conf >= 0.5)
        colour = tuple(int(c) for c in np.random.default_rng(p.track_id + 7).integers(80, 256, 3))
        for a, b in SKELETON:
            if ok[a] and ok[b]:
                cv2.line(out, tuple(np.round(p.joints[a]).astype(int)), tuple(np.round(p.joints[b]).astype(int)),
                         colour, 2, cv2.LINE_AA)
        for j in np.flatnonzero(ok):
            cv2.circle(out, tuple(np.round(p.joints[j]).astype(int)), 3, (255, 255, 0), -1, cv2.LINE_AA)
    for p in people:  # the track id at the top of each person: what `mcfx remove-people --people ID` takes
        if p.track_id >= 0 and p.mask.any():
            ys, xs = np.nonzero(p.mask)
            org = (int(np.median(xs)) - 6, max(12, int(ys.min()) - 4))
            cv2.putText(out, str(p.track_id), org, cv2.FONT_HERSHEY_SIMPLEX, 0.5, (0, 0, 0), 3, cv2.LINE_AA)
            cv2.putText(out, str(p.track_id), org, cv2.FONT_HERSHEY_SIMPLEX, 0.5, (255, 255, 255), 1, cv2.LINE_AA)
    return out


def build_sources(names: Sequence[str], mattes: str | Path | None, progress: Progress,
                  motion_threshold: float = FUSED_C_EP_THRESHOLD, with_cameras: bool = True) -> list:
    """Source objects for the requested names; a missing mediapipe is reported and skipped, not fatal
    when another source (mattes or motion) is left. with_cameras: the motion source reads the parallax
    stage's C_ep (else it computes its own maps from the flow: `FlowMotionSource`)."""
    from mcfx.people.learned import INSTALL_HINT, MediapipeSource, SelfieSource, learned_available
    from mcfx.people.mattes import MatteSource

    bad = [n for n in names if n not in SOURCES]
    if bad:
        raise McfxError(f"unknown people source {bad[0]!r}", f"choose from {', '.join(SOURCES)}")
    sources: list = []
    if mattes is not None:
        sources.append(MatteSource(Path(mattes)))
    wants_learned = [n for n in names if n in ("learned", "selfie")]
    if wants_learned and not learned_available():
        if mattes is None and "motion" not in names:
            raise McfxError("no people source available: mediapipe is not installed and no --mattes were given",
                            f"install it with: {INSTALL_HINT}; or pass --mattes FOLDER_OR_VIDEO")
        progress.message(f"people: learned source skipped (mediapipe not installed; install: {INSTALL_HINT})")
    else:
        if "learned" in names:
            sources.append(MediapipeSource())
        if "selfie" in names:
            sources.append(SelfieSource())
    if "motion" in names:
        sources.append(MotionSource(threshold=motion_threshold) if with_cameras else FlowMotionSource())
    return sources


CACHED_SOURCES = ("learned", "selfie")  # slow, and independent of other stages


def save_source_result(path: Path, result: SourceResult) -> None:
    """Store a SourceResult as one npz (instance masks bit-packed), atomically."""
    from mcfx.workspace import atomic_save_npz

    flat = [(t, p) for t, people in enumerate(result.people) for p in people]
    hw = result.height * result.width
    atomic_save_npz(
        path,
        n_frames=np.int64(len(result.people)), size=np.array([result.height, result.width], np.int64),
        frame=np.array([t for t, _ in flat], np.int64),
        masks=(np.stack([np.packbits(p.mask.ravel()) for _, p in flat]) if flat
               else np.zeros((0, (hw + 7) // 8), np.uint8)),
        joints=np.stack([p.joints for _, p in flat]) if flat else np.zeros((0, N_JOINTS, 2), np.float32),
        joint_conf=np.stack([p.joint_conf for _, p in flat]) if flat else np.zeros((0, N_JOINTS), np.float32),
        score=np.array([p.score for _, p in flat], np.float32),
    )


def load_source_result(path: Path, name: str) -> SourceResult:
    """Inverse of `save_source_result`."""
    with np.load(path, allow_pickle=False) as z:  # each z[key] reads (and inflates) the whole array again
        n, (h, w) = int(z["n_frames"]), z["size"].tolist()
        frame, masks, joints, joint_conf, score = (z[k] for k in ("frame", "masks", "joints", "joint_conf", "score"))
    people: list[list[Person]] = [[] for _ in range(n)]
    for k, t in enumerate(frame):
        mask = np.unpackbits(masks[k], count=h * w).reshape(h, w).astype(bool)
        people[int(t)].append(Person(mask=mask, joints=joints[k], joint_conf=joint_conf[k], score=float(score[k]),
                                     source=name))
    return SourceResult(name, tuple(tuple(f) for f in people), h, w)


def _mattes_key(path: Path) -> str:
    """Fingerprint of a matte folder or video (names, sizes, modification times): edited mattes re-run the stage."""
    import hashlib

    path = path.resolve()
    files = sorted(p for p in path.iterdir() if p.is_file()) if path.is_dir() else [path] if path.exists() else []
    blob = json.dumps([str(path)] + [[p.name, p.stat().st_size, p.stat().st_mtime_ns] for p in files])
    return hashlib.sha256(blob.encode()).hexdigest()[:16]


class _ParallaxMaps:
    """Per frame, C_ep and the confident D_pp (>= 0.25) of the parallax stage, read on demand with the last
    few frames kept: a list of both for the whole clip would hold 1.2 MB a frame (700 MB for 600 frames)."""

    def __init__(self, ws, keep: int = 48):
        from functools import lru_cache

        self.n = ws.n_frames
        self._load = lru_cache(maxsize=keep)(lambda i: self._read(ws, i))

    @staticmethod
    def _read(ws, i: int) -> dict:
        if not ws.parallax_path(i).exists():
            return {"epipolar": None, "depth": None}
        pp = ws.load_parallax(i, ("epipolar_confidence", "depth_unmasked", "confidence_unmasked"))
        if "depth_unmasked" not in pp:  # a workspace from before the unmasked maps were stored
            pp |= ws.load_parallax(i, ("depth", "confidence"))
        d, c = pp.get("depth_unmasked", pp.get("depth")), pp.get("confidence_unmasked", pp.get("confidence"))
        return {"epipolar": pp.get("epipolar_confidence"),
                "depth": np.where(c >= 0.25, d, 0).astype(np.float32) if d is not None and c is not None else None}

    def view(self, key: str) -> FrameSequence:
        return FrameSequence(self.n, lambda i: self._load(i)[key])


def run_workspace_stage(ws, mattes: str | Path | None = None, sources: Sequence[str] = ("learned", "motion"),
                        params: CombineParams = CombineParams(), force: bool = False, preview: bool = False,
                        progress: Progress | None = None, stage_name: str = "people", threads: int = 1,
                        extras: bool = True) -> dict:
    """The people stage on a workspace: reads frames (and parallax C_ep when that stage has run), writes
    people/%05d.png + people/keypoints.json (and people_preview.mp4). Returns a summary dict.

    The motion source reads the parallax stage's C_ep when that stage is complete, else it computes its own
    maps from the flow (`FlowMotionSource`: static or panning cameras, clips the camera solve refused).
    stage_name: the manifest record (the pipeline may run a first pass, e.g. "people_initial", before
        parallax exists and the full one after; both write people/).
    threads: worker threads for frame-by-frame work (`mcfx.parallel`); the results do not depend on it.
    extras: also write the soft mattes (people/alpha/) and track maps (people/tracks/); the pipeline's first
        pass, whose masks only feed the camera solve and parallax, skips them.
    """
    from mcfx.workspace import atomic_write_image, atomic_write_json, params_key

    progress = progress or Progress(quiet=True)
    frames = ws.frames()
    n = len(frames)
    # Frames without a source pair have no parallax file; the motion source skips those frames.
    have_parallax = bool(ws.manifest["stages"].get("parallax", {}).get("complete")) and any(
        ws.parallax_path(i).exists() for i in range(n))
    names = list(sources)
    if "motion" in sources and not have_parallax:
        progress.message("people: no parallax stage; the motion source uses the flow's dominant motion instead")
    mattes_key = _mattes_key(Path(mattes)) if mattes is not None else None
    combine_key = asdict(params)
    if not ("motion" in names and have_parallax):
        # views and still people need the parallax stage's cameras, depth and C_ep: a first pass's key holds
        # no parameters of theirs (as before they had any), so its cache and the camera solve after it stay valid
        combine_key.pop("views")
        combine_key["frozen"] = params.frozen is not None
    if not extras:
        # the pipeline's first pass: its masks only keep people out of the camera solve and parallax, and its
        # key holds nothing of the outline snap (newer than it), so existing camera solves stay valid
        combine_key.pop("snap")
        params = replace(params, snap=None)
    stage_params = {"sources": names, "mattes": mattes_key, "combine": combine_key, "version": 3,
                    "motion_from": ("parallax" if have_parallax else "flow") if "motion" in names else None}
    uses_parallax = "motion" in names and have_parallax
    if uses_parallax:
        stage_params["motion_scene_check"] = True  # motion regions the static scene explains are dropped
        stage_params["lying_still_dropped"] = "flat, still, static scene"  # such learned finds are dropped
    stage = ws.stage(stage_name, stage_params, depends_on=["parallax"] if uses_parallax else [],
                     outputs=["people", "people_preview.mp4"])
    out_dir = ws.path / "people"
    if stage.done and not force and (out_dir / "keypoints.json").exists():
        progress.message("people: cached")
        return dict(stage.summary)
    built = build_sources(names, mattes, progress, with_cameras=have_parallax)
    if not built:
        raise McfxError("no people source to run", "pass --mattes, or --sources learned,motion")
    context = PeopleContext(fps=ws.fps, threads=threads)
    if any(isinstance(s, MotionSource) for s in built):
        from mcfx.cameras import load_solve

        maps = _ParallaxMaps(ws)
        cameras = load_solve(ws.path).cameras if (ws.path / "cameras.json").exists() else None
        context = PeopleContext(epipolar_confidence=maps.view("epipolar"), cameras=cameras,
                                scene_depth=maps.view("depth"), fps=ws.fps, threads=threads)
    stage.begin(force=force)
    # The slow learned sources are cached apart from the stage, so a second pass (after parallax, adding the
    # motion source) or changed combination parameters do not run the detector again.
    cache = ws.path / "people_cache"
    precomputed = {}
    for source in built:
        if source.name in CACHED_SOURCES:
            key = params_key({"source": asdict(source), "size": list(frames.shape[1:3]), "n": n}, [])
            path = cache / f"{source.name}-{key}.npz"
            if path.exists() and not force:
                precomputed[source.name] = load_source_result(path, source.name)
            else:
                with progress.stage(f"people: {source.name}", total=n) as tick:
                    precomputed[source.name] = source.detect(frames, replace(context, on_frame=tick.advance))
                save_source_result(path, precomputed[source.name])
    result = run_people(frames, built, context, params, progress, precomputed=precomputed)
    from mcfx.parallel import map_ordered
    from mcfx.people.refine import refine_mask

    def write(i: int) -> None:
        mask = result.masks[i]
        atomic_write_image(ws.people_path(i), (mask * 255).astype(np.uint8))
        if not extras:
            return
        # the soft matte for compositors: the mask feathered onto the frame's colour edges
        alpha, _ = refine_mask(frames[i], mask)
        atomic_write_image(out_dir / "alpha" / f"{i:05d}.png", np.round(alpha * 255).astype(np.uint8))
        # within the final mask, whose outline was snapped onto the colour edges after the instances were made
        atomic_write_image(ws.people_tracks_path(i), np.where(mask, track_map(result.people[i], mask.shape), 0))

    with progress.stage("people: write", total=n) as tick:
        for _ in map_ordered(write, range(n), threads):
            tick.advance()
    atomic_write_json(out_dir / "keypoints.json", keypoints_json(result))
    atomic_write_json(out_dir / "tracks.json", tracks_json(result))
    pixels = [int(np.count_nonzero(m)) for m in result.masks]
    h, w = result.masks.shape[1:]
    summary = {
        "frames": n, "sources": list(result.sources),
        "frames_with_people": sum(1 for c in pixels if c),
        "mean_mask_fraction": sum(pixels) / (n * h * w),
        "tracks": len({p.track_id for f in result.people for p in f}),
        "still_tracks": sorted(int(k) for k in result.still_tracks),
        "people_dir": str(out_dir),
    }
    if preview:
        from mcfx.video import VideoWriter

        h, w = frames.shape[1:3]
        with VideoWriter(ws.path / "people_preview.mp4", ws.fps, (w, h)) as writer:
            for i in range(n):
                writer.write(draw_preview(frames[i], result.masks[i], result.people[i]))
        summary["preview"] = str(ws.path / "people_preview.mp4")
    stage.finish(summary)
    return summary


TRACKS_FORMAT = "mcfx-tracks-1"


def tracks_json(result: PeopleResult) -> dict:
    """The tracks.json document: per track (the ids of people/tracks/ and keypoints.json) its first and last
    frame, how many frames it is in, whether the person stands still (`frozen.still_people`) and the
    sources that found it."""
    tracks: dict[int, dict] = {}
    for t, people in enumerate(result.people):
        for p in people:
            if p.track_id < 0:
                continue
            entry = tracks.setdefault(p.track_id, {"id": int(p.track_id), "first": t, "last": t, "frames": 0,
                                                   "still": p.track_id in result.still_tracks, "sources": set()})
            entry["last"], entry["frames"] = t, entry["frames"] + 1
            entry["sources"].add(p.source)
    return {"format": TRACKS_FORMAT, "tracks": [{**e, "sources": sorted(e["sources"])}
                                                for _, e in sorted(tracks.items())]}


def load_tracks(ws) -> list[dict] | None:
    """The tracks of a workspace's people/tracks.json, or None when the people stage that wrote it predates
    the file."""
    path = Path(ws.path) / "people" / "tracks.json"
    if not path.exists():
        return None
    doc = json.loads(path.read_text())
    if doc.get("format") != TRACKS_FORMAT:
        raise McfxError(f"{path} is not in the {TRACKS_FORMAT} format", "re-run `mcfx people CLIP --force`")
    return list(doc["tracks"])


def track_map(people: Sequence[Person], shape: tuple[int, int]) -> np.ndarray:
    """(H, W) uint16 map of one frame's people: 0 = nobody, k = the person of track k - 1 (where instances
    overlap, the later one in the list)."""
    out = np.zeros(shape, np.uint16)
    for p in people:
        if p.track_id >= 0:
            out[p.mask] = p.track_id + 1
    return out


def load_keypoint_maps(ws, radius: float | None = None) -> FrameSequence:
    """Per frame, the (H, W) int32 official keypoint label map of a workspace (all 0 when the stage has not
    run), drawn on demand."""
    path = ws.path / "people" / "keypoints.json"
    if not path.exists():
        w, h = ws.working_size
        return FrameSequence(ws.n_frames, lambda i: np.zeros((h, w), np.int32))
    return keypoint_maps_from_json(json.loads(path.read_text()), radius=radius)


def load_joints(ws) -> list[list[np.ndarray]]:
    """Per frame, the (18, 2) joint arrays (NaN where unknown) of the people in keypoints.json ([] when the
    stage has not run or found no joints)."""
    path = ws.path / "people" / "keypoints.json"
    if not path.exists():
        return [[] for _ in range(ws.n_frames)]
    doc = json.loads(path.read_text())
    if doc.get("format") != KEYPOINTS_FORMAT:
        raise McfxError("keypoints.json is not in the mcfx-keypoints-1 format", "re-run `mcfx people CLIP --force`")
    out = []
    for frame in doc["frames"]:
        people = []
        for person in frame["people"]:
            arr = np.full((N_JOINTS, 2), np.nan, np.float32)
            for j, entry in enumerate(person["joints"]):
                if entry is not None:
                    arr[j] = entry[:2]
            people.append(arr)
        out.append(people)
    return out
