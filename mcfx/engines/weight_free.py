"""The weight-free depth engine: image-guided completion of D_pp plus a standing-person prior.

Why: without the paper's network, D_pp alone has holes exactly where the interesting content is (people,
the ring around them, depth edges). Nearest-valid fill or inpainting paints each person with the wall
behind. This engine instead

1. fits the floor plane once for the whole clip (`prepare`, from a sample of its frames; otherwise once
   per `predict` batch), in world coordinates: RANSAC with the normal near the cameras' "up", on the SfM
   points when they hold a floor, else on back-projected confident D_pp of the lower image (biased on
   grazing floors). One floor per clip keeps a person's depth from jumping between batches;
2. moves the people mask's outline onto the image's colour edges (`snap_to_edges`, a random walker in a
   band of 1.6% of the long side inside and 0.4% outside the outline): a detector's mask spills a few
   pixels onto the background, and every spilled pixel would otherwise carry the person's depth (a halo);
   the depth discontinuities of steps 3-4 then sit on the image edges;
3. gives every person instance (connected component of the people mask) a depth prior: the ray through
   the person's lowest visible pixel (ground contact) meets the floor, and the person is an upright plane
   through that point, facing the camera. Hidden contacts fall back: feet below the image's bottom edge
   -> the floor where their soles are, two torso lengths below the hips when the keypoints show the torso
   (at most the floor at the bottom row, an upper bound); furniture just below -> between the object's depth (a
   lower bound) and the floor seen on the mask's bottom row (an upper one); another person just below ->
   that person's depth (a lower bound); no floor -> the nearest confident environment depth around the
   person's bottom. People who are in fact static (most of their pixels with D_pp and high C_ep, and that
   D_pp consistent with those geometric bounds) keep their parallax depth instead;
4. solves an edge-aware weighted least squares (colourisation-style) problem in log depth: data = D_pp with
   weight C (dropped in a ring around people, where real D_pp is wrong: flow halos, background the walker
   covers in the source frames), person priors, other frames' D_pp moved into this frame with the poses
   where the frame has none of its own (`FrameInputs.borrowed_depth`: frames in which the walker stood
   elsewhere measured the background right next to where he stands now), SfM points, and the floor in
   background holes enclosed by people; smoothness = image-affinity weighted differences between 4-neighbours, cut across person
   boundaries so people and background do not bleed into each other. Solved coarse-to-fine: a direct solve
   at 1/4 resolution, then Jacobi-scaled conjugate gradients at full resolution from that start.

Output: (H, W) float32 camera z in the solve's scene units, every pixel > 0.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Sequence

import cv2
import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla
from scipy import ndimage

from mcfx.engines.base import FrameInputs
from mcfx.engines.baselines import fallback_depth
from mcfx.geometry import Camera, transform_points
from mcfx.parallel import map_ordered, single_threaded_libraries
from mcfx.people.refine import SnapParams, snapped_mask
from mcfx.progress import Progress


# --------------------------------------------------------------------------------------------- floor plane
@dataclass(frozen=True)
class Plane:
    """Plane n . X + d = 0 with unit normal n (3,); the side the cameras are on has n . X + d > 0."""

    normal: np.ndarray
    offset: float

    def in_camera(self, camera: Camera) -> "Plane":
        """The same plane in this camera's coordinates."""
        c2w = camera.cam_to_world
        n_c = c2w[:3, :3].T @ self.normal
        d_c = float(self.normal @ c2w[:3, 3] + self.offset)
        return Plane(n_c, d_c)

    def distance(self, points: np.ndarray) -> np.ndarray:
        """Signed distance of points (..., 3)."""
        return points @ self.normal + self.offset


def fit_floor_plane(
    points_world: np.ndarray,
    up_world: np.ndarray,
    camera_centers: np.ndarray,
    *,
    max_tilt_deg: float = 35.0,
    threshold: float | None = None,
    iterations: int = 300,
    min_inlier_fraction: float = 0.08,
    seed: int = 0,
) -> Plane | None:
    """RANSAC floor plane from world points.

    points_world: (N, 3); up_world: (3,) unit "up" of the cameras (minus their mean image-down axis);
    camera_centers: (F, 3). Candidates must have a normal within max_tilt_deg of up and every camera above
    them. threshold: inlier distance in scene units (default 1% of the points' median distance from the
    cameras). Returns the plane refit by least squares on the inliers, or None when no plane qualifies.
    """
    pts = np.asarray(points_world, np.float64)
    if len(pts) < 30:
        return None
    rng = np.random.default_rng(seed)
    scale = float(np.median(np.linalg.norm(pts - camera_centers.mean(axis=0), axis=1)))
    tau = threshold if threshold is not None else 0.01 * scale
    cos_tilt = np.cos(np.deg2rad(max_tilt_deg))
    idx = rng.integers(0, len(pts), size=(iterations, 3))
    a, b, c = pts[idx[:, 0]], pts[idx[:, 1]], pts[idx[:, 2]]
    n = np.cross(b - a, c - a)
    norm = np.linalg.norm(n, axis=1)
    ok = norm > 1e-12
    n = n[ok] / norm[ok, None]
    a = a[ok]
    n *= np.sign(n @ up_world)[:, None] + (n @ up_world == 0)[:, None]
    d = -np.einsum("ij,ij->i", n, a)
    keep = (n @ up_world) >= cos_tilt
    keep &= np.all(camera_centers @ n.T + d > tau, axis=0)
    if not keep.any():
        return None
    n, d = n[keep], d[keep]
    counts = (np.abs(pts @ n.T + d) < tau).sum(axis=0)
    best = int(np.argmax(counts))
    if counts[best] < min_inlier_fraction * len(pts):
        return None
    inl = np.abs(pts @ n[best] + d[best]) < tau
    for _ in range(2):  # least-squares refits on the inliers
        q = pts[inl]
        centroid = q.mean(axis=0)
        normal = np.linalg.svd(q - centroid, full_matrices=False)[2][-1]
        if normal @ up_world < 0:
            normal = -normal
        off = -float(normal @ centroid)
        inl = np.abs(pts @ normal + off) < tau
        if inl.sum() < 3:
            return None
    if normal @ up_world < cos_tilt or np.any(camera_centers @ normal + off <= 0):
        return None
    return Plane(normal, off)


