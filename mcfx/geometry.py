"""Camera conventions and small geometric functions, stated once for all of mcfx.

Convention: OpenCV pinhole camera, x right, y down, z forward. A camera is an intrinsic matrix K (3x3)
and a world-to-camera rigid transform (4x4): ``X_cam = world_to_cam @ X_world``. Pixel centres sit at
integer coordinates: pixel (u, v) = column u, row v. Depth means camera-space z.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np


@dataclass(frozen=True)
class Camera:
    """One frame's camera. K: (3, 3) float64; world_to_cam: (4, 4) float64."""

    K: np.ndarray
    world_to_cam: np.ndarray

    @property
    def cam_to_world(self) -> np.ndarray:
        return invert_rigid(self.world_to_cam)

    @property
    def center(self) -> np.ndarray:
        """Camera centre in world coordinates, (3,)."""
        R, t = self.world_to_cam[:3, :3], self.world_to_cam[:3, 3]
        return -R.T @ t


def invert_rigid(T: np.ndarray) -> np.ndarray:
    """Inverse of a (4, 4) rigid transform without a general matrix inverse."""
    R, t = T[:3, :3], T[:3, 3]
    out = np.eye(4)
    out[:3, :3] = R.T
    out[:3, 3] = -R.T @ t
    return out


def relative_pose(ref: Camera, src: Camera) -> np.ndarray:
    """(4, 4) transform taking reference-camera coordinates to source-camera coordinates."""
    return src.world_to_cam @ invert_rigid(ref.world_to_cam)


@lru_cache(maxsize=4)
def pixel_grid(height: int, width: int) -> np.ndarray:
    """(H, W, 2) float64 pixel coordinates (u, v) of every pixel centre; read-only, made once per size (the
    parallax stage asks for it for every pair)."""
    v, u = np.mgrid[0:height, 0:width].astype(np.float64)
    grid = np.stack([u, v], axis=-1)
    grid.flags.writeable = False
    return grid


def backproject(depth: np.ndarray, K: np.ndarray) -> np.ndarray:
    """Camera-space points (H, W, 3) from a z-depth map (H, W)."""
    h, w = depth.shape
    uv = pixel_grid(h, w)
    x = (uv[..., 0] - K[0, 2]) / K[0, 0]
    y = (uv[..., 1] - K[1, 2]) / K[1, 1]
    return np.stack([x * depth, y * depth, depth], axis=-1)


