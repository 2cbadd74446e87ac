"""temporal_consistency: exact depth reprojects onto itself; a per-frame scale flicker shows up as its size."""

from __future__ import annotations

import numpy as np
import pytest

from mcfx.engines.temporal import reprojection_disagreement, temporal_consistency
from tests.test_weight_free import _camera, _render


def test_exact_depth_is_consistent_and_flicker_is_measured():
    cams = [_camera(72, 128, x=0.08 * i) for i in range(4)]
    renders = [_render(c, [(-1.0, 4.5, -0.2)]) for c in cams]
    depths = [r[1] for r in renders]
    static = [r[2] == 0 for r in renders]
    assert temporal_consistency(depths, cams, static) < 1e-3
    flicker = [d * (1.1 if i % 2 else 1.0) for i, d in enumerate(depths)]
    # every pair has one frame scaled by 1.1: |z - 1.1 z| / 1.1 z or |1.1 z - z| / z -> between 0.09 and 0.1
    assert 0.085 < temporal_consistency(flicker, cams, static) < 0.105
    assert temporal_consistency(depths, cams, static, gap=2) < 1e-3
    # unregistered frames are skipped; nothing left -> NaN
    assert np.isnan(temporal_consistency(depths[:2], [cams[0], None], static[:2]))


def test_reprojection_disagreement_drops_points_outside():
    cam_a, cam_b = _camera(72, 128), _camera(72, 128, x=5.0)  # moved far: most points leave the view
    _, d, ids = _render(cam_a, [])
    out = reprojection_disagreement(d, d, cam_a, cam_b, ids == 0)
    assert out.size < d.size
    with pytest.raises(ValueError):
        temporal_consistency([d], [cam_a, cam_b], [ids == 0])


def test_fusion_averages_static_noise_and_leaves_people_alone(small_synth_clip):
    from mcfx.engines.temporal import fuse_static_depth

    clip = small_synth_clip
    rng = np.random.default_rng(0)
    noisy = {i: (clip.depth[i] * np.exp(rng.normal(0, 0.03, clip.depth[i].shape))).astype(np.float32)
             for i in range(clip.n_frames)}
    static = {i: clip.person_ids[i] == 0 for i in range(clip.n_frames)}
    i = clip.n_frames // 2
    fused = fuse_static_depth(i, noisy, clip.cameras, static, window=4, tolerance=0.1)
    err = lambda d: np.median(np.abs(np.log(d) - np.log(clip.depth[i]))[static[i]])  # noqa: E731
    assert err(fused) < 0.5 * err(noisy[i])  # 9 views of each static point: ~1/3 of the noise
    np.testing.assert_array_equal(fused[~static[i]], noisy[i][~static[i]])  # moving people keep their depth
    # with no neighbours, nothing changes
    np.testing.assert_allclose(fuse_static_depth(i, {i: noisy[i]}, clip.cameras, static), noisy[i], rtol=1e-6)


def test_fusion_ignores_neighbours_that_disagree(small_synth_clip):
    """A neighbour whose depth is off by far more than the tolerance (an occluder, a bad frame) is left out."""
    from mcfx.engines.temporal import fuse_static_depth

    clip = small_synth_clip
    i = 5
    depths = {j: clip.depth[j].astype(np.float32) for j in range(i - 2, i + 3)}
    depths[i + 1] = depths[i + 1] * 1.5  # log(1.5) = 0.41 > tolerance
    static = {j: clip.person_ids[j] == 0 for j in depths}
    fused = fuse_static_depth(i, depths, clip.cameras, static, window=2, tolerance=0.1)
    rel = np.abs(fused - clip.depth[i]) / clip.depth[i]
    assert np.median(rel[static[i]]) < 0.005


def test_reproject_pixels_matches_the_whole_frame_projection():
    from mcfx.geometry import Camera, backproject, project, relative_pose, reproject_pixels, transform_points

    rng = np.random.default_rng(4)
    K = np.array([[300.0, 0, 63.5], [0, 300.0, 35.5], [0, 0, 1]])
    a = Camera(K=K, world_to_cam=np.eye(4))
    pose = np.eye(4)
    pose[:3, 3] = [0.2, -0.05, 0.1]
    c, s = np.cos(0.05), np.sin(0.05)
    pose[:3, :3] = [[c, 0, s], [0, 1, 0], [-s, 0, c]]
    b = Camera(K=K, world_to_cam=pose)
    depth = rng.uniform(1.0, 6.0, (72, 128))
    ys, xs = np.nonzero(rng.random((72, 128)) < 0.3)
    u, v, z = reproject_pixels(depth, ys, xs, a, b)
    uv, z_ref = project(transform_points(relative_pose(a, b), backproject(depth, K)[ys, xs]), K)
    assert np.allclose(z, z_ref) and np.array_equal(u, np.round(uv[:, 0])) and np.array_equal(v, np.round(uv[:, 1]))


def test_fusion_offsets_spread_by_powers_of_two():
    from mcfx.engines.temporal import fusion_offsets

    assert fusion_offsets(16) == (-16, -8, -4, -2, -1, 1, 2, 4, 8, 16)
    assert fusion_offsets(6) == (-6, -4, -2, -1, 1, 2, 4, 6)
    assert fusion_offsets(0) == ()