def floor_from_points(
    points_world: np.ndarray, cameras: Sequence[Camera], max_tilt_deg: float = 35.0, seed: int = 0
) -> Plane | None:
    """The floor plane of a whole clip from its SfM points (N, 3) and cameras: pass it to
    ``GeometricEngine(floor_plane=...)`` so every batch of frames uses the same floor."""
    cams = [c for c in cameras if c is not None]
    if not cams:
        return None
    up = -np.mean([c.cam_to_world[:3, 1] for c in cams], axis=0)
    up /= max(np.linalg.norm(up), 1e-12)
    centers = np.array([c.center for c in cams])
    return fit_floor_plane(np.asarray(points_world, np.float64), up, centers, max_tilt_deg=max_tilt_deg, seed=seed)


def _bool_mask(f: FrameInputs) -> FrameInputs:
    return f if f.human_mask.dtype == bool else dataclasses.replace(f, human_mask=f.human_mask > 0)


# --------------------------------------------------------------------------------------------- WLS solve
def _edge_weights(image: np.ndarray, labels: np.ndarray, sigma: float, cut: float) -> tuple[np.ndarray, np.ndarray]:
    """Affinities of horizontal (H, W-1) and vertical (H-1, W) neighbours from colour and label changes."""
    img = image.astype(np.float32) / 255.0
    dx = np.sum((img[:, 1:] - img[:, :-1]) ** 2, axis=-1)
    dy = np.sum((img[1:] - img[:-1]) ** 2, axis=-1)
    ax = np.exp(-dx / (2 * sigma**2)) + 1e-3
    ay = np.exp(-dy / (2 * sigma**2)) + 1e-3
    ax = np.where(labels[:, 1:] != labels[:, :-1], ax * cut, ax)
    ay = np.where(labels[1:] != labels[:-1], ay * cut, ay)
    return ax, ay


def _system(weights: np.ndarray, ax: np.ndarray, ay: np.ndarray, smoothness: float) -> sp.csr_matrix:
    """(W + smoothness * L) as a sparse (N, N) matrix for an (H, W) grid."""
    h, w = weights.shape
    n = h * w
    hx = np.zeros((h, w))
    hx[:, :-1] = ax
    hy = np.zeros((h, w))
    hy[:-1] = ay
    hx, hy = smoothness * hx.ravel(), smoothness * hy.ravel()
    diag = weights.ravel().astype(np.float64) + hx + hy
    diag[1:] += hx[:-1]
    diag[w:] += hy[:-w]
    return sp.diags(
        [diag, -hx[:-1], -hx[:-1], -hy[:-w], -hy[:-w]], [0, 1, -1, w, -w], shape=(n, n), format="csr"
    )


def _label_aware_start(
    y: np.ndarray, wts: np.ndarray, labels: np.ndarray, x_coarse: np.ndarray | None, band: int
) -> np.ndarray:
    """CG start (N,): the coarse solution, except near label boundaries, where coarse blocks mix people and
    background (and thin background gaps vanish): there, the nearest data value of the same kind
    (environment from environment, people from people)."""
    h, w = y.shape
    start = np.empty((h, w))
    have = wts > 0
    for group in (labels == 0, labels != 0):
        src = have & group
        if not group.any():
            continue
        if not src.any():
            src = have
        _, (iy, ix) = ndimage.distance_transform_edt(~src, return_indices=True)
        start[group] = y[iy, ix][group]
    if x_coarse is None:
        return start.ravel()
    edge = np.zeros((h, w), np.uint8)
    edge[:, 1:] |= labels[:, 1:] != labels[:, :-1]
    edge[1:] |= labels[1:] != labels[:-1]
    near = cv2.dilate(edge, np.ones((2 * band + 1, 2 * band + 1), np.uint8)).astype(bool)
    return np.where(near.ravel(), start.ravel(), x_coarse)


