"""People who stand still are found in every frame once seen; walkers are not spread."""

from __future__ import annotations

import numpy as np
import pytest

from mcfx.geometry import Camera
from mcfx.people.base import PeopleContext, Person
from mcfx.people.frozen import FrozenParams, extend_frozen_people, still_people

H, W, N, Z = 60, 80, 30, 4.0
K = np.array([[60.0, 0, 39.5], [0, 60.0, 29.5], [0, 0, 1]])


def _camera(t: int) -> Camera:
    T = np.eye(4)
    T[0, 3] = -0.02 * t  # the camera slides right 2 cm a frame: the scene shifts left 0.3 px a frame
    return Camera(K, T)


def _box(x0: float, t: int) -> np.ndarray:
    m = np.zeros((H, W), bool)
    shift = int(round(-0.02 * t * K[0, 0] / Z))
    m[20:45, int(x0) + shift:int(x0) + shift + 10] = True
    return m


def test_a_frozen_person_seen_in_a_few_frames_is_found_in_all_and_a_walker_is_not():
    cams = [_camera(t) for t in range(N)]
    frozen_seen = {0, 12, 25}
    tracked = []
    for t in range(N):
        people = [Person(mask=_box(30, t), track_id=0)] if t in frozen_seen else []
        if t in (0, 12, 25):  # a walker, seen at the same frames, moving 1 px a frame
            walker = np.roll(_box(55, t), -t, axis=1)
            people.append(Person(mask=walker, track_id=1))
        tracked.append(people)
    c_ep = [np.ones((H, W), np.float32) for _ in range(N)]  # both look epipolar-consistent
    depth = [np.full((H, W), Z, np.float32) for _ in range(N)]
    context = PeopleContext(epipolar_confidence=c_ep, cameras=cams, scene_depth=depth)
    assert set(still_people(tracked, context)) == {0}  # the walker passes the C_ep test, not the geometry
    out = extend_frozen_people(tracked, context)
    for t in range(N):
        frozen = [p for p in out[t] if p.track_id == 0]
        assert len(frozen) == 1
        truth = _box(30, t)
        iou = (frozen[0].mask & truth).sum() / (frozen[0].mask | truth).sum()
        assert iou > 0.8, (t, iou)
        assert [p.track_id for p in out[t]].count(1) == (1 if t in (0, 12, 25) else 0)
    # without cameras (no parallax stage) nothing changes
    assert extend_frozen_people(tracked, PeopleContext()) == [list(f) for f in tracked]


def test_a_static_detection_lying_on_the_floor_is_not_spread_as_a_still_person():
    """The detector's false find of a body lying on a floor pattern (people_family member 5: a wide mask on
    the floor in frames 22-24 and 46-48) is static scene and passes the C_ep and geometry tests; it lies flat,
    so it is not spread over the clip, while the person standing beside it is."""
    cams = [_camera(t) for t in range(N)]
    seen = {0, 1, 2, 15, 16, 17}

    def lying(t: int) -> np.ndarray:
        m = np.zeros((H, W), bool)
        shift = int(round(-0.02 * t * K[0, 0] / Z))
        m[46:54, 45 + shift:70 + shift] = True  # 25 px wide, 8 px tall
        return m

    tracked = [[Person(mask=_box(20, t), track_id=0), Person(mask=lying(t), track_id=1)] if t in seen else []
               for t in range(N)]
    c_ep = [np.ones((H, W), np.float32) for _ in range(N)]
    depth = [np.full((H, W), Z, np.float32) for _ in range(N)]
    context = PeopleContext(epipolar_confidence=c_ep, cameras=cams, scene_depth=depth)
    assert set(still_people(tracked, context)) == {0}
    assert set(still_people(tracked, context, FrozenParams(min_aspect=0.0))) == {0, 1}  # the test that tells
    out = extend_frozen_people(tracked, context)
    assert all([p.track_id for p in out[t]].count(1) == (1 if t in seen else 0) for t in range(N))
    assert all([p.track_id for p in out[t]].count(0) == 1 for t in range(N))


