"""Depth from motion parallax and its confidence: analytic cases first, then ground truth from mcfx.synth."""

import cv2
import numpy as np
import pytest

from mcfx.flow import DISFlow
from mcfx.geometry import (
    Camera,
    backproject,
    pixel_grid,
    project,
    relative_pose,
    transform_points,
    triangulate_ref_depth,
)
from mcfx.parallax import (
    ParallaxParams,
    SourceView,
    angle_confidence,
    combine_pairs,
    edge_confidence,
    epipolar_confidence,
    frame_parallax,
    fuse_candidates,
    lr_confidence,
    pair_parallax,
)

H, W = 96, 160
K = np.array([[150.0, 0, (W - 1) / 2], [0, 150.0, (H - 1) / 2], [0, 0, 1]])


def _pose(rotvec, t):
    T = np.eye(4)
    T[:3, :3] = cv2.Rodrigues(np.asarray(rotvec, float))[0]
    T[:3, 3] = t
    return T


def _rigid_flow(depth, ref, src):
    """Exact flow (H, W, 2) of a static scene with the given ref depth, ref -> src."""
    pts = transform_points(relative_pose(ref, src), backproject(depth, ref.K))
    uv, _ = project(pts, src.K)
    return (uv - pixel_grid(*depth.shape)).astype(np.float32)


def _scene_depth(seed=0):
    rng = np.random.default_rng(seed)
    coarse = rng.uniform(2.0, 8.0, (6, 10))
    return cv2.resize(coarse, (W, H), interpolation=cv2.INTER_CUBIC).clip(1.5, 10.0)


REF = Camera(K, np.eye(4))
SIDE = Camera(K, _pose([0.01, -0.03, 0.005], [-0.25, 0.02, 0.03]))  # mostly sideways: good parallax


# --- triangulation ----------------------------------------------------------------------------------------


def test_triangulation_stereo_closed_form():
    # Rectified stereo (baseline b along x): depth = f b / disparity exactly.
    b = 0.3
    src = Camera(K, _pose([0, 0, 0], [-b, 0, 0]))
    disparity = np.full((H, W), 7.5)
    uv = pixel_grid(H, W)
    q = uv - np.stack([disparity, np.zeros_like(disparity)], -1)
    z = triangulate_ref_depth(K, K, relative_pose(REF, src), uv, q)
    assert np.allclose(z, K[0, 0] * b / 7.5, rtol=1e-12)


def test_triangulation_recovers_depth_general_motion():
    depth = _scene_depth()
    flow = _rigid_flow(depth, REF, SIDE)
    pp = pair_parallax(REF, SIDE, flow, -flow * 0, ParallaxParams(edge_radius_px=0))
    # Exact rigid flow (float32): depth to 1e-4 relative; ray angle is the true triangulation angle.
    ok = pp.depth > 0
    assert ok.mean() > 0.9
    assert np.abs(pp.depth[ok] / depth[ok] - 1).max() < 1e-4


def test_triangulation_is_least_squares_with_noise_along_and_across_the_epipolar_line():
    depth = _scene_depth(1)
    flow = _rigid_flow(depth, REF, SIDE).astype(np.float64)
    rng = np.random.default_rng(0)
    uv = pixel_grid(H, W)
    # Noise across the epipolar line must not change the depth (it is projected away).
    T = relative_pose(REF, SIDE)
    from mcfx.geometry import epipolar_residual, fundamental_matrix

    F = fundamental_matrix(REF, SIDE)
    line = uv[..., 0, None] * F[:, 0] + uv[..., 1, None] * F[:, 1] + F[:, 2]
    normal = line[..., :2] / np.linalg.norm(line[..., :2], axis=-1, keepdims=True)
    q = uv + flow + normal * rng.normal(0, 1.0, (H, W, 1))
    z = triangulate_ref_depth(K, K, T, uv, q)
    assert np.nanmax(np.abs(z / depth - 1)) < 1e-6
    gamma, _ = epipolar_residual(F, uv, q)
    assert np.median(gamma) > 0.5


# --- confidence terms -------------------------------------------------------------------------------------


