"""Depth from motion parallax (the paper's D_pp) and its confidence C = C_lr * C_ep * C_pa (Sec. 4.1-4.2).

For a reference frame and one or more source frames with known cameras:
1. dense flow ref -> src and src -> ref (`mcfx.flow`);
2. each pixel's correspondence (p, p + flow) is triangulated to a depth along the reference ray
   (`mcfx.geometry.triangulate_ref_depth`, same depth as plane-plus-parallax);
3. confidence as the authors coded it (official-spec section 3):
   C_lr = max(0, 1 - r^2), r = forward-backward error in px;
   C_ep = max(0, 1 - (gamma / 2)^2), gamma = px distance of the flowed point to its epipolar line;
   C_pa = 1 - ((min(beta_bar, beta) - beta_bar) / beta_bar)^2, beta = ray angle, beta_bar = 1 degree;
4. pixels near depth discontinuities and occlusions are down-weighted (DIS smooths flow across occlusion
   boundaries and leaves halos of wrong depth; see `edge_confidence`, `occlusion_confidence`);
5. several source frames are fused per pixel by a confidence-weighted median in log depth (over a clip, a
   source whose pair mostly fails is swapped for the frame halfway to it, see `clip_parallax`);
6. pixels with C < 0.25 and human pixels are invalid (depth 0).

All depth is in the scene units of the cameras, so it is consistent across frames.
"""

from __future__ import annotations

import threading
from collections import Counter
from dataclasses import dataclass, field
from typing import Sequence

import cv2
import numpy as np

from mcfx.flow import DISFlow, FlowBackend, forward_backward_error
from mcfx.geometry import (
    Camera,
    epipolar_residual,
    fundamental_matrix,
    pixel_grid,
    ray_angle,
    relative_pose,
    triangulate_ref_depth,
)
from mcfx.progress import Progress


@dataclass(frozen=True)
class ParallaxParams:
    """Thresholds. Defaults are the paper's / official code's values where those exist."""

    lr_tolerance_px: float = 1.0  # C_lr reaches 0 at this forward-backward error (official lr_t)
    epipolar_tolerance_px: float = 2.0  # gamma_bar (official e_t)
    angle_tolerance_deg: float = 1.0  # beta_bar (official alpha_t)
    min_confidence: float = 0.25  # C below this -> invalid (paper Sec. 4.2)
    # Edge clean-up: C is multiplied by a factor that falls to 0 where the local range of log depth within
    # `edge_radius_px` exceeds `edge_log_jump` (a depth jump of ~e^x). 0 radius disables it.
    edge_radius_px: int = 3
    edge_log_jump: float = 0.08
    # Pixels next to an occlusion (forward-backward check failed inside the image) carry the same halo, on
    # the side the range test cannot see: C ramps from 0 to 1 over this distance from them. 0 disables it.
    occlusion_radius_px: float = 4.0
    # Person masks are grown by this many pixels before zeroing D_pp: DIS drags a moving person's flow a few
    # pixels into the background around them. 0 = use the masks as given.
    human_dilate_px: int = 3
    # Fusion: candidates within this relative depth of the weighted median count as agreeing.
    fusion_agreement: float = 0.05
    # Flow backend used when none is passed explicitly (a `mcfx.flow.PRESETS` name).
    flow_preset: str = "medium"
    # Over a whole clip: a source whose pair leaves less than this fraction of pixels valid (typically a
    # far keyframe under fast motion, where DIS fails) is replaced by the frame halfway to it when that
    # one does better. 0 disables it.
    min_pair_coverage: float = 0.5


@dataclass(frozen=True)
class PairParallax:
    """One (ref, src) pair's result; every array (H, W). depth float64 (NaN/<=0 where undefined)."""

    depth: np.ndarray
    confidence: np.ndarray  # C = C_lr * C_ep * C_pa * C_edge, float32 in [0, 1], before any threshold
    c_lr: np.ndarray
    c_ep: np.ndarray
    c_pa: np.ndarray
    c_edge: np.ndarray  # edge * occlusion clean-up factor (not in the paper)
    fb_error: np.ndarray  # r, px (inf where the flow leaves the source image)
    epipolar_error: np.ndarray  # gamma, px
    angle_deg: np.ndarray  # beta, degrees


