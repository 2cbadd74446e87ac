"""The layered engine: approximate depth without weights for clips whose camera only pans or stands still.

Without camera translation there is no depth from parallax, and without the single-view network there is
no learned depth either. What such a clip still tells us is where its people stand: a standing person of
typical height whose head and feet are both in view is at the distance their pixel height implies, and
their feet touch the ground. This engine therefore

1. finds person instances (connected components of the people masks) in every frame and follows them
   through the clip (`people.tracking.assign_tracks`);
2. fits the ground plane and the horizon, once for the clip, in the rotation solve's world frame (every
   centre at the origin): the ground normal ("up") starts at the cameras' mean image-up and the camera
   height at the median implied by the full-body sightings, then both are refined (up only by a pitch about
   the cameras' right axis) so that every sighting's head, PERSON_HEIGHT_M above its ground contact,
   projects onto its head pixel (robust least squares; a weak prior keeps up near the cameras' up when the
   sightings do not determine it);
3. gives every sighting a distance: where its feet meet the ground, averaged (in log) with the distance
   its pixel height implies when the whole body is in view; from the torso (neck to hips, with keypoints)
   when the feet or the head are cut off; otherwise where the head would be if the person stood at typical
   height. Each track's distances are smoothed over time (running median, then a Gaussian), so a person's
   depth has no jumps and frames without a good sighting take the track's neighbouring values;
4. renders each frame: the ground plane below the horizon, a backdrop (a vertical cylinder round the
   camera, BACKDROP_FACTOR beyond the farthest person) elsewhere, every person an upright plane facing the camera
   through their ground contact, then the same edge-aware WLS as the geometric engine
   (`weight_free.wls_complete`, links cut across person boundaries), so depth edges sit on the masks.

The result is one scale for the whole clip (metres, if people are of typical height), ordered correctly
(people in front of what is behind them) but approximate: the pipeline labels it so in the manifest
(`frames_by_engine`) and on stderr.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Sequence

import cv2
import numpy as np
from scipy import ndimage
from threadpoolctl import threadpool_limits

from mcfx.engines.base import FrameInputs
from mcfx.engines.weight_free import Plane, _rays, _upright_plane_depth, wls_complete
from mcfx.geometry import Camera
from mcfx.people.keypoints import JOINT_INDEX
from mcfx.progress import Progress

PERSON_HEIGHT_M = 1.70  # a standing adult; sets the clip's scale
TORSO_FRACTION = 0.30  # neck (mid-shoulders) to mid-hip over body height, standing adults
HIP_FRACTION = 0.53  # hip height over body height
DEFAULT_CAMERA_HEIGHT_M = 1.5  # hand-held or tripod at chest/eye height, when no full-body person is seen
BACKDROP_FACTOR = 1.5  # backdrop distance over the farthest person's (90th percentile) distance
MAX_PITCH_DEG = 15.0  # how far the fitted ground normal may turn from the cameras' mean up
ROBUST_PX = 3.0  # head-pixel residual (px) beyond which a sighting counts less (soft L1)


@dataclass(frozen=True)
class LayeredParams:
    """Knobs of the layered engine (see the module docstring; chosen on `synth.still_family`'s tune half)."""

    person_height_m: float = PERSON_HEIGHT_M
    backdrop_factor: float = BACKDROP_FACTOR
    min_person_fraction: float = 4e-4  # smallest person instance, fraction of the frame's pixels
    median_frames: int = 7  # running median over a track's distances (frames)
    smooth_sigma_frames: float = 3.0  # then a Gaussian of this width
    up_prior: float = 0.3  # px of prior residual per radian of pitch per px of focal ("up stays the cameras' up")
    person_weight: float = 4.0  # WLS data weight on people
    scene_weight: float = 0.5  # WLS data weight of the ground plane / backdrop
    smoothness: float = 1.0
    sigma: float = 0.06
    cut: float = 1e-4
    coarse: int = 4


@dataclass(frozen=True)
class Sighting:
    """One person instance in one frame: its pixels' extent and what its keypoints say (working px)."""

    frame: int
    label: int  # connected-component label in that frame
    top: float
    bottom: float
    u_foot: float
    u_head: float
    feet_in_view: bool
    head_in_view: bool
    torso_px: float = float("nan")  # neck to mid-hip, when both are known
    hip: tuple[float, float] | None = None  # mid-hip pixel


@dataclass
class LayerPlan:
    """The clip's layers: ground (world up and camera height), backdrop distance, and per frame the
    ground contact (camera coordinates) of every person instance, keyed by component label."""

    up_world: np.ndarray
    camera_height: float
    backdrop: float
    contacts: list[dict[int, np.ndarray]] = field(default_factory=list)
    ground_source: str = "people"  # "people" (fitted from full-body sightings) or "prior"


def person_components(mask: np.ndarray, min_pixels: int) -> tuple[np.ndarray, list[int]]:
    """(labels (H, W) int32, labels kept) of a person mask's 8-connected instances of >= min_pixels."""
    n, labels = cv2.connectedComponents(mask.astype(np.uint8), connectivity=8)
    sizes = np.bincount(labels.ravel(), minlength=n)
    return labels, [k for k in range(1, n) if sizes[k] >= min_pixels]


def _sighting(frame: int, label: int, comp: np.ndarray, offset: tuple[int, int], shape: tuple[int, int],
              joints: Sequence[np.ndarray]) -> Sighting:
    ys, xs = np.nonzero(comp)
    ys, xs = ys + offset[0], xs + offset[1]
    h, w = shape
    top, bottom = int(ys.min()), int(ys.max())
    torso, hip = float("nan"), None
    for j in joints:  # the keypoint set whose mid-hip falls on this instance
        neck = j[JOINT_INDEX["neck"]]
        hips = j[[JOINT_INDEX["right_hip"], JOINT_INDEX["left_hip"]]]
        hips = hips[np.isfinite(hips).all(axis=1)]  # side-on, one hip hides the other: use the one seen
        if not (np.isfinite(neck).all() and len(hips)):
            continue
        mid = hips.mean(axis=0)
        r, c = int(round(mid[1])) - offset[0], int(round(mid[0])) - offset[1]
        if 0 <= r < comp.shape[0] and 0 <= c < comp.shape[1] and comp[r, c]:
            torso, hip = float(np.linalg.norm(neck - mid)), (float(mid[0]), float(mid[1]))
            break
    return Sighting(frame, label, top - 0.5, bottom + 0.5, float(np.median(xs[ys >= bottom - 2])),
                    float(np.median(xs[ys <= top + 1])), feet_in_view=bottom < h - 2, head_in_view=top > 1,
                    torso_px=torso, hip=hip)


def _ray(K: np.ndarray, u: float, v: float) -> np.ndarray:
    return _rays(K, np.array([u]), np.array([v]))[0]


def _metrology(K: np.ndarray, up_c: np.ndarray, s: Sighting, height: float) -> np.ndarray | None:
    """Ground contact (3,) of a full-body sighting: t * foot ray + height * up = s * head ray (least squares)."""
    rf, rh = _ray(K, s.u_foot, s.bottom), _ray(K, s.u_head, s.top)
    A = np.stack([rf, -rh], axis=1)
    (t, sh), *_ = np.linalg.lstsq(A, -height * up_c, rcond=None)
    return t * rf if t > 0 and sh > 0 else None


def fit_ground(sightings: Sequence[Sighting], cameras: Sequence[Camera], height: float, up0: np.ndarray,
               prior_weight: float) -> tuple[np.ndarray, float] | None:
    """(world up (3,), camera height) from full-body sightings, or None when there are none.

    Residuals: for each sighting the head pixel against where the head of a person `height` tall standing
    at its foot pixel's ground contact projects (in px), plus a weak prior keeping up near up0."""
    from scipy.optimize import least_squares

    full = [s for s in sightings if s.feet_in_view and s.head_in_view]
    starts = []
    for s in full:
        cam = cameras[s.frame]
        up_c = cam.world_to_cam[:3, :3] @ up0
        contact = _metrology(cam.K, up_c, s, height)
        if contact is not None:
            starts.append(-float(up_c @ contact))
    starts = [x for x in starts if x > 0]
    if not starts:
        return None
    h0 = float(np.median(starts))
    feet = np.array([(s.u_foot, s.bottom) for s in full])
    heads = np.array([(s.u_head, s.top) for s in full])
    Ks = np.array([cameras[s.frame].K for s in full])
    Rs = np.array([cameras[s.frame].world_to_cam[:3, :3] for s in full])
    # up turns about the cameras' mean right axis only (a pitch): a walker's head and feet pixels say little
    # about roll, which hand-held and tripod footage keeps small anyway
    right = np.mean([R.T @ np.array([1.0, 0, 0]) for R in Rs], axis=0)
    right -= (right @ up0) * up0
    right /= np.linalg.norm(right)
    f = float(np.median(Ks[:, 0, 0]))

    def up_of(x):
        c, s_ = np.cos(x[0]), np.sin(x[0])
        return c * up0 + s_ * np.cross(right, up0)

    def residuals(x):
        up = up_of(x)
        hc = np.exp(x[1])
        up_c = Rs @ up  # (S, 3)
        rf = np.stack([(feet[:, 0] - Ks[:, 0, 2]) / Ks[:, 0, 0], (feet[:, 1] - Ks[:, 1, 2]) / Ks[:, 1, 1],
                       np.ones(len(full))], axis=1)
        den = np.einsum("ij,ij->i", rf, up_c)
        t = np.where(den < -1e-6, -hc / np.minimum(den, -1e-6), 1e3)
        head = rf * t[:, None] + height * up_c
        z = np.maximum(head[:, 2], 1e-3)
        proj = np.stack([Ks[:, 0, 0] * head[:, 0] / z + Ks[:, 0, 2], Ks[:, 1, 1] * head[:, 1] / z + Ks[:, 1, 2]], 1)
        res = (proj - heads).ravel()
        # robust (soft-L1) on the sightings, quadratic on the prior: so the prior holds where they say little
        robust = np.sign(res) * ROBUST_PX * np.sqrt(2 * (np.sqrt(1 + (res / ROBUST_PX) ** 2) - 1))
        return np.concatenate([robust, [prior_weight * f * x[0]]])

    # pitch kept within MAX_PITCH_DEG of the cameras' up: a single walker at one distance trades pitch for
    # camera height almost freely
    lim = np.radians(MAX_PITCH_DEG)
    lo, hi = np.log(0.2 * height), np.log(3.0 * height)
    fit = least_squares(residuals, np.array([0.0, float(np.clip(np.log(h0), lo + 1e-6, hi - 1e-6))]),
                        bounds=([-lim, lo], [lim, hi]))
    return up_of(fit.x), float(np.exp(fit.x[1]))


def _distance_of(s: Sighting, cam: Camera, up_c: np.ndarray, camera_height: float, height: float
                 ) -> tuple[float, np.ndarray] | None:
    """(distance of the ground contact from the camera, unit ray to it) for one sighting, or None."""
    K = cam.K
    floor_c = Plane(up_c, camera_height)
    logs, ray = [], None
    if s.feet_in_view:
        rf = _ray(K, s.u_foot, s.bottom)
        den = float(rf @ up_c)
        if den < -1e-6:
            ray = rf / np.linalg.norm(rf)
            logs.append(np.log(-camera_height / den * np.linalg.norm(rf)))
            if s.head_in_view:
                contact = _metrology(K, up_c, s, height)
                if contact is not None:
                    logs.append(np.log(np.linalg.norm(contact)))
    if not logs and np.isfinite(s.torso_px) and s.torso_px > 2 and s.hip is not None:
        # the torso's pixel length gives the distance of the hips; the contact is below them
        rh = _ray(K, *s.hip)
        z_hip = K[0, 0] * TORSO_FRACTION * height / s.torso_px
        contact = rh * z_hip - HIP_FRACTION * height * up_c
        if contact[2] > 0:
            ray = contact / np.linalg.norm(contact)
            logs.append(np.log(np.linalg.norm(contact)))
    if not logs and s.head_in_view:
        # head at typical height above the ground (ill-conditioned near camera height: guarded)
        rh = _ray(K, s.u_head, s.top)
        rise = float(rh @ up_c)
        above = height - camera_height
        if abs(rise) > 0.05 and rise * above > 0 and abs(above) > 0.15 * camera_height:
            contact = rh * (above / rise) - height * floor_c.normal
            if contact[2] > 0:
                ray = contact / np.linalg.norm(contact)
                logs.append(np.log(np.linalg.norm(contact)))
    if not logs:
        # feet below the frame and nothing else: the ground at the bottom row (an upper bound)
        rb = _ray(K, s.u_foot, K[1, 2] * 2 + 1.0)
        den = float(rb @ up_c)
        if den >= -1e-6:
            return None
        contact = rb * (-camera_height / den)
        ray = contact / np.linalg.norm(contact)
        logs.append(np.log(np.linalg.norm(contact)))
    return float(np.exp(np.mean(logs))), ray


def smooth_track(frames: np.ndarray, log_d: np.ndarray, median_frames: int, sigma: float) -> np.ndarray:
    """Smoothed log distances of one track at its frames (sorted): running median, then a Gaussian whose
    weights follow the frame numbers (gaps in the track weigh as time, not as samples)."""
    n = len(frames)
    half = median_frames // 2
    med = np.array([np.median(log_d[max(0, i - half):i + half + 1]) for i in range(n)])
    if sigma <= 0 or n == 1:
        return med
    dt = frames[:, None] - frames[None, :]
    wts = np.exp(-0.5 * (dt / sigma) ** 2)
    return (wts @ med) / wts.sum(axis=1)


def plan_layers(masks: np.ndarray, cameras: Sequence[Camera], joints: Sequence[Sequence[np.ndarray]] | None = None,
                params: LayeredParams = LayeredParams()) -> LayerPlan:
    """The clip's LayerPlan from its people masks (N, H, W) bool, cameras (every centre at the origin) and
    optional keypoints (per frame, a list of (18, 2) joint arrays, NaN where unknown)."""
    from mcfx.people.base import Person
    from mcfx.people.tracking import TrackingParams, assign_tracks

    n, h, w = masks.shape
    min_px = max(20, int(params.min_person_fraction * h * w))
    height = params.person_height_m
    sightings: list[Sighting] = []
    detections = []
    for i in range(n):
        labels, keep = person_components(masks[i], min_px)
        objs = ndimage.find_objects(labels)
        people = []
        for k in keep:
            sl = objs[k - 1]
            comp = labels[sl] == k
            sightings.append(_sighting(i, k, comp, (sl[0].start, sl[1].start), (h, w), joints[i] if joints else ()))
            people.append(Person(mask=labels == k, score=float(k)))  # score carries the label through tracking
        detections.append(people)
    tracked = assign_tracks(detections, TrackingParams(min_track_len=1, max_gap=0))
    track_of = {(i, int(p.score)): p.track_id for i, people in enumerate(tracked) for p in people}

    downs = np.array([c.world_to_cam[:3, :3].T @ np.array([0.0, 1.0, 0.0]) for c in cameras])
    up0 = -downs.mean(axis=0)
    up0 /= np.linalg.norm(up0)
    ground = fit_ground(sightings, cameras, height, up0, params.up_prior)
    if ground is None:
        up, hc, source = up0, DEFAULT_CAMERA_HEIGHT_M, "prior"
    else:
        (up, hc), source = ground, "people"
    hc = float(np.clip(hc, 0.2 * height, 3.0 * height))

    raw: dict[int, list[tuple[int, int, float, np.ndarray]]] = {}
    for s in sightings:
        cam = cameras[s.frame]
        got = _distance_of(s, cam, cam.world_to_cam[:3, :3] @ up, hc, height)
        if got is None:
            continue
        tid = track_of.get((s.frame, s.label), -1 - len(raw))
        raw.setdefault(tid, []).append((s.frame, s.label, got[0], got[1]))
    contacts: list[dict[int, np.ndarray]] = [dict() for _ in range(n)]
    distances = []
    for entries in raw.values():
        entries.sort(key=lambda e: e[0])
        fr = np.array([e[0] for e in entries], float)
        smooth = np.exp(smooth_track(fr, np.log([e[2] for e in entries]), params.median_frames,
                                     params.smooth_sigma_frames))
        for (frame, label, _, ray), d in zip(entries, smooth):
            contacts[frame][label] = ray * d
            distances.append(d)
    far = float(np.percentile(distances, 90)) if distances else 4.0 * hc
    return LayerPlan(up, hc, params.backdrop_factor * far, contacts, source)


def scene_depth(camera: Camera, plan: LayerPlan, shape: tuple[int, int]) -> np.ndarray:
    """(H, W) depth of the layers behind people: the ground plane, and the backdrop beyond it."""
    h, w = shape
    v, u = np.mgrid[0:h, 0:w].astype(np.float64)
    r = _rays(camera.K, u, v)
    up_c = camera.world_to_cam[:3, :3] @ plan.up_world
    den = r @ up_c
    with np.errstate(divide="ignore", invalid="ignore"):
        z_ground = np.where(den < -1e-9, -plan.camera_height / den, np.inf)
    # the backdrop: a vertical cylinder round the camera (walls all round at one distance, standing on the
    # ground), so it meets the ground on a level line and keeps its depth as the camera pans
    horizontal = r - (r @ up_c)[..., None] * up_c
    z_back = plan.backdrop / np.maximum(np.linalg.norm(horizontal, axis=-1), 1e-6)
    return np.minimum(z_ground, z_back)


class LayeredEngine:
    """Weight-free DepthEngine for pans and tripod shots (see the module docstring). Built for one clip:
    `plan` holds its ground, backdrop and people's contacts; frames are rendered from it by index."""

    name = "layered"

    def __init__(self, plan: LayerPlan, params: LayeredParams = LayeredParams(), progress: Progress | None = None):
        self.plan = plan
        self.params = params
        self.progress = progress or Progress(quiet=True)

    def prepare(self, frames: Sequence[FrameInputs]) -> None:
        """Nothing to do: the plan already holds the clip-wide estimates."""

    def predict_frame(self, f: FrameInputs) -> np.ndarray:
        p = self.params
        h, w = f.human_mask.shape
        scene = scene_depth(f.camera, self.plan, (h, w))
        y = np.log(scene)
        wts = np.full((h, w), p.scene_weight)
        labels, keep = person_components(f.human_mask, 1)
        up_c = f.camera.world_to_cam[:3, :3] @ self.plan.up_world
        floor_c = Plane(up_c, self.plan.camera_height)
        for label, contact in self.plan.contacts[f.index].items():
            ys, xs = np.nonzero(labels == label)
            if not len(ys):
                continue
            z = _upright_plane_depth(f.camera.K, contact, floor_c, xs.astype(float), ys.astype(float))
            y[ys, xs] = np.log(z)
            wts[ys, xs] = p.person_weight
        x = wls_complete(y, wts, f.image, labels, smoothness=p.smoothness, sigma=p.sigma, cut=p.cut, coarse=p.coarse)
        return np.exp(x).astype(np.float32)

    def predict(self, frames: Sequence[FrameInputs]) -> list[np.ndarray]:
        with threadpool_limits(1, "blas"):  # see GeometricEngine.predict
            return [self.predict_frame(f) for f in frames]
