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
    # A track seen only within a few frames has no far sightings of its own: then it must land on another
    # track's sightings (the same person found again) in two frames, of at most `max_cross_checks` tried.
    max_cross_checks: int = 12


def _median_cep(person: Person, c_ep: np.ndarray | None) -> float:
    if c_ep is None:
        return float("nan")
    vals = c_ep[person.mask]
    vals = vals[np.isfinite(vals)]
    return float(np.median(vals)) if vals.size >= 20 else float("nan")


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
                cep[p.track_id, t] = _median_cep(p, c_ep)
                known_px[p.track_id, t] = -1 if d is None else int(np.count_nonzero(p.mask & (d > 0)))
    still: dict[int, StillPerson] = {}
    for track, sightings in seen.items():
        if len(sightings) < params.min_sightings:
            continue
        ceps = [cep[track, t] for t in sightings]
        ceps = [c for c in ceps if np.isfinite(c)]
        if not ceps or np.median(ceps) < params.min_cep:
            continue
        # the reference: the sighting of the track's typical size (not the largest: a walker passing in front
        # merges into one sighting's mask, and a partial detection shrinks another) with parallax depth on
        # enough of it
        typical = float(np.median([p.mask.sum() for p in sightings.values()]))
        best = None
        for t, p in sightings.items():
            if known_px[track, t] < 0 or cams[t] is None:
                continue
            gap = abs(float(p.mask.sum()) - typical)
            if known_px[track, t] >= params.min_depth * p.mask.sum() and (best is None or gap < best[3]):
                best = (t, p, None, gap)
        if best is None:
            continue
        best = (best[0], best[1], best[1].mask & (depths[best[0]] > 0), best[3])
        t_ref, ref, known, _ = best
        depth = np.where(known, depths[t_ref], float(np.median(depths[t_ref][known])))
        # verified by the geometry: moved into the frames where the track was seen, the mask must land on
        # those sightings (a walker along the epipolar lines passes the C_ep test, not this one)
        checks = []
        for t, p in sightings.items():
            if abs(t - t_ref) >= params.check_gap and cams[t] is not None:
                moved = _moved_mask(ref.mask, depth, cams[t_ref], cams[t])
                union = np.count_nonzero(moved | p.mask)
                checks.append(np.count_nonzero(moved & p.mask) / union if union else 0.0)
        aliases: tuple[int, ...] = ()
        if len(checks) >= 2:
            if np.median(checks) < params.min_overlap:
                continue
        else:
            aliases = _found_again(tracked, track, ref.mask, depth, t_ref, cams, params)
            if aliases is None:
                continue
        still[track] = StillPerson(t_ref, ref, depth, aliases)
    return _merged(still, cams, params)


def _found_again(tracked: Sequence[Sequence[Person]], track: int, mask: np.ndarray, depth: np.ndarray, t_ref: int,
                 cams, params: FrozenParams) -> tuple[int, ...] | None:
    """For a track seen only within a few frames (the detector lost the person, then found them again under
    another track id): the other tracks on which its reference (frame t_ref), moved with the cameras into
    frames at least `check_gap` away, lands (IoU >= min_overlap) in at least two frames; None when there
    are none (not verified)."""
    far = [t for t in range(len(tracked)) if abs(t - t_ref) >= params.check_gap and cams[t] is not None
           and any(p.track_id not in (-1, track) for p in tracked[t])]
    tried: dict[int, int] = {}
    landed: dict[int, int] = {}
    for t in far[::max(1, len(far) // params.max_cross_checks)]:
        moved = _moved_mask(mask, depth, cams[t_ref], cams[t])
        for p in tracked[t]:
            if p.track_id in (-1, track):
                continue
            other = p.mask
            union = np.count_nonzero(moved | other)
            tried[p.track_id] = tried.get(p.track_id, 0) + 1
            if union and np.count_nonzero(moved & other) / union >= params.min_overlap:
                landed[p.track_id] = landed.get(p.track_id, 0) + 1
    # the same person lands on most of that track's sightings; a walker crossing the spot, on a few
    again = tuple(sorted(k for k, count in landed.items() if count >= 2 and count >= 0.5 * tried[k]))
    return again or None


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
                kept[k] = replace(other, aliases=other.aliases + (track,))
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
    for track, ref in still.items():
        seen_at = {t for t, people in enumerate(out) for p in people if p.track_id == track}
        for t in range(len(out)):
            if t in seen_at or cams[t] is None:
                continue  # where the detector saw them, its mask stands (the moved one is coarser)
            moved = _moved_mask(ref.person.mask, ref.depth, cams[ref.frame], cams[t])
            if moved.any():
                out[t].append(Person(mask=moved, score=0.0, source=f"{ref.person.source}+frozen", track_id=track))
    return out
