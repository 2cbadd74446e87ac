"""The paper's depth metrics (Sec. 5, Table 2), computed as the official evaluation code computes them.

Per image, with residual ``d = P - log(gt)`` (P = predicted log depth, no alignment) and pixel sets
``F`` (valid ground truth), ``E = F minus people`` (environment) and ``H = F and people`` (humans):

- si-full  = pairwise RMS of ``d_i - d_j`` over F x F   (= sqrt(2 * scale-invariant MSE over F))
- si-env   = same over E x E
- si-intra = same over H x H
- si-hum   = same over H x F   (pairs with at least one human pixel, as coded: i in H, j in F)
- si-inter = same over H x E
- RMSE / Rel after one least-squares scale in linear depth over F: ``s = sum(pd*g) / sum(pd^2)``,
  ``RMSE = sqrt(mean_F (g - s*pd)^2)``, ``Rel = mean_F |g - s*pd| / g``.

Every si metric is the square root of the mean of ``(d_i - d_j)^2`` over its pairs, computed here from
moments of a centred residual (mathematically identical to the coded sums, better conditioned), with
the code's ``EPS = 1e-6`` in the denominators and a clamp at 0 before the square root (the code does
not guard against a slightly negative variance).

Empty sets: a frame with no human (or no environment) ground truth has no pairs, so the per-image value
is NaN here. **[FLAG]** The official code instead contributes 0 for such a frame and still counts it in
the denominator of the clip average; :func:`clip_metrics` reproduces that with ``empty="official"``
(the default, so numbers are comparable with the paper) and offers ``empty="skip"`` (average over frames
that have the set), which is the honest choice when many frames have no people.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Iterable, Literal, Sequence

import numpy as np

EPS = 1e-6
METRIC_NAMES: tuple[str, ...] = ("si_full", "si_env", "si_hum", "si_intra", "si_inter", "rmse", "rel")
EmptyRule = Literal["official", "skip"]


@dataclass(frozen=True)
class DepthMetrics:
    """One image's (or a clip's average) metrics; NaN where the pixel set was empty."""

    si_full: float
    si_env: float
    si_hum: float
    si_intra: float
    si_inter: float
    rmse: float
    rel: float

    def as_dict(self) -> dict[str, float]:
        return asdict(self)


def _pair_rms(d_a: np.ndarray, d_b: np.ndarray) -> float:
    """sqrt(mean over (i in a, j in b) of (d_i - d_j)^2); NaN when either set is empty.

    d_a: (n_a,) and d_b: (n_b,) float64 residuals. Uses the coded closed form
    ``sum_i [n_b d_i^2 + sum_j d_j^2 - 2 d_i sum_j d_j] / (n_a n_b + EPS)``.
    """
    n_a, n_b = d_a.size, d_b.size
    if n_a == 0 or n_b == 0:
        return float("nan")
    # Pairwise differences are shift invariant: centre first so the moments do not cancel badly.
    c = 0.5 * (d_a.mean() + d_b.mean())
    a, b = d_a - c, d_b - c
    total = n_b * np.dot(a, a) + n_a * np.dot(b, b) - 2.0 * a.sum() * b.sum()
    return float(np.sqrt(max(total / (n_a * n_b + EPS), 0.0)))


def _check_shapes(*arrays: np.ndarray) -> None:
    shape = arrays[0].shape
    if len(shape) != 2 or any(a.shape != shape for a in arrays):
        raise ValueError(f"metrics need equal (H, W) arrays, got {[a.shape for a in arrays]}")


def depth_metrics(
    pred: np.ndarray,
    gt_depth: np.ndarray,
    valid: np.ndarray | None = None,
    human_mask: np.ndarray | None = None,
    *,
    pred_is_log: bool = False,
) -> DepthMetrics:
    """The seven metrics for one image.

    pred: (H, W) predicted depth (> 0 on valid pixels), or log depth when ``pred_is_log``; any scale.
    gt_depth: (H, W) ground-truth depth; pixels <= 1e-8 or non-finite are invalid.
    valid: (H, W) bool, extra restriction of the valid set (ANDed with the gt test), or None.
    human_mask: (H, W) bool, True on people, or None (no people: human metrics are NaN).
    """
    pred = np.asarray(pred, dtype=np.float64)
    gt = np.asarray(gt_depth, dtype=np.float64)
    human = np.zeros(gt.shape, bool) if human_mask is None else np.asarray(human_mask, bool)
    _check_shapes(pred, gt, human)
    full = np.isfinite(gt) & (gt > 1e-8)
    if valid is not None:
        _check_shapes(pred, np.asarray(valid))
        full &= np.asarray(valid, bool)

    if pred_is_log:
        log_pred = pred[full]
        if not np.all(np.isfinite(log_pred)):
            raise ValueError("predicted log depth is not finite on valid pixels")
        lin_pred = np.exp(log_pred)
    else:
        lin_pred = pred[full]
        if not np.all(np.isfinite(lin_pred) & (lin_pred > 0)):
            raise ValueError("predicted depth must be finite and > 0 on valid pixels")
        log_pred = np.log(lin_pred)
    g = gt[full]
    d = log_pred - np.log(g)
    is_h = human[full]
    d_f, d_h, d_e = d, d[is_h], d[~is_h]

    if g.size:
        s = float(np.dot(lin_pred, g) / np.dot(lin_pred, lin_pred))
        err = g - s * lin_pred
        rmse = float(np.sqrt(np.dot(err, err) / (g.size + EPS)))
        rel = float(np.sum(np.abs(err) / (g + EPS)) / (g.size + EPS))
    else:
        rmse = rel = float("nan")

    return DepthMetrics(
        si_full=_pair_rms(d_f, d_f),
        si_env=_pair_rms(d_e, d_e),
        si_hum=_pair_rms(d_h, d_f),
        si_intra=_pair_rms(d_h, d_h),
        si_inter=_pair_rms(d_h, d_e),
        rmse=rmse,
        rel=rel,
    )


def average_metrics(per_image: Sequence[DepthMetrics], empty: EmptyRule = "official") -> DepthMetrics:
    """Average of per-image metrics.

    empty="official": a NaN (empty set) counts as 0 and stays in the denominator, as the official code.
    empty="skip": NaNs are left out of that metric's average (NaN if no image has the set).
    """
    if not per_image:
        raise ValueError("no images to average")
    table = np.array([[getattr(m, k) for k in METRIC_NAMES] for m in per_image], dtype=np.float64)
    if empty == "official":
        means = np.nan_to_num(table, nan=0.0).mean(axis=0)
    elif empty == "skip":
        counts = np.isfinite(table).sum(axis=0)
        sums = np.nansum(table, axis=0)
        means = np.where(counts > 0, sums / np.maximum(counts, 1), np.nan)
    else:
        raise ValueError(f"empty must be 'official' or 'skip', got {empty!r}")
    return DepthMetrics(**{k: float(v) for k, v in zip(METRIC_NAMES, means)})


def clip_metrics(
    preds: Iterable[np.ndarray],
    gt_depths: Iterable[np.ndarray],
    human_masks: Iterable[np.ndarray | None],
    valids: Iterable[np.ndarray | None] | None = None,
    *,
    pred_is_log: bool = False,
    empty: EmptyRule = "official",
) -> DepthMetrics:
    """Per-frame :func:`depth_metrics` averaged over a clip (each argument yields (H, W) arrays per frame)."""
    preds, gts, humans = list(preds), list(gt_depths), list(human_masks)
    vals = [None] * len(preds) if valids is None else list(valids)
    if not (len(preds) == len(gts) == len(humans) == len(vals)):
        raise ValueError("preds, gt_depths, human_masks and valids must have one entry per frame")
    per = [depth_metrics(p, g, v, h, pred_is_log=pred_is_log) for p, g, h, v in zip(preds, gts, humans, vals)]
    return average_metrics(per, empty=empty)


def format_table(rows: dict[str, DepthMetrics], extra: dict[str, dict[str, str]] | None = None) -> str:
    """Markdown table, one row per method, columns in the paper's Table 2 order (+ optional extras)."""
    extra = extra or {}
    extra_cols = sorted({c for e in extra.values() for c in e})
    head = ["method", "si-full", "si-env", "si-hum", "si-intra", "si-inter", "RMSE", "Rel", *extra_cols]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for name, m in rows.items():
        vals = [f"{getattr(m, k):.4f}" for k in METRIC_NAMES]
        vals += [extra.get(name, {}).get(c, "") for c in extra_cols]
        lines.append("| " + " | ".join([name, *vals]) + " |")
    return "\n".join(lines)
