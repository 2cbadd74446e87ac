"""The paper's cleaning of multi-view-stereo targets and its frame and clip filters (Sec. 3; official-spec 3.3).

Pixels (Eq. 1 plus the official code's extra conditions): with Delta = |D_mvs - D_pp| / (D_mvs + D_pp + 1e-8)
computed against the *unmasked* parallax depth, a target pixel is removed where

    Delta > 0.2  and  the parallax depth is reliable there,

reliable meaning lr_error < 2 px and C_pa > 0.5 when those maps are known (the authors' data, TUM hdf5),
and otherwise (mcfx workspaces store only the fused C = C_lr * C_ep * C_pa * C_edge) C > 0.5, which implies
C_pa > 0.5 and lr_error < 1 px. Where the parallax depth is unreliable or missing, MVS is kept.
Optional keypoint fill (official training loader): target holes at keypoint pixels take the parallax depth
where it is reliable (C_pa > 0.5, lr_error < 1; C_ep > 0), so people keep some supervision.

Frames: removed with fewer than 20 % valid target pixels after cleaning, with a radial distortion
|k1| > 0.1, or with a focal length f / W outside (0.6, 1.2) (the paper: "<= 0.6 or >= 1.2"; normalised by
the image width, as the MannequinChallenge files store fx). Clips: kept with at least 30 frames left.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np


@dataclass(frozen=True)
class CleaningRules:
    """Thresholds of the paper (Sec. 3) and of the official loader (official-spec 3.3)."""

    max_rel_diff: float = 0.2  # delta of Eq. 1
    reliable_lr_error_px: float = 2.0  # the official loader rejects only where lr_error < this ...
    reliable_angle_confidence: float = 0.5  # ... and C_pa > this
    reliable_confidence: float = 0.5  # without lr_error / C_pa maps: C > this
    min_valid_fraction: float = 0.2  # frames with fewer valid target pixels are removed
    max_abs_k1: float = 0.1
    focal_range: tuple[float, float] = (0.6, 1.2)  # f / W strictly inside
    min_clip_frames: int = 30
    keypoint_fill: bool = True

    def as_dict(self) -> dict:
        return asdict(self)


def relative_difference(target: np.ndarray, parallax: np.ndarray) -> np.ndarray:
    """Eq. 1: |D_mvs - D_pp| / (D_mvs + D_pp + 1e-8), (H, W) float64."""
    t, p = np.asarray(target, np.float64), np.asarray(parallax, np.float64)
    return np.abs(t - p) / (t + p + 1e-8)


def reliable_parallax(parallax: np.ndarray, confidence: np.ndarray | None = None,
                      lr_error: np.ndarray | None = None, angle_confidence: np.ndarray | None = None,
                      rules: CleaningRules = CleaningRules()) -> np.ndarray:
    """(H, W) bool: where the parallax depth is trusted enough to veto the MVS depth (see module doc)."""
    ok = np.asarray(parallax) > 1e-8
    if lr_error is not None and angle_confidence is not None:
        return ok & (np.asarray(lr_error) < rules.reliable_lr_error_px) & \
            (np.asarray(angle_confidence) > rules.reliable_angle_confidence)
    if confidence is None:
        raise ValueError("reliable_parallax needs lr_error and angle_confidence, or confidence")
    return ok & (np.asarray(confidence) > rules.reliable_confidence)


def clean_target(target: np.ndarray, parallax: np.ndarray, *, confidence: np.ndarray | None = None,
                 lr_error: np.ndarray | None = None, angle_confidence: np.ndarray | None = None,
                 epipolar_confidence: np.ndarray | None = None, keypoints: np.ndarray | None = None,
                 rules: CleaningRules = CleaningRules()) -> tuple[np.ndarray, np.ndarray]:
    """Cleaned target depth and validity for one frame.

    target: (H, W) MVS (or other) depth, <= 1e-8 = missing; parallax: (H, W) unmasked D_pp in the same units,
    0 = none; confidence / lr_error / angle_confidence: as for :func:`reliable_parallax`;
    epipolar_confidence, keypoints: (H, W), for the keypoint fill (skipped when either is None).
    Returns (depth (H, W) float32, 0 where invalid; valid (H, W) bool).
    """
    t = np.asarray(target, np.float64)
    p = np.asarray(parallax, np.float64)
    if t.shape != p.shape:
        raise ValueError(f"target {t.shape} and parallax {p.shape} differ in size")
    original = np.isfinite(t) & (t > 1e-8)
    reliable = reliable_parallax(p, confidence, lr_error, angle_confidence, rules)
    reject = original & reliable & (relative_difference(np.where(original, t, 0.0), p) > rules.max_rel_diff)
    valid = original & ~reject
    depth = np.where(valid, t, 0.0)
    if rules.keypoint_fill and keypoints is not None and epipolar_confidence is not None:
        if lr_error is not None and angle_confidence is not None:
            strict = (np.asarray(angle_confidence) > 0.5) & (np.asarray(lr_error) < 1.0)
        else:
            strict = np.asarray(confidence) > rules.reliable_confidence
        fill = (np.asarray(keypoints) > 0) & ~original & strict & (np.asarray(epipolar_confidence) > 1e-8) & (p > 1e-8)
        depth = np.where(fill, p, depth)
        valid = valid | fill
    return depth.astype(np.float32), valid


def frame_kept(valid: np.ndarray, K: np.ndarray, width: int, k1: float = 0.0,
               rules: CleaningRules = CleaningRules()) -> tuple[bool, str]:
    """Whether a frame passes the paper's frame filters, and the reason when it does not."""
    fraction = float(np.mean(valid))
    if fraction < rules.min_valid_fraction:
        return False, f"{fraction:.1%} valid target pixels (< {rules.min_valid_fraction:.0%})"
    if abs(k1) > rules.max_abs_k1:
        return False, f"|k1| = {abs(k1):.3g} > {rules.max_abs_k1}"
    focal = float(K[0, 0]) / float(width)
    lo, hi = rules.focal_range
    if not lo < focal < hi:
        return False, f"focal {focal:.3f} W outside ({lo}, {hi})"
    return True, ""


def clip_kept(n_frames_left: int, rules: CleaningRules = CleaningRules()) -> bool:
    """The paper keeps sequences of at least 30 frames (after the frame filters)."""
    return n_frames_left >= rules.min_clip_frames
