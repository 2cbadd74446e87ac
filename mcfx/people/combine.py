"""Combine people sources into the final per-frame masks and keypoints.

Rules (why in brackets):
- User mattes, when given, are the masks [an editor's roto is better than any detector]; joints come from the
  learned source's person that overlaps each matte region most.
- Otherwise the learned sources' instances are tracked and their short gaps filled; with C_ep (the final
  pass), finds that lie flat on static scene are dropped first [a "body" on a floor pattern: `lying_still`].
- Motion regions count only where they do not overlap a learned person and form a steady track
  (`motion_min_track` sightings, seen in most frames of their span) [flow failures flicker; people persist].
- The union of all kept people has its outline moved onto the frame's colour edges (`snap`) [a detector's
  mask spills a pixel or two onto the background all round] and is dilated by `dilate_px`, 0 by default [a
  grown mask paints a band of the background with the person's depth; the effects and the parallax stage add
  their own margins].
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Sequence

import cv2
import numpy as np

from mcfx.flow import DISFlow, FlowBackend
from mcfx.parallel import map_ordered
from mcfx.people.base import BoxMask, MaskStack, PeopleContext, PeopleResult, Person, SourceResult
from mcfx.people.frozen import FrozenParams, extend_frozen_people, lying_still, still_people
from mcfx.people.motion import grey_frames
from mcfx.people.refine import SnapParams, snapped_mask
from mcfx.people.tracking import FlowFn, TrackingParams, assign_tracks, fill_gaps
from mcfx.people.views import ViewsParams, grown_onto_unexplained, regions_apart, unexplained_maps
from mcfx.progress import Progress
from mcfx.workspace import FrameSequence

MATTE_SOURCES = ("mattes",)
MOTION_SOURCES = ("motion", "views")  # regions found from motion: combined by the same rules


@dataclass(frozen=True)
class CombineParams:
    """dilate_px: radius of the final dilation (0 = none). It was 2; at 0, on `synth.people_family` members 0
        (tune) / 1 (report) through the pipeline: mask IoU 0.744 -> 0.862 / 0.678 -> 0.768, boundary F at
        2 px 0.565 -> 0.869 / 0.551 -> 0.766, depth |log error| p90 in the 7 px band round people
        0.554 -> 0.166 / 0.573 -> 0.364, si-full 0.114 -> 0.084 / 0.139 -> 0.120; the share of frames in
        which the worst-found person is >= 90 % covered fell 0.83 -> 0.76 / 0.23 -> 0.08 (the outline's last
        pixel), remove-people's PSNR moved -0.5 / -0.2 dB (it grows masks by its own 3 px).
    tracking: association and gap filling of learned people.
    motion_min_track / motion_min_coverage: how steady a motion-only track must be (flow failures flicker).
    motion_min_coverage_checked: the same when the motion source already dropped the regions the static
        scene explains (`motion.explained_by_static_scene`): the persistence rule then only has to catch what
        that test cannot, and a walker seen in 55-65 % of the frames of its track (intermittently off the
        epipolar lines) is kept. With the test and 0.6 instead of 0.7 (masks against ground truth): the
        small generated clip's motion-only IoU 0.36 -> 0.41 at the same precision; in the pipeline, DAVIS
        lucia 0.79 -> 0.80 and parkour 0.75 -> 0.78.
    motion_max_overlap: motion regions overlapping learned people by more than this fraction are dropped.
    motion_min_aspect: least height / width of a motion-only region's box when a learned source ran (flow
        failures and misfit parallax on real footage form wide blobs; a walking or running person is upright).
    find_again / find_again_min_area: before combining, a learned source that can (`find_again`) runs its
        detector on crops around the motion regions that none of its people explain (`unexplained_motion`).
    """

    dilate_px: int = 0
    tracking: TrackingParams = field(default_factory=TrackingParams)
    motion_min_track: int = 5
    motion_min_coverage: float = 0.7
    motion_min_coverage_checked: float = 0.6
    motion_max_overlap: float = 0.2
    motion_min_aspect: float = 1.0
    frozen: FrozenParams | None = field(default_factory=FrozenParams)  # spread people who stand still over
    # every frame (`frozen.still_people`; needs cameras and C_ep); None = off
    find_again: bool = True  # look for people with the detector again where something moves unexplained
    find_again_min_area: float = 0.002  # ... in regions of at least this fraction of the frame
    views: ViewsParams | None = field(default_factory=ViewsParams)  # regions other frames' static scene does
    # not explain (`views.unexplained_maps`): new people apart from those found, and the final masks grown
    # onto them (`grow_px`), when cameras and depth are known; None = off
    snap: SnapParams | None = field(default_factory=SnapParams)  # the final masks' outlines moved onto the
    # frame's colour edges (`refine.snapped_mask`), before `dilate_px`; not user mattes; None = off


def flow_cache(frames: Sequence[np.ndarray], backend: FlowBackend, keep: int = 16) -> FlowFn:
    """flow(a, b) over `frames`, computed on first use and the last `keep` remembered: gap filling chains
    one-frame flows through a gap (<= max_gap + 1 of them) and may come back to them for the next person in
    the same frames; remembering every flow of a long clip held 1.2 MB per pair (hundreds of MB)."""
    from functools import lru_cache

    return lru_cache(maxsize=keep)(lambda a, b: backend.flow(frames[a], frames[b]))


def dilate(mask: np.ndarray, radius: int) -> np.ndarray:
    """(H, W) bool grown by a disk of `radius` px."""
    if radius <= 0:
        return mask.copy()
    disk = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * radius + 1, 2 * radius + 1))
    return cv2.dilate(mask.astype(np.uint8), disk) > 0


def _attach_joints(targets: Sequence[Person], donors: Sequence[Person]) -> list[Person]:
    """Give each target (e.g. a matte region) the joints of the donor person overlapping it most."""
    out = []
    for p in targets:
        best, best_overlap = None, 0
        for d in donors:
            if d.has_joints:
                overlap = np.count_nonzero(p.mask & d.mask)
                if overlap > best_overlap:
                    best, best_overlap = d, overlap
        out.append(replace(p, joints=best.joints, joint_conf=best.joint_conf) if best is not None else p)
    return out


def combine(results: Sequence[SourceResult], frames: Sequence[np.ndarray], params: CombineParams = CombineParams(),
            flow_backend: FlowBackend | None = None, context: PeopleContext | None = None,
            unexplained: Sequence[np.ndarray] | None = None) -> PeopleResult:
    """Merge source results (same clip, same size) into a PeopleResult.

    frames: the N RGB frames (H, W, 3) uint8, used for flow when gaps are filled.
    flow_backend: defaults to DISFlow("fast").
    context: with C_ep, cameras and scene depth (the pipeline's final pass), people who stand still are
        found in every frame (`frozen.extend_frozen_people`).
    unexplained: per frame the pixels other frames' static scene does not explain (`views.unexplained_maps`,
        any resolution); the final masks grow onto them within `params.views.grow_px`.
    """
    if not results:
        raise ValueError("combine needs at least one source result")
    n = len(frames)
    h, w = results[0].height, results[0].width
    for r in results:
        if len(r.people) != n or (r.height, r.width) != (h, w):
            raise ValueError(f"source {r.name} has {len(r.people)} frames of {r.width}x{r.height}, "
                             f"expected {n} of {w}x{h}")
    flow = flow_cache(frames, flow_backend or DISFlow("fast"))
    mattes = [r for r in results if r.name in MATTE_SOURCES]
    motion = [r for r in results if r.name in MOTION_SOURCES]
    learned = [r for r in results if r.name not in MATTE_SOURCES + MOTION_SOURCES]

    learned_people = [[p for r in learned for p in r.people[t]] for t in range(n)]
    if params.frozen is not None and context is not None and not mattes:
        grey = grey_frames(frames)
        learned_people = [[p for p in people if not lying_still(p, t, context, grey, params.frozen)]
                          for t, people in enumerate(learned_people)]
    if mattes:
        people = [_attach_joints([p for r in mattes for p in r.people[t]], learned_people[t]) for t in range(n)]
        # Mattes are trusted as given: identities only, no filling or dropping.
        tracked = assign_tracks(people, replace(params.tracking, max_gap=0))
    else:
        tracked = fill_gaps(assign_tracks(learned_people, params.tracking), flow, params.tracking)
        if motion:
            extra = []
            for t in range(n):
                covered = np.zeros((h, w), bool)
                for p in tracked[t]:
                    covered |= p.mask
                covered = dilate(covered, 4)
                extra.append([
                    p for r in motion for p in r.people[t]
                    if np.count_nonzero(p.mask & covered) <= params.motion_max_overlap * np.count_nonzero(p.mask)
                    and (not learned or p.box_aspect >= params.motion_min_aspect)])
            checked = all(r.scene_checked for r in motion)
            motion_params = replace(params.tracking, min_track_len=params.motion_min_track,
                                    min_coverage=params.motion_min_coverage_checked if checked
                                    else params.motion_min_coverage)
            moving = fill_gaps(assign_tracks(extra, motion_params), flow, motion_params)
            offset = 1 + max((p.track_id for f in tracked for p in f), default=-1)
            tracked = [list(a) + [replace(p, track_id=p.track_id + offset) for p in b] for a, b in zip(tracked, moving)]

    still: dict = {}
    if params.frozen is not None and context is not None and not mattes:
        still = still_people(tracked, context, params.frozen)
        tracked = extend_frozen_people(tracked, context, params.frozen, still=still)
    def final_mask(t: int) -> np.ndarray:
        union = np.zeros((h, w), bool)
        for p in tracked[t]:
            union |= p.mask
        if unexplained is not None and params.views is not None:
            union = grown_onto_unexplained(union, unexplained[t], params.views.grow_px)
        if params.snap is not None and not mattes and union.any():
            union = snapped_mask(np.asarray(frames[t]), union, params.snap)
        return dilate(union, params.dilate_px)

    threads = context.threads if context is not None else 1  # the outline snap costs ~15 ms a frame
    return PeopleResult(masks=MaskStack(map_ordered(final_mask, range(n), threads), (h, w)),
                        people=tuple(tuple(f) for f in tracked), sources=tuple(r.name for r in results),
                        still_tracks=frozenset(still))


def unexplained_motion(people: Sequence[Sequence], motion: Sequence[Sequence], h: int, w: int,
                       min_area: float) -> list[list[BoxMask]]:
    """Per frame, the parts of the motion source's regions (`motion[t]`: Person) that stay apart from every
    person in `people[t]` (beyond 6 px), as `BoxMask`s (small for a long clip) of connected parts of at least
    `min_area` x the frame: where something moves that the detector did not explain. Parts that touch a
    person found are left out: mostly that person's own shadow or limbs. Looking there too (tried) made
    six times the crops (the demo clip: 118 a clip, 116 of them touching someone; +3-4 s per 60 frames) for
    about twice the gain in mask IoU on `people_family` (docs/people.md)."""
    out = []
    for found, moving in zip(people, motion):
        regions: list[BoxMask] = []
        if moving:
            covered = np.zeros((h, w), bool)
            for p in found:
                covered |= p.mask
            covered = dilate(covered, 4)
            near = dilate(covered, 2)
            rest = np.zeros((h, w), np.uint8)
            for p in moving:
                rest |= (p.mask & ~covered).astype(np.uint8)
            n, comp, stats, _ = cv2.connectedComponentsWithStats(rest, connectivity=8)
            touching = np.zeros(n, bool)
            touching[np.unique(comp[near & (rest > 0)])] = True
            regions = [BoxMask.of(comp == k) for k in range(1, n)
                       if stats[k, cv2.CC_STAT_AREA] >= min_area * h * w and not touching[k]]
        out.append(regions)
    return out


def _union(results: Sequence[SourceResult], t: int, h: int, w: int) -> np.ndarray:
    out = np.zeros((h, w), bool)
    for r in results:
        out |= r.mask(t)
    return out


def run_people(frames: Sequence[np.ndarray], sources: Sequence, context: PeopleContext | None = None,
               params: CombineParams = CombineParams(), progress: Progress | None = None,
               flow_backend: FlowBackend | None = None,
               precomputed: dict[str, SourceResult] | None = None) -> PeopleResult:
    """The people stage: run each source (a `MaskSource`) on the clip and combine them.

    frames: N RGB frames (H, W, 3) uint8 at working resolution.
    context: other stages' arrays (C_ep maps for the motion source); fps.
    precomputed: results already known by source name (e.g. loaded from a cache); those sources are not run.
    """
    progress = progress or Progress(quiet=True)
    context = context or PeopleContext()
    results = []
    for source in sources:
        if precomputed and source.name in precomputed:
            results.append(precomputed[source.name])
            continue
        with progress.stage(f"people: {source.name}", total=len(frames)) as tick:
            results.append(source.detect(frames, replace(context, on_frame=tick.advance)))
            tick.advance(len(frames) - tick.done)  # sources that do not report per frame
    mattes = any(r.name in MATTE_SOURCES for r in results)
    unexplained = None
    if (params.views is not None and not mattes and context.cameras is not None and context.scene_depth is not None
            and any(r.name in MOTION_SOURCES for r in results)):
        found = [r for r in results if r.name not in MOTION_SOURCES]
        h, w = results[0].height, results[0].width
        people_found = FrameSequence(len(frames), lambda t: _union(found, t, h, w))
        with progress.stage("people: what other frames do not explain", total=len(frames)) as tick:
            maps = unexplained_maps(frames, context.scene_depth, context.cameras, people_found, params.views,
                                    threads=context.threads, on_frame=tick.advance)
        regions = tuple(regions_apart(m, people_found[t], params.views) for t, m in enumerate(maps))
        results.append(SourceResult("views", regions, h, w, scene_checked=True))
        small = next((m.shape for m in maps if m is not None), (1, 1))
        unexplained = MaskStack((np.zeros(small, bool) if m is None else m for m in maps), small)
    motion = [r for r in results if r.name in MOTION_SOURCES]
    if params.find_again and motion and not mattes:
        for k, source in enumerate(sources):
            if not hasattr(source, "find_again"):
                continue
            h, w = results[k].height, results[k].width
            regions = unexplained_motion(results[k].people, [[p for r in motion for p in r.people[t]]
                                                             for t in range(len(frames))],
                                         h, w, params.find_again_min_area)
            with progress.stage(f"people: {source.name} again where something moves",
                                total=sum(1 for r in regions if r)) as tick:
                results[k] = source.find_again(frames, results[k], regions, threads=context.threads)
                tick.advance(tick.total)
    with progress.stage("people: combine", total=1) as tick:
        out = combine(results, frames, params, flow_backend, context, unexplained)
        tick.advance()
    return out