@dataclass(frozen=True)
class ParallaxDepth:
    """One reference frame's D_pp and C, as written to `parallax/%05d.npz`. Arrays (H, W).

    depth: float32, 0 = invalid (C < min_confidence, or a human pixel, masks grown by human_dilate_px).
    confidence: float32 in [0, 1], 0 where depth is 0.
    epipolar_confidence: float32 C_ep before any masking (fused over sources): low on things that move.
    depth_unmasked / confidence_unmasked: the same before the human mask (people who stand still keep
        their parallax depth here).
    source_count: uint8, how many sources gave a valid candidate at each pixel.
    sources: frame indices of the source frames used.
    coverage_single: fraction of non-human pixels valid with the best single source (fusion's gain is
        `coverage - coverage_single`).
    """

    depth: np.ndarray
    confidence: np.ndarray
    epipolar_confidence: np.ndarray
    depth_unmasked: np.ndarray
    confidence_unmasked: np.ndarray
    source_count: np.ndarray
    sources: tuple[int, ...]
    coverage_single: float = 0.0
    human_mask: np.ndarray | None = field(default=None, repr=False)

    @property
    def coverage(self) -> float:
        """Fraction of non-human pixels with valid depth."""
        env = np.ones(self.depth.shape, bool) if self.human_mask is None else ~self.human_mask
        return float((self.depth[env] > 0).mean()) if env.any() else 0.0

    def to_npz_dict(self) -> dict[str, np.ndarray]:
        """Arrays for `parallax/%05d.npz` (public layout: depth, confidence, sources; extras documented)."""
        return {
            "depth": self.depth.astype(np.float32),
            "confidence": self.confidence.astype(np.float32),
            "sources": np.asarray(self.sources, dtype=np.int32),
            "source_count": self.source_count.astype(np.uint8),
            "epipolar_confidence": self.epipolar_confidence.astype(np.float32),
            "depth_unmasked": self.depth_unmasked.astype(np.float32),
            "confidence_unmasked": self.confidence_unmasked.astype(np.float32),
            "coverage_single": np.float32(self.coverage_single),
        }


@dataclass(frozen=True)
class SourceView:
    """A source frame for parallax: its frame index, image (H, W, 3) uint8 RGB and camera."""

    index: int
    rgb: np.ndarray
    camera: Camera


# --- confidence terms (pure, elementwise) ------------------------------------------------------------


def lr_confidence(fb_error: np.ndarray, tolerance_px: float = 1.0) -> np.ndarray:
    """C_lr = max(0, 1 - (r / tol)^2); r (H, W) px, inf -> 0."""
    r = np.asarray(fb_error, np.float64) / tolerance_px
    return np.where(np.isfinite(r), np.maximum(0.0, 1.0 - r * r), 0.0).astype(np.float32)


def epipolar_confidence(epipolar_error: np.ndarray, tolerance_px: float = 2.0) -> np.ndarray:
    """C_ep = max(0, 1 - (gamma / gamma_bar)^2); gamma (H, W) px."""
    g = np.asarray(epipolar_error, np.float64) / tolerance_px
    return np.where(np.isfinite(g), np.maximum(0.0, 1.0 - g * g), 0.0).astype(np.float32)


def angle_confidence(angle_deg: np.ndarray, tolerance_deg: float = 1.0) -> np.ndarray:
    """C_pa = 1 - ((min(beta_bar, beta) - beta_bar) / beta_bar)^2; beta (H, W) degrees, NaN -> 0."""
    b = np.minimum(np.nan_to_num(np.asarray(angle_deg, np.float64), nan=0.0), tolerance_deg)
    return (1.0 - ((b - tolerance_deg) / tolerance_deg) ** 2).astype(np.float32)


