"""Keyframe pairs (paper Sec. 4.1): for each reference frame r, the source frame s maximising d·o.

d(r, j) is the distance between the camera centres and o(r, j) = 2|V_r ∩ V_j| / (|V_r| + |V_j|) the
fraction of co-visible SfM points; neighbours are at most `max_interval` (10) frames away and pairs with
o < `min_overlap` (0.6) are discarded. We keep the best `n_candidates` candidates (best first) so later
stages can fuse several source frames; a frame without any valid candidate gets no pair.

`select_pairs(solve)` works on a `mcfx.cameras.CameraSolve`; `choose_pairs` on plain arrays.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import numpy as np

from mcfx.errors import McfxError


@dataclass(frozen=True)
class FramePair:
    """A reference frame and one source frame for depth from parallax."""

    ref: int
    src: int
    baseline: float  # camera-centre distance d (scene units)
    overlap: float   # co-visible SfM point fraction o in [0, 1]

    @property
    def score(self) -> float:
        return self.baseline * self.overlap


def covisibility(a: np.ndarray, b: np.ndarray) -> float:
    """o = 2|A ∩ B| / (|A| + |B|) for two arrays of point ids (duplicates ignored); 0 if both empty."""
    a, b = np.unique(a), np.unique(b)
    if len(a) + len(b) == 0:
        return 0.0
    return 2.0 * len(np.intersect1d(a, b, assume_unique=True)) / (len(a) + len(b))


def choose_pairs(centers: np.ndarray, visible: Sequence[np.ndarray], registered: np.ndarray | None = None,
                 max_interval: int = 10, min_overlap: float = 0.6, n_candidates: int = 3) -> list[FramePair]:
    """The paper's keyframe choice for every frame.

    centers: (N, 3) camera centres; visible: N arrays of SfM point ids seen by each frame;
    registered: (N,) bool (unregistered frames are neither reference nor source).
    Returns pairs ordered by ref, then best score first (so the first pair of each ref is the paper's s).
    """
    centers = np.asarray(centers, dtype=np.float64)
    n = len(centers)
    if len(visible) != n:
        raise ValueError(f"{len(visible)} visibility sets for {n} cameras")
    registered = np.ones(n, bool) if registered is None else np.asarray(registered, bool)
    sets = [np.unique(np.asarray(v)) for v in visible]
    pairs: list[FramePair] = []
    for r in range(n):
        if not registered[r]:
            continue
        cands = []
        for j in range(max(0, r - max_interval), min(n, r + max_interval + 1)):
            if j == r or not registered[j]:
                continue
            o = covisibility(sets[r], sets[j])
            d = float(np.linalg.norm(centers[r] - centers[j]))
            if o < min_overlap or d <= 0.0:
                continue
            cands.append(FramePair(r, j, d, o))
        cands.sort(key=lambda p: (-p.score, abs(p.src - p.ref), p.src))
        pairs += cands[:n_candidates]
    return pairs


def select_pairs(solve, max_interval: int = 10, min_overlap: float = 0.6, n_candidates: int = 3) -> list[FramePair]:
    """`choose_pairs` on a `mcfx.cameras.CameraSolve` (its camera centres and per-frame observations)."""
    centers = np.array([cam.center for cam in solve.cameras])
    visible = [solve.observed(i) for i in range(solve.n_frames)]
    return choose_pairs(centers, visible, solve.registered, max_interval, min_overlap, n_candidates)


def frames_without_pair(pairs: Sequence[FramePair], n_frames: int) -> list[int]:
    """Frames (0-based) that are the reference of no pair."""
    have = {p.ref for p in pairs}
    return [i for i in range(n_frames) if i not in have]


def best_source(pairs: Sequence[FramePair]) -> dict[int, FramePair]:
    """ref -> its highest-scoring pair (the paper's single source frame)."""
    out: dict[int, FramePair] = {}
    for p in pairs:
        if p.ref not in out or p.score > out[p.ref].score:
            out[p.ref] = p
    return out


def pairs_to_json(pairs: Sequence[FramePair]) -> list[dict]:
    """The public ``pairs.json`` document: ``[{"ref", "src", "baseline", "overlap"}, ...]``."""
    return [{"ref": int(p.ref), "src": int(p.src), "baseline": float(p.baseline), "overlap": float(p.overlap)}
            for p in pairs]


def pairs_from_json(doc: list) -> list[FramePair]:
    """Parse a ``pairs.json`` document, validating every field."""
    try:
        out = [FramePair(int(d["ref"]), int(d["src"]), float(d["baseline"]), float(d["overlap"])) for d in doc]
    except (KeyError, TypeError, ValueError) as err:
        raise McfxError(f"pairs.json is malformed: {err}", "re-run `mcfx cameras --force`") from err
    if any(p.ref < 0 or p.src < 0 or p.ref == p.src or not 0.0 <= p.overlap <= 1.0 for p in out):
        raise McfxError("pairs.json holds an invalid pair", "re-run `mcfx cameras --force`")
    return out


def save_pairs(path: str | Path, pairs: Sequence[FramePair]) -> None:
    """Write ``pairs.json`` atomically."""
    from mcfx.workspace import atomic_write_json

    atomic_write_json(path, pairs_to_json(pairs))


def load_pairs(path: str | Path) -> list[FramePair]:
    return pairs_from_json(json.loads(Path(path).read_text()))
