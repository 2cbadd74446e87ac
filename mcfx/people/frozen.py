"""People who stand still are static scene: once seen, they can be found in every frame.

The learned detector misses a frozen (mannequin-style) person in many frames: an unusual pose, another
person in front, a far or small figure. The motion source cannot find them either: they do not move. But
a person who stands still obeys the camera geometry like a wall does, which the parallax stage measures:
their pixels are epipolar-consistent (high C_ep) and have parallax depth. So a track whose pixels are
epipolar-consistent, and whose best sighting moved with the cameras lands on its other sightings, is moved
from that sighting into every other frame with the solved cameras and the parallax depth on it, and added
to the frames where the detector missed it.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Sequence

import cv2
import numpy as np

from mcfx.geometry import reproject_pixels
from mcfx.people.base import PeopleContext, Person
from mcfx.people.motion import explained_by_static_scene
from mcfx.people.tracking import assign_tracks


@dataclass(frozen=True)
class FrozenParams:
    """min_cep: median C_ep over a track's pixels (median over its sightings) from which it stands still
    (the geometric engine's `static_cep`). min_depth: least fraction of the reference sighting's pixels with
    parallax depth. min_sightings: a track must be seen this often before it is spread over the clip.
    min_overlap: ... and its best sighting, moved into the frames of the others, must overlap them this much."""

    min_cep: float = 0.7
    min_depth: float = 0.3
    min_sightings: int = 3
    min_overlap: float = 0.5  # median IoU of the moved mask with the track's own sightings ...
    check_gap: int = 10  # ... at least this many frames away (a walker barely moves in a few frames)
    # A track seen only within a few frames has no far sightings of its own: then it must land on other
    # tracks' sightings (the same person found again) in two frames, of at most 4 x `max_cross_checks` tried.
    max_cross_checks: int = 12
    # A sighting of a still track is that person only where it lies on their moved mask (grown by
    # `split_margin` x the mask's height): the rest, in parts of at least `split_min_share` x the mask's
    # area, is someone else (a walker whose detection took the still person's track id when passing them, or
    # one merged into the same detection); a sighting keeping less than `split_min_share` is not them at all.
    split_margin: float = 0.1
    split_min_share: float = 0.25
    # The reference sighting must not lie flat (box height / width at least `min_aspect`): the detector's
    # false finds of a body lying on a floor pattern are static scene and pass every other test here (box
    # about 0.46 on `synth.people_family` member 5), while people sitting still are about as tall as wide
    # (DAVIS dance-twirl's seated audience 0.71-0.98) and standing ones taller.
    min_aspect: float = 0.6


def median_cep(person: Person, c_ep: np.ndarray | None) -> float:
    """Median epipolar confidence over the person's pixels (NaN without a map or with fewer than 20 finite
    values)."""
    if c_ep is None:
        return float("nan")
    vals = c_ep[person.mask]
    vals = vals[np.isfinite(vals)]
    return float(np.median(vals)) if vals.size >= 20 else float("nan")


def lying_still(person: Person, t: int, context: PeopleContext, grey: Sequence[np.ndarray],
                params: FrozenParams = FrozenParams()) -> bool:
    """Whether detection `person` of frame t is the detector's "body lying on a floor pattern": it lies flat
    (box height / width below `min_aspect`), stands still (median C_ep at least `min_cep`) and is static scene
    (moved 3 frames on as the surface around it, it lands where that surface does:
    `motion.explained_by_static_scene`, on `grey` frames). Such finds are sure of themselves (presence
    0.97-1.00 on `synth.people_family` member 5), last a few frames, and a walker's track picks them up, so
    they are dropped before tracking. C_ep alone does not tell: in a clip with little parallax it is high on
    everything, a leaping dancer's legs included (DAVIS dance-jump, box 0.59, C_ep 0.95), but a moving body
    does not land where the floor around it does. False without C_ep, cameras or scene depth."""
    maps, cams, depths = context.epipolar_confidence, context.cameras, context.scene_depth
    if person.box_aspect >= params.min_aspect or maps is None or cams is None or depths is None:
        return False
    cep = median_cep(person, maps[t])
    return bool(np.isfinite(cep) and cep >= params.min_cep
                and explained_by_static_scene(person.mask, t, grey, cams, depths))


def _moved_mask(mask: np.ndarray, depth: np.ndarray, cam_from, cam_to) -> np.ndarray:
    """The pixels `mask` (with z-depth `depth` on it) seen from cam_to, closed over small splat gaps."""
    h, w = mask.shape
    ys, xs = np.nonzero(mask)
    ui, vi, z = reproject_pixels(depth, ys, xs, cam_from, cam_to)
    ok = (z > 0) & (ui >= 0) & (ui < w) & (vi >= 0) & (vi < h)
    out = np.zeros((h, w), np.uint8)
    out[vi[ok], ui[ok]] = 1
    return cv2.morphologyEx(out, cv2.MORPH_CLOSE, np.ones((5, 5), np.uint8)) > 0


@dataclass(frozen=True)
class StillPerson:
    """A track that stands still: its reference sighting (frame, person) and the z-depth on its mask."""

    frame: int
    person: Person
    depth: np.ndarray
    aliases: tuple[int, ...] = ()  # other tracks of the same person (the detector lost and found them again)


def still_people(tracked: Sequence[Sequence[Person]], context: PeopleContext,
                 params: FrozenParams = FrozenParams()) -> dict[int, StillPerson]:
    """The tracks of `tracked` that stand still (epipolar-consistent, and their reference sighting moved with
    the cameras lands on their other sightings, or for a track without far sightings, on another track's:
    the same person found again, its alias), by track id. Needs context.epipolar_confidence, cameras and
    scene_depth (else {})."""
    maps, cams, depths = context.epipolar_confidence, context.cameras, context.scene_depth
    if maps is None or cams is None or depths is None:
        return {}
    # One pass over the frames (each frame's maps read once; they may be loaded from disk on demand):
    # per sighting its median C_ep, its size and how much of it has parallax depth.
    seen: dict[int, dict[int, Person]] = {}
    cep: dict[tuple[int, int], float] = {}
    known_px: dict[tuple[int, int], int] = {}
    for t, people in enumerate(tracked):
        if not any(p.track_id >= 0 for p in people):
            continue
        c_ep, d = maps[t], depths[t]
        for p in people:
            if p.track_id >= 0:
                seen.setdefault(p.track_id, {})[t] = p
                cep[p.track_id, t] = median_cep(p, c_ep)
                known_px[p.track_id, t] = -1 if d is None else int(np.count_nonzero(p.mask & (d > 0)))
    still: dict[int, StillPerson] = {}
    for track, sightings in seen.items():
        if len(sightings) < params.min_sightings:
            continue
        # the reference: among the sightings that look static themselves (C_ep) with parallax depth on enough
        # of them, the one of their typical size (not the largest: a walker passing in front merges into one
        # sighting's mask, and a partial detection shrinks another)
        usable = {t: p for t, p in sightings.items() if cams[t] is not None and np.isfinite(cep[track, t])
                  and cep[track, t] >= params.min_cep
                  and known_px[track, t] >= max(1.0, params.min_depth * p.mask.sum())}
        if not usable:
            continue
        typical = float(np.median([p.mask.sum() for p in usable.values()]))
        t_ref = min(usable, key=lambda t: (abs(float(usable[t].mask.sum()) - typical), t))
        ref = usable[t_ref]
        if ref.box_aspect < params.min_aspect:
            continue
        known = ref.mask & (depths[t_ref] > 0)
        depth = np.where(known, depths[t_ref], float(np.median(depths[t_ref][known])))
        overlap = _overlaps(ref.mask, depth, t_ref, sightings, cams)
        # the still part of the track: the run of sightings around the reference on which it lands, moved with
        # the cameras (the tracker may have passed the id on to a walker going by: those are someone else,
        # `split_off_others`)
        times = sorted(sightings)
        first, last = _still_run(times, t_ref, overlap, params)
        part = [t for t in times if first <= t <= last]
        ceps = [cep[track, t] for t in part if np.isfinite(cep[track, t])]
        if len(part) < params.min_sightings or not ceps or np.median(ceps) < params.min_cep:
            continue
        # verified by the geometry: moved into the frames where the track was seen, the mask must land on
        # those sightings (a walker along the epipolar lines passes the C_ep test, not this one)
        checks = [overlap(t) for t in part if abs(t - t_ref) >= params.check_gap]
        aliases: tuple[int, ...] = ()
        if len(checks) >= 2 and len(part) >= 0.5 * len(times):
            if np.median(checks) < params.min_overlap:
                continue
        else:  # seen standing only for a while: they must be found again elsewhere in the clip
            aliases, landings = _found_again(tracked, track, ref.mask, depth, t_ref, cams, params)
            if landings < 2:
                continue
        still[track] = StillPerson(t_ref, ref, depth, aliases)
    return _merged(still, cams, params)


def _overlaps(mask: np.ndarray, depth: np.ndarray, t_ref: int, sightings: dict[int, Person], cams):
    """IoU of `mask` (frame t_ref, z-depth `depth`) moved into frame t with the sighting there, t -> float,
    computed once per frame."""
    cache: dict[int, float] = {}

    def overlap(t: int) -> float:
        if t not in cache:
            if t == t_ref:
                cache[t] = 1.0
            elif cams[t] is None:
                cache[t] = 0.0
            else:
                moved, other = _moved_mask(mask, depth, cams[t_ref], cams[t]), sightings[t].mask
                union = np.count_nonzero(moved | other)
                cache[t] = np.count_nonzero(moved & other) / union if union else 0.0
        return cache[t]

    return overlap


def _still_run(times: list[int], t_ref: int, overlap, params: FrozenParams, max_misses: int = 2,
               samples: int = 64) -> tuple[int, int]:
    """(first, last) frame of the run of sightings (`times`, sorted) around t_ref on which the reference
    lands (overlap(t) >= min_overlap), passing over up to `max_misses` in a row (occlusions, partial
    detections); a long track is walked in steps, `samples` sightings each way at most."""
    i_ref = times.index(t_ref)
    ends = []
    for step in (-1, 1):
        stride = max(1, (i_ref if step < 0 else len(times) - 1 - i_ref) // samples)
        end, misses, i = t_ref, 0, i_ref + step * stride
        while 0 <= i < len(times) and misses <= max_misses:
            if overlap(times[i]) >= params.min_overlap:
                end, misses = times[i], 0
            else:
                misses += 1
            i += step * stride
        ends.append(end)
    return ends[0], ends[1]


def _found_again(tracked: Sequence[Sequence[Person]], track: int, mask: np.ndarray, depth: np.ndarray, t_ref: int,
                 cams, params: FrozenParams) -> tuple[tuple[int, ...], int]:
    """For a track seen only within a few frames (the detector lost the person, then found them again under
    other track ids): (the other tracks its reference (frame t_ref), moved with the cameras, lands on
    (IoU >= min_overlap) in frames at least `check_gap` away and on most of their sightings, how many
    landings in those far frames that makes). Two landings verify the track: a person the detector finds
    again only now and then comes back under a new id each time (one sighting each), so the two may belong
    to different tracks; a walker crossing the spot is landed on in a few of their sightings, not most."""
    moved_into: dict[int, np.ndarray] = {}  # the reference moved into frame t, once per frame

    def lands(t: int, other: np.ndarray) -> bool:
        if t not in moved_into:
            moved_into[t] = _moved_mask(mask, depth, cams[t_ref], cams[t])
        moved = moved_into[t]
        union = np.count_nonzero(moved | other)
        return bool(union) and np.count_nonzero(moved & other) / union >= params.min_overlap

    sightings: dict[int, dict[int, Person]] = {}
    for t, people in enumerate(tracked):
        if cams[t] is not None:
            for p in people:
                if p.track_id not in (-1, track):
                    sightings.setdefault(p.track_id, {})[t] = p
    far = [t for t in range(len(tracked)) if abs(t - t_ref) >= params.check_gap and cams[t] is not None
           and any(p.track_id not in (-1, track) for p in tracked[t])]
    landed: dict[int, int] = {}
    for t in far[::max(1, len(far) // (4 * params.max_cross_checks))]:
        for p in tracked[t]:
            if p.track_id not in (-1, track) and lands(t, p.mask):
                landed[p.track_id] = landed.get(p.track_id, 0) + 1
    again = []
    for k in sorted(landed):  # the same person: landed on in most of that track's sightings, near or far
        times = sorted(sightings[k])
        tried = times[::max(1, len(times) // params.max_cross_checks)]
        if sum(lands(t, sightings[k][t].mask) for t in tried) >= 0.5 * len(tried):
            again.append(k)
    return tuple(again), sum(landed[k] for k in again)


def _merged(still: dict[int, StillPerson], cams, params: FrozenParams) -> dict[int, StillPerson]:
    """One entry per person: a still track whose reference, moved into a kept track's reference frame, lands
    on that one (IoU >= min_overlap) is the same person seen again after the detector lost them, and
    becomes an alias of the kept track (largest reference first)."""
    kept: dict[int, StillPerson] = {}
    for track in sorted(still, key=lambda k: -int(still[k].person.mask.sum())):
        ref = still[track]
        for k, other in kept.items():
            moved = _moved_mask(ref.person.mask, ref.depth, cams[ref.frame], cams[other.frame])
            union = np.count_nonzero(moved | other.person.mask)
            if union and np.count_nonzero(moved & other.person.mask) / union >= params.min_overlap:
                kept[k] = replace(other, aliases=tuple(sorted({*other.aliases, track, *ref.aliases} - {k})))
                break
        else:
            kept[track] = ref
    return kept


def extend_frozen_people(tracked: Sequence[Sequence[Person]], context: PeopleContext,
                         params: FrozenParams = FrozenParams(),
                         still: dict[int, StillPerson] | None = None) -> list[list[Person]]:
    """Per frame, the people of `tracked` plus, for every track that stands still (`still_people`, or as
    given), its mask moved from its reference sighting into the frames where it was missed (source
    "<source>+frozen", score 0); sightings of its aliases take its track id. Without cameras (context) the
    tracks come back unchanged."""
    cams = context.cameras
    still = still_people(tracked, context, params) if still is None else still
    alias_of = {a: track for track, ref in still.items() for a in ref.aliases}
    out = [[replace(p, track_id=alias_of[p.track_id]) if p.track_id in alias_of else p for p in people]
           for people in tracked]
    out = split_off_others(out, still, cams, params)
    for track, ref in still.items():
        seen_at = {t for t, people in enumerate(out) for p in people if p.track_id == track}
        for t in range(len(out)):
            if t in seen_at or cams[t] is None:
                continue  # where the detector saw them, its mask stands (the moved one is coarser)
            moved = _moved_mask(ref.person.mask, ref.depth, cams[ref.frame], cams[t])
            if moved.any():
                out[t].append(Person(mask=moved, score=0.0, source=f"{ref.person.source}+frozen", track_id=track))
    return out


def split_off_others(tracked: Sequence[Sequence[Person]], still: dict[int, StillPerson], cams,
                     params: FrozenParams = FrozenParams()) -> list[list[Person]]:
    """Per frame, the people of `tracked` with the sightings of still tracks cut down to the still person:
    the parts of a sighting away from the person's reference mask moved into that frame (beyond
    `split_margin` x its height) that cover at least `split_min_share` of it become other people (source
    "<source>+split", tracked among themselves under new ids: they move, so remove-people's default takes
    them out); a sighting left with less than that share of the person is not them and goes whole.

    Why: the tracker matches detections by overlap, so a walker who passes a person standing still can
    carry the still person's track id on (or arrive merged with them in one detection); the still test,
    which looks at the typical sighting, then keeps that walker as filmed (`--people moving`).
    """
    out = [list(people) for people in tracked]
    split: list[list[Person]] = [[] for _ in out]
    for t, people in enumerate(out):
        if cams is None or cams[t] is None:
            continue
        for i, p in enumerate(people):
            ref = still.get(p.track_id)
            if ref is None:
                continue
            moved = ref.person.mask if t == ref.frame else _moved_mask(ref.person.mask, ref.depth, cams[ref.frame],
                                                                      cams[t])
            size = int(np.count_nonzero(moved))
            if size == 0:
                continue
            rows = np.flatnonzero(moved.any(axis=1))
            grow = max(1, int(round(params.split_margin * (rows[-1] - rows[0] + 1))))
            near = cv2.dilate(moved.astype(np.uint8), cv2.getStructuringElement(cv2.MORPH_ELLIPSE,
                                                                                 (2 * grow + 1,) * 2)) > 0
            mask = p.mask
            rest = cv2.morphologyEx((mask & ~near).astype(np.uint8), cv2.MORPH_OPEN, np.ones((3, 3), np.uint8))
            n, comp, stats, _ = cv2.connectedComponentsWithStats(rest, connectivity=8)
            parts = [comp == k for k in range(1, n) if stats[k, cv2.CC_STAT_AREA] >= params.split_min_share * size]
            if not parts:
                continue
            others = np.logical_or.reduce(parts)
            mine = mask & ~others
            whole = np.count_nonzero(mine) < params.split_min_share * size
            if whole:  # all of it is someone else: the still person was not seen here (moved in below)
                people[i] = None
                parts = [mask]
            else:
                people[i] = replace(p, mask=mine)
            for part in parts:
                joints = dict(joints=p.joints, joint_conf=p.joint_conf) if whole else {}
                split[t].append(Person(mask=part, score=p.score, source=f"{p.source}+split", **joints))
        out[t] = [p for p in people if p is not None]
    if any(split):
        offset = 1 + max((p.track_id for people in tracked for p in people), default=-1)
        for t, people in enumerate(assign_tracks(split)):
            out[t] += [replace(p, track_id=p.track_id + offset) for p in people]
    return out
