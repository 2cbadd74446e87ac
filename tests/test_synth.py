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


# --- room size, mural, person scale, camera modes, the camera family ---------------------------------------

# Recorded with the generator as it was before room_width / room_depth / back_wall / person_scale existed
# (SceneConfig(n_frames=6, width=128, height=72, seed=s)): the geometry (room size, vertex sums, camera
# translations, joints) must come out the same to float precision, the rendered frames to GL precision.
PRE_FIELDS_REFERENCE = {
    0: dict(room=(7.467686549533761, 6.378569025103113, 2.9203632347567887), n_static=6240,
            vsum=(-8055.981122, 5130.604847, 27910.16385, 0.0, 0.0, 0.0, -15827.218859, 2358.70316, -3116.915929,
                  2483.11807, 3017.687195, 2776.816428, 6750900.0, 5832.0, 0.0),
            t0=(-0.731308965, 1.54107543, -0.155752271), t5=(0.949548864, 1.600588931, -0.310045834),
            jsum=1036.593568635, fmean=(97.0237, 92.2535, 81.7112), dmean=5.03955),
    1: dict(room=(6.798246870241721, 6.405947986822829, 2.8030530639569666), n_static=5412,
            vsum=(-3654.074667, 4458.921587, 28780.895624, 0.0, 0.0, 0.0, 12410.705451, 4881.677814, -11948.776233,
                  2739.038735, 2246.401317, 1994.179502, 5788488.0, 5004.0, 0.0),
            t0=(0.562861909, 1.321211537, -0.301703395), t5=(-1.107365481, 1.345090437, -0.563610961),
            jsum=1114.569272399, fmean=(99.2811, 80.1762, 70.7618), dmean=5.05409),
}


@pytest.mark.parametrize("seed", [0, 1])
def test_new_fields_at_defaults_reproduce_old_clips(seed):
    cfg = SceneConfig(n_frames=6, width=128, height=72, seed=seed, room_width=None, room_depth=None,
                      back_wall="plaster", person_scale=1.0)
    assert cfg == SceneConfig(n_frames=6, width=128, height=72, seed=seed)
    ref = PRE_FIELDS_REFERENCE[seed]
    clip = generate_clip(cfg)
    scene = clip.scene
    assert scene.room == ref["room"] and scene.corridor == CORRIDOR_Z
    assert len(scene.static_vertices) == ref["n_static"]
    assert np.allclose(scene.static_vertices.astype(np.float64).sum(0), ref["vsum"], rtol=1e-9, atol=2e-6)
    assert np.allclose(clip.world_to_cam[0, :3, 3], ref["t0"], atol=1e-8)
    assert np.allclose(clip.world_to_cam[5, :3, 3], ref["t5"], atol=1e-8)
    assert clip.joints3d.sum() == pytest.approx(ref["jsum"], rel=1e-10)
    assert np.allclose(clip.frames.reshape(-1, 3).mean(0), ref["fmean"], atol=0.05)
    assert clip.depth.mean() == pytest.approx(ref["dmean"], abs=1e-4)


def test_cache_keys_unchanged_by_new_fields():
    """Configs that do not use the new fields hash as before (tests/.cache file names stay the same)."""
    cfg = SceneConfig(n_frames=60, width=512, height=288, seed=0, n_people=2, static_people=0)
    assert cfg.key(include_source=False) == "35f4eec83ae4c26c"
    assert SceneConfig(room_depth=8.0).key() != SceneConfig().key()
    assert SceneConfig(back_wall="mural").key(include_source=False) != SceneConfig().key(include_source=False)


def test_new_fields_validated():
    for bad in (dict(room_depth=3.5), dict(room_width=3.0), dict(room_depth=25.0), dict(back_wall="brick"),
                dict(person_scale=2.0), dict(person_scale=0.1), dict(room_depth=5.0, foreground_objects=1),
                dict(room_width=4.5, foreground_objects=1)):
        with pytest.raises(ValueError):
            SceneConfig(**bad)
    SceneConfig(room_width=4.0, room_depth=4.0)
    SceneConfig(room_width=5.0, room_depth=5.5, foreground_objects=2)


