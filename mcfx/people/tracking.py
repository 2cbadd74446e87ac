"""Temporal consistency: give people identities over time and fill short gaps by propagating masks with flow.

Detections of consecutive frames are matched by mask overlap (Hungarian assignment). A person missing for up to
`max_gap` frames between two sightings is filled in: the previous mask is carried forward by the optical flow
(the median flow over the mask, frame to frame) and the next one backward, and each gap frame takes the nearer
of the two; joints are interpolated linearly.
Tracks seen in fewer than `min_track_len` frames are dropped as flickering false positives.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Callable, Sequence

import cv2
import numpy as np
from scipy.optimize import linear_sum_assignment

from mcfx.people.base import Person

FlowFn = Callable[[int, int], np.ndarray]  # (a, b) -> (H, W, 2) flow from frame a to frame b


@dataclass(frozen=True)
class TrackingParams:
    """match_iou: least overlap (IoU of slightly grown masks) to continue a track.
    max_gap: longest run of missed frames that is filled (0 = no filling).
    min_track_len: tracks with fewer sightings are dropped (not applied to clips shorter than this).
    min_coverage: least fraction of its time span a track must be seen in to be kept.
    """

    match_iou: float = 0.2
    max_gap: int = 5
    min_track_len: int = 3
    min_coverage: float = 0.0


def _small(mask: np.ndarray, grow: int = 2) -> np.ndarray:
    """A quarter-resolution, slightly grown copy for cheap overlap tests (tolerates a few px of motion)."""
    m = cv2.resize(mask.astype(np.uint8), (max(1, mask.shape[1] // 4), max(1, mask.shape[0] // 4)),
                   interpolation=cv2.INTER_AREA) > 0
    if grow:
        m = cv2.dilate(m.astype(np.uint8), np.ones((2 * grow + 1, 2 * grow + 1), np.uint8)) > 0
    return m


def _iou(a: np.ndarray, b: np.ndarray) -> float:
    union = np.count_nonzero(a | b)
    return np.count_nonzero(a & b) / union if union else 0.0


def assign_tracks(people: Sequence[Sequence[Person]], params: TrackingParams = TrackingParams()) -> list[list[Person]]:
    """Same detections with `track_id` set (ids start at 0, in order of first appearance)."""
    out: list[list[Person]] = []
    last: dict[int, tuple[int, np.ndarray]] = {}  # track id -> (frame of last sighting, small mask)
    next_id = 0
    for t, dets in enumerate(people):
        smalls = [_small(p.mask) for p in dets]
        alive = [k for k, (f, _) in last.items() if t - f <= params.max_gap + 1]
        ids = [-1] * len(dets)
        if alive and dets:
            cost = np.array([[_iou(last[k][1], s) for s in smalls] for k in alive])
            rows, cols = linear_sum_assignment(-cost)
            for r, c in zip(rows, cols):
                if cost[r, c] >= params.match_iou:
                    ids[c] = alive[r]
        frame_out = []
        for p, s, k in zip(dets, smalls, ids):
            if k < 0:
                k, next_id = next_id, next_id + 1
            last[k] = (t, s)
            frame_out.append(replace(p, track_id=k))
        out.append(frame_out)
    return out


def shift_mask(mask: np.ndarray, flow_from_mask: np.ndarray) -> np.ndarray:
    """Move a mask (H, W) bool by the median of the flow (H, W, 2) over its pixels (mask's frame -> next).

    A robust whole-person translation: per-pixel warping erodes the leading edge, because flow is smoothed
    across motion boundaries and each chained step loses a few pixels.
    """
    if not mask.any():
        return mask.copy()
    du, dv = np.median(flow_from_mask[mask], axis=0)
    M = np.float32([[1, 0, du], [0, 1, dv]])
    h, w = mask.shape
    return cv2.warpAffine(mask.astype(np.uint8), M, (w, h), flags=cv2.INTER_NEAREST, borderValue=0) > 0


def _propagate(mask: np.ndarray, start: int, stop: int, flow: FlowFn) -> dict[int, np.ndarray]:
    """Masks for frames start+-1 .. stop (inclusive), chaining one-frame flows from `start`."""
    step = 1 if stop > start else -1
    out, m = {}, mask
    for t in range(start + step, stop + step, step):
        m = shift_mask(m, flow(t - step, t))
        out[t] = m
    return out


def fill_gaps(tracked: Sequence[Sequence[Person]], flow: FlowFn | None,
              params: TrackingParams = TrackingParams()) -> list[list[Person]]:
    """Fill interior gaps of each track (<= max_gap frames) and drop short tracks.

    tracked: per frame, detections with track ids (from `assign_tracks`).
    flow: flow(a, b) between frames a and b (consecutive), or None to hold masks still instead.
    Filled people get source "<source>+tracked" and score 0.
    """
    n = len(tracked)
    seen: dict[int, dict[int, Person]] = {}
    for t, dets in enumerate(tracked):
        for p in dets:
            seen.setdefault(p.track_id, {})[t] = p
    out: list[list[Person]] = [[] for _ in range(n)]
    for k, frames in seen.items():
        times = sorted(frames)
        span = times[-1] - times[0] + 1
        if n >= params.min_track_len and len(times) < params.min_track_len:
            continue
        if len(times) < params.min_coverage * span:
            continue
        for t in times:
            out[t].append(frames[t])
        for a, b in zip(times[:-1], times[1:]):
            if b - a <= 1 or b - a - 1 > params.max_gap:
                continue
            pa, pb = frames[a], frames[b]
            if flow is not None:
                fwd = _propagate(pa.mask, a, (a + b) // 2, flow)
                bwd = _propagate(pb.mask, b, (a + b) // 2 + 1, flow)
            else:
                fwd = {t: pa.mask for t in range(a + 1, (a + b) // 2 + 1)}
                bwd = {t: pb.mask for t in range((a + b) // 2 + 1, b)}
            for t in range(a + 1, b):
                w = (t - a) / (b - a)
                joints = (1 - w) * pa.joints + w * pb.joints
                conf = np.minimum(pa.joint_conf, pb.joint_conf).astype(np.float32)
                out[t].append(Person(mask=fwd[t] if t in fwd else bwd[t], joints=joints.astype(np.float32),
                                     joint_conf=conf, score=0.0, source=f"{pa.source}+tracked", track_id=k))
    return out
