"""Scale alignment of network log depth: to D_pp, and over time (pixel-wise and reprojected)."""

from __future__ import annotations

import numpy as np
import pytest

from mcfx.engines.align import align_sequence, align_to_parallax, temporal_log_scale, weighted_median
from mcfx.geometry import Camera

H, W = 60, 80
K = np.array([[70.0, 0, 39.5], [0, 70.0, 29.5], [0, 0, 1]])


def test_weighted_median_hand_values():
    assert weighted_median(np.array([1.0, 2.0, 10.0]), np.array([1.0, 1.0, 0.1])) == 2.0
    assert weighted_median(np.array([1.0, 2.0, 10.0]), np.array([1.0, 1.0, 5.0])) == 10.0
    assert weighted_median(np.array([3.0, 1.0, 2.0]), np.ones(3)) == 2.0
    assert weighted_median(np.array([5.0, 7.0]), np.array([0.0, 1.0])) == 7.0  # zero weight ignored
    with pytest.raises(ValueError):
        weighted_median(np.array([1.0]), np.array([0.0]))


def test_align_to_parallax_recovers_scale_despite_outliers():
    rng = np.random.default_rng(0)
    true_depth = 2.0 + rng.random((H, W))
    log_pred = np.log(true_depth) - np.log(3.7)  # network: right shape, wrong scale
    parallax = true_depth * np.exp(rng.normal(0, 0.01, (H, W)))
    confidence = np.full((H, W), 0.9)
    bad = rng.random((H, W)) < 0.3  # 30 % gross errors (halos), low confidence
    parallax[bad] *= 3.0
    confidence[bad] = 0.2
    human = np.zeros((H, W), bool)
    human[20:40, 30:50] = True
    parallax[human] = 0.0
    confidence[human] = 0.0
    a = align_to_parallax(log_pred, parallax, confidence, human)
    assert a.method == "parallax" and a.n_pixels == int(((parallax > 0) & (confidence >= 0.1)).sum())
    assert abs(a.scale - 3.7) / 3.7 < 0.005
    # the plain (unweighted) mean of the log ratio is pulled far off by the outliers
    valid = parallax > 0
    assert abs(np.exp(np.mean(np.log(parallax[valid]) - log_pred[valid])) - 3.7) > 0.5


def test_align_to_parallax_needs_enough_pixels_and_ignores_humans():
    log_pred = np.zeros((H, W))
    parallax = np.zeros((H, W))
    confidence = np.zeros((H, W))
    parallax[:2, :10] = 5.0
    confidence[:2, :10] = 1.0
    assert align_to_parallax(log_pred, parallax, confidence, min_pixels=64) is None
    parallax[:] = 5.0
    confidence[:] = 1.0
    human = np.zeros((H, W), bool)
    human[:, : W // 2 + 5] = True
    parallax[human] = 50.0  # a wrong value on people must not matter
    assert align_to_parallax(log_pred, parallax, confidence, human).scale == pytest.approx(5.0)


def test_pixelwise_temporal_chaining_removes_flicker():
    rng = np.random.default_rng(1)
    base = np.log(2.0 + np.sin(np.linspace(0, 3, W))[None, :] + np.zeros((H, 1)))
    offsets = rng.normal(0, 0.2, 8)  # a flickering per-frame scale, 20 %
    logs = [base + o + rng.normal(0, 0.01, (H, W)) for o in offsets]
    static = [np.ones((H, W), bool) for _ in logs]
    static[3][10:30, 10:30] = False  # a person: excluded from matching
    logs[3][10:30, 10:30] += 1.0
    out = align_sequence(logs, static, reference_log_depth=np.log(2.5))
    assert out[0].method == "reference" and all(a.method == "temporal" for a in out[1:])
    aligned = np.array([o + a.log_scale for o, a in zip(offsets, out)])
    assert np.ptp(aligned) < 0.01  # residual flicker < 1 % (was ~50 % peak to peak)
    assert np.median(logs[0] + out[0].log_scale) == pytest.approx(np.log(2.5))


def test_anchors_are_kept_and_history_continues_a_previous_batch():
    logs = [np.zeros((H, W)) + o for o in (0.0, 0.3, -0.2)]
    static = [np.ones((H, W), bool)] * 3
    from mcfx.engines.align import Alignment

    anchor = Alignment(1.0, "parallax", 999)
    out = align_sequence(logs, static, [anchor, None, None])
    assert out[0] is anchor
    assert [round(o + a.log_scale, 9) for o, a in zip((0.0, 0.3, -0.2), out)] == [1.0, 1.0, 1.0]
    # a second batch chains onto the first through `history`
    history = [(lg + a.log_scale, m, None) for lg, m, a in zip(logs, static, out)]
    nxt = align_sequence([np.zeros((H, W)) + 0.7], [np.ones((H, W), bool)], history=history)
    assert nxt[0].log_scale == pytest.approx(0.3) and nxt[0].method == "temporal"


def _plane_depth(camera: Camera) -> np.ndarray:
    """Exact z-depth of the tilted world plane n.X = 6 (n = normalised (0, -0.3, 1)) seen by camera."""
    n = np.array([0.0, -0.3, 1.0])
    n /= np.linalg.norm(n)
    v, u = np.mgrid[0:H, 0:W].astype(np.float64)
    rays = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(u)], -1)  # z = 1
    R, t = camera.world_to_cam[:3, :3], camera.world_to_cam[:3, 3]
    centre = -R.T @ t
    rays_world = rays @ R  # R^T d for every ray
    return (6.0 - n @ centre) / (rays_world @ n)  # ray parameter = z-depth since d_z = 1