@pytest.mark.parametrize("size", [(8.0, 11.0), (4.0, 4.0)])
def test_room_size_back_wall_depth(size):
    """A lateral clip in a room of a given size looks at the back wall at about room depth - camera z; the
    corridor, furniture and people stay inside the room and nobody's lane touches furniture."""
    from mcfx.synth.scene import build_scene

    W, D = size
    clip = generate_clip(SceneConfig(n_frames=1, width=160, height=90, seed=1, n_people=0, camera_motion="lateral",
                                     room_width=W, room_depth=D))
    assert clip.scene.room[:2] == (W, D)
    h, w = clip.height, clip.width
    centre = clip.background_depth[0, h // 2 - 9:h // 2 + 9, w // 2 - 16:w // 2 + 16]
    expected = D - clip.cameras[0].center[2]
    assert abs(np.percentile(centre, 90) - expected) < 0.03 * expected
    assert abs(np.median(centre) - expected) < 0.08 * expected  # low furniture stands in front of the wall
    for seed in range(4):
        scene = build_scene(SceneConfig(seed=seed, n_people=4, static_people=3, room_width=W, room_depth=D))
        z0, z1 = scene.corridor
        assert 1.5 < z0 < z1 < D - 0.6
        for box in scene.boxes:
            lo, hi = box.center - box.size / 2, box.center + box.size / 2
            assert lo[0] >= -W / 2 - 1e-9 and hi[0] <= W / 2 + 1e-9 and lo[2] >= 0 and hi[2] <= D + 1e-9
            for p in scene.people:
                x0, x1, pz0, pz1 = p.bounds if p.moving else (p.start_xz[0],) * 2 + (p.start_xz[1],) * 2
                assert not (x0 - 0.25 < hi[0] and x1 + 0.25 > lo[0] and pz0 - 0.25 < hi[2] and pz1 + 0.25 > lo[2])


@pytest.mark.parametrize("seed", [0, 1])
def test_mural_back_wall_is_more_textured(seed):
    from mcfx.geometry import backproject

    grads, masks = {}, {}
    for wall in ("plaster", "mural"):
        clip = generate_clip(SceneConfig(n_frames=1, width=192, height=108, seed=seed, n_people=0,
                                         camera_motion="static", back_wall=wall))
        gray = cv2.cvtColor(clip.frames[0], cv2.COLOR_RGB2GRAY).astype(np.float64)
        grads[wall] = cv2.Sobel(gray, cv2.CV_64F, 1, 0) ** 2 + cv2.Sobel(gray, cv2.CV_64F, 0, 1) ** 2
        world = transform_points(invert_rigid(clip.world_to_cam[0]),
                                 backproject(clip.background_depth[0].astype(np.float64), clip.K))
        on_wall = (world[..., 2] > clip.scene.room[1] - 0.05).astype(np.uint8)
        masks[wall] = cv2.erode(on_wall, np.ones((5, 5), np.uint8)) > 0  # away from furniture edges
    both = masks["plaster"] & masks["mural"]
    assert both.mean() > 0.2 and masks["mural"].mean() > 0.3  # the back wall fills much of the view
    assert grads["mural"][both].mean() > 2.0 * grads["plaster"][both].mean()


def test_person_scale_scales_people():
    from mcfx.synth.scene import build_scene

    base = build_scene(SceneConfig(seed=2, n_people=2, static_people=1))
    kids = build_scene(SceneConfig(seed=2, n_people=2, static_people=1, person_scale=0.6))
    for a, b in zip(base.people, kids.people):
        assert b.height == pytest.approx(0.6 * a.height, rel=1e-12) and b.shirt == a.shirt
    _, ja = base.people_vertices(0)
    _, jb = kids.people_vertices(0)
    nose = JOINT_NAMES.index("nose")
    assert np.allclose(jb[:, nose, 1], 0.6 * ja[:, nose, 1], rtol=0.03)


def test_rotation_clips_keep_one_centre():
    """"rotation" stays a pure rotation with any hand shake (the shake moves only the angles) and turns by
    rotation_deg; "handheld" with no travel only shakes around one spot."""
    from mcfx.synth.scene import build_scene

    def centres(T):
        return np.einsum("nji,nj->ni", T[:, :3, :3], -T[:, :3, 3])

    def angle(R0, R1):
        return np.degrees(np.arccos(np.clip((np.trace(R1 @ R0.T) - 1) / 2, -1, 1)))

    for jitter, deg in ((2.0, 20.0), (0.0, 35.0), (1.0, -12.0)):
        cfg = SceneConfig(n_frames=30, seed=3, camera_motion="rotation", jitter=jitter, rotation_deg=deg)
        T = build_scene(cfg).world_to_cam
        c = centres(T)
        assert np.abs(c - c[0]).max() < 1e-12
        assert abs(angle(T[0, :3, :3], T[-1, :3, :3]) - abs(deg)) < (0.01 if jitter == 0 else 1.5)
    yaw = []
    for d in (15, -15):
        axes = build_scene(SceneConfig(n_frames=2, seed=3, camera_motion="rotation", rotation_deg=d,
                                       jitter=0.0)).world_to_cam[[0, -1], 2, :3]
        yaw.append(np.arctan2(axes[:, 0], axes[:, 2]))
    assert np.sign(np.diff(yaw[0])) == -np.sign(np.diff(yaw[1]))  # a negative angle pans the other way
    shake = build_scene(SceneConfig(n_frames=60, seed=3, camera_motion="handheld", camera_travel=0.0)).world_to_cam
    c = centres(shake)
    assert 0.003 < np.ptp(c, axis=0).max() < 0.04  # a couple of centimetres of hand shake
    assert 0.1 < max(angle(shake[0, :3, :3], R) for R in shake[:, :3, :3]) < 2.0
    still = build_scene(SceneConfig(n_frames=10, seed=3, camera_motion="handheld", camera_travel=0.0, jitter=0.0))
    assert np.allclose(still.world_to_cam, still.world_to_cam[0])


def test_camera_family():
    from mcfx.synth import FamilyMember, camera_family

    fam = camera_family()
    assert len(fam) == 36 and fam == camera_family() and fam != camera_family(base_seed=7)
    assert all(isinstance(m, FamilyMember) for m in fam) and len({m.name for m in fam}) == 36
    for split in ("tune", "report"):
        half = [m for m in fam if m.split == split]
        assert 15 <= len(half) <= 21
        assert {m.kind for m in half} == {"rotation", "static", "translating"}
        assert any(0.05 <= m.travel_m <= 0.4 for m in half) and any(m.travel_m >= 1.0 for m in half)
    kinds = [m.kind for m in fam]
    assert 4 <= kinds.count("rotation") <= 8 and 2 <= kinds.count("static") <= 4
    travels = [m.travel_m for m in fam if m.kind == "translating"]
    assert sum(0.05 <= t <= 0.4 for t in travels) >= 4 and sum(t >= 0.5 for t in travels) > len(travels) / 2
    assert max(travels) <= 1.5
    assert 8 <= sum(m.config.back_wall == "mural" for m in fam) <= 18
    for m in fam:
        cfg = m.config
        assert SceneConfig(**cfg.to_dict()) == cfg  # valid config
        assert (cfg.n_frames, cfg.width, cfg.height, cfg.fps) == (60, 512, 288, 30.0)
        assert 5 <= cfg.room_width <= 8 and 5 <= cfg.room_depth <= 11 and 40 <= cfg.fov_deg <= 90
        assert 1 <= cfg.n_people <= 3 and 0 <= cfg.static_people <= 1 and 0.6 <= cfg.person_scale <= 1.15
        assert cfg.jitter in (0.0, 1.0) and 0 <= cfg.noise <= 3
        motion = {"rotation": ("rotation",), "static": ("static",), "translating": ("handheld", "lateral")}[m.kind]
        assert cfg.camera_motion in motion
        if m.kind == "rotation":
            assert 10 <= cfg.rotation_deg <= 40
        assert m.travel_m == (cfg.camera_travel if m.kind == "translating" else 0.0)


def test_pan_and_dolly_share_the_room():
    from mcfx.synth import pan_and_dolly
    from mcfx.synth.scene import build_scene

    pan, dolly = pan_and_dolly(0)
    assert (pan.camera_motion, dolly.camera_motion, dolly.camera_travel) == ("rotation", "handheld", 1.2)
    assert (pan.n_frames, pan.width, pan.height) == (dolly.n_frames, dolly.width, dolly.height) == (40, 256, 144)
    a, b = build_scene(pan), build_scene(dolly)
    assert np.array_equal(a.static_vertices, b.static_vertices)
    assert np.array_equal(a.people_vertices(20)[0], b.people_vertices(20)[0])
    ca = np.einsum("nji,nj->ni", a.world_to_cam[:, :3, :3], -a.world_to_cam[:, :3, 3])
    cb = np.einsum("nji,nj->ni", b.world_to_cam[:, :3, :3], -b.world_to_cam[:, :3, 3])
    assert np.abs(ca - ca[0]).max() < 1e-12 and 1.1 < np.linalg.norm(cb[-1] - cb[0]) < 1.3
    yaw = [np.degrees(np.arctan2(s.world_to_cam[[0, -1], 2, 0], s.world_to_cam[[0, -1], 2, 2])) for s in (a, b)]
    assert np.abs(yaw[0] - yaw[1]).max() < 1.5  # both sweep about the same views


# --- pans made by turning one's body (SceneConfig.pivot_m, camera_family(pivot_pans=...)) -------------------

def _centres(T: np.ndarray) -> np.ndarray:
    return np.einsum("nji,nj->ni", T[:, :3, :3], -T[:, :3, 3])


def test_pivot_m_default_key_validation_and_other_motions():
    from mcfx.synth.scene import build_scene

    assert SceneConfig(pivot_m=0.0) == SceneConfig() and SceneConfig(pivot_m=0.0).key() == SceneConfig().key()
    assert SceneConfig(camera_motion="rotation", pivot_m=0.3).key(include_source=False) != \
        SceneConfig(camera_motion="rotation").key(include_source=False)
    assert SceneConfig(n_frames=60, width=512, height=288, seed=0, n_people=2, static_people=0,
                       pivot_m=0.0).key(include_source=False) == "35f4eec83ae4c26c"  # as recorded before pivot_m
    for bad in (dict(pivot_m=-0.1), dict(pivot_m=1.2), dict(pivot_m=float("nan")),
                dict(camera_motion="rotation", pivot_m=1.0, rotation_deg=120.0)):  # would swing 0.5 m back
        with pytest.raises(ValueError):
            SceneConfig(**bad)
    SceneConfig(camera_motion="rotation", pivot_m=1.0, rotation_deg=-70.0)
    # only "rotation" uses it: the other motions give the same camera path
    for motion in ("handheld", "lateral", "forward", "static"):
        cfg = SceneConfig(n_frames=5, seed=2, camera_motion=motion)
        a, b = build_scene(cfg).world_to_cam, build_scene(SceneConfig(**{**cfg.to_dict(), "pivot_m": 0.4})).world_to_cam
        assert np.array_equal(a, b)


@pytest.mark.parametrize("jitter, deg", [(0.0, 25.0), (1.0, -18.0)])
def test_pivot_pan_swings_the_centre_round_an_axis_behind_it(jitter, deg):
    """A tiny pivot clip: centres on a horizontal circle of radius pivot_m round one vertical axis, that axis
    pivot_m behind the camera, the viewing direction exactly that of the pivot_m 0 pan (turning by rotation_deg),
    and the first-to-last chord 2 * pivot_m * sin(|rotation_deg| / 2)."""
    from mcfx.synth.scene import build_scene

    pivot = 0.3
    cfg = SceneConfig(n_frames=8, width=64, height=36, seed=4, n_people=1, camera_motion="rotation",
                      rotation_deg=deg, jitter=jitter, pivot_m=pivot)
    clip = generate_clip(cfg)
    T = clip.world_to_cam
    c = np.array([cam.center for cam in clip.cameras])
    assert np.allclose(c, _centres(T), atol=1e-9)
    assert np.ptp(c[:, 1]) < 1e-12  # a horizontal circle
    # the circle's centre in x-z from |c - a|^2 = r^2 (linear in a and r^2 - |a|^2)
    A = np.column_stack([2 * c[:, 0], 2 * c[:, 2], np.ones(len(c))])
    sol = np.linalg.lstsq(A, c[:, 0] ** 2 + c[:, 2] ** 2, rcond=None)[0]
    axis = sol[:2]
    radius = np.sqrt(sol[2] + axis @ axis)
    assert radius == pytest.approx(pivot, abs=1e-9)
    assert np.allclose(np.hypot(c[:, 0] - axis[0], c[:, 2] - axis[1]), pivot, atol=1e-9)
    chord = 2 * pivot * np.sin(np.radians(abs(deg)) / 2)
    assert np.linalg.norm(c[-1] - c[0]) == pytest.approx(chord, rel=1e-9) and 0.05 < chord < 0.15
    # the viewing direction: bit for bit that of the pure pan, which turns by rotation_deg
    pure = build_scene(SceneConfig(**{**cfg.to_dict(), "pivot_m": 0.0})).world_to_cam
    assert np.array_equal(T[:, :3, :3], pure[:, :3, :3]) and np.abs(_centres(pure) - _centres(pure)[0]).max() < 1e-12
    R0, R1 = T[0, :3, :3], T[-1, :3, :3]
    turn = np.degrees(np.arccos(np.clip((np.trace(R1 @ R0.T) - 1) / 2, -1, 1)))
    assert abs(turn - abs(deg)) < (1e-6 if jitter == 0 else 1.5)
    # the centre swept the same angle round the axis, and the axis stands behind the camera
    v0, v1 = c[0, [0, 2]] - axis, c[-1, [0, 2]] - axis
    swept = np.degrees(np.arccos(np.clip(v0 @ v1 / pivot ** 2, -1, 1)))
    assert swept == pytest.approx(abs(deg), abs=1e-6)
    if jitter == 0:
        view = T[:, 2, [0, 2]] / np.linalg.norm(T[:, 2, [0, 2]], axis=1, keepdims=True)  # optical axes, horizontal
        assert np.allclose(c[:, [0, 2]] - pivot * view, axis, atol=1e-9)
    # at mid-pan the centre is where the pure pan keeps it
    assert np.min(np.linalg.norm(c - _centres(pure)[0], axis=1)) < pivot * np.radians(abs(deg)) / 7


def test_camera_family_pivot_pans():
    import re

    from mcfx.synth import camera_family
    from mcfx.synth.family import KINDS, pivot_travel

    assert "pivot" in KINDS
    base = camera_family()
    fam = camera_family(pivot_pans=6)
    assert len(fam) == 42 and fam == camera_family(pivot_pans=6)
    # the first 36 are untouched (a running benchmark depends on their names and configs)
    assert [m.name for m in fam[:36]] == [m.name for m in base] and fam[:36] == base
    assert [m.config for m in fam[:36]] == [m.config for m in base]
    assert camera_family(pivot_pans=0) == base and "pivot" not in {m.kind for m in base}
    assert camera_family(12, base_seed=5, pivot_pans=3)[:12] == camera_family(12, base_seed=5)
    piv = fam[36:]
    assert all(m.kind == "pivot" for m in piv) and len({m.name for m in fam}) == 42
    assert [m.split for m in piv] == ["tune", "report"] * 3
    pivots = [m.config.pivot_m for m in piv]
    assert pivots == sorted(pivots)
    edges = np.linspace(0.15, 0.5, 7)
    assert all(edges[k] - 0.005 <= p <= edges[k + 1] + 0.005 for k, p in enumerate(pivots))  # spread evenly
    for i, m in enumerate(piv, start=36):
        cfg = m.config
        assert SceneConfig(**cfg.to_dict()) == cfg and cfg.seed == 1000 + i
        assert (cfg.camera_motion, cfg.camera_travel) == ("rotation", 0.0) and 15 <= cfg.rotation_deg <= 40
        assert (cfg.n_frames, cfg.width, cfg.height, cfg.fps) == (60, 512, 288, 30.0)
        assert 5 <= cfg.room_width <= 8 and 5 <= cfg.room_depth <= 11 and 40 <= cfg.fov_deg <= 90
        assert 1 <= cfg.n_people <= 3 and 0 <= cfg.static_people <= 1 and 0.6 <= cfg.person_scale <= 1.15
        assert cfg.jitter in (0.0, 1.0) and 0 <= cfg.noise <= 3 and cfg.back_wall in ("plaster", "mural")
        assert m.travel_m == pytest.approx(2 * cfg.pivot_m * np.sin(np.radians(cfg.rotation_deg) / 2), rel=1e-12)
        assert m.travel_m == pivot_travel(cfg.pivot_m, cfg.rotation_deg) and 0.03 < m.travel_m < 0.4
        assert re.fullmatch(rf"fam{i}-pivot-{cfg.pivot_m:.2f}m-{cfg.rotation_deg:g}deg-{cfg.back_wall}-"
                            rf"{cfg.room_width:g}x{cfg.room_depth:g}m", m.name)
    for bad in (-1, 1.5):
        with pytest.raises(ValueError):
            camera_family(pivot_pans=bad)