def edge_confidence(depth: np.ndarray, valid: np.ndarray, radius_px: int, log_jump: float) -> np.ndarray:
    """Factor (H, W) in [0, 1] that is 0 within radius_px of a depth discontinuity, 1 far from one.

    DIS flow is smoothed across occlusion boundaries, so depth next to an edge is a blend of both sides.
    The local range (max - min) of log depth over a (2 radius + 1)^2 window measures the jump; the factor
    is max(0, 1 - (range / log_jump)^2). Invalid pixels do not create edges. radius_px = 0 -> all ones.
    """
    if radius_px <= 0:
        return np.ones(depth.shape, np.float32)
    logd = np.log(np.where(valid, depth, 1.0)).astype(np.float32)
    big = np.float32(1e6)
    kernel = cv2.getStructuringElement(cv2.MORPH_RECT, (2 * radius_px + 1, 2 * radius_px + 1))
    hi = cv2.dilate(np.where(valid, logd, -big), kernel)
    lo = cv2.erode(np.where(valid, logd, big), kernel)
    rng = np.where(valid, hi - lo, 0.0)
    return np.maximum(0.0, 1.0 - (rng / log_jump) ** 2).astype(np.float32)


def occlusion_confidence(fb_error: np.ndarray, lr_tolerance_px: float, radius_px: float) -> np.ndarray:
    """Factor (H, W) in [0, 1] rising linearly from 0 at occluded pixels to 1 at radius_px away.

    Occluded = the forward-backward check failed (r >= lr_tolerance_px) for a pixel whose flow stays inside
    the source image; flow leaving the image is not an occlusion edge. radius_px = 0 -> all ones.
    """
    if radius_px <= 0:
        return np.ones(fb_error.shape, np.float32)
    occluded = np.isfinite(fb_error) & (fb_error >= lr_tolerance_px)
    if not occluded.any():
        return np.ones(fb_error.shape, np.float32)
    dist = cv2.distanceTransform((~occluded).astype(np.uint8), cv2.DIST_L2, 3)
    return np.clip(dist / radius_px, 0.0, 1.0).astype(np.float32)


# --- one pair ------------------------------------------------------------------------------------------


def pair_parallax(
    ref: Camera,
    src: Camera,
    flow_fw: np.ndarray,
    flow_bw: np.ndarray | None,
    params: ParallaxParams = ParallaxParams(),
) -> PairParallax:
    """D_pp and its confidence terms for one pair from given flows.

    flow_fw: (H, W, 2) ref -> src (dx, dy); flow_bw: (H, W, 2) src -> ref, or None to skip the
    forward-backward check (C_lr = 1). Cameras at the flow's resolution.
    """
    h, w = flow_fw.shape[:2]
    uv = pixel_grid(h, w)
    q = uv + flow_fw.astype(np.float64)
    fb = np.zeros((h, w), np.float32) if flow_bw is None else forward_backward_error(flow_fw, flow_bw)
    # Flow that leaves the source image has no checkable correspondence.
    outside = (q[..., 0] < 0) | (q[..., 0] > w - 1) | (q[..., 1] < 0) | (q[..., 1] > h - 1)
    fb = np.where(outside, np.inf, fb)

    T = relative_pose(ref, src)
    F = fundamental_matrix(ref, src)
    gamma, foot = epipolar_residual(F / max(float(np.linalg.norm(F)), 1e-300), uv, q)  # F is defined up to scale
    depth = triangulate_ref_depth(ref.K, src.K, T, uv, q, foot=foot)
    # A baseline at rounding-noise level (a pure rotation solved in floating point) is no baseline: its
    # "epipolar lines" point anywhere, and anything that moves would triangulate with a large ray angle.
    if np.linalg.norm(src.center - ref.center) <= 1e-9 * max(np.linalg.norm(src.center), np.linalg.norm(ref.center)):
        depth = np.full((h, w), np.nan)
    Ki = np.linalg.inv(ref.K)
    z = np.nan_to_num(depth, nan=0.0)
    points = np.stack([(Ki[0, 0] * uv[..., 0] + Ki[0, 1] * uv[..., 1] + Ki[0, 2]) * z,
                       (Ki[1, 0] * uv[..., 0] + Ki[1, 1] * uv[..., 1] + Ki[1, 2]) * z, z], axis=-1)
    z_src = T[2, 0] * points[..., 0] + T[2, 1] * points[..., 1] + T[2, 2] * z + T[2, 3]
    good = np.isfinite(depth) & (depth > 0) & (z_src > 0)
    beta = np.where(good, np.degrees(ray_angle(T, points)), 0.0)

    c_lr = lr_confidence(fb, params.lr_tolerance_px)
    c_ep = epipolar_confidence(gamma, params.epipolar_tolerance_px)
    c_pa = angle_confidence(beta, params.angle_tolerance_deg)
    base = c_lr * c_ep * c_pa * good
    c_edge = edge_confidence(depth, good & (base >= params.min_confidence), params.edge_radius_px, params.edge_log_jump)
    c_edge = c_edge * occlusion_confidence(fb, params.lr_tolerance_px, params.occlusion_radius_px)
    conf = (base * c_edge).astype(np.float32)
    return PairParallax(
        depth=np.where(good, depth, 0.0),
        confidence=conf,
        c_lr=c_lr,
        c_ep=c_ep,
        c_pa=c_pa,
        c_edge=c_edge,
        fb_error=fb,
        epipolar_error=gamma.astype(np.float32),
        angle_deg=beta.astype(np.float32),
    )