def reproject_pixels(depth: np.ndarray, ys: np.ndarray, xs: np.ndarray, camera_from: Camera, camera_to: Camera
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Pixels (ys, xs) of a frame, at their z-depth `depth` (H, W), seen from another camera: the rounded
    pixel (u, v) int64 and z there (points behind it have z <= 0; nothing is clipped to the image).

    Only the given pixels are unprojected, component by component: 5x faster than `backproject` of the
    whole frame followed by indexing (temporal fusion calls this 8 times a frame)."""
    K, K_to = camera_from.K, camera_to.K
    T = relative_pose(camera_from, camera_to)
    d = depth[ys, xs].astype(np.float64)
    rx, ry = (xs - K[0, 2]) / K[0, 0], (ys - K[1, 2]) / K[1, 1]
    X, Y, Z = (d * (T[k, 0] * rx + T[k, 1] * ry + T[k, 2]) + T[k, 3] for k in range(3))
    safe_z = np.where(np.abs(Z) > 1e-12, Z, 1e-12)
    u = np.round(K_to[0, 0] * X / safe_z + K_to[0, 2]).astype(np.int64)
    v = np.round(K_to[1, 1] * Y / safe_z + K_to[1, 2]).astype(np.int64)
    return u, v, Z


def transform_points(T: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Apply a (4, 4) transform to points (..., 3)."""
    return points @ T[:3, :3].T + T[:3, 3]


def project(points_cam: np.ndarray, K: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Project camera-space points (..., 3) to pixels (..., 2); also returns their z (...)."""
    z = points_cam[..., 2]
    safe_z = np.where(np.abs(z) > 1e-12, z, 1e-12)
    u = K[0, 0] * points_cam[..., 0] / safe_z + K[0, 2]
    v = K[1, 1] * points_cam[..., 1] / safe_z + K[1, 2]
    return np.stack([u, v], axis=-1), z


def skew(t: np.ndarray) -> np.ndarray:
    """(3, 3) cross-product matrix [t]_x."""
    return np.array([[0.0, -t[2], t[1]], [t[2], 0.0, -t[0]], [-t[1], t[0], 0.0]])


def fundamental_matrix(ref: Camera, src: Camera) -> np.ndarray:
    """F with x_src^T F x_ref = 0 for corresponding homogeneous pixels."""
    T = relative_pose(ref, src)
    E = skew(T[:3, 3]) @ T[:3, :3]
    return np.linalg.inv(src.K).T @ E @ np.linalg.inv(ref.K)


def scale_intrinsics(K: np.ndarray, sx: float, sy: float) -> np.ndarray:
    """K for an image resized by (sx, sy), keeping pixel centres at integer coordinates."""
    out = K.astype(np.float64).copy()
    out[0, 0] *= sx
    out[0, 2] = (K[0, 2] + 0.5) * sx - 0.5
    out[1, 1] *= sy
    out[1, 2] = (K[1, 2] + 0.5) * sy - 0.5
    return out


def epipolar_residual(F: np.ndarray, uv_ref: np.ndarray, uv_src: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Distance of source pixels to the epipolar lines of their reference pixels, and the nearest line point.

    F: (3, 3) with x_src^T F x_ref = 0 (see `fundamental_matrix`); uv_ref, uv_src: (..., 2) pixels.
    Returns (distance (...), foot (..., 2)), foot = uv_src moved perpendicularly onto its epipolar line.
    Where the line is undefined (F = 0, e.g. no baseline) the distance is 0 and foot = uv_src.
    """
    u, v = uv_ref[..., 0], uv_ref[..., 1]
    a = F[0, 0] * u + F[0, 1] * v + F[0, 2]
    b = F[1, 0] * u + F[1, 1] * v + F[1, 2]
    c = F[2, 0] * u + F[2, 1] * v + F[2, 2]
    norm2 = a * a + b * b
    ok = norm2 > (1e-12 * max(1.0, float(np.abs(F).max()))) ** 2
    inv = np.where(ok, 1.0 / np.where(ok, norm2, 1.0), 0.0)
    s = (a * uv_src[..., 0] + b * uv_src[..., 1] + c) * inv  # signed distance / |(a, b)|
    foot = np.stack([uv_src[..., 0] - s * a, uv_src[..., 1] - s * b], axis=-1)
    return np.abs(s) * np.sqrt(norm2), foot


def triangulate_ref_depth(
    K_ref: np.ndarray, K_src: np.ndarray, ref_to_src: np.ndarray, uv_ref: np.ndarray, uv_src: np.ndarray,
    foot: np.ndarray | None = None,
) -> np.ndarray:
    """Depth (z in the reference camera) of the point seen at uv_ref (ref) and uv_src (src), (..., 2) each.

    ref_to_src: (4, 4) from `relative_pose`. The reference pixel is taken as exact (flow is defined on its
    grid): the source pixel is first moved onto its epipolar line, and the depth is the one whose
    projection lands there, i.e. the minimiser of the source reprojection error (same depth as the
    plane-plus-parallax form). Returns (...) float64; NaN where undefined (parallel rays, no baseline),
    and negative values for points behind a camera. foot: uv_src already moved onto its epipolar line
    (`epipolar_residual`'s second result, for F of these cameras at any scale), when the caller has it.
    """
    R, t = ref_to_src[:3, :3], ref_to_src[:3, 3]
    if foot is None:
        F = np.linalg.inv(K_src).T @ skew(t) @ R @ np.linalg.inv(K_ref)
        _, foot = epipolar_residual(F, uv_ref, uv_src)
    # Projective image of the ref ray's direction in src: A = M [u, v, 1]; of the src centre offset: B.
    M = K_src @ R @ np.linalg.inv(K_ref)
    B = K_src @ t
    u, v = uv_ref[..., 0], uv_ref[..., 1]
    A0 = M[0, 0] * u + M[0, 1] * v + M[0, 2]
    A1 = M[1, 0] * u + M[1, 1] * v + M[1, 2]
    A2 = M[2, 0] * u + M[2, 1] * v + M[2, 2]
    fx, fy = foot[..., 0], foot[..., 1]
    # (z A + B) x f = 0 with f = (fx, fy, 1): least squares over the three components.
    ax = (A1 - A2 * fy, A2 * fx - A0, A0 * fy - A1 * fx)
    bx = (B[1] - B[2] * fy, B[2] * fx - B[0], B[0] * fy - B[1] * fx)
    den = ax[0] * ax[0] + ax[1] * ax[1] + ax[2] * ax[2]
    num = -(ax[0] * bx[0] + ax[1] * bx[1] + ax[2] * bx[2])
    scale = (A0 * A0 + A1 * A1 + A2 * A2) * (fx * fx + fy * fy + 1.0)
    ok = (den > 1e-18 * scale) & (float(t @ t) > 0.0)
    return np.where(ok, num / np.where(ok, den, 1.0), np.nan)


def ray_angle(ref_to_src: np.ndarray, points_ref: np.ndarray) -> np.ndarray:
    """Angle in radians (...) at 3-D points (..., 3) (ref-camera coords) between the rays to both camera centres."""
    R, t = ref_to_src[:3, :3], ref_to_src[:3, 3]
    c = -R.T @ t
    x, y, z = points_ref[..., 0], points_ref[..., 1], points_ref[..., 2]
    # a = X, b = X - c: |a x b| = |X x c|, a . b = |X|^2 - X . c
    cx = y * c[2] - z * c[1]
    cy = z * c[0] - x * c[2]
    cz = x * c[1] - y * c[0]
    dot = x * x + y * y + z * z - (x * c[0] + y * c[1] + z * c[2])
    return np.arctan2(np.sqrt(cx * cx + cy * cy + cz * cz), dot)


def umeyama_similarity(src: np.ndarray, dst: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
    """Least-squares similarity (Umeyama 1991) mapping points src (N, 3) onto dst (N, 3).

    Returns (s, R, t) with ``dst ~= s * src @ R.T + t``; s scalar, R (3, 3) rotation, t (3,).
    Used to compare camera paths that are only defined up to scale, rotation and translation.
    """
    src = np.asarray(src, dtype=np.float64)
    dst = np.asarray(dst, dtype=np.float64)
    mu_s, mu_d = src.mean(axis=0), dst.mean(axis=0)
    xs, xd = src - mu_s, dst - mu_d
    cov = xd.T @ xs / len(src)
    U, S, Vt = np.linalg.svd(cov)
    D = np.eye(3)
    if np.linalg.det(U) * np.linalg.det(Vt) < 0:
        D[2, 2] = -1.0
    R = U @ D @ Vt
    var_s = (xs ** 2).sum() / len(src)
    s = float(np.trace(np.diag(S) @ D) / var_s) if var_s > 0 else 1.0
    t = mu_d - s * R @ mu_s
    return s, R, t


# ---------------------------------------------------------------- rotation-only (pan) model

@dataclass(frozen=True)
class RotationFit:
    """Best pure-rotation explanation of point matches between frame pairs (one pinhole focal for all).

    focal: the fitted focal (px); rotations: (P, 3, 3) per pair, maps rays of frame a to rays of frame b;
    residuals: per pair (M_k,) pixel distances in frame b between the match and K R K^-1 x_a.
    """

    focal: float
    rotations: np.ndarray
    residuals: tuple[np.ndarray, ...]


def _rays(uv: np.ndarray, focal: float, centre: np.ndarray) -> np.ndarray:
    d = np.concatenate([(uv - centre) / focal, np.ones((len(uv), 1))], axis=1)
    return d / np.linalg.norm(d, axis=1, keepdims=True)


def _wahba(a: np.ndarray, b: np.ndarray, w: np.ndarray) -> np.ndarray:
    """Rotation R minimising sum w |R a - b|^2 (rays (M, 3)); Kabsch via SVD."""
    U, _, Vt = np.linalg.svd((b * w[:, None]).T @ a)
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt))])
    return U @ D @ Vt


