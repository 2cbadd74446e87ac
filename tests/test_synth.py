"""Tests of the synthetic scene generator: its ground truth must agree with mcfx.geometry exactly."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from mcfx.geometry import invert_rigid, pixel_grid, project, transform_points
from mcfx.synth import JOINT_NAMES, SceneConfig, SynthClip, generate_clip
from mcfx.synth.scene import CORRIDOR_Z

TINY = SceneConfig(n_frames=4, width=128, height=72, seed=3, n_people=1, static_people=1)


@pytest.fixture(scope="module")
def tiny_clip() -> SynthClip:
    return generate_clip(TINY)


def floor_depth(K: np.ndarray, world_to_cam: np.ndarray, h: int, w: int, shift: float = 0.0):
    """Analytic z-depth where each pixel-centre ray hits the floor y = 0, and the hit points (H, W, 3)."""
    uv = pixel_grid(h, w) + shift
    rays = np.stack([(uv[..., 0] - K[0, 2]) / K[0, 0], (uv[..., 1] - K[1, 2]) / K[1, 1], np.ones((h, w))], -1)
    c2w = invert_rigid(world_to_cam)
    origin = c2w[:3, 3]
    dirs = rays @ c2w[:3, :3].T  # world direction per unit camera z
    z = -origin[1] / np.where(np.abs(dirs[..., 1]) > 1e-12, dirs[..., 1], 1e-12)
    return z, origin + dirs * z[..., None]


def test_background_depth_matches_analytic_floor(synth_clip):
    """Rendered depth at pixel centres equals the ray/floor intersection of mcfx.geometry's camera model
    (so pixel centres sit at integer coordinates); a half-pixel shift would be detected."""
    clip = synth_clip
    W = clip.scene.room[0]
    checked = 0
    for i in (0, clip.n_frames // 2, clip.n_frames - 1):
        z, hit = floor_depth(clip.K, clip.world_to_cam[i], clip.height, clip.width)
        corridor = (z > 0) & (hit[..., 2] > CORRIDOR_Z[0]) & (hit[..., 2] < CORRIDOR_Z[1]) & (np.abs(hit[..., 0]) < W / 2 - 1.1)
        assert corridor.sum() > 0.05 * z.size
        rendered = clip.background_depth[i][corridor]
        rel = np.abs(rendered - z[corridor]) / z[corridor]
        assert rel.max() < 2e-4, rel.max()
        z_shift, _ = floor_depth(clip.K, clip.world_to_cam[i], clip.height, clip.width, shift=0.5)
        rel_shift = np.abs(rendered - z_shift[corridor]) / z_shift[corridor]
        assert np.median(rel_shift) > 10 * np.median(rel) and np.median(rel_shift) > 5e-4
        checked += corridor.sum()
    assert checked > 10000


def test_box_corners_project_onto_furniture(synth_clip):
    """Points 2 cm in from furniture box corners, on faces that look at the camera, projected with clip.K /
    world_to_cam: the rendered depth interpolated at the projected sub-pixel position equals their depth."""
    clip = synth_clip
    i = 0
    T = clip.world_to_cam[i]
    centre = clip.cameras[i].center
    n_ok = n_tested = 0
    for box in clip.scene.boxes:
        for corner in box.corners():
            inward = np.sign(box.center - corner) * np.minimum(0.02, box.size / 4)
            for axis in range(3):
                normal = np.zeros(3)
                normal[axis] = -np.sign(inward[axis])
                p = corner + inward
                p[axis] = corner[axis]  # on the face perpendicular to `axis`
                if np.dot(normal, centre - p) < 0.2 * np.linalg.norm(centre - p):
                    continue  # back face or grazing view
                pc = transform_points(T, p[None])
                uv, z = project(pc, clip.K)
                u, v = uv[0]
                if z[0] <= 0.1 or not (1 <= u < clip.width - 2 and 1 <= v < clip.height - 2):
                    continue
                u0, v0 = int(np.floor(u)), int(np.floor(v))
                patch = clip.background_depth[i][v0:v0 + 2, u0:u0 + 2].astype(np.float64)
                if np.abs(patch - z[0]).max() > 0.01:
                    continue  # hidden behind something, or next to an edge
                a, b = u - u0, v - v0
                interp = (patch[0, 0] * (1 - a) * (1 - b) + patch[0, 1] * a * (1 - b)
                          + patch[1, 0] * (1 - a) * b + patch[1, 1] * a * b)
                n_tested += 1
                n_ok += abs(interp - z[0]) < 2e-4 * z[0]
    assert n_tested >= 20
    assert n_ok >= 0.9 * n_tested  # a few points sit under 1-2 cm overhangs (cabinet tops, shelf boards)


def test_depth_positive_and_people_in_front(small_synth_clip):
    clip = small_synth_clip
    assert clip.depth.dtype == np.float32 and clip.depth.shape == clip.frames.shape[:3]
    assert (clip.depth > 0).all() and (clip.background_depth > 0).all()
    assert (clip.depth <= clip.background_depth + 1e-5).all()
    bg = clip.person_ids == 0
    assert np.array_equal(clip.depth[bg], clip.background_depth[bg])
    person = ~bg
    assert (clip.depth[person] < clip.background_depth[person] - 0.01).mean() > 0.98


def test_masks_match_people(small_synth_clip):
    clip = small_synth_clip
    P = clip.joints3d.shape[1]
    assert P == 2 and clip.person_moving.tolist() == [True, True]
    assert set(np.unique(clip.person_ids)) <= set(range(P + 1))
    for k in range(1, P + 1):
        area = (clip.person_ids == k).mean(axis=(1, 2))
        assert (area > 0.005).mean() > 0.8, area
    # rendered colour equals the background away from people (supersampling blends only at their edges)
    near_person = np.stack([cv2.dilate((m > 0).astype(np.uint8), np.ones((3, 3), np.uint8)) > 0
                            for m in clip.person_ids])
    far = ~near_person
    far[:, [0, -1], :] = False  # a person just outside the frame can tint border pixels' outer samples
    far[:, :, [0, -1]] = False
    assert np.array_equal(clip.frames[far], clip.background[far])
    assert (np.abs(clip.frames.astype(int) - clip.background.astype(int)).max(-1)[clip.person_ids > 0] > 0).mean() > 0.5


def test_visible_joints_lie_on_their_person(small_synth_clip):
    clip = small_synth_clip
    names = clip.joint_names
    assert names == JOINT_NAMES and len(names) == 18 and names[:3] == ["nose", "neck", "right_shoulder"]
    N, P, J = clip.joint_visible.shape
    for i in range(N):
        uv, z = project(transform_points(clip.world_to_cam[i], clip.joints3d[i]), clip.K)
        assert np.allclose(uv, clip.joints2d[i])
    torso = [names.index(n) for n in ("neck", "right_hip", "left_hip", "right_shoulder", "left_shoulder")]
    hits = total = 0
    for i in range(N):
        for p in range(P):
            for j in torso:
                if not clip.joint_visible[i, p, j]:
                    continue
                u, v = np.rint(clip.joints2d[i, p, j]).astype(int)
                total += 1
                hits += clip.person_ids[i, v, u] == p + 1
    assert total > 0.5 * N * P * len(torso)
    assert hits > 0.9 * total


def test_people_stand_on_floor_and_walk(synth_clip):
    clip = synth_clip
    names = clip.joint_names
    ankles = clip.joints3d[:, :, [names.index("right_ankle"), names.index("left_ankle")], 1]
    lowest = ankles.min(axis=2)
    assert (lowest > 0.03).all() and (lowest < 0.12).all()  # ankles just above the floor
    nose_h = clip.joints3d[:, :, names.index("nose"), 1]
    assert (nose_h > 1.35).all() and (nose_h < 1.85).all()  # person-sized
    hips = clip.joints3d[:, :, [names.index("right_hip"), names.index("left_hip")]].mean(axis=2)
    dist = np.linalg.norm(hips[-1, :, [0, 2]].T - hips[0, :, [0, 2]].T, axis=1)
    speed = dist / ((clip.n_frames - 1) / clip.fps)
    assert ((speed > 0.8) & (speed < 1.8)).all(), speed
    assert np.array_equal(clip.floor_plane, [0.0, 1.0, 0.0, 0.0])


def test_static_people_are_frozen(tiny_clip):
    clip = tiny_clip
    assert clip.person_moving.tolist() == [True, False]
    assert np.allclose(clip.joints3d[0, 1], clip.joints3d[-1, 1])
    assert not np.allclose(clip.joints3d[0, 0], clip.joints3d[-1, 0])


def test_render_without_people_is_background(small_synth_clip):
    from mcfx.render import create_context

    clip = small_synth_clip
    i = 5
    rgb, depth, ids = clip.render(clip.K, clip.world_to_cam[i], i, people=False)
    other = create_context()  # another GL context in the process must not disturb ours
    other.clear(1.0, 0.0, 0.0)
    assert not ids.any()
    assert np.array_equal(depth, clip.background_depth[i])
    assert np.array_equal(rgb, clip.background[i])
    rgb, depth, ids = clip.render(clip.K, clip.world_to_cam[i], i, people=True)
    assert np.array_equal(ids, clip.person_ids[i]) and np.array_equal(depth, clip.depth[i])
    assert np.array_equal(rgb, clip.frames[i])
    clip.close()
    other.release()


def test_render_any_camera_and_size(small_synth_clip):
    """A half-size render with scaled intrinsics sees the same depth at corresponding pixel centres."""
    from mcfx.geometry import scale_intrinsics

    clip = small_synth_clip
    i = 2
    K2 = scale_intrinsics(clip.K, 2.0, 2.0)
    _, depth2, ids2 = clip.render(K2, clip.world_to_cam[i], i, width=2 * clip.width, height=2 * clip.height)
    clip.close()
    assert depth2.shape == (2 * clip.height, 2 * clip.width)
    # full-res pixel (u, v) centre is at (2u + 0.5, 2v + 0.5) in the double-size image: compare the mean
    # of its four samples on smooth regions
    quad = depth2.reshape(clip.height, 2, clip.width, 2).mean(axis=(1, 3))
    spread = depth2.reshape(clip.height, 2, clip.width, 2).max(axis=(1, 3)) - depth2.reshape(
        clip.height, 2, clip.width, 2).min(axis=(1, 3))
    smooth = spread < 0.02 * clip.depth[i]
    rel = np.abs(quad[smooth] - clip.depth[i][smooth]) / clip.depth[i][smooth]
    assert smooth.mean() > 0.8 and np.median(rel) < 1e-4


def test_deterministic(tiny_clip):
    again = generate_clip(TINY)
    for name in ("frames", "depth", "person_ids", "background", "world_to_cam", "joints3d"):
        assert np.array_equal(getattr(again, name), getattr(tiny_clip, name)), name
    other = generate_clip(SceneConfig(**{**TINY.to_dict(), "seed": 4}))
    assert not np.array_equal(other.frames, tiny_clip.frames)


def test_texture_is_feature_rich(synth_clip):
    sift = cv2.SIFT_create()
    orb = cv2.ORB_create(nfeatures=5000)
    for i in (0, 30, 59):
        gray = cv2.cvtColor(clip_frame := synth_clip.frames[i], cv2.COLOR_RGB2GRAY)
        assert len(sift.detect(gray, None)) > 400
        assert len(orb.detect(gray, None)) > 1000
        assert clip_frame.std() > 25
    # matches between frames 0 and 10 on the background are consistent with the true epipolar geometry
    from mcfx.geometry import fundamental_matrix

    a, b = (cv2.cvtColor(synth_clip.frames[k], cv2.COLOR_RGB2GRAY) for k in (0, 10))
    ka, da = sift.detectAndCompute(a, (synth_clip.person_ids[0] == 0).astype(np.uint8))
    kb, db = sift.detectAndCompute(b, (synth_clip.person_ids[10] == 0).astype(np.uint8))
    matches = cv2.BFMatcher().knnMatch(da, db, k=2)
    good = [m for m, n in matches if m.distance < 0.75 * n.distance]
    assert len(good) > 150
    pa = np.array([ka[m.queryIdx].pt for m in good])
    pb = np.array([kb[m.trainIdx].pt for m in good])
    F = fundamental_matrix(synth_clip.cameras[0], synth_clip.cameras[10])
    ha, hb = np.c_[pa, np.ones(len(pa))], np.c_[pb, np.ones(len(pb))]
    lines = ha @ F.T
    dist = np.abs(np.sum(hb * lines, axis=1)) / np.linalg.norm(lines[:, :2], axis=1)
    assert np.median(dist) < 0.5 and (dist < 2).mean() > 0.9


def test_handheld_camera_motion(synth_clip):
    centres = np.array([c.center for c in synth_clip.cameras])
    travel = np.linalg.norm(centres[-1] - centres[0])
    path = np.linalg.norm(np.diff(centres, axis=0), axis=1).sum()
    assert 1.2 < travel < 2.0 and path < 1.3 * travel
    # scene depth for good parallax, and a field of view near 60 degrees
    assert 2.0 < np.median(synth_clip.depth) < 6.0
    fov = np.degrees(2 * np.arctan(synth_clip.width / 2 / synth_clip.K[0, 0]))
    assert abs(fov - 60) < 1
    # small rotational jitter on top of the smooth look-at rotation
    R = synth_clip.world_to_cam[:, :3, :3]
    step = [np.degrees(np.arccos(np.clip((np.trace(R[k + 1] @ R[k].T) - 1) / 2, -1, 1))) for k in range(len(R) - 1)]
    assert 0.05 < np.median(step) < 2.0


@pytest.mark.parametrize("motion", ["static", "rotation"])
def test_no_parallax_camera_modes(motion):
    clip = generate_clip(SceneConfig(n_frames=6, width=96, height=54, seed=1, n_people=1, camera_motion=motion))
    centres = np.array([c.center for c in clip.cameras])
    assert np.abs(centres - centres[0]).max() < 1e-9
    R = clip.world_to_cam[:, :3, :3]
    angle = np.degrees(np.arccos(np.clip((np.trace(R[-1] @ R[0].T) - 1) / 2, -1, 1)))
    if motion == "static":
        assert np.allclose(clip.world_to_cam, clip.world_to_cam[0])
        assert np.array_equal(clip.background[0], clip.background[-1])
    else:
        assert angle > 10


def test_save_load_roundtrip(tiny_clip, tmp_path):
    path = tiny_clip.save(tmp_path / "clip.npz")
    loaded = SynthClip.load(path)
    assert loaded.config == tiny_clip.config and loaded.joint_names == tiny_clip.joint_names
    for name in ("frames", "depth", "person_ids", "background", "background_depth", "K", "world_to_cam",
                 "joints2d", "joint_visible", "joints3d", "person_moving", "floor_plane"):
        assert np.array_equal(getattr(loaded, name), getattr(tiny_clip, name)), name
    _, depth, _ = loaded.render(loaded.K, loaded.world_to_cam[1], 1)
    loaded.close()
    assert np.array_equal(depth, tiny_clip.depth[1])


def test_write_video(tiny_clip, tmp_path):
    import imageio_ffmpeg

    path = tiny_clip.write_video(tmp_path / "clip.mp4", audio=True)
    reader = imageio_ffmpeg.read_frames(str(path))
    meta = reader.__next__()
    frames = [np.frombuffer(f, np.uint8).reshape(TINY.height, TINY.width, 3) for f in reader]
    assert meta["size"] == (TINY.width, TINY.height) and abs(meta["fps"] - TINY.fps) < 1e-6
    assert meta.get("codec") == "h264" and meta.get("audio_codec") == "aac"
    assert len(frames) == TINY.n_frames
    err = np.abs(np.stack(frames).astype(int) - tiny_clip.frames.astype(int)).mean()
    assert err < 8


def test_shadows_noise_and_empty_room():
    base = dict(n_frames=2, width=160, height=90, seed=2, n_people=1, static_people=1)
    plain = generate_clip(SceneConfig(**base))
    shaded = generate_clip(SceneConfig(**base, shadows=True))
    diff = plain.frames.astype(int) - shaded.frames.astype(int)
    assert (diff >= 0).all() and (diff > 0).any()  # shadows only darken
    changed = np.abs(diff).max(-1) > 0
    assert (shaded.person_ids[changed] == 0).all()  # ... the background, never a person
    assert np.array_equal(plain.depth, shaded.depth) and np.array_equal(plain.background, shaded.background)
    noisy = generate_clip(SceneConfig(**base, noise=2.0))
    residual = noisy.frames.astype(float) - plain.frames
    assert 1.5 < residual.std() < 2.5 and np.array_equal(noisy.background, plain.background)
    empty = generate_clip(SceneConfig(**{**base, "n_people": 0, "static_people": 0}))
    assert not empty.person_ids.any() and empty.joints3d.shape == (2, 0, 18, 3)
    assert np.array_equal(empty.depth, empty.background_depth) and np.array_equal(empty.frames, empty.background)


def test_foreground_objects_occlude_people():
    base = dict(n_frames=8, width=192, height=108, seed=0, n_people=2)
    open_room = generate_clip(SceneConfig(**base))
    cluttered = generate_clip(SceneConfig(**base, foreground_objects=2))
    # same room, people and camera; the objects only ever add something in front
    assert np.array_equal(open_room.world_to_cam, cluttered.world_to_cam)
    assert np.array_equal(open_room.joints3d, cluttered.joints3d)
    assert (cluttered.depth <= open_room.depth + 1e-6).all() and (cluttered.depth < open_room.depth - 0.1).mean() > 0.02
    names = cluttered.joint_names
    ankles = [names.index("right_ankle"), names.index("left_ankle")]
    assert cluttered.joint_visible[:, :, ankles].sum() < open_room.joint_visible[:, :, ankles].sum()
    assert (cluttered.person_ids > 0).sum() < (open_room.person_ids > 0).sum()
