"""Keyframe pairs: the paper's argmax d·o with o >= 0.6 and |r - j| <= 10, checked against brute force."""

from __future__ import annotations


import numpy as np
import pytest

from mcfx.cameras import CameraSolve
from mcfx.errors import McfxError
from mcfx.geometry import Camera
from mcfx.pairs import (FramePair, best_source, covisibility, frames_without_pair, pairs_from_json,
                        select_pairs, pairs_to_json, save_pairs, load_pairs, choose_pairs)


def _hand_made_solve(n: int = 30, seed: int = 0) -> CameraSolve:
    """Cameras on a wavy path; each frame sees a sliding window of points with random drop-outs."""
    rng = np.random.default_rng(seed)
    K = np.array([[300.0, 0, 160], [0, 300.0, 90], [0, 0, 1]])
    centers = np.cumsum(rng.uniform(0.0, 0.2, size=(n, 3)), axis=0)
    cams = []
    for c in centers:
        T = np.eye(4)
        T[:3, 3] = -c
        cams.append(Camera(K, T))
    obs = []
    for i in range(n):
        ids = np.arange(10 * i, 10 * i + 120)
        obs.append(ids[rng.uniform(size=len(ids)) < 0.85])
    registered = np.ones(n, bool)
    registered[[7, 21]] = False
    obs[7] = obs[7][:0]
    obs[21] = obs[21][:0]
    offsets = np.concatenate([[0], np.cumsum([len(o) for o in obs])])
    ids = np.concatenate(obs)
    m = int(ids.max()) + 1
    return CameraSolve(320, 180, 24.0, cams, registered, rng.normal(size=(m, 3)), np.zeros((m, 3), np.uint8),
                       offsets, ids, np.zeros((len(ids), 2), np.float32))


def test_covisibility_formula():
    assert covisibility(np.array([1, 2, 3, 4]), np.array([3, 4, 5, 6])) == pytest.approx(2 * 2 / 8)
    assert covisibility(np.array([1, 1, 2]), np.array([2])) == pytest.approx(2 * 1 / 3)
    assert covisibility(np.array([], int), np.array([], int)) == 0.0


def test_pairs_match_brute_force():
    solve = _hand_made_solve()
    pairs = select_pairs(solve, n_candidates=3)
    n = solve.n_frames
    centers = np.array([c.center for c in solve.cameras])
    for r in range(n):
        brute = []
        for j in range(n):
            if j == r or abs(j - r) > 10 or not (solve.registered[r] and solve.registered[j]):
                continue
            a, b = set(solve.observed(r).tolist()), set(solve.observed(j).tolist())
            o = 2 * len(a & b) / (len(a) + len(b))
            d = float(np.linalg.norm(centers[r] - centers[j]))
            if o >= 0.6:
                brute.append((d * o, j, d, o))
        brute.sort(key=lambda t: -t[0])
        mine = [p for p in pairs if p.ref == r]
        assert [p.src for p in mine] == [t[1] for t in brute[:3]], r
        for p, t in zip(mine, brute):
            assert p.baseline == pytest.approx(t[2]) and p.overlap == pytest.approx(t[3])
        if brute:  # the first pair is the paper's argmax
            assert best_source(pairs)[r].src == max(brute)[1]
    # the overlap threshold really bites in this scene, and unregistered frames get no pair
    assert any(p.overlap < 0.75 for p in pairs)
    assert {7, 21} <= set(frames_without_pair(pairs, n))
    assert all(p.src not in (7, 21) for p in pairs)


def test_low_overlap_discards_all():
    centers = np.arange(12, dtype=float)[:, None] * np.array([[1.0, 0, 0]])
    visible = [np.arange(100 * i, 100 * i + 50) for i in range(12)]  # nothing shared
    assert choose_pairs(centers, visible) == []


def test_interval_limit():
    n = 25
    centers = np.arange(n, dtype=float)[:, None] * np.array([[1.0, 0, 0]])
    visible = [np.arange(100)] * n  # all overlap 1: the farthest allowed neighbour wins
    best = best_source(choose_pairs(centers, visible, n_candidates=1))
    assert best[0].src == 10 and best[24].src == 14 and best[12].src in (2, 22)


def test_json_round_trip(tmp_path):
    pairs = [FramePair(0, 3, 0.5, 0.8), FramePair(1, 0, 0.25, 0.9)]
    assert pairs_from_json(pairs_to_json(pairs)) == pairs
    save_pairs(tmp_path / "pairs.json", pairs)
    assert load_pairs(tmp_path / "pairs.json") == pairs
    with pytest.raises(McfxError):
        pairs_from_json([{"ref": 0, "src": 0, "baseline": 1.0, "overlap": 0.7}])
    with pytest.raises(McfxError):
        pairs_from_json([{"ref": 0}])
