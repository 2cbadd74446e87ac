"""The layered engine: depth without weights or parallax for pans and tripod shots."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from mcfx.engines.base import FrameInputs
from mcfx.engines.layered import LayeredEngine, Sighting, fit_ground, plan_layers, smooth_track
from mcfx.geometry import Camera
from mcfx.rotation_solve import solve_still_camera
from mcfx.synth import SceneConfig

from .conftest import cached_clip


def _camera(pitch_deg: float, yaw_deg: float = 0.0, f: float = 400.0) -> Camera:
    """A camera at the origin (y down), pitched down by pitch_deg, turned by yaw_deg; world y is down too."""
    p, y = np.radians(pitch_deg), np.radians(yaw_deg)
    Rx = np.array([[1, 0, 0], [0, np.cos(p), -np.sin(p)], [0, np.sin(p), np.cos(p)]])
    Ry = np.array([[np.cos(y), 0, np.sin(y)], [0, 1, 0], [-np.sin(y), 0, np.cos(y)]])
    T = np.eye(4)
    T[:3, :3] = Rx @ Ry
    return Camera(np.array([[f, 0, 255.5], [0, f, 143.5], [0, 0, 1]]), T)


def _project(cam: Camera, X: np.ndarray) -> np.ndarray:
    x = cam.K @ (cam.world_to_cam[:3, :3] @ X)
    return x[:2] / x[2]


def test_ground_and_horizon_come_from_people_of_typical_height():
    """People 1.7 m tall standing 3-9 m away on a floor 1.4 m below a camera pitched down 6 degrees: the
    fit recovers the camera height and the tilt of the floor's normal, which the cameras' "up" alone misses."""
    pitch, height, cam_h = 6.0, 1.7, 1.4
    cams, sightings = [], []
    rng = np.random.default_rng(0)
    for i in range(12):
        cam = _camera(pitch, yaw_deg=2.0 * i)
        cams.append(cam)
        for _ in range(2):
            foot = np.array([rng.uniform(-2, 2), cam_h, rng.uniform(3, 9)])  # world y down: floor at y = +1.4
            head = foot - np.array([0, height, 0])
            (uf, vf), (uh, vh) = _project(cam, foot), _project(cam, head)
            sightings.append(Sighting(i, len(sightings) + 1, vh, vf, uf, uh, True, True))
    up0 = -np.mean([c.world_to_cam[:3, :3].T @ np.array([0, 1.0, 0]) for c in cams], axis=0)
    up0 /= np.linalg.norm(up0)
    up, hc = fit_ground(sightings, cams, height, up0, prior_weight=0.3)
    assert abs(hc / cam_h - 1) < 0.02, hc
    true_up = np.array([0, -1.0, 0])
    assert np.degrees(np.arccos(up0 @ true_up)) > 5  # the cameras' mean up is pitched with them
    assert np.degrees(np.arccos(np.clip(up @ true_up, -1, 1))) < 0.5


def test_a_track_is_smoothed_without_jumps_and_keeps_its_trend():
    frames = np.arange(30.0)
    truth = np.log(3.0 + 0.05 * frames)  # walking away
    noisy = truth + np.where(frames % 7 == 3, 0.3, 0.0) + 0.01 * np.sin(frames * 2.1)  # gait and outliers
    out = smooth_track(frames, noisy, median_frames=7, sigma=3.0)
    assert np.abs(np.diff(out)).max() < 0.02
    assert np.abs(out - truth)[3:-3].max() < 0.03


@pytest.mark.slow
def test_people_on_a_generated_pan_are_in_front_at_their_depth():
    """The solved pan, the true person masks and keypoints: every person nearer than the scene around them,
    median depth error (one scale for the clip) within 15 %, no jumps (issue 13's bars)."""
    clip = cached_clip(SceneConfig(n_frames=30, width=512, height=288, seed=4, camera_motion="rotation",
                                   rotation_deg=25, fov_deg=70))
    ids = clip.person_ids
    masks = ids > 0
    solve = solve_still_camera(clip.frames, masks)
    assert solve.verdict == "rotation only" and solve.focal_source == "solved"
    cams = solve.cameras()
    joints = np.where(clip.joint_visible[..., None], clip.joints2d, np.nan)
    plan = plan_layers(masks, cams, [list(j) for j in joints])
    assert plan.ground_source == "people"
    engine = LayeredEngine(plan)
    n, h, w = masks.shape
    zeros = np.zeros((h, w), np.float32)
    est = np.stack([engine.predict([FrameInputs(clip.frames[i], zeros, zeros, masks[i], np.zeros((h, w), np.int32),
                                                cams[i], index=i)])[0] for i in range(n)])
    assert est.min() > 0 and np.isfinite(est).all()
    scale = np.exp(np.median(np.log(clip.depth[masks]) - np.log(est[masks])))
    errors, nearer, jumps = [], [], []
    for person in range(1, int(ids.max()) + 1):
        previous = None
        for i in range(n):
            mine = ids[i] == person
            if mine.sum() < 100:
                previous = None
                continue
            z = float(np.median(est[i][mine])) * scale
            errors.append(abs(z / float(np.median(clip.depth[i][mine])) - 1))
            around = cv2.dilate(mine.astype(np.uint8), np.ones((15, 15), np.uint8)).astype(bool) & ~masks[i]
            nearer.append(z < float(np.median(est[i][around])) * scale)
            if previous is not None:
                jumps.append(abs(z / previous - 1))
            previous = z
    assert np.mean(nearer) >= 0.95, np.mean(nearer)
    assert np.median(errors) <= 0.15, np.median(errors)
    assert np.percentile(jumps, 90) <= 0.03, np.percentile(jumps, 90)
