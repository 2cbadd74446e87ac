"""People masks on the frame's colour edges, and a soft matte of them for compositors.

`snap_to_edges` moves a mask's outline onto the image's colour edges: a random walker (Grady 2006) in a
band around the outline, on colour affinities. A detector's mask spills a pixel or two onto the background
all round (the segmentation runs at a lower resolution), and every spilled pixel would carry the person's
depth; the final people masks (`combine`) and the geometric engine's input masks both go through it.

`refine_mask` makes the soft matte (`people/alpha/%05d.png`): a colour guided filter (He, Sun and Tang,
"Guided Image Filtering") of the binary mask, guided by the frame: its output is locally an affine function
of the colours, so where the mask's boundary lies on a colour edge the matte stays hard (a sharp step on
the edge), and where it crosses uniform colour (where the detector's outline is a guess) the matte ramps
smoothly across the window. The matte is clipped to [0, 1]; only a band around the boundary changes.
Its matte >= 0.5 as the final mask moved IoU less than snapping did and widened the band of wrong depth
around people on three of five tune members (docs/people.md, "Outlines on colour edges").
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla


def snap_to_edges(
    image: np.ndarray,
    mask: np.ndarray,
    *,
    inner: int = 8,
    outer: int = 2,
    sigma: float = 0.06,
    prior: float = 0.02,
    margin: float = 0.2,
    tol: float = 1e-2,
    max_iter: int = 40,
) -> np.ndarray:
    """The people mask (H, W) bool with its outline moved onto the image's colour edges.

    A random walker (Grady 2006) on the band between the mask eroded by `inner` px (pinned to person)
    and dilated by `outer` px (pinned to background): each band pixel's person-ness x minimises
    sum a_pq (x_p - x_q)^2 + prior * (x_p - mask_p)^2 over the colour affinities a_pq of `_edge_weights`
    (sigma), and the band pixels with x >= 0.5 are person; a pixel changes side only beyond 0.5 +- margin
    (a wrong removal costs more than a kept spill pixel: it gives the person the background's depth).
    A detector's outline that spills a few pixels onto a wall of another colour is pulled back to the
    silhouette (those pixels are strongly tied to the wall, weakly across the edge); where nothing in the
    colours says otherwise, `prior` keeps the mask.
    image: (H, W, 3) uint8; returns a new (H, W) bool array.

    Example:
        >>> img = np.zeros((40, 40, 3), np.uint8); img[10:30, 10:30] = 200
        >>> m = np.zeros((40, 40), bool); m[8:32, 8:32] = True  # 2 px of spill on every side
        >>> int(snap_to_edges(img, m).sum())
        400
    """
    m = mask.astype(bool)
    if not m.any():
        return m.copy()
    m8 = m.astype(np.uint8)
    interior = cv2.erode(m8, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * inner + 1,) * 2)).astype(bool)
    grown = cv2.dilate(m8, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * outer + 1,) * 2)).astype(bool)
    band = grown & ~interior
    ys, xs = np.nonzero(band)
    h, w = m.shape
    n = len(ys)
    index = np.full((h, w), -1, np.int64)
    index[ys, xs] = np.arange(n)
    img = image.astype(np.float32) * np.float32(1.0 / 255.0)
    colour = img[ys, xs]
    diag = np.full(n, prior)
    rhs = prior * m[ys, xs]
    rows, cols, vals = [], [], []
    for dy, dx in ((0, 1), (1, 0), (0, -1), (-1, 0)):  # each band pixel's 4 neighbours, inside the image
        qy, qx = ys + dy, xs + dx
        ok = (qy >= 0) & (qy < h) & (qx >= 0) & (qx < w)
        i, qy, qx = np.flatnonzero(ok), qy[ok], qx[ok]
        j = index[qy, qx]
        if dy < 0 or dx < 0:  # band-band links were counted from the other end: only the pinned ones left
            keep = j < 0
            i, qy, qx, j = i[keep], qy[keep], qx[keep], j[keep]
        a = np.exp(np.sum((colour[i] - img[qy, qx]) ** 2, axis=-1) * (-0.5 / sigma**2)) + 1e-3
        free = j >= 0
        diag += np.bincount(i, a, minlength=n)
        diag += np.bincount(j[free], a[free], minlength=n)
        rows.append(i[free])
        cols.append(j[free])
        vals.append(a[free])
        rhs += np.bincount(i[~free], a[~free] * interior[qy[~free], qx[~free]], minlength=n)  # 1 in, 0 out
    rows, cols = rows + cols, cols + rows  # the matrix is symmetric
    vals = vals + vals
    # symmetric Jacobi scaling: unit diagonal, off-diagonals -a_pq / sqrt(d_p d_q)
    s = 1.0 / np.sqrt(diag)
    r, c = np.concatenate(rows), np.concatenate(cols)
    As = sp.csr_matrix((-np.concatenate(vals) * s[r] * s[c], (r, c)), shape=(n, n)) + sp.identity(n, format="csr")
    x0_ = m[ys, xs].astype(np.float64)
    xs_, _ = spla.cg(As, s * rhs, x0=x0_ / s, rtol=tol, maxiter=max_iter)
    x = s * xs_
    out = m.copy()
    out[ys, xs] = np.where(m[ys, xs], x >= 0.5 - margin, x >= 0.5 + margin)
    return out



@dataclass(frozen=True)
class SnapParams:
    """`snap_to_edges` as a fraction of the long image side: an outline may move up to `inner` into the mask
    and `outer` out of it (at 512x288: 8 and 2 px); prior, margin, sigma as in `snap_to_edges`. The defaults
    are the geometric engine's (`GeometricParams.snap_*`, chosen there on generated clips)."""

    inner: float = 0.016
    outer: float = 0.004
    prior: float = 0.02
    margin: float = 0.2
    sigma: float = 0.06


def snapped_mask(image: np.ndarray, mask: np.ndarray, params: SnapParams = SnapParams()) -> np.ndarray:
    """`snap_to_edges` of one frame's mask (H, W) with the band widths of `params` at this frame's size."""
    side = max(mask.shape)
    inner, outer = int(round(params.inner * side)), int(round(params.outer * side))
    if inner <= 0 and outer <= 0:
        return mask.astype(bool)
    return snap_to_edges(image, mask, inner=inner, outer=outer, sigma=params.sigma, prior=params.prior,
                         margin=params.margin)


@dataclass(frozen=True)
class RefineParams:
    """radius: guided-filter window radius (px at working resolution), also how far a boundary may move.
    eps: regularisation (colours in [0, 1]): larger = smoother, less edge-following."""

    radius: int = 4
    eps: float = 1e-3


def _box(x: np.ndarray, r: int) -> np.ndarray:
    return cv2.boxFilter(x, -1, (2 * r + 1, 2 * r + 1), normalize=True, borderType=cv2.BORDER_REFLECT)


def _solve_symmetric3(v: dict, rhs: np.ndarray) -> np.ndarray:
    """Per-pixel solution of S x = rhs for symmetric 3x3 S given by its upper entries v[a, b] (H, W) and
    rhs (H, W, 3), by the adjugate: ~10x faster than batched np.linalg.solve on millions of tiny systems."""
    a, b, c, d, e, f = v[0, 0], v[0, 1], v[0, 2], v[1, 1], v[1, 2], v[2, 2]
    c00, c01, c02 = d * f - e * e, c * e - b * f, b * e - c * d
    c11, c12, c22 = a * f - c * c, b * c - a * e, a * d - b * b
    det = a * c00 + b * c01 + c * c02
    r0, r1, r2 = rhs[..., 0], rhs[..., 1], rhs[..., 2]
    return np.stack([c00 * r0 + c01 * r1 + c02 * r2, c01 * r0 + c11 * r1 + c12 * r2,
                     c02 * r0 + c12 * r1 + c22 * r2], axis=-1) / det[..., None]


def guided_filter(guide: np.ndarray, src: np.ndarray, radius: int, eps: float) -> np.ndarray:
    """Colour guided filter: guide (H, W, 3) uint8 RGB, src (H, W) float -> (H, W) float32."""
    I = guide.astype(np.float32) / 255.0
    p = src.astype(np.float32)
    mean_I = np.stack([_box(I[..., c], radius) for c in range(3)], axis=-1)
    mean_p = _box(p, radius)
    cov_Ip = np.stack([_box(I[..., c] * p, radius) for c in range(3)], axis=-1) - mean_I * mean_p[..., None]
    v = {}
    for a in range(3):
        for b in range(a, 3):
            v[a, b] = _box(I[..., a] * I[..., b], radius) - mean_I[..., a] * mean_I[..., b] + (eps if a == b else 0.0)
    coef = _solve_symmetric3(v, cov_Ip)  # (H, W, 3)
    offset = mean_p - np.einsum("hwc,hwc->hw", coef, mean_I)
    mean_coef = np.stack([_box(coef[..., c], radius) for c in range(3)], axis=-1)
    return np.einsum("hwc,hwc->hw", mean_coef, I) + _box(offset, radius)


def refine_mask(image: np.ndarray, mask: np.ndarray, params: RefineParams = RefineParams()
                ) -> tuple[np.ndarray, np.ndarray]:
    """(soft matte (H, W) float32 in [0, 1], refined mask (H, W) bool) of one frame's person mask.

    Outside a band of `radius + 1` px around the mask's boundary the matte is the mask itself."""
    m = mask.astype(bool)
    if not m.any():
        return np.zeros(m.shape, np.float32), m.copy()
    k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * params.radius + 3,) * 2)
    band = cv2.dilate(m.astype(np.uint8), k).astype(bool) & ~cv2.erode(m.astype(np.uint8), k).astype(bool)
    ys, xs = np.nonzero(band)
    pad = 2 * params.radius + 2
    y0, y1 = max(0, ys.min() - pad), min(m.shape[0], ys.max() + pad + 1)
    x0, x1 = max(0, xs.min() - pad), min(m.shape[1], xs.max() + pad + 1)
    alpha = m.astype(np.float32)
    filtered = np.clip(guided_filter(image[y0:y1, x0:x1], m[y0:y1, x0:x1].astype(np.float32),
                                     params.radius, params.eps), 0.0, 1.0)
    sub = band[y0:y1, x0:x1]
    alpha[y0:y1, x0:x1][sub] = filtered[sub]
    return alpha, alpha >= 0.5