def test_confidence_formulas_match_the_official_thresholds():
    assert lr_confidence(np.array([0.0, 0.5, 1.0, 2.0, np.inf])).tolist() == pytest.approx([1, 0.75, 0, 0, 0])
    assert epipolar_confidence(np.array([0.0, 1.0, 2.0, 3.0])).tolist() == pytest.approx([1, 0.75, 0, 0])
    assert angle_confidence(np.array([0.0, 0.5, 1.0, 5.0, np.nan])).tolist() == pytest.approx([0, 0.75, 1, 1, 0])


def test_epipolar_confidence_one_on_rigid_flow_zero_when_constraint_broken():
    depth = _scene_depth(2)
    flow = _rigid_flow(depth, REF, SIDE)
    pp = pair_parallax(REF, SIDE, flow, None)
    inside = np.isfinite(pp.fb_error)
    assert pp.epipolar_error[inside].max() < 1e-3
    assert pp.c_ep[inside].min() > 0.999
    # An independently moving object: 3 px motion perpendicular to the epipolar lines.
    from mcfx.geometry import fundamental_matrix

    F = fundamental_matrix(REF, SIDE)
    uv = pixel_grid(H, W)
    line = uv[..., 0, None] * F[:, 0] + uv[..., 1, None] * F[:, 1] + F[:, 2]
    normal = (line[..., :2] / np.linalg.norm(line[..., :2], axis=-1, keepdims=True)).astype(np.float32)
    moved = pair_parallax(REF, SIDE, flow + 3.0 * normal, None)
    ins = np.isfinite(moved.fb_error)
    assert np.allclose(moved.epipolar_error[ins], 3.0, atol=1e-3)
    assert moved.c_ep[ins].max() == 0.0
    assert moved.confidence[ins].max() == 0.0


def test_angle_confidence_small_near_the_epipole():
    # Forward motion: the epipole is the principal point; rays there are nearly parallel.
    fwd = Camera(K, _pose([0, 0, 0], [0, 0, -0.3]))
    depth = np.full((H, W), 4.0)
    pp = pair_parallax(REF, fwd, _rigid_flow(depth, REF, fwd), None, ParallaxParams(edge_radius_px=0))
    cy, cx = H // 2, W // 2
    assert pp.c_pa[cy - 1 : cy + 1, cx - 1 : cx + 1].max() < 0.1
    assert pp.c_pa[cy, cx] < pp.c_pa[5, 5]
    # With sideways motion the same scene has full parallax confidence nearly everywhere.
    side = pair_parallax(REF, SIDE, _rigid_flow(depth, REF, SIDE), None, ParallaxParams(edge_radius_px=0))
    assert np.median(side.c_pa[np.isfinite(side.fb_error)]) > 0.99


def test_pure_rotation_gives_no_parallax_confidence():
    rot = Camera(K, _pose([0.02, -0.05, 0.01], [0, 0, 0]))
    depth = _scene_depth(3)
    pp = pair_parallax(REF, rot, _rigid_flow(depth, REF, rot), None)
    assert pp.c_pa.max() < 1e-6
    assert pp.confidence.max() < 1e-6
    # A tiny baseline (1 mm at 2-10 m) is nearly as bad: C_pa stays far below the 0.25 threshold.
    tiny = Camera(K, _pose([0.02, -0.05, 0.01], [0.001, 0, 0]))
    pt = pair_parallax(REF, tiny, _rigid_flow(depth, REF, tiny), None)
    assert pt.c_pa.max() < 0.1


def test_lr_confidence_from_inconsistent_backward_flow():
    depth = _scene_depth(4)
    fw = _rigid_flow(depth, REF, SIDE)
    bw = _rigid_flow(np.full((H, W), 4.0), SIDE, REF)  # wrong on purpose except near depth 4
    pp = pair_parallax(REF, SIDE, fw, bw)
    far = np.abs(depth - 4.0) > 2.0
    assert np.median(pp.c_lr[far & np.isfinite(pp.fb_error)]) < 0.1


