"""Depth from motion parallax (the paper's D_pp) and its confidence C = C_lr * C_ep * C_pa (Sec. 4.1-4.2).

For a reference frame and one or more source frames with known cameras:
1. dense flow ref -> src and src -> ref (`mcfx.flow`);
2. each pixel's correspondence (p, p + flow) is triangulated to a depth along the reference ray
   (`mcfx.geometry.triangulate_ref_depth`, same depth as plane-plus-parallax);
3. confidence as the authors coded it (official-spec section 3):
   C_lr = max(0, 1 - r^2), r = forward-backward error in px;
   C_ep = max(0, 1 - (gamma / 2)^2), gamma = px distance of the flowed point to its epipolar line;
   C_pa = 1 - ((min(beta_bar, beta) - beta_bar) / beta_bar)^2, beta = ray angle, beta_bar = 1 degree;
4. pixels near flow/depth discontinuities are down-weighted (DIS smooths flow across occlusion
   boundaries and leaves halos of wrong depth; see `edge_confidence`);
5. several source frames are fused per pixel by a confidence-weighted median in log depth;
6. pixels with C < 0.25 and human pixels are invalid (depth 0).

All depth is in the scene units of the cameras, so it is consistent across frames.
"""

from __future__ import annotations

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
    # Fusion: candidates within this relative depth of the weighted median count as agreeing.
    fusion_agreement: float = 0.05


@dataclass(frozen=True)
class PairParallax:
    """One (ref, src) pair's result; every array (H, W). depth float64 (NaN/<=0 where undefined)."""

    depth: np.ndarray
    confidence: np.ndarray  # C = C_lr * C_ep * C_pa * C_edge, float32 in [0, 1], before any threshold
    c_lr: np.ndarray
    c_ep: np.ndarray
    c_pa: np.ndarray
    c_edge: np.ndarray
    fb_error: np.ndarray  # r, px (inf where the flow leaves the source image)
    epipolar_error: np.ndarray  # gamma, px
    angle_deg: np.ndarray  # beta, degrees


@dataclass(frozen=True)
class ParallaxDepth:
    """One reference frame's D_pp and C, as written to `parallax/%05d.npz`. Arrays (H, W).

    depth: float32, 0 = invalid (C < min_confidence, or a human pixel).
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
    gamma, _ = epipolar_residual(fundamental_matrix(ref, src), uv, q)
    depth = triangulate_ref_depth(ref.K, src.K, T, uv, q)
    rays = np.concatenate([uv, np.ones((h, w, 1))], axis=-1) @ np.linalg.inv(ref.K).T
    points = rays * np.nan_to_num(depth, nan=0.0)[..., None]
    z_src = points @ T[2, :3] + T[2, 3]
    good = np.isfinite(depth) & (depth > 0) & (z_src > 0)
    beta = np.where(good, np.degrees(ray_angle(T, points)), 0.0)

    c_lr = lr_confidence(fb, params.lr_tolerance_px)
    c_ep = epipolar_confidence(gamma, params.epipolar_tolerance_px)
    c_pa = angle_confidence(beta, params.angle_tolerance_deg)
    base = c_lr * c_ep * c_pa * good
    c_edge = edge_confidence(depth, good & (base >= params.min_confidence), params.edge_radius_px, params.edge_log_jump)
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
    wts = np.where(valid, confidences, 0.0).astype(np.float64)
    logd = np.log(np.where(valid, depths, 1.0))
    order = np.argsort(np.where(valid, logd, np.inf), axis=0)
    ls = np.take_along_axis(logd, order, 0)
    ws = np.take_along_axis(wts, order, 0)
    total = ws.sum(0)
    cum = np.cumsum(ws, 0)
    pick = np.argmax(cum >= 0.5 * total[None] - 1e-12, axis=0)
    med = np.take_along_axis(ls, pick[None], 0)[0]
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
    single = [((p.confidence >= params.min_confidence) & (p.depth > 0) & env).sum() for p in pairs]
    coverage_single = float(max(single) / max(1, env.sum()))
    keep = env & (depth > 0)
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
    backend: flow backend (default DISFlow("medium")).
    """
    if not sources:
        raise ValueError("frame_parallax needs at least one source view")
    backend = backend or DISFlow("medium")
    pairs = []
    for s in sources:
        if s.rgb.shape[:2] != ref_rgb.shape[:2]:
            raise ValueError(f"source frame {s.index} is {s.rgb.shape[:2]}, reference is {ref_rgb.shape[:2]}")
        fw = backend.flow(ref_rgb, s.rgb)
        bw = backend.flow(s.rgb, ref_rgb)
        pairs.append(pair_parallax(ref_camera, s.camera, fw, bw, params))
    mask = None if human_mask is None else np.asarray(human_mask) > 0
    return combine_pairs(pairs, [s.index for s in sources], mask, params)


def clip_parallax(
    frames: Sequence[np.ndarray],
    cameras: Sequence[Camera | None],
    sources_of: dict[int, Sequence[int]],
    human_masks: Sequence[np.ndarray | None] | None = None,
    backend: FlowBackend | None = None,
    params: ParallaxParams = ParallaxParams(),
    progress: Progress | None = None,
):
    """Iterate (frame index, ParallaxDepth) for every frame in `sources_of` that has a camera.

    frames: indexable (N, H, W, 3) uint8; cameras: per frame (None = unregistered); sources_of: ref index
    -> source indices (e.g. built from pairs.json); human_masks: per frame or None.
    """
    progress = progress or Progress(quiet=True)
    refs = sorted(sources_of)
    with progress.stage("parallax", total=len(refs)) as tick:
        for r in refs:
            srcs = [SourceView(s, frames[s], cameras[s]) for s in sources_of[r] if cameras[s] is not None]
            if cameras[r] is None or not srcs:
                tick.advance()
                continue
            mask = None if human_masks is None else human_masks[r]
            yield r, frame_parallax(frames[r], cameras[r], srcs, mask, backend, params)
            tick.advance()