def wls_complete(
    log_data: np.ndarray,
    weights: np.ndarray,
    image: np.ndarray,
    labels: np.ndarray,
    *,
    smoothness: float = 1.0,
    sigma: float = 0.06,
    cut: float = 1e-4,
    coarse: int = 4,
    tol: float = 1e-4,
    max_iter: int = 500,
    start: np.ndarray | None = None,
    edges: tuple[np.ndarray, np.ndarray] | None = None,
) -> np.ndarray:
    """Edge-aware weighted least squares: argmin_x sum w (x - y)^2 + smoothness * sum a_pq (x_p - x_q)^2.

    log_data: (H, W) y (any value where weights == 0); weights: (H, W) >= 0, not all zero;
    image: (H, W, 3) uint8 guide; labels: (H, W) int, edges between different labels get affinity * cut.
    Coarse-to-fine: exact solve at 1/coarse resolution, then Jacobi-preconditioned CG at full resolution;
    start: (H, W) a previous solution to start CG from instead (skips the coarse level).
    edges: the affinities `_edge_weights(image, labels, sigma, cut)` when already known (a second solve of
    the same frame with other data).
    Returns x (H, W) float64.
    """
    h, w = weights.shape
    wts = weights.astype(np.float64)
    y = np.where(wts > 0, log_data, 0.0).astype(np.float64)
    if not (wts > 0).any():
        raise ValueError("wls_complete needs at least one pixel with positive weight")
    x0 = None
    if start is None and coarse > 1 and min(h, w) >= 8 * coarse:
        hc, wc = h // coarse, w // coarse
        crop = (slice(0, hc * coarse), slice(0, wc * coarse))
        blk = lambda a: a[crop].reshape(hc, coarse, wc, coarse).sum(axis=(1, 3))  # noqa: E731
        wc_ = blk(wts)
        yc = np.where(wc_ > 0, blk(wts * y) / np.maximum(wc_, 1e-12), 0.0)
        img_c = cv2.resize(image[crop], (wc, hc), interpolation=cv2.INTER_AREA)
        lab_c = labels[crop][coarse // 2 :: coarse, coarse // 2 :: coarse][:hc, :wc]
        if (wc_ > 0).any():
            axc, ayc = _edge_weights(img_c, lab_c, sigma, cut)
            A = _system(wc_, axc, ayc, smoothness)
            xc = spla.spsolve(A.tocsc(), (wc_ * yc).ravel()).reshape(hc, wc)
            x0 = cv2.resize(xc.astype(np.float32), (wc * coarse, hc * coarse), interpolation=cv2.INTER_LINEAR)
            x0 = cv2.copyMakeBorder(x0, 0, h - hc * coarse, 0, w - wc * coarse, cv2.BORDER_REPLICATE)
            x0 = x0.astype(np.float64).ravel()
    ax, ay = edges if edges is not None else _edge_weights(image, labels, sigma, cut)
    A = _system(wts, ax, ay, smoothness)
    b = (wts * y).ravel()
    x0 = start.ravel() if start is not None else _label_aware_start(y, wts, labels, x0, band=2 * max(coarse, 1))
    # Symmetric Jacobi scaling, so the stopping test is relative to each pixel's own coupling: weakly
    # connected regions (a thin gap between legs, lost at the coarse level) must converge too.
    s = 1.0 / np.sqrt(A.diagonal())
    rows = np.repeat(np.arange(A.shape[0]), np.diff(A.indptr))
    As = sp.csr_matrix((A.data * s[rows] * s[A.indices], A.indices, A.indptr), shape=A.shape)
    xs, _ = spla.cg(As, s * b, x0=x0 / s, rtol=tol, maxiter=max_iter)
    return (s * xs).reshape(h, w)


# --------------------------------------------------------------------------------------------- people
def _human_parallax(f: FrameInputs) -> np.ndarray:
    """D_pp on people before masking (H, W): FrameInputs.human_parallax_depth, else what D_pp has there."""
    src = f.human_parallax_depth if f.human_parallax_depth is not None else f.parallax_depth
    d = np.nan_to_num(np.asarray(src, np.float64))
    return np.where(f.human_mask & (d > 0), d, 0.0)


@dataclass(frozen=True)
class PersonPrior:
    """What the engine decided for one person instance in one frame (for reports and tests)."""

    label: int
    pixels: int
    kind: str  # "contact", "too_tall", "static", "occluded_object", "occluded_person", "border", "nearest_env", "none"
    depth: float  # depth at the contact/anchor pixel (median D_pp for "static", 0 for "none")
    height: float = float("nan")  # height above the floor of the top pixel, for "contact" people
    torso_px: float = float("nan")  # rows from the shoulders to the hips (keypoint labels), where both show


def _torso_span(keypoints: np.ndarray | None, ys: np.ndarray, xs: np.ndarray, min_px: int = 3) -> tuple[float, float]:
    """(shoulder row, hip row) of a person instance (pixels ys, xs): the median row of its shoulder labels and
    that of its hip labels in the keypoint label map (`people.keypoints`: labels 6/7 and 12/13); NaN, NaN where
    either shows on fewer than `min_px` pixels or the hips are not 2 rows or more below the shoulders.
    Why: a person whose feet are below the image has their soles a body proportion of the torso's length below
    the hips (`GeometricParams.leg_ratio`), whatever their size and whichever way they face."""
    if keypoints is None:
        return float("nan"), float("nan")
    lab = keypoints[ys, xs]
    shoulders, hips = ys[(lab == 6) | (lab == 7)], ys[(lab == 12) | (lab == 13)]
    if len(shoulders) < min_px or len(hips) < min_px:
        return float("nan"), float("nan")
    top, bottom = float(np.median(shoulders)), float(np.median(hips))
    return (top, bottom) if bottom - top >= 2 else (float("nan"), float("nan"))


def _contact_from_height(
    K: np.ndarray, floor_c: Plane, u: float, v: float, height: float, z_max: float
) -> np.ndarray | None:
    """Ground contact (3,) (camera coords) of an upright person whose top pixel (u, v) is `height` above the
    floor, or None where that is ill-conditioned (head ray nearly parallel to the floor, head near camera
    height) or beyond z_max (the floor at the image's bottom row, an upper bound)."""
    r = _rays(K, np.array([u]), np.array([v]))[0]
    rise = float(r @ floor_c.normal)  # height gained per unit of depth along the head ray
    above = height - floor_c.offset  # head height minus camera height
    if abs(rise) < 0.05 or abs(above) < 0.15 * floor_c.offset or rise * above <= 0:
        return None
    head = r * (above / rise)
    contact = head - height * floor_c.normal
    if not (0 < contact[2] <= z_max):
        return None
    return contact


def _static_agrees(kind: str, z_parallax: float, z_anchor: float, tolerance: float) -> bool:
    """May a person's median parallax depth be trusted, given the geometric anchor of their instance?

    Someone walking along the epipolar lines passes the C_ep test with a wrong depth, so D_pp must also be
    consistent with the geometry: equal to a seen ground contact, not beyond the floor at the image's bottom
    row when the feet are cut off (an upper bound), not in front of an occluder (a lower bound).
    """
    if not np.isfinite(z_anchor) or z_anchor <= 0:
        return True
    ratio = z_parallax / z_anchor
    if kind == "contact":
        return abs(np.log(ratio)) < np.log(1 + tolerance)
    if kind == "border":
        return ratio < 1 + tolerance
    if kind in ("occluded_object", "occluded_person"):
        return ratio > 1 - tolerance
    return True


def _rays(K: np.ndarray, u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Camera rays (..., 3) with z = 1 through pixels (u, v)."""
    return np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(u)], axis=-1)


def _ray_plane_depth(rays: np.ndarray, plane: Plane) -> np.ndarray:
    """z (=t for z-normalised rays) where rays from the camera centre meet the plane (camera coords); NaN if not in front."""
    den = rays @ plane.normal
    with np.errstate(divide="ignore", invalid="ignore"):
        t = -plane.offset / den
    return np.where((den < -1e-9) & (t > 0), t, np.nan)


def _upright_plane_depth(K: np.ndarray, contact: np.ndarray, floor_c: Plane, u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Depth (N,) of pixels (u, v) on the vertical plane through contact (3,) facing the camera."""
    horiz = contact - (contact @ floor_c.normal) * floor_c.normal
    m = horiz / max(np.linalg.norm(horiz), 1e-12)
    r = _rays(K, u, v)
    den = r @ m
    depth = (m @ contact) / np.maximum(den, 1e-6)
    # rays nearly parallel to the plane (grazing) would blow up: cap at a few times the contact depth
    return np.clip(depth, 0.5 * contact[2], 3.0 * contact[2])


@dataclass(frozen=True)
class GeometricParams:
    """Knobs of the weight-free engine (defaults tuned on the synthetic clips at 512x288)."""

    smoothness: float = 1.0  # WLS smoothness relative to a confidence-1 data pixel
    sigma: float = 0.06  # colour difference (RGB in [0, 1]) at which affinity falls to exp(-1/2)
    cut: float = 1e-4  # affinity factor across person boundaries (small: env holes must not take people's depth)
    enclosed_floor_weight: float = 0.1  # floor-plane prior in env holes that touch no env data
    min_confidence: float = 0.05  # D_pp pixels below this confidence are ignored
    ring: float = 0.03  # width of the dropped ring around people, fraction of the long image side (halos + cover)
    ring_readmit: float = 0.2  # ring D_pp within this (log) of the first solve's fill is used in a second one
    person_weight: float = 4.0  # data weight of the person prior
    sparse_weight: float = 0.5  # data weight of projected SfM points on pixels without D_pp
    static_cep: float = 0.7  # median C_ep on a person above which they count as static ...
    static_coverage: float = 0.5  # ... if this fraction of their pixels has D_pp
    static_agreement: float = 0.25  # ... and that D_pp is within this of the ground-contact depth (if seen)
    height_prior: bool = True  # feet below the image: use the height of people seen standing in the batch
    height_blend: float = 0.5  # log-depth weight of that height estimate against the bottom-row floor bound
    max_height_ratio: float = 1.3  # a "contact" whose top pixel stands higher than this x the clip's people
    # (`clip_height`) is re-anchored with its top at their height ("too_tall"; 0: off). Seen-standing people
    # came out 0.82-1.21 x; every sighting above 1.3 on the tune half was placed over 2 (log) too far
    leg_ratio: float = 2.0  # feet below the image, hips and shoulders in view: the soles this many torso
    # lengths (shoulder row to hip row) below the hips, on the floor; the height prior only when the torso is
    # not seen (0: off; swept 1.6-2.2 on the tune members with people cut off, docs/depth_engines.md)
    occluder_tolerance: float = 0.1  # environment below the feet this much closer than the floor = occluder
    occluded_blend: float = 0.5  # feet behind an object: the contact this far (log) from the object's depth
    # towards the floor on the mask's bottom row (0: at the object, a lower bound) ...
    occluded_max_ratio: float = 4.0  # ... where that floor is at most this many times deeper (a usable bound)
    borrow_weight: float = 0.5  # data weight of other frames' D_pp (`FrameInputs.borrowed_depth`) on environment
    # pixels without data of their own (0: not borrowed)
    min_person_pixels: int = 30
    floor_tilt_deg: float = 35.0
    coarse: int = 4
    snap_inner: float = 0.016  # people outlines move onto colour edges (`snap_to_edges`): up to this far in ...
    snap_outer: float = 0.004  # ... and out (fractions of the long image side; 0 and 0: the masks as given) ...
    snap_prior: float = 0.02  # ... with this pull of the given mask where the colours say nothing ...
    snap_margin: float = 0.2  # ... and a pixel changing side only where its person-ness is this far from 0.5


class GeometricEngine:
    """Weight-free DepthEngine (see module docstring).

    floor_plane: a known world floor plane (e.g. `floor_from_points` over the clip's SfM model) to use
    instead of fitting one per `predict` batch; `prepare` fits one (and the people's typical height)
    from a sample of the clip's frames. After each call, `last_floor` and `last_priors` (per
    frame, one PersonPrior per person instance) say what was used, for reports and tests. threads: frames
    of one `predict` call solved side by side (`mcfx.parallel`; the depth does not depend on it).
    """

    name = "geometric"

    def __init__(
        self,
        params: GeometricParams | None = None,
        floor_plane: Plane | None = None,
        progress: Progress | None = None,
        threads: int = 1,
    ) -> None:
        self.params = params or GeometricParams()
        self.threads = threads
        self.floor_plane = floor_plane
        self.progress = progress or Progress(quiet=True)
        self.last_priors: list[list[PersonPrior]] = []
        self.last_floor: Plane | None = None
        self.last_person_height: float | None = None
        self.clip_person_height: float | None = None
        self.prepared = False

    def prepare(self, frames: Sequence[FrameInputs]) -> None:
        """Fit the floor and the typical person height once from a sample of the clip's frames; every later
        `predict` uses them, so a person's depth does not jump where one batch's floor differs from the next."""
        frames = [_bool_mask(f) for f in frames]
        if self.floor_plane is None:
            self.floor_plane = self.fit_floor(frames)
        self.clip_person_height = self.clip_height(frames, self.floor_plane)
        self.prepared = True

    # ---- floor
    def fit_floor(self, frames: Sequence[FrameInputs], samples_per_frame: int = 2000, seed: int = 0) -> Plane | None:
        """World floor plane of a batch: from the SfM points when they hold one (accurate, triangulated over
        many views), else from the confident lower-image D_pp of all frames (dense, but flow on a floor
        seen at a grazing angle is biased)."""
        rng = np.random.default_rng(seed)
        dense, sparse, downs, centers = [], [], [], []
        for f in frames:
            cam = f.camera
            c2w = cam.cam_to_world
            downs.append(c2w[:3, 1])
            centers.append(cam.center)
            h, w = f.parallax_depth.shape
            ok = (f.parallax_depth > 0) & (f.confidence >= 0.3) & ~f.human_mask
            ok[: h // 3] = False  # the floor is in the lower part of a roughly upright view
            ys, xs = np.nonzero(ok)
            if len(ys):
                pick = rng.choice(len(ys), size=min(samples_per_frame, len(ys)), replace=False)
                ys, xs = ys[pick], xs[pick]
                z = f.parallax_depth[ys, xs].astype(np.float64)
                pc = _rays(cam.K, xs.astype(np.float64), ys.astype(np.float64)) * z[:, None]
                dense.append(transform_points(c2w, pc))
            if len(f.sparse_points):
                sparse.append(np.asarray(f.sparse_points, np.float64))
        up = -np.mean(downs, axis=0)
        up /= max(np.linalg.norm(up), 1e-12)
        fit = lambda pts: fit_floor_plane(  # noqa: E731
            np.unique(np.concatenate(pts), axis=0), up, np.array(centers),
            max_tilt_deg=self.params.floor_tilt_deg, seed=seed,
        )
        if sparse and sum(len(q) for q in sparse) >= 100:
            plane = fit(sparse)
            if plane is not None:
                return plane
        return fit(dense) if dense else None

    # ---- people
    def _person_priors(
        self, f: FrameInputs, floor: Plane | None, env_valid: np.ndarray, ring_px: int,
        person_height: float | None = None,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, list[PersonPrior]]:
        """Prior log depth (H, W), its weight (H, W), instance labels (H, W), one PersonPrior per instance."""
        p = self.params
        h, w = f.human_mask.shape
        n_lab, labels = cv2.connectedComponents(f.human_mask.astype(np.uint8), connectivity=8)
        human_dpp = _human_parallax(f)
        prior = np.zeros((h, w))
        weight = np.zeros((h, w))
        report: list[PersonPrior] = []
        floor_c = floor.in_camera(f.camera) if floor is not None else None
        K = f.camera.K
        dpp = f.parallax_depth
        # front-most first (lowest bottom row), so a person behind can use the one in front as a bound
        objs = ndimage.find_objects(labels)
        order = sorted(range(1, n_lab), key=lambda k: -objs[k - 1][0].stop)
        anchored: dict[int, float] = {}
        for k in order:
            sl = objs[k - 1]
            comp = labels[sl] == k
            ys, xs = np.nonzero(comp)
            ys, xs = ys + sl[0].start, xs + sl[1].start
            if len(ys) < p.min_person_pixels:
                report.append(PersonPrior(k, len(ys), "none", 0.0))
                continue
            # people who are in fact static (epipolar-consistent D_pp on most of them) are candidates for
            # keeping their parallax depth; decided below, once the geometric anchor is known
            static_dpp = np.nan
            if f.epipolar_confidence is not None:
                has = human_dpp[ys, xs] > 0
                if has.mean() >= p.static_coverage and np.median(f.epipolar_confidence[ys, xs]) >= p.static_cep:
                    static_dpp = float(np.median(human_dpp[ys, xs][has]))
            shoulder_row, hip_row = _torso_span(f.keypoints_img, ys, xs)
            torso_px = hip_row - shoulder_row
            bottom = int(ys.max())
            foot = ys >= bottom - 2
            u_c = float(np.median(xs[foot]))
            u_lo, u_hi = int(xs[foot].min()), int(xs[foot].max())
            # what lies just below the feet?
            # (environment data starts beyond the dropped ring around people)
            r0, r1 = bottom + 1, min(h, bottom + 1 + ring_px + max(4, h // 30))
            c0, c1 = max(0, u_lo - 2), min(w, u_hi + 3)
            below_lab = labels[r0:r1, c0:c1]
            below_env = env_valid[r0:r1, c0:c1]
            # the first row with data below the feet: the occluder's edge nearest the person (its tightest bound)
            rows_with = np.flatnonzero(below_env.any(axis=1))
            z_below = float(np.median(dpp[r0 + rows_with[0], c0:c1][below_env[rows_with[0]]])) if len(rows_with) else np.nan
            kind, z_anchor = "none", np.nan
            if bottom >= h - 2:
                kind = "border"
            elif below_lab.size and np.mean((below_lab != 0) & (below_lab != k)) > 0.3:
                kind = "occluded_person"
            if floor_c is not None and kind == "none":
                z_floor = float(_ray_plane_depth(_rays(K, np.array([u_c]), np.array([bottom + 0.5])), floor_c)[0])
                if np.isfinite(z_floor):
                    if np.isfinite(z_below):
                        # the floor seen just below: compare like with like (same pixels)
                        vb, ub = np.nonzero(below_env)
                        zf_b = _ray_plane_depth(_rays(K, (ub + c0).astype(float), (vb + r0).astype(float)), floor_c)
                        zf_b = float(np.nanmedian(zf_b)) if np.isfinite(zf_b).any() else np.nan
                        if np.isfinite(zf_b) and z_below < (1 - p.occluder_tolerance) * zf_b:
                            kind, z_anchor = "occluded_object", z_below
                    if kind == "none":
                        kind, z_anchor = "contact", z_floor
            contact = None
            if kind == "border" and floor_c is not None:
                # feet below the frame: the floor at the bottom row is an upper bound on the contact depth
                z_anchor = float(_ray_plane_depth(_rays(K, np.array([u_c]), np.array([h - 0.5])), floor_c)[0])
                top = int(ys.min())
                feet_row = hip_row + p.leg_ratio * torso_px if p.leg_ratio > 0 else float("nan")
                if np.isfinite(feet_row) and np.isfinite(z_anchor):
                    # hips and shoulders in view: the soles lie leg_ratio torso lengths below the hips, on the
                    # floor (a body proportion, the same for people of every size, unlike the torso's length)
                    if feet_row > h - 0.5:
                        ray = _rays(K, np.array([u_c]), np.array([feet_row]))
                        z_feet = float(_ray_plane_depth(ray, floor_c)[0])
                        if np.isfinite(z_feet) and 0 < z_feet < z_anchor:
                            z_anchor, contact = z_feet, ray[0] * z_feet
                elif person_height is not None and top > 0 and np.isfinite(z_anchor):
                    # the head is in view: a person as tall as those whose feet were seen in this batch
                    u_t = float(np.median(xs[ys <= top + 1]))
                    contact = _contact_from_height(K, floor_c, u_t, top - 0.5, person_height, z_anchor)
                    if contact is not None:
                        # the height of one instance is uncertain (a component can hold several people):
                        # settle between it and the bound, in log depth
                        z_h = float(contact[2])
                        z_mix = float(np.exp((1 - p.height_blend) * np.log(z_anchor) + p.height_blend * np.log(z_h)))
                        contact = contact * (z_mix / z_h)
                        z_anchor = z_mix
            if kind == "occluded_object" and p.occluded_blend > 0 and z_below < z_floor <= p.occluded_max_ratio * z_below:
                # feet behind an object: they stand on the floor beyond it (z_below, a lower bound) and project
                # below the mask's bottom row, so nearer than the floor seen on that row (z_floor, an upper bound)
                z_anchor = float(np.exp((1 - p.occluded_blend) * np.log(z_below) + p.occluded_blend * np.log(z_floor)))
            if kind == "occluded_person":
                front = [anchored[j] for j in np.unique(below_lab) if j != 0 and j != k and j in anchored]
                z_anchor = max(front) if front else z_below
            if kind == "occluded_object" and not np.isfinite(z_anchor):
                z_anchor = z_below
            if np.isfinite(static_dpp) and _static_agrees(kind, static_dpp, z_anchor, p.static_agreement):
                report.append(PersonPrior(k, len(ys), "static", static_dpp))
                continue
            if not np.isfinite(z_anchor) or z_anchor <= 0:
                # last resort: the confident environment depth around the person's bottom third
                z_env = self._depth_around(comp, sl, env_valid, dpp, ring_px,
                                           from_row=bottom - (bottom - sl[0].start) // 3)
                if np.isfinite(z_env):
                    kind, z_anchor = "nearest_env", z_env
                else:
                    report.append(PersonPrior(k, len(ys), "none", 0.0))
                    continue
            height = float("nan")
            if floor_c is not None:
                if contact is None:
                    contact = _rays(K, np.array([u_c]), np.array([bottom + 0.5]))[0] * z_anchor
                z = _upright_plane_depth(K, contact, floor_c, xs.astype(float), ys.astype(float))
                if kind == "contact":
                    top = ys == ys.min()
                    head = _rays(K, xs[top].astype(float), ys[top] - 0.5) * z[top][:, None]
                    height = float(np.median(floor_c.distance(head)))
                    if person_height is not None and p.max_height_ratio > 0 \
                            and height > p.max_height_ratio * person_height:
                        # nobody is that tall: the instance does not stand on the floor at its bottom row (a
                        # body part whose feet are hidden or masked apart, the bottom near the horizon); the
                        # feet are lower in the image, so nearer. Its top at the clip's height where that is
                        # well conditioned, else no farther than the scene around it (what it stands in front of)
                        u_t = float(np.median(xs[top]))
                        lifted = _contact_from_height(K, floor_c, u_t, float(ys.min()) - 0.5, person_height, z_anchor)
                        if lifted is None:
                            z_around = self._depth_around(comp, sl, env_valid, dpp, ring_px)
                            if np.isfinite(z_around) and z_around < z_anchor:
                                lifted = contact * (z_around / z_anchor)
                        if lifted is not None:
                            kind, contact, z_anchor = "too_tall", lifted, float(lifted[2])
                            z = _upright_plane_depth(K, contact, floor_c, xs.astype(float), ys.astype(float))
            else:  # no floor: a fronto-parallel plane at the anchor depth
                z = np.full(len(ys), z_anchor)
            prior[ys, xs] = np.log(z)
            weight[ys, xs] = p.person_weight
            anchored[k] = float(z_anchor)
            report.append(PersonPrior(k, len(ys), kind, float(z_anchor), height, torso_px))
        return prior, weight, labels, sorted(report, key=lambda r: r.label)

    @staticmethod
    def _depth_around(comp: np.ndarray, sl: tuple[slice, slice], env_valid: np.ndarray, dpp: np.ndarray,
                      ring_px: int, from_row: int = 0) -> float:
        """Median usable environment depth within ring_px + 8 px of a person instance (`comp`, the instance's
        mask over the box `sl`), beyond the dropped ring (no usable data lies nearer), from image row
        `from_row` down; NaN where there is none."""
        h, w = env_valid.shape
        r = ring_px + 8
        y0, y1 = max(0, sl[0].start - r), min(h, sl[0].stop + r)
        x0, x1 = max(0, sl[1].start - r), min(w, sl[1].stop + r)
        inst = np.zeros((y1 - y0, x1 - x0), np.uint8)
        inst[sl[0].start - y0:sl[0].stop - y0, sl[1].start - x0:sl[1].stop - x0] = comp
        near = cv2.dilate(inst, np.ones((2 * r + 1,) * 2, np.uint8)).astype(bool) & env_valid[y0:y1, x0:x1]
        near[: max(0, from_row - y0)] = False
        return float(np.median(dpp[y0:y1, x0:x1][near])) if near.any() else float("nan")

    # ---- one frame
    def _environment(self, f: FrameInputs) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, int]:
        """(D_pp float64, C, has D_pp, usable environment D_pp (outside the ring), ring width px) for a frame."""
        p = self.params
        h, w = f.parallax_depth.shape
        dpp = f.parallax_depth.astype(np.float64)
        conf = np.clip(np.nan_to_num(f.confidence.astype(np.float64)), 0, 1)
        has = np.isfinite(dpp) & (dpp > 0)
        ring_px = max(1, int(round(p.ring * max(h, w))))
        near_people = cv2.dilate(f.human_mask.astype(np.uint8), np.ones((2 * ring_px + 1,) * 2, np.uint8)).astype(bool)
        env_valid = has & ~near_people & (conf >= p.min_confidence)
        return dpp, conf, has, env_valid, ring_px

    def _snapped(self, f: FrameInputs) -> FrameInputs:
        """f with its people mask's outline on the image's colour edges (`snap_to_edges`)."""
        p = self.params
        if p.snap_inner <= 0 and p.snap_outer <= 0:
            return f
        snap = SnapParams(inner=p.snap_inner, outer=p.snap_outer, prior=p.snap_prior, margin=p.snap_margin,
                          sigma=p.sigma)
        return dataclasses.replace(f, human_mask=snapped_mask(f.image, f.human_mask, snap))

    def borrow_exclusion_px(self, shape: tuple[int, int]) -> int | None:
        """How far from people another frame's D_pp must lie to be borrowed (`FrameInputs.borrowed_depth`):
        this engine's ring, in px at this frame size; None when the engine does not borrow."""
        if self.params.borrow_weight <= 0:
            return None
        return max(1, int(round(self.params.ring * max(shape))))

    def borrow_wanted(self, f: FrameInputs) -> np.ndarray:
        """(H, W) bool: the pixels of frame f where this engine may take borrowed D_pp (`FrameInputs.
        borrowed_depth`): those without usable D_pp of their own, grown by as far as the outline snap may
        move a mask outwards (`snap_outer`; the ring around people grows with it)."""
        _, _, _, env_valid, _ = self._environment(f)
        grow = int(np.ceil(max(0.0, self.params.snap_outer) * max(f.human_mask.shape)))
        return cv2.dilate((~env_valid).astype(np.uint8), np.ones((2 * grow + 1,) * 2, np.uint8)).astype(bool)

    def clip_height(self, frames: Sequence[FrameInputs], floor: Plane | None) -> float | None:
        """Median height above the floor of the people whose ground contact is seen in these frames; None when
        off (`height_prior`) or unknown."""
        if floor is None or not self.params.height_prior:
            return None
        heights = []
        for f in frames:  # the masks as given: outlines moved by a few pixels change no one's height much
            _, _, _, env_valid, ring_px = self._environment(f)
            heights += [r.height for r in self._person_priors(f, floor, env_valid, ring_px)[3]
                        if r.kind == "contact" and np.isfinite(r.height) and r.height > 0]
        return float(np.median(heights)) if heights else None

    def predict_frame(
        self, f: FrameInputs, floor: Plane | None, person_height: float | None = None,
    ) -> tuple[np.ndarray, list[PersonPrior]]:
        """(H, W) float32 depth for one frame and the per-person decisions.

        person_height: typical height above the floor of people in the clip (`clip_height`), used for people
        whose feet are below the image and whose torso is not seen; None = the bottom-row floor bound only."""
        p = self.params
        h, w = f.parallax_depth.shape
        f = self._snapped(f)
        dpp, conf, has, env_valid, ring_px = self._environment(f)
        human = f.human_mask.astype(bool)
        near_people = cv2.dilate(human.astype(np.uint8), np.ones((2 * ring_px + 1,) * 2, np.uint8)).astype(bool)

        prior, prior_w, labels, report = self._person_priors(f, floor, env_valid, ring_px, person_height)
        static = np.zeros((h, w), bool)
        for r in report:
            if r.kind == "static":
                static |= labels == r.label
        human_dpp = _human_parallax(f)
        static &= human_dpp > 0
        dpp = np.where(static, human_dpp, dpp)
        has |= static
        data_ok = env_valid | static
        conf = np.where(static, np.maximum(conf, 0.5), conf)
        y = np.where(data_ok, np.log(np.where(has, dpp, 1.0)), 0.0)
        wts = np.where(data_ok, np.maximum(conf, p.min_confidence), 0.0)
        use_prior = prior_w > 0
        y = np.where(use_prior, prior, y)
        wts = np.where(use_prior, prior_w, wts)
        if p.borrow_weight > 0 and f.borrowed_depth is not None:
            # the background right next to people, as frames in which they stood elsewhere measured it
            borrow = (f.borrowed_depth > 0) & (wts == 0) & ~human
            y = np.where(borrow, np.log(np.where(borrow, f.borrowed_depth, 1.0)), y)
            wts = np.where(borrow, p.borrow_weight, wts)

        if len(f.sparse_points):
            pc = transform_points(f.camera.world_to_cam, np.asarray(f.sparse_points, np.float64))
            front = pc[:, 2] > 1e-9
            pc = pc[front]
            uv = pc[:, :2] / pc[:, 2:3] * np.diag(f.camera.K)[:2] + f.camera.K[:2, 2]
            ui, vi = np.round(uv[:, 0]).astype(int), np.round(uv[:, 1]).astype(int)
            inside = (ui >= 0) & (ui < w) & (vi >= 0) & (vi < h)
            ui, vi, zs = ui[inside], vi[inside], pc[inside, 2]
            free = (wts[vi, ui] == 0) & ~near_people[vi, ui]
            y[vi[free], ui[free]] = np.log(zs[free])
            wts[vi[free], ui[free]] = p.sparse_weight

        if floor is not None:
            self._floor_in_enclosed_holes(f, floor, human, y, wts)
        if not (wts > 0).any():
            return np.full((h, w), fallback_depth(f), np.float32), report
        # people are their own regions for the smoothness term; the environment is label 0
        edges = _edge_weights(f.image, labels, p.sigma, p.cut)  # the same for both solves below
        solve = lambda yy, ww, start=None: wls_complete(  # noqa: E731
            yy, ww, f.image, labels, smoothness=p.smoothness, sigma=p.sigma, cut=p.cut, coarse=p.coarse, start=start,
            edges=edges)
        x = solve(y, wts)
        # Two passes for the ring around people: real D_pp there is often wrong (halos, background the walker
        # covers in the source frames), but where it agrees with the fill from outside it is worth keeping.
        ring_data = has & near_people & ~human & (conf >= p.min_confidence) & (wts == 0)
        if p.ring_readmit > 0 and ring_data.any():
            agree = ring_data & (np.abs(np.log(np.where(ring_data, dpp, 1.0)) - x) < p.ring_readmit)
            if agree.any():
                y = np.where(agree, np.log(np.where(agree, dpp, 1.0)), y)
                wts = np.where(agree, np.maximum(conf, p.min_confidence), wts)
                x = solve(y, wts, start=x)
        depth = np.exp(np.clip(x, -30, 30)).astype(np.float32)
        return np.maximum(depth, np.finfo(np.float32).tiny), report

    def _floor_in_enclosed_holes(
        self, f: FrameInputs, floor: Plane, human: np.ndarray, y: np.ndarray, wts: np.ndarray
    ) -> None:
        """Environment holes that touch no environment data (e.g. the floor between a person's legs at the
        image border) would otherwise take the person's depth through the cut links: give them the floor
        plane's depth where their rays meet it. Edits y, wts (H, W) in place."""
        hole = ~human & (wts == 0)
        n, lab = cv2.connectedComponents(hole.astype(np.uint8), connectivity=4)
        if n <= 1:
            return
        data_env = ~human & (wts > 0)
        touch = cv2.dilate(data_env.astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool)
        touched = np.bincount(lab[touch & hole], minlength=n) > 0
        enclosed = ~touched
        enclosed[0] = False
        sel = enclosed[lab]
        if not sel.any():
            return
        vs, us = np.nonzero(sel)
        z = _ray_plane_depth(_rays(f.camera.K, us.astype(float), vs.astype(float)), floor.in_camera(f.camera))
        # near the horizon the floor runs off to infinity: trust it only up to the farthest seen depth
        far = float(np.exp(y[data_env].max())) if data_env.any() else np.inf
        ok = np.isfinite(z) & (z <= far)
        y[vs[ok], us[ok]] = np.log(z[ok])
        wts[vs[ok], us[ok]] = self.params.enclosed_floor_weight

    def predict(self, frames: Sequence[FrameInputs]) -> list[np.ndarray]:
        """Depth (H, W) float32 > 0 for each frame; the floor plane is fitted once over the whole batch."""
        frames = [_bool_mask(f) for f in frames]
        floor = self.floor_plane if self.floor_plane is not None else self.fit_floor(frames)
        self.last_floor = floor
        self.last_priors = []
        out = []
        height = self.clip_person_height if self.prepared else self.clip_height(frames, floor)
        self.last_person_height = height
        # The solve is dominated by vector dot products and sparse mat-vecs of ~150k entries: multi-threaded
        # BLAS makes those ~10x slower here (thread hand-off costs more than the work), so BLAS gets one
        # thread and the frames are solved side by side instead.
        with self.progress.stage("depth (geometric)", total=len(frames)) as tick, single_threaded_libraries():
            for d, rep in map_ordered(lambda f: self.predict_frame(f, floor, height), frames, self.threads):
                out.append(d)
                self.last_priors.append(rep)
                tick.advance()
        return out