def test_edge_confidence_drops_only_near_depth_jumps():
    depth = np.full((H, W), 5.0)
    depth[:, W // 2 :] = 2.5
    e = edge_confidence(depth, np.ones_like(depth, bool), radius_px=3, log_jump=0.08)
    assert e[:, W // 2 - 3 : W // 2 + 3].max() == 0.0
    assert e[:, : W // 2 - 4].min() == 1.0 and e[:, W // 2 + 4 :].min() == 1.0
    assert edge_confidence(depth, np.ones_like(depth, bool), 0, 0.08).min() == 1.0


# --- fusion ---------------------------------------------------------------------------------------------


def test_fusion_weighted_median_fills_holes_and_flags_disagreement():
    d = np.array([[[2.0, 2.0, 2.0, 2.0]], [[2.1, 0.0, 9.0, 3.0]], [[1.9, 3.0, 2.02, 3.0]]])  # (K=3, 1, 4)
    c = np.array([[[0.9, 0.1, 0.9, 0.3]], [[0.5, 0.0, 0.3, 0.9]], [[0.5, 0.8, 0.4, 0.9]]])
    depth, conf, count = fuse_candidates(d, c)
    # px0: median of {1.9, 2.0, 2.1} weighted -> 2.0; px1: only source 2 is valid -> 3.0 (hole filled)
    assert depth[0, 0] == pytest.approx(2.0) and depth[0, 1] == pytest.approx(3.0)
    # px2: the outlier 9.0 is rejected; agreeing weight 1.3 of 1.6 -> conf 0.9 * 1.3/1.6
    assert depth[0, 2] == pytest.approx(2.0) and conf[0, 2] == pytest.approx(0.9 * 1.3 / 1.6, rel=1e-6)
    # px3: two confident sources say 3.0 against a weak 2.0
    assert depth[0, 3] == pytest.approx(3.0)
    assert count.tolist() == [[3, 1, 3, 3]]


# --- end to end with real flow on an exactly rendered plane ------------------------------------------------


def _plane_pair(src_pose):
    """Ref image of a textured tilted plane and the exact src image (homography) plus GT ref depth."""
    rng = np.random.default_rng(7)
    # Multi-octave noise: structure at every scale, as DIS's coarse-to-fine search needs.
    tex = sum(cv2.resize(rng.random((H // s, W // s, 3)), (W, H), interpolation=cv2.INTER_CUBIC) for s in (16, 8, 4, 2, 1))
    tex = cv2.normalize(tex, None, 0, 255, cv2.NORM_MINMAX).astype(np.uint8)
    n, d = np.array([0.2, -0.1, 1.0]), 4.0  # plane n.X = d in ref coordinates
    rays = np.concatenate([pixel_grid(H, W), np.ones((H, W, 1))], -1) @ np.linalg.inv(K).T
    depth = d / (rays @ n)
    T = src_pose
    Hm = K @ (T[:3, :3] + np.outer(T[:3, 3], n) / d) @ np.linalg.inv(K)
    src = cv2.warpPerspective(tex, Hm, (W, H), flags=cv2.INTER_CUBIC, borderMode=cv2.BORDER_REFLECT)
    return tex, src, depth


def test_frame_parallax_on_rendered_plane_with_dis_flow():
    T = _pose([0.005, -0.02, 0.0], [-0.2, 0.03, 0.02])
    ref_rgb, src_rgb, depth = _plane_pair(T)
    human = np.zeros((H, W), bool)
    human[40:60, 70:90] = True
    res = frame_parallax(ref_rgb, REF, [SourceView(3, src_rgb, Camera(K, T))], human, DISFlow("medium"))
    ok = res.depth > 0
    assert res.sources == (3,)
    assert not ok[human].any() and (res.depth_unmasked[human] > 0).mean() > 0.5
    assert ok[~human].mean() > 0.7
    rel = np.abs(res.depth[ok] / depth[ok] - 1)
    assert np.median(rel) < 0.01 and np.percentile(rel, 90) < 0.03
    assert res.confidence[ok].min() >= 0.25 and (res.confidence[~ok] == 0).all()
    npz = res.to_npz_dict()
    assert npz["depth"].dtype == np.float32 and npz["sources"].tolist() == [3]


# --- ground truth from the synthetic generator (GT cameras, so no dependence on SfM) -----------------------

REFS = (12, 24, 36, 48)
OFFSETS = (5, -5, 10)


@pytest.fixture(scope="module")
def synth_results(synth_clip):
    """Per reference frame: (index, fused result without person masks, best single-source static coverage)."""
    clip = synth_clip
    n = len(clip.frames)
    params = ParallaxParams()
    backend = DISFlow(params.flow_preset)
    out = []
    for r in REFS:
        srcs = [r + o for o in OFFSETS if 0 <= r + o < n]
        pairs = [pair_parallax(clip.cameras[r], clip.cameras[s], backend.flow(clip.frames[r], clip.frames[s]),
                               backend.flow(clip.frames[s], clip.frames[r]), params) for s in srcs]
        static = clip.person_ids[r] == 0
        single = max(((p.confidence >= params.min_confidence) & (p.depth > 0))[static].mean() for p in pairs)
        out.append((r, combine_pairs(pairs, srcs, None, params), single))
    return out


def _static_errors(clip, results):
    pred, gt, conf = [], [], []
    for r, res, _ in results:
        ok = (res.depth > 0) & (clip.person_ids[r] == 0)
        pred.append(res.depth[ok])
        gt.append(clip.depth[r][ok])
        conf.append(res.confidence[ok])
    pred, gt, conf = map(np.concatenate, (pred, gt, conf))
    scale = np.median(gt / pred)  # one scale for the whole clip
    return np.abs(pred * scale / gt - 1), conf, scale


def test_static_depth_accuracy_and_coverage(synth_clip, synth_results):
    err, conf, scale = _static_errors(synth_clip, synth_results)
    assert abs(scale - 1) < 0.01  # GT cameras: D_pp is already in scene units
    assert conf.min() >= 0.25
    assert np.median(err) < 0.02
    assert np.percentile(err, 90) < 0.08
    fused = np.mean([(res.depth > 0)[synth_clip.person_ids[r] == 0].mean() for r, res, _ in synth_results])
    single = np.mean([single for _, _, single in synth_results])
    print(f"static coverage: fused {fused:.1%}, best single source {single:.1%}")
    assert fused > 0.8
    assert fused > single + 0.03  # fusion fills holes (epipole, occlusions, out-of-view)


def test_confidence_is_informative(synth_clip, synth_results):
    err, conf, _ = _static_errors(synth_clip, synth_results)
    high, low = err[conf >= 0.75], err[conf < 0.5]
    assert len(high) > 1000 and len(low) > 100
    assert np.median(high) < 0.6 * np.median(low)
    assert np.percentile(high, 90) < 0.6 * np.percentile(low, 90)


def test_moving_people_have_low_confidence_before_masks(synth_clip, synth_results):
    assert synth_clip.person_moving.all()
    conf = np.concatenate([res.confidence_unmasked[synth_clip.person_ids[r] > 0] for r, res, _ in synth_results])
    assert conf.size > 1000
    assert (conf < 0.25).mean() > 0.75
    # ... and they break the epipolar constraint much more than the static scene does.
    c_ep_people = np.concatenate([res.epipolar_confidence[synth_clip.person_ids[r] > 0] for r, res, _ in synth_results])
    c_ep_static = np.concatenate([res.epipolar_confidence[synth_clip.person_ids[r] == 0] for r, res, _ in synth_results])
    assert np.median(c_ep_people) < 0.5 < np.median(c_ep_static)


def test_human_mask_invalidates_people(synth_clip):
    clip = synth_clip
    r = 30
    human = clip.person_ids[r] > 0
    res = frame_parallax(clip.frames[r], clip.cameras[r], [SourceView(r + 6, clip.frames[r + 6], clip.cameras[r + 6])],
                         human, DISFlow("medium"))
    assert (res.depth[human] == 0).all() and (res.confidence[human] == 0).all()
    assert res.coverage == pytest.approx((res.depth[~human] > 0).mean())


# --- the workspace stage and the command --------------------------------------------------------------------


def _synth_workspace(clip, folder):
    """A clip file plus cameras.json / pairs.json holding the generator's exact cameras."""
    from mcfx.workspace import atomic_write_json

    video = clip.write_video(folder / "clip.mp4")
    ws_path = folder / "clip.mcfx"
    from mcfx.workspace import Workspace

    ws = Workspace.open(video, ws_path)
    h, w = clip.frames.shape[1:3]
    assert ws.working_size == (w, h)
    atomic_write_json(ws_path / "cameras.json", {"width": w, "height": h, "fps": clip.fps, "frames": [
        {"index": i, "K": clip.K.tolist(), "world_to_cam": T.tolist(), "registered": True}
        for i, T in enumerate(clip.world_to_cam)]})
    n = len(clip.frames)
    centres = [c.center for c in clip.cameras]
    pairs = [{"ref": r, "src": r + o, "baseline": float(np.linalg.norm(centres[r] - centres[r + o])), "overlap": 0.9}
             for r in range(n) for o in (4, -4, 8) if 0 <= r + o < n]
    atomic_write_json(ws_path / "pairs.json", pairs)
    return video, ws_path


def test_parallax_command_writes_workspace_and_preview(small_synth_clip, tmp_path):
    from click.testing import CliRunner

    from mcfx.cli import main

    clip = small_synth_clip
    video, ws_path = _synth_workspace(clip, tmp_path)
    runner = CliRunner()
    result = runner.invoke(main, ["parallax", str(video), "-o", str(ws_path), "--preview", "--json", "-q"])
    assert result.exit_code == 0, result.output
    import json

    summary = json.loads(result.output)
    n = len(clip.frames)
    assert summary["frames"] == n and summary["coverage"] > summary["coverage_single"] > 0.3
    with np.load(ws_path / "parallax" / "00010.npz", allow_pickle=False) as z:
        depth, conf, sources = z["depth"], z["confidence"], z["sources"]
        assert depth.dtype == np.float32 and conf.dtype == np.float32 and depth.shape == clip.depth.shape[1:]
        assert set(sources.tolist()) <= {14, 6, 18} and len(sources) == 3
        assert ((conf >= 0.25) == (depth > 0)).all() and conf.max() <= 1.0
        # D_pp decoded from the H.264 clip, GT cameras: scene units, accurate on static pixels
        st = (depth > 0) & (clip.person_ids[10] == 0)
        assert np.median(np.abs(depth[st] / clip.depth[10][st] - 1)) < 0.03
    assert (ws_path / "parallax_preview.mp4").stat().st_size > 0
    # A second run is a cache hit and leaves the files alone.
    before = (ws_path / "parallax" / "00010.npz").stat().st_mtime_ns
    again = runner.invoke(main, ["parallax", str(video), "-o", str(ws_path), "--json", "-q"])
    assert again.exit_code == 0 and (ws_path / "parallax" / "00010.npz").stat().st_mtime_ns == before


def test_parallax_command_without_cameras_says_what_to_run(small_synth_clip, tmp_path):
    from click.testing import CliRunner

    from mcfx.cli import main

    video = small_synth_clip.write_video(tmp_path / "clip.mp4")
    result = CliRunner().invoke(main, ["parallax", str(video), "-o", str(tmp_path / "ws"), "-q"])
    assert result.exit_code == 2
    assert "cameras.json" in result.output and "mcfx cameras" in result.output


def test_rotating_camera_clip_gives_almost_no_valid_parallax():
    from mcfx.synth import SceneConfig
    from tests.conftest import cached_clip

    clip = cached_clip(SceneConfig(n_frames=12, width=256, height=144, seed=1, n_people=1, camera_motion="rotation",
                                   rotation_deg=10.0))
    r = 5
    views = [SourceView(s, clip.frames[s], clip.cameras[s]) for s in (1, 9, 11)]
    res = frame_parallax(clip.frames[r], clip.cameras[r], views, None, DISFlow("medium"))
    assert res.coverage < 0.02
    assert res.confidence_unmasked.max() < 0.25


def test_sources_from_pairs_orders_by_baseline_times_overlap():
    from mcfx.parallax import sources_from_pairs

    rows = [{"ref": 5, "src": 6, "baseline": 0.1, "overlap": 0.9}, {"ref": 5, "src": 9, "baseline": 0.4, "overlap": 0.7},
            {"ref": 5, "src": 1, "baseline": 0.5, "overlap": 0.65}, {"ref": 5, "src": 9, "baseline": 0.4, "overlap": 0.7},
            {"ref": 7, "src": 8, "baseline": 0.2, "overlap": 0.8}]
    assert sources_from_pairs(rows, 2) == {5: [1, 9], 7: [8]}
    assert sources_from_pairs(rows, 5) == {5: [1, 9, 6], 7: [8]}


def test_occlusion_confidence_ramps_away_from_failed_checks():
    from mcfx.parallax import occlusion_confidence

    fb = np.zeros((20, 40), np.float32)
    fb[:, 20] = 3.0  # an occlusion column
    fb[:, 0] = np.inf  # flow leaving the image is not an occlusion
    c = occlusion_confidence(fb, 1.0, 4.0)
    assert c[:, 20].max() == 0.0 and c[:, 22] == pytest.approx(0.5, abs=0.05) and c[:, 26:].min() == 1.0
    assert c[:, 1:10].min() == 1.0


def test_preview_frame_layout():
    from mcfx.parallax import preview_frame

    T = _pose([0.005, -0.02, 0.0], [-0.2, 0.03, 0.02])
    ref_rgb, src_rgb, _ = _plane_pair(T)
    res = frame_parallax(ref_rgb, REF, [SourceView(1, src_rgb, Camera(K, T))], None, DISFlow("fast"))
    view = preview_frame(ref_rgb, res)
    assert view.shape == (H, 3 * W, 3) and view.dtype == np.uint8
    assert np.array_equal(view[:, :W], ref_rgb)
    invalid = res.depth == 0
    assert (view[:, W : 2 * W][invalid] == 0).all() and (view[:, 2 * W :][~invalid] > 0).any()


def test_clip_parallax_reuses_symmetric_flows_and_matches_frame_parallax(small_synth_clip):
    from mcfx.parallax import clip_parallax

    clip = small_synth_clip

    class Counting:
        def __init__(self):
            self.calls, self.inner = 0, DISFlow("fast")

        def flow(self, a, b):
            self.calls += 1
            return self.inner.flow(a, b)

    sources_of = {r: [s for s in (r - 3, r + 3) if 0 <= s < 12] for r in range(12)}
    counting = Counting()
    results = dict(clip_parallax(clip.frames, clip.cameras, sources_of, None, counting))
    n_pairs = sum(len(v) for v in sources_of.values())
    assert sorted(results) == list(range(12))
    assert counting.calls == n_pairs  # each unordered pair's two flows computed once, not twice
    r = 7
    direct = frame_parallax(clip.frames[r], clip.cameras[r],
                            [SourceView(s, clip.frames[s], clip.cameras[s]) for s in sources_of[r]], None, DISFlow("fast"))
    assert np.array_equal(direct.depth, results[r].depth) and results[r].sources == (4, 10)


# --- real footage: two-view cameras from the flow itself (no SfM), people from the DAVIS masks --------------


@pytest.mark.parametrize("name,r,s", [("dance-twirl", 20, 23), ("lucia", 20, 24)])
def test_real_clip_moving_person_has_low_confidence(shared_dir, name, r, s):
    from mcfx.video import read_frames, working_size

    root = shared_dir / "data" / "davis2016" / name
    if not root.is_dir():
        pytest.skip(f"{root} not found")
    size = working_size(854, 480)
    frames = list(read_frames(root / "JPEGImages", size, start=r, stop=r + 1)) + \
        list(read_frames(root / "JPEGImages", size, start=s, stop=s + 1))
    person = cv2.resize(cv2.imread(str(root / "Annotations" / f"{r:05d}.png"), 0), size,
                        interpolation=cv2.INTER_NEAREST) > 127
    backend = DISFlow("medium")
    fw, bw = backend.flow(frames[0], frames[1]), backend.flow(frames[1], frames[0])
    h, w = fw.shape[:2]
    # Relative pose from background correspondences only (a guessed focal length is enough here).
    Kg = np.array([[0.72 * w, 0, (w - 1) / 2], [0, 0.72 * w, (h - 1) / 2], [0, 0, 1.0]])
    env = cv2.dilate(person.astype(np.uint8), np.ones((15, 15), np.uint8)) == 0
    uv = pixel_grid(h, w)
    p1 = uv[::6, ::6][env[::6, ::6]].astype(np.float32)
    p2 = (uv + fw)[::6, ::6][env[::6, ::6]].astype(np.float32)
    E, inliers = cv2.findEssentialMat(p1, p2, Kg, cv2.RANSAC, 0.999, 1.0)
    _, R, t, _ = cv2.recoverPose(E, p1, p2, Kg, mask=inliers)
    pp = pair_parallax(Camera(Kg, np.eye(4)), Camera(Kg, _pose(cv2.Rodrigues(R)[0].ravel(), t.ravel())), fw, bw)
    assert (pp.confidence[env] >= 0.25).mean() > 0.5
    assert (pp.confidence[person] >= 0.25).mean() < 0.05
    assert (pp.c_ep[person] < 0.5).mean() > (pp.c_ep[env] < 0.5).mean() + 0.15


def test_parallax_command_on_a_clip_without_solved_cameras(small_synth_clip, tmp_path):
    import json

    from click.testing import CliRunner

    from mcfx.cli import main

    video, ws_path = _synth_workspace(small_synth_clip, tmp_path)
    doc = json.loads((ws_path / "cameras.json").read_text())
    doc["solve"] = {"verdict": "no parallax: the camera is static"}
    for f in doc["frames"]:
        f["registered"] = False
    (ws_path / "cameras.json").write_text(json.dumps(doc))
    result = CliRunner().invoke(main, ["parallax", str(video), "-o", str(ws_path), "-q"])
    assert result.exit_code == 3 and "the camera is static" in result.output
    assert not (ws_path / "parallax").exists()


def test_clip_parallax_swaps_a_failing_far_source_for_the_halfway_frame(small_synth_clip):
    from dataclasses import replace

    from mcfx.parallax import clip_parallax

    clip = small_synth_clip
    far = clip.frames[20]

    class FailsOnFrame20:
        """DIS, except that any flow involving frame 20 is noise (as DIS on a too-distant keyframe)."""

        inner = DISFlow("fast")

        def flow(self, a, b):
            if a is far or b is far or np.array_equal(a, far) or np.array_equal(b, far):
                return np.random.default_rng(0).normal(0, 20, a.shape[:2] + (2,)).astype(np.float32)
            return self.inner.flow(a, b)

    sources_of = {10: [20, 7]}
    res = dict(clip_parallax(clip.frames, clip.cameras, sources_of, None, FailsOnFrame20()))[10]
    assert res.sources == (15, 7)
    off = dict(clip_parallax(clip.frames, clip.cameras, sources_of, None, FailsOnFrame20(),
                             replace(ParallaxParams(), min_pair_coverage=0.0)))[10]
    assert off.sources == (20, 7) and off.coverage < res.coverage


def test_parallax_command_with_empty_pairs(small_synth_clip, tmp_path):
    from click.testing import CliRunner

    from mcfx.cli import main

    video, ws_path = _synth_workspace(small_synth_clip, tmp_path)
    (ws_path / "pairs.json").write_text("[]")
    result = CliRunner().invoke(main, ["parallax", str(video), "-o", str(ws_path), "-q"])
    assert result.exit_code == 3 and "no frame pair" in result.output


@pytest.mark.parametrize("content,message", [("{not json", "not valid JSON"), ('[{"ref": 1}]', "malformed"),
                                             ('[{"ref": 1, "src": 400, "baseline": 1, "overlap": 0.9}]',
                                              "does not have")])
def test_parallax_command_rejects_bad_pairs_json(small_synth_clip, tmp_path, content, message):
    from click.testing import CliRunner

    from mcfx.cli import main

    video, ws_path = _synth_workspace(small_synth_clip, tmp_path)
    (ws_path / "pairs.json").write_text(content)
    result = CliRunner().invoke(main, ["parallax", str(video), "-o", str(ws_path), "-q"])
    assert result.exit_code == 2 and message in result.output, result.output
