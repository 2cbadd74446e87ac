"""Tracking: identities by overlap, gap filling by carrying masks with real optical flow, short tracks dropped."""

import numpy as np

from mcfx.flow import DISFlow
from mcfx.people.base import Person
from mcfx.people.combine import flow_cache
from mcfx.people.tracking import TrackingParams, assign_tracks, fill_gaps, shift_mask


def _iou(a, b):
    return (a & b).sum() / max(1, (a | b).sum())


def _moving_disk_clip(n=10, h=96, w=128, speed=4.0, radius=18):
    """A textured disk sliding right over a static textured background; returns frames and true masks."""
    rng = np.random.default_rng(1)
    bg = (rng.uniform(0, 255, (h // 4, w // 4, 3))).astype(np.uint8).repeat(4, 0).repeat(4, 1)
    tex = rng.uniform(0, 255, (h // 3 + 1, (w + int(n * speed)) // 3 + 1, 3)).astype(np.uint8)
    tex = tex.repeat(3, 0).repeat(3, 1)
    v, u = np.mgrid[0:h, 0:w]
    frames, masks = [], []
    for t in range(n):
        cx = 30 + speed * t
        m = (u - cx) ** 2 + (v - 48) ** 2 <= radius ** 2
        img = bg.copy()
        shift = int(round(speed * t))
        moving = np.zeros_like(img)
        moving[:, shift:] = tex[:h, : w - shift] if shift else tex[:h, :w]  # texture moves with the disk
        img[m] = moving[m]
        frames.append(img)
        masks.append(m)
    return frames, masks


def test_shift_mask_moves_by_the_median_flow():
    m = np.zeros((20, 20), bool)
    m[5:10, 5:10] = True
    flow = np.zeros((20, 20, 2), np.float32)
    flow[..., 0] = 3.0
    flow[5, 5] = [40.0, 40.0]  # one outlier does not move the person
    out = shift_mask(m, flow)
    assert out[5:10, 8:13].all() and out.sum() == 25


def test_gap_filled_by_flow_follows_the_person():
    frames, masks = _moving_disk_clip()
    people = [[Person(mask=m, score=1.0, source="learned")] for m in masks]
    for t in (3, 4, 5, 6):  # the detector misses four frames
        people[t] = []
    params = TrackingParams(max_gap=5, min_track_len=3)
    tracked = assign_tracks(people, params)
    filled = fill_gaps(tracked, flow_cache(frames, DISFlow("medium")), params)
    held = fill_gaps(tracked, None, params)
    for t in (3, 4, 5, 6):
        assert len(filled[t]) == 1 and filled[t][0].track_id == 0 and filled[t][0].source == "learned+tracked"
        assert _iou(filled[t][0].mask, masks[t]) > 0.85, t
    # Carrying the mask with the flow beats holding it still.
    assert np.mean([_iou(filled[t][0].mask, masks[t]) for t in (4, 5)]) > \
        np.mean([_iou(held[t][0].mask, masks[t]) for t in (4, 5)]) + 0.1


def test_identities_and_short_false_positives():
    h, w = 60, 80
    a = np.zeros((h, w), bool)
    a[10:40, 5:20] = True
    b = np.zeros((h, w), bool)
    b[10:40, 50:65] = True
    blip = np.zeros((h, w), bool)
    blip[45:55, 30:40] = True
    people = [[Person(mask=np.roll(b, t, 1)), Person(mask=np.roll(a, t, 1))] for t in range(8)]
    people[4].append(Person(mask=blip))  # one-frame false positive
    tracked = assign_tracks(people, TrackingParams())
    ids_a = {p.track_id for f in tracked for p in f if p.mask[20, 5:30].any() and not p.mask[50].any()}
    assert len(ids_a) == 1
    kept = fill_gaps(tracked, None, TrackingParams(min_track_len=3))
    assert all(len(f) == 2 for f in kept)
    assert not any(p.mask[50, 35] for f in kept for p in f)
    # A gap longer than max_gap is not filled.
    people2 = [[Person(mask=a)] if t in (0, 1, 2, 9, 10, 11) else [] for t in range(12)]
    out = fill_gaps(assign_tracks(people2, TrackingParams(max_gap=3)), None, TrackingParams(max_gap=3))
    assert [len(f) for f in out] == [1, 1, 1, 0, 0, 0, 0, 0, 0, 1, 1, 1]