# --- fusion --------------------------------------------------------------------------------------------


def fuse_candidates(
    depths: np.ndarray, confidences: np.ndarray, min_confidence: float = 0.25, agreement: float = 0.05
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per-pixel fusion of K candidates by confidence-weighted median in log depth.

    depths, confidences: (K, H, W); candidates with confidence < min_confidence or depth <= 0 are ignored.
    Returns (depth (H, W) float32, 0 = none; confidence (H, W) float32; count (H, W) uint8 of valid
    candidates). The fused confidence is the best confidence among candidates that agree with the median
    (within `agreement` relative depth) times the share of the total weight that agrees, so disagreeing
    sources lower it.
    """
    valid = (confidences >= min_confidence) & (depths > 0) & np.isfinite(depths)
    wts = np.where(valid, confidences, 0.0).astype(np.float32)
    logd = np.log(np.where(valid, depths, 1.0)).astype(np.float32)
    total = wts.sum(0)
    half = 0.5 * total - 1e-6
    # Weighted (lower) median = the smallest candidate whose "weight at or below it" reaches half the total.
    # K is small (a few sources), so K^2 comparisons beat sorting along the candidate axis.
    med = np.full(total.shape, np.inf, np.float32)
    for k in range(len(logd)):
        at_or_below = np.where(logd <= logd[k], wts, np.float32(0.0)).sum(0)
        is_med = valid[k] & (at_or_below >= half)
        med = np.where(is_med & (logd[k] < med), logd[k], med)
    med = np.where(np.isfinite(med), med, 0.0)
    agree = valid & (np.abs(logd - med[None]) <= np.log1p(agreement))
    agree_w = np.where(agree, wts, 0.0)
    share = np.divide(agree_w.sum(0), total, out=np.zeros_like(total), where=total > 0)
    conf = agree_w.max(0) * share
    count = valid.sum(0).astype(np.uint8)
    ok = (total > 0) & (conf >= min_confidence)
    return (
        np.where(ok, np.exp(med), 0.0).astype(np.float32),
        np.where(ok, conf, 0.0).astype(np.float32),
        np.where(ok, count, 0).astype(np.uint8),
    )


def fuse_epipolar(pairs: Sequence[PairParallax]) -> np.ndarray:
    """C_ep fused over sources (H, W): mean weighted by C_lr (only checkable flow counts), plain mean if none."""
    c_ep = np.stack([p.c_ep for p in pairs]).astype(np.float64)
    w = np.stack([p.c_lr for p in pairs]).astype(np.float64)
    tot = w.sum(0)
    weighted = np.divide((w * c_ep).sum(0), tot, out=c_ep.mean(0), where=tot > 1e-6)
    return weighted.astype(np.float32)


def grow_person_mask(human: np.ndarray, pixels: int) -> np.ndarray:
    """(H, W) bool person mask grown by a disk of `pixels` radius (DIS drags a person's flow a few pixels
    into the background, so D_pp right next to a person is unreliable)."""
    human = np.asarray(human, bool)
    if pixels <= 0:
        return human
    k = 2 * pixels + 1
    return cv2.dilate(human.astype(np.uint8), cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (k, k))) > 0


def combine_pairs(
    pairs: Sequence[PairParallax],
    source_indices: Sequence[int],
    human_mask: np.ndarray | None = None,
    params: ParallaxParams = ParallaxParams(),
) -> ParallaxDepth:
    """Fuse per-pair results into one frame's ParallaxDepth; human_mask (H, W) bool (True = person) or None."""
    if not pairs:
        raise ValueError("combine_pairs needs at least one pair")
    depths = np.stack([p.depth for p in pairs])
    confs = np.stack([p.confidence for p in pairs])
    depth, conf, count = fuse_candidates(depths, confs, params.min_confidence, params.fusion_agreement)
    human = None if human_mask is None else np.asarray(human_mask, bool)
    env = np.ones(depth.shape, bool) if human is None else ~human
    grown = None if human is None else grow_person_mask(human, params.human_dilate_px)
    keep_env = np.ones(depth.shape, bool) if grown is None else ~grown
    single = [((p.confidence >= params.min_confidence) & (p.depth > 0) & keep_env).sum() for p in pairs]
    coverage_single = float(max(single) / max(1, env.sum()))
    keep = keep_env & (depth > 0)
    return ParallaxDepth(
        depth=np.where(keep, depth, 0.0).astype(np.float32),
        confidence=np.where(keep, conf, 0.0).astype(np.float32),
        epipolar_confidence=fuse_epipolar(pairs),
        depth_unmasked=depth,
        confidence_unmasked=conf,
        source_count=count,
        sources=tuple(int(i) for i in source_indices),
        coverage_single=coverage_single,
        human_mask=human,
    )


def frame_parallax(
    ref_rgb: np.ndarray,
    ref_camera: Camera,
    sources: Sequence[SourceView],
    human_mask: np.ndarray | None = None,
    backend: FlowBackend | None = None,
    params: ParallaxParams = ParallaxParams(),
) -> ParallaxDepth:
    """One reference frame's D_pp and C from its source frames. The per-frame entry point of the stage.

    ref_rgb: (H, W, 3) uint8 RGB; sources: the frame's source views (same size, e.g. from pairs.json);
    cameras at this image resolution; human_mask: (H, W) bool or uint8 (nonzero = person) or None;
    backend: flow backend (default DISFlow(params.flow_preset)).
    """
    if not sources:
        raise ValueError("frame_parallax needs at least one source view")
    backend = backend or DISFlow(params.flow_preset)
    pairs = []
    for s in sources:
        if s.rgb.shape[:2] != ref_rgb.shape[:2]:
            raise ValueError(f"source frame {s.index} is {s.rgb.shape[:2]}, reference is {ref_rgb.shape[:2]}")
        fw = backend.flow(ref_rgb, s.rgb)
        bw = backend.flow(s.rgb, ref_rgb)
        pairs.append(pair_parallax(ref_camera, s.camera, fw, bw, params))
    mask = None if human_mask is None else np.asarray(human_mask) > 0
    return combine_pairs(pairs, [s.index for s in sources], mask, params)


def _valid_fraction(pair: PairParallax, params: ParallaxParams) -> float:
    return float(((pair.confidence >= params.min_confidence) & (pair.depth > 0)).mean())


def clip_parallax(
    frames: Sequence[np.ndarray],
    cameras: Sequence[Camera | None],
    sources_of: dict[int, Sequence[int]],
    human_masks: Sequence[np.ndarray | None] | None = None,
    backend: FlowBackend | None = None,
    params: ParallaxParams = ParallaxParams(),
    progress: Progress | None = None,
    threads: int = 1,
):
    """Iterate (frame index, ParallaxDepth) for every frame in `sources_of` that has a camera, in order.

    frames: indexable (N, H, W, 3) uint8; cameras: per frame (None = unregistered); sources_of: ref index
    -> source indices (e.g. built from pairs.json); human_masks: per frame or None. A source that leaves
    less than `params.min_pair_coverage` of the pixels valid is swapped for the frame halfway to it when
    that does better; `ParallaxDepth.sources` lists the frames actually used. threads: frames computed
    side by side (`mcfx.parallel`); the results do not depend on it.
    """
    from mcfx.parallel import map_ordered

    progress = progress or Progress(quiet=True)
    backend = backend or DISFlow(params.flow_preset)
    refs = sorted(sources_of)
    for r in refs:
        for s in sources_of[r]:
            if cameras[r] is not None and cameras[s] is not None and \
                    np.asarray(frames[s]).shape[:2] != np.asarray(frames[r]).shape[:2]:
                raise ValueError(f"frame {s} differs in size from frame {r}")
    # Flow a -> b of ref a is the backward flow of ref b when b uses a as a source (symmetric pairs are
    # the rule): computed once, kept until every reference that needs it has had it.
    wanted = Counter()
    for r in refs:
        if cameras[r] is not None:
            for s in sources_of[r]:
                if cameras[s] is not None:
                    wanted[(r, s)] += 1
                    wanted[(s, r)] += 1
    flows = _FlowMemo(lambda a, b: backend.flow(frames[a], frames[b]), wanted)

    def one(r: int) -> ParallaxDepth | None:
        srcs = [s for s in sources_of[r] if cameras[s] is not None]
        if cameras[r] is None or not srcs:
            return None
        pairs, used = [], []
        for s in srcs:
            pair, s_used = pair_parallax(cameras[r], cameras[s], flows.get(r, s), flows.get(s, r), params), s
            half = r + (s - r) // 2
            if (_valid_fraction(pair, params) < params.min_pair_coverage and abs(s - r) >= 2
                    and cameras[half] is not None and half not in srcs and half not in used):
                alt = pair_parallax(cameras[r], cameras[half], flows.get(r, half), flows.get(half, r), params)
                if _valid_fraction(alt, params) > _valid_fraction(pair, params):
                    pair, s_used = alt, half
            pairs.append(pair)
            used.append(s_used)
        mask = None if human_masks is None or human_masks[r] is None else np.asarray(human_masks[r]) > 0
        return combine_pairs(pairs, used, mask, params)

    with progress.stage("parallax", total=len(refs)) as tick:
        for r, result in zip(refs, map_ordered(one, refs, threads)):
            if result is not None:
                yield r, result
            tick.advance()


class _FlowMemo:
    """Flows shared between worker threads: each (a, b) computed once, by whichever thread asks first,
    and dropped after its `wanted` number of uses (1 for flows nobody announced)."""

    def __init__(self, compute, wanted: Counter):
        self._compute = compute
        self._left = Counter(wanted)
        self._entries: dict[tuple[int, int], tuple[threading.Event, list]] = {}
        self._lock = threading.Lock()

    def get(self, a: int, b: int) -> np.ndarray:
        key = (a, b)
        with self._lock:
            entry = self._entries.get(key)
            owner = entry is None
            if owner:
                entry = self._entries[key] = (threading.Event(), [])
        done, box = entry
        if owner:
            try:
                box.append(self._compute(a, b))
            except BaseException as err:  # waiting threads must not hang: they re-raise it
                box.append(err)
                raise
            finally:
                done.set()
        else:
            done.wait()
        value = box[0]
        with self._lock:
            self._left[key] -= 1
            if self._left[key] <= 0:
                self._entries.pop(key, None)
                del self._left[key]
        if isinstance(value, BaseException):
            raise value
        return value


def preview_frame(rgb: np.ndarray, result: ParallaxDepth,
                  inverse_range: tuple[float, float] | None = None) -> np.ndarray:
    """Side-by-side (H, 3 W, 3) uint8: frame | D_pp (turbo on inverse depth, black = invalid) | C (grey).

    inverse_range: (min, max) of 1/depth for the colour scale, one for the whole clip so colours do not
    flicker; default: this frame's 1st-99th percentile.
    """
    depth = result.depth
    valid = depth > 0
    inv = np.where(valid, 1.0 / np.where(valid, depth, 1.0), 0.0)
    if inverse_range is None:
        lo, hi = np.percentile(inv[valid], [1, 99]) if valid.any() else (0.0, 1.0)
    else:
        lo, hi = inverse_range
    grey = np.clip((inv - lo) / max(hi - lo, 1e-12), 0, 1)
    colour = cv2.applyColorMap(np.round(grey * 255).astype(np.uint8), cv2.COLORMAP_TURBO)[..., ::-1]
    colour = np.where(valid[..., None], colour, 0).astype(np.uint8)
    conf = np.repeat(np.round(result.confidence * 255).astype(np.uint8)[..., None], 3, axis=2)
    return np.concatenate([np.asarray(rgb, np.uint8), colour, conf], axis=1)


def sources_from_pairs(pairs: Sequence[dict], n_sources: int) -> dict[int, list[int]]:
    """ref -> up to n_sources source indices from pairs.json rows {"ref", "src", "baseline", "overlap"},
    best (largest baseline * overlap, the paper's d * o) first."""
    by_ref: dict[int, list[tuple[float, int]]] = {}
    for p in pairs:
        score = float(p.get("baseline", 0.0)) * float(p.get("overlap", 1.0))
        by_ref.setdefault(int(p["ref"]), []).append((score, int(p["src"])))
    out = {}
    for ref, cands in by_ref.items():
        seen: list[int] = []
        for _, s in sorted(cands, key=lambda c: -c[0]):
            if s != ref and s not in seen:
                seen.append(s)
        out[ref] = seen[:n_sources]
    return out


def run_workspace_stage(ws, params: ParallaxParams = ParallaxParams(), n_sources: int = 3, force: bool = False,
                        preview: bool = False, progress: Progress | None = None,
                        mask_stage: str = "people_initial", threads: int = 1) -> dict:
    """The parallax stage on a clip workspace: reads frames, cameras.json, pairs.json (and person masks when
    the people stage `mask_stage` is complete), writes parallax/%05d.npz (resuming frame by frame) and optionally
    parallax_preview.mp4. Returns a summary dict (frames, coverage, coverage_single, preview). threads: see
    `clip_parallax`."""
    from dataclasses import asdict

    from mcfx.errors import McfxError
    from mcfx.workspace import FrameSequence, atomic_save_npz

    progress = progress or Progress(quiet=True)
    if not (ws.path / "cameras.json").exists() or not (ws.path / "pairs.json").exists():
        raise McfxError(f"{ws.path} has no cameras.json / pairs.json yet",
                        "run `mcfx cameras CLIP` (or `mcfx depth CLIP`) first")
    frames = ws.frames()
    cams_json = ws.load_camera_json()["frames"]
    cams = ws.load_cameras()
    cameras = [c if f.get("registered", True) else None for c, f in zip(cams, cams_json)]
    if all(c is None for c in cameras) or ws.load_camera_json().get("solve", {}).get("kind") == "rotation":
        from mcfx.errors import NoParallaxError

        verdict = ws.load_camera_json().get("solve", {}).get("verdict", "no frame has a solved camera")
        raise NoParallaxError(f"no depth from parallax for this clip: {verdict}",
                              "depth from parallax needs a camera that moves sideways; `mcfx depth` gives "
                              "such clips layered depth (or the single-view network's, when it is installed)")
    from mcfx.pairs import pairs_from_json

    try:
        rows = ws.load_pairs()
    except ValueError as err:  # not JSON at all
        raise McfxError(f"{ws.path / 'pairs.json'} is not valid JSON ({err})",
                        "re-run `mcfx cameras --force`") from err
    pairs_from_json(rows)  # validates every field, McfxError naming the problem
    if any(not 0 <= int(p["ref"]) < ws.n_frames or not 0 <= int(p["src"]) < ws.n_frames for p in rows):
        raise McfxError("pairs.json names frames this clip does not have", "re-run `mcfx cameras --force`")
    sources_of = sources_from_pairs(rows, n_sources)
    if not sources_of:
        from mcfx.errors import NoParallaxError

        raise NoParallaxError("pairs.json holds no frame pair: no two frames have enough baseline and overlap",
                              "depth from parallax needs a camera that moves sideways between nearby frames")
    # mask_stage: the people stage whose masks zero human pixels. `mcfx depth` passes its first people pass
    # ("people_initial", no motion source) because the final people pass reads this stage's C_ep.
    people_done = bool(ws.manifest["stages"].get(mask_stage, {}).get("complete"))
    # read per frame when needed: a clip's masks held as a list are 88 MB per 600 frames
    masks = FrameSequence(ws.n_frames, ws.load_people_mask) if people_done else None
    stage = ws.stage("parallax", {"params": asdict(params), "masks": masks is not None, "n_sources": n_sources},
                     depends_on=["pairs"] + ([mask_stage] if people_done else []), outputs=["parallax"])
    if stage.done and not force:
        progress.message("parallax: cached")
    else:
        stage.begin(force=force)
        todo = {r: s for r, s in sources_of.items() if not ws.parallax_path(r).exists()}
        for index, result in clip_parallax(frames, cameras, todo, masks, params=params, progress=progress,
                                           threads=threads):
            atomic_save_npz(ws.parallax_path(index), compress=False, **result.to_npz_dict())
        stage.finish()
    done = [i for i in range(ws.n_frames) if ws.parallax_path(i).exists()]
    cov, cov1 = [], []
    for i in done:
        d = ws.load_parallax(i)
        env = ~masks[i] if masks is not None else np.ones(d["depth"].shape, bool)
        cov.append(float((d["depth"][env] > 0).mean()) if env.any() else 0.0)
        cov1.append(float(d.get("coverage_single", np.nan)))
    summary = {"frames": len(done), "coverage": float(np.mean(cov)) if cov else 0.0,
               "coverage_single": float(np.nanmean(cov1)) if cov1 else 0.0, "flow": params.flow_preset,
               "n_sources": n_sources}
    if preview and done:
        summary["preview"] = str(write_preview(ws, done, frames))
    stage_record = ws.manifest["stages"].get("parallax", {})
    stage_record["summary"] = {k: v for k, v in summary.items() if k != "preview"}
    ws.save_manifest()
    return summary


def write_preview(ws, indices: Sequence[int], frames) -> "Path":
    """parallax_preview.mp4 in the workspace: frame | D_pp | C for the given frames, one colour scale."""
    from pathlib import Path

    from mcfx.video import VideoWriter

    results = {i: ws.load_parallax(i) for i in indices}
    inv = np.concatenate([1.0 / r["depth"][r["depth"] > 0][::7] for r in results.values()] or [np.ones(1)])
    rng = tuple(np.percentile(inv, [1, 99])) if inv.size else (0.0, 1.0)
    h, w = frames.shape[1:3]
    path = Path(ws.path) / "parallax_preview.mp4"
    with VideoWriter(path, ws.fps, (3 * w, h)) as writer:
        for i in indices:
            r = results[i]
            view = ParallaxDepth(r["depth"], r["confidence"], r["epipolar_confidence"], r["depth"], r["confidence"],
                                 r["source_count"], tuple(r["sources"].tolist()))
            writer.write(preview_frame(np.asarray(frames[i]), view, rng))
    return path