def test_a_frozen_person_lost_and_found_again_under_new_track_ids_is_one_still_person():
    """Seen in frames 0-4 (track 0) and 20-24 (track 3), never 10 frames apart within one track; a walker
    seen in frames 0-4 and 20-24 too (tracks 1 and 4) is not joined up, nor one who walks through the
    frozen person's place in frames 10-29 (track 5)."""
    cams = [_camera(t) for t in range(N)]
    depth = [np.full((H, W), Z, np.float32) for _ in range(N)]
    c_ep = [np.ones((H, W), np.float32) for _ in range(N)]
    tracked = []
    for t in range(N):
        people = []
        if t < 5 or t >= 20:
            people.append(Person(mask=_box(30, t), track_id=0 if t < 5 else 3))
            people.append(Person(mask=np.roll(_box(45, t), t, axis=1), track_id=1 if t < 5 else 4))
        if t >= 10:  # from the left edge through the frozen person's place, 2 px a frame
            people.append(Person(mask=np.roll(_box(0, t), 2 * (t - 10), axis=1), track_id=5))
        tracked.append(people)
    context = PeopleContext(epipolar_confidence=c_ep, cameras=cams, scene_depth=depth)
    still = still_people(tracked, context)
    assert len(still) == 1
    (track, ref), = still.items()
    assert {track, *ref.aliases} == {0, 3}
    out = extend_frozen_people(tracked, context)
    for t in range(N):
        mine = [p for p in out[t] if p.track_id == track]
        assert len(mine) == 1 and (mine[0].mask & _box(30, t)).sum() >= 0.8 * _box(30, t).sum(), t
        assert not any(p.track_id in (0, 3) and p.track_id != track for p in out[t])
        assert sum(p.track_id in (1, 4) for p in out[t]) == (1 if t < 5 or t >= 20 else 0)
        assert sum(p.track_id == 5 for p in out[t]) == (1 if t >= 10 else 0)


@pytest.mark.parametrize("swap", [22, 12])
def test_a_walker_who_takes_a_still_persons_track_id_is_split_off_and_moves(swap):
    """The walker passes the frozen person and their detection carries the still track's id on from frame
    `swap` (the tracker matched it by overlap), while the frozen person is found again as track 2 from
    frame swap + 2: the walker's sightings leave the still track (they move: remove-people's default takes
    them out) and the frozen person stays in every frame. With the swap at frame 12 most of the track's
    sightings are the walker's: the still part is the run of sightings the reference lands on."""
    cams = [_camera(t) for t in range(N)]
    depth = [np.full((H, W), Z, np.float32) for _ in range(N)]
    c_ep = [np.ones((H, W), np.float32) for _ in range(N)]

    def walker(t: int) -> np.ndarray:  # 2 px a frame across the image: at the frozen person's place at `swap` - 2
        m = np.zeros((H, W), bool)
        x = 30 + 2 * (t - swap + 2) + int(round(-0.02 * t * K[0, 0] / Z))
        if x < W:
            m[20:45, max(x, 0):x + 10] = True
        return m

    tracked = []
    for t in range(N):
        people = []
        if t < swap:
            people.append(Person(mask=_box(30, t), track_id=0))
        elif t >= swap + 1:
            people.append(Person(mask=_box(30, t), track_id=2))
        if walker(t).any():
            people.append(Person(mask=walker(t), track_id=1 if t < swap else 0))
        tracked.append(people)
    context = PeopleContext(epipolar_confidence=c_ep, cameras=cams, scene_depth=depth)
    still = set(still_people(tracked, context))
    assert len(still) == 1
    out = extend_frozen_people(tracked, context)
    for t in range(N):
        frozen = np.zeros((H, W), bool)
        for p in out[t]:
            if p.track_id in still:
                frozen |= p.mask
        truth = _box(30, t)
        if not swap - 2 <= t <= swap + 1:  # where the walker overlaps them, the merged detection stands
            assert (frozen & truth).sum() >= 0.8 * truth.sum(), t
        if t >= swap + 4 and walker(t).any():  # the walker is clear of the frozen person: none of them is still
            others = np.zeros((H, W), bool)
            for p in out[t]:
                if p.track_id not in still:
                    others |= p.mask
            assert (others & walker(t)).sum() >= 0.8 * walker(t).sum(), t
            assert not (frozen & walker(t) & ~truth).any(), t
    # the walker's split-off sightings, clear of the frozen person, form one track of their own
    split_ids = {p.track_id for f in out[swap + 4:] for p in f if p.source.endswith("+split")}
    assert len(split_ids) == 1 and not split_ids & still