def rotation_residuals(R: np.ndarray, ua: np.ndarray, ub: np.ndarray, focal: float, centre: np.ndarray) -> np.ndarray:
    """(M,) pixel distances between ub and ua mapped by K R K^-1 (focal, principal point `centre`)."""
    r = _rays(ua, focal, centre) @ R.T
    z = np.where(r[:, 2] > 1e-6, r[:, 2], 1e-6)  # rays turned behind the camera: huge residual, as they should
    uv = r[:, :2] / z[:, None] * focal + centre
    return np.linalg.norm(uv - ub, axis=1)


def fit_rotation_only(matches: list[tuple[np.ndarray, np.ndarray]], width: int, height: int,
                      focal: float | None = None, huber_px: float = 1.0) -> RotationFit:
    """Fit x_b ~ K R_k K^-1 x_a to the matches (ua (M, 2), ub (M, 2)) of each pair k: a camera that only
    rotates (about its centre), one unknown focal shared by the pairs (or the given one), principal point
    at the image centre. What a pan cannot explain is parallax, i.e. camera translation.

    The focal is scanned on a log grid (0.25-4 x the long side, then refined around the best); at each
    focal every pair's rotation is the weighted Wahba solution with Huber weights (a few reweightings), and
    the score is the median residual over all matches. Points are matched pixels in one convention
    (the centre is (width/2, height/2) in the matches' own pixel convention: pass consistent coordinates).
    """
    centre = np.array([width / 2.0, height / 2.0])
    long_side = float(max(width, height))
    matches = [(np.asarray(a, np.float64), np.asarray(b, np.float64)) for a, b in matches if len(a) >= 3]
    if not matches:
        raise ValueError("fit_rotation_only needs at least one pair with 3 or more matches")

    def at_focal(f: float) -> tuple[float, list[np.ndarray], list[np.ndarray]]:
        rots, res = [], []
        for ua, ub in matches:
            ra, rb = _rays(ua, f, centre), _rays(ub, f, centre)
            w = np.ones(len(ua))
            for _ in range(3):
                R = _wahba(ra, rb, w)
                e = rotation_residuals(R, ua, ub, f, centre)
                w = np.minimum(1.0, huber_px / np.maximum(e, 1e-9))
            rots.append(R)
            res.append(e)
        return float(np.median(np.concatenate(res))), rots, res

    if focal is not None:
        _, rots, res = at_focal(float(focal))
        return RotationFit(float(focal), np.array(rots), tuple(res))
    grid = long_side * np.geomspace(0.25, 4.0, 25)
    k = int(np.argmin([at_focal(f)[0] for f in grid]))
    fine = np.geomspace(grid[max(k - 1, 0)], grid[min(k + 1, len(grid) - 1)], 13)
    best_focal, (_, rots, res) = min(((float(f), at_focal(f)) for f in fine), key=lambda fr: fr[1][0])
    return RotationFit(best_focal, np.array(rots), tuple(res))