def test_two_spread_passes_make_frames_ten_apart_agree(small_synth_clip, tmp_path):
    """Per-frame depth errors that are smooth over the image (a scale and a tilt differing frame to frame,
    as the completion of sparse parallax makes them): the pipeline's two passes over frames +-1..16 leave
    frames 10 apart agreeing far better than one pass over +-4, and closer to the true depth."""
    from mcfx.pipeline import fusion_pass
    from mcfx.progress import Progress

    clip = small_synth_clip
    n, (h, w) = clip.n_frames, clip.depth.shape[1:]
    rng = np.random.default_rng(1)
    v, u = np.mgrid[0:h, 0:w] / max(h, w)
    people = [clip.person_ids[i] > 0 for i in range(n)]
    for i in range(n):
        a, b, c = rng.normal(0, 0.04, 3)
        np.save(tmp_path / f"engine{i:05d}.npy", (clip.depth[i] * np.exp(a + b * u + c * v)).astype(np.float32))

    def run(window, passes):
        source = lambda i: tmp_path / f"engine{i:05d}.npy"  # noqa: E731
        for k in range(passes):
            target = lambda i, k=k, window=window: tmp_path / f"w{window}p{k}" / f"{i:05d}.npy"  # noqa: E731
            fusion_pass(n, source, target, clip.cameras, people, 3, window, 0.15, Progress(quiet=True), "fusion")
            source = target
        return [np.load(source(i)) for i in range(n)]

    static = [~p for p in people]
    engine = [np.load(tmp_path / f"engine{i:05d}.npy") for i in range(n)]
    one, two = run(4, 1), run(16, 2)
    ten = lambda d: temporal_consistency(d, clip.cameras, static, gap=10)  # noqa: E731
    error = lambda d: np.median(np.concatenate([np.abs(np.log(d[i] / clip.depth[i]))[static[i]]  # noqa: E731
                                                for i in range(n)]))
    assert ten(two) < 0.5 * ten(one) < 0.5 * ten(engine)
    assert error(two) < error(one) < error(engine)


def test_borrowed_depth_brings_other_frames_measurements_next_to_a_walker():
    """The wall right next to a walker, which frame i's parallax cannot measure, as frames in which the
    walker stood elsewhere saw it: within 0.5 % of the truth; a pixel only one frame saw gets nothing."""
    from mcfx.engines.temporal import borrowed_depth, static_points
    from mcfx.parallax import grow_person_mask

    cams = [_camera(72, 128, x=0.06 * k) for k in range(7)]
    renders = [_render(c, [(-1.2 + 0.25 * k, 4.5, -0.2)]) for k, c in enumerate(cams)]  # the walker moves
    i = 3
    _, depth_i, ids_i = renders[i]
    # each frame lends only its depth away from its own walker (12 px: where its parallax is trustworthy)
    lent = {j: static_points(r[1], cams[j], ~grow_person_mask(r[2] > 0, 12)) for j, r in enumerate(renders) if j != i}
    out = borrowed_depth(i, lent, cams, depth_i.shape)
    ring = grow_person_mask(ids_i > 0, 12) & (ids_i == 0)
    got = ring & (out > 0)
    assert got.sum() > 0.8 * ring.sum()  # the walker stood elsewhere in the other frames
    assert np.median(np.abs(out[got] / depth_i[got] - 1)) < 0.005
    behind = (ids_i > 0) & (out > 0)  # the wall behind the walker: it is not what frame i sees there (the
    assert np.median(out[behind] / depth_i[behind]) > 1.05  # engine borrows only off people): farther
    one = borrowed_depth(i, {0: lent[0]}, cams, depth_i.shape)
    assert not one.any()  # one view alone is not enough


def test_a_frame_that_puts_a_person_far_off_is_outvoted_along_their_track():
    # one walker (track 1) at depth 3 in every frame but frame 4, where the engine put them at 6 (a mask
    # without legs: the lowest pixel a knee); a second person (track 2) only in frames 3-5, steady at 5
    from mcfx.engines.temporal import along_tracks, rescale_people, track_log_depths

    h, w = 40, 60
    tracks = np.zeros((h, w), np.int32)
    tracks[5:35, 10:20] = 1
    tracks[10:30, 40:50] = 2
    people = tracks > 0
    people[5:35, 20] = True  # an outline pixel the track map does not hold: it follows the nearest track
    frames = []
    for t in range(9):
        d = np.full((h, w), 10.0, np.float32)
        d[tracks == 1] = 6.0 if t == 4 else 3.0
        d[tracks == 2] = 5.0
        d[5:35, 20] = d[20, 15]
        frames.append((d, tracks if 3 <= t <= 5 else np.where(tracks == 2, 0, tracks)))
    own = [track_log_depths(d, tr) for d, tr in frames]
    assert set(own[4]) == {1, 2} and set(own[0]) == {1}
    target = along_tracks(own, reach=3)
    assert np.isclose(np.exp(target[4][1]), 3.0) and np.isclose(np.exp(target[4][2]), 5.0)
    d4, tr4 = frames[4]
    fixed = rescale_people(d4, tr4, people, own[4], target[4])
    assert np.allclose(fixed[tracks == 1], 3.0) and np.allclose(fixed[5:35, 20], 3.0)  # outline follows
    assert np.allclose(fixed[tracks == 2], 5.0) and np.allclose(fixed[~people], 10.0)  # background untouched
    # a frame that agrees with its neighbours keeps its depth exactly
    d0, tr0 = frames[0]
    assert np.array_equal(rescale_people(d0, tr0, tr0 > 0, own[0], target[0]), d0)