def _camera(x: float, yaw: float) -> Camera:
    c, s = np.cos(yaw), np.sin(yaw)
    R = np.array([[c, 0, -s], [0, 1, 0], [s, 0, c]])
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = -R @ np.array([x, 0.0, 0.0])
    return Camera(K, T)


def test_reprojected_chaining_beats_pixelwise_under_camera_motion():
    cams = [_camera(0.25 * i, 0.04 * i) for i in range(5)]
    depths = [_plane_depth(c) for c in cams]
    assert all((d > 0).all() for d in depths)
    offsets = np.array([0.0, 0.15, -0.1, 0.2, -0.05])
    logs = [np.log(d) + o for d, o in zip(depths, offsets)]
    static = [np.ones((H, W), bool)] * 5
    from mcfx.engines.align import Alignment

    first = Alignment(-offsets[0], "parallax", H * W)  # frame 0 known in scene units
    reproj = align_sequence(logs, static, [first] + [None] * 4, cameras=cams)
    pixel = align_sequence(logs, static, [first] + [None] * 4)
    err_reproj = np.abs(np.array([a.log_scale for a in reproj]) + offsets).max()
    err_pixel = np.abs(np.array([a.log_scale for a in pixel]) + offsets).max()
    assert all(a.method == "temporal-reprojected" for a in reproj[1:])
    assert err_reproj < 0.01  # scale within 1 % of the truth on every frame
    assert err_pixel > 3 * err_reproj  # the camera moved: pixel-wise matching compares different points


def test_temporal_log_scale_reports_no_overlap():
    logs = np.zeros((H, W))
    mask = np.zeros((H, W), bool)
    assert temporal_log_scale(logs, mask, logs, mask) is None


def test_alignment_on_synthetic_clip_gives_consistent_scene_units(small_synth_clip):
    """A stand-in network on the rendered clip (hand-held camera, two walking people): right shape up to
    a 3 % smooth distortion, but a random per-frame scale (+-35 %). Aligned to a noisy D_pp with 20 %
    outliers it must land in scene units on every frame and agree across frames; with D_pp only on
    frame 0, temporal chaining through the poses must keep the scale."""
    from mcfx.engines.temporal import temporal_consistency

    clip = small_synth_clip
    n = 10
    rng = np.random.default_rng(0)
    gt = [clip.depth[i].astype(np.float64) for i in range(n)]
    static = [clip.person_ids[i] == 0 for i in range(n)]
    cams = list(clip.cameras[:n])
    h, w = gt[0].shape
    v, u = np.mgrid[0:h, 0:w]
    offsets = rng.uniform(-0.3, 0.3, n)
    logs = [np.log(gt[i]) + offsets[i] + 0.03 * np.sin(u / 37.0 + i) * np.cos(v / 23.0) for i in range(n)]
    anchors, dpps = [], []
    for i in range(n):
        dpp = gt[i] * np.exp(rng.normal(0, 0.01, gt[i].shape))
        conf = np.full(gt[i].shape, 0.9)
        bad = rng.random(gt[i].shape) < 0.2
        dpp[bad] *= rng.uniform(0.5, 2.0, bad.sum())
        conf[bad] = 0.15
        dpp[~static[i]] = 0.0
        conf[~static[i]] = 0.0
        anchors.append(align_to_parallax(logs[i], dpp, conf, ~static[i]))
        dpps.append(dpp)

    raw = [np.exp(lg) for lg in logs]
    aligned = [np.exp(lg + a.log_scale) for lg, a in zip(logs, anchors)]
    scale_error = max(abs(np.median(np.log(d[s]) - np.log(g[s]))) for d, g, s in zip(aligned, gt, static))
    assert scale_error < 0.01  # every frame in scene units to 1 %
    tc_raw = temporal_consistency(raw, cams, static)
    tc_aligned = temporal_consistency(aligned, cams, static)
    tc_gt = temporal_consistency(gt, cams, static)
    assert tc_raw > 0.05 and tc_aligned < 0.02 and tc_aligned < tc_raw / 4
    assert tc_gt < 0.01  # the figure itself is sound on exact depth

    # fallback: only frame 0 has D_pp; the rest chain through the poses
    chained = align_sequence(logs, static, [anchors[0]] + [None] * (n - 1), cameras=cams)
    assert all(a.method == "temporal-reprojected" for a in chained[1:])
    depth_chained = [np.exp(lg + a.log_scale) for lg, a in zip(logs, chained)]
    drift = max(abs(np.median(np.log(d[s]) - np.log(g[s]))) for d, g, s in zip(depth_chained, gt, static))
    assert drift < 0.005  # scale held within 0.5 % over 10 frames without any D_pp (measured 8e-4)
    pixelwise = align_sequence(logs, static, [anchors[0]] + [None] * (n - 1))
    drift_pixelwise = max(abs(np.median(lg[s] + a.log_scale - np.log(g[s])))
                          for lg, a, g, s in zip(logs, pixelwise, gt, static))
    assert drift_pixelwise > 2 * drift  # without poses the hand-held motion makes the chain drift (2.5 %)
