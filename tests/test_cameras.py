"""Camera solve: exact ground truth on a generated clip, the no-parallax refusals, file formats, real footage."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest

from mcfx.cameras import (DEFAULT_ATTEMPTS, VERDICTS, Attempt, AttemptReport, CameraSolve, SolveOptions, _independent,
                          _interpolate_pose, _overlap_similarity, _Result, _settled_attempts,
                          format_frame_ranges, keyframe_pairs, keyframe_windows, load_solve, save_solve,
                          select_keyframes, solve_cameras)
from mcfx.errors import McfxError, NoParallaxError
from mcfx.geometry import Camera, umeyama_similarity
from mcfx.pairs import frames_without_pair, select_pairs

from .conftest import SMALL_SYNTH_CONFIG, cached_clip

SHARED = Path(__file__).resolve().parents[2] / "shared"


def _centre_errors(est: list[Camera], gt: list[Camera]) -> np.ndarray:
    """Per-frame camera-centre error after a similarity alignment, as a fraction of the GT path length."""
    e = np.array([c.center for c in est])
    g = np.array([c.center for c in gt])
    s, R, t = umeyama_similarity(e, g)
    path = np.linalg.norm(np.diff(g, axis=0), axis=1).sum()
    return np.linalg.norm(s * e @ R.T + t - g, axis=1) / path


# ---------------------------------------------------------------- small pure pieces

def test_umeyama_recovers_similarity():
    rng = np.random.default_rng(1)
    src = rng.normal(size=(20, 3))
    q = np.linalg.qr(rng.normal(size=(3, 3)))[0]
    R = q * np.sign(np.linalg.det(q))
    dst = 2.5 * src @ R.T + np.array([1.0, -2.0, 0.5])
    s, R_est, t = umeyama_similarity(src, dst)
    assert s == pytest.approx(2.5)
    np.testing.assert_allclose(R_est, R, atol=1e-9)
    np.testing.assert_allclose(s * src @ R_est.T + t, dst, atol=1e-9)


def test_select_keyframes_by_motion():
    motion = np.array([1.0] * 10 + [20.0] * 5 + [0.0] * 10)  # slow, fast, still
    keys = select_keyframes(motion, target_px=5.0, max_gap=4)
    assert keys[0] == 0 and keys[-1] == 25
    gaps = np.diff(keys)
    assert gaps.max() <= 4 and gaps.min() >= 1
    assert keys[:3] == [0, 4, 8]            # slow part: every 4th (max_gap before 5 px)
    assert {11, 12, 13, 14, 15} <= set(keys)  # fast part: every frame


def test_keyframe_pairs_neighbours_and_quadratic():
    keys = list(range(0, 40, 2))
    pairs = keyframe_pairs(keys, neighbours=2, quadratic=True)
    assert (0, 2) in pairs and (0, 4) in pairs and (0, 6) not in pairs  # 3 keyframes apart: neither rule
    assert (0, 8) in pairs and (0, 16) in pairs and (0, 32) in pairs   # 4, 8, 16 keyframes apart
    assert all(a < b for a, b in pairs)
    assert (0, 8) not in keyframe_pairs(keys, neighbours=2, quadratic=False)


def test_keyframe_windows_are_bounded_and_overlap():
    keys = list(range(0, 300, 3))  # 100 keyframes
    assert keyframe_windows(keys[:64], 64, 16) == [keys[:64]]  # a model that fits stays one
    windows = keyframe_windows(keys, 40, 12)
    assert len(windows) == 4 and max(map(len, windows)) <= 40
    assert windows[0][0] == keys[0] and windows[-1][-1] == keys[-1]
    assert sorted({k for w in windows for k in w}) == keys
    for before, after in zip(windows, windows[1:]):
        assert before[-12:] == after[:12]  # each window continues from the last 12 of the one before
    assert max(map(len, windows)) - min(map(len, windows)) <= 1  # evenly split, no stub window at the end


def test_overlap_similarity_puts_a_window_onto_the_chain():
    rng = np.random.default_rng(4)
    q = np.linalg.qr(rng.normal(size=(3, 3)))[0]
    R = q * np.sign(np.linalg.det(q))
    s, t = 0.37, np.array([2.0, -1.0, 5.0])
    chain, local = {}, {}
    for i in range(6):  # cameras on a nearly straight path (a centre-only fit leaves the roll about it loose)
        Rl = np.linalg.qr(rng.normal(size=(3, 3)))[0]
        Rl = Rl * np.sign(np.linalg.det(Rl))
        c_local = np.array([0.1 * i, 0.002 * i * i, 0.0])
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = Rl, -Rl @ c_local
        local[i] = T
        Tc = np.eye(4)
        Tc[:3, :3] = Rl @ R.T
        Tc[:3, 3] = -Tc[:3, :3] @ (s * R @ c_local + t)
        chain[i] = Tc
    est = _overlap_similarity(chain, local, list(range(6)))
    assert est[0] == pytest.approx(s) and np.allclose(est[1], R) and np.allclose(est[2], t)
    assert _overlap_similarity(chain, local, [0, 1]) is None  # too few shared keyframes


def test_agreement_needs_different_focal_starts():
    assert not _independent(Attempt("a"), Attempt("b", keyframe_motion_px=30.0))  # same 1.2 x start
    assert _independent(Attempt("a"), Attempt("b", focal_factor=0.87))
    assert _independent(Attempt("a"), Attempt("b", map_focal=True, refine_k1=True))
    # the default attempts offer independent pairs early (the first two already differ)
    assert _independent(DEFAULT_ATTEMPTS[0], DEFAULT_ATTEMPTS[1])


def _result(name: str, focal: float, error: float, failed: tuple[str, ...] = ()) -> _Result:
    return _Result(AttemptReport(name, 10, 1, 60, focal, focal, 0.0, 6.0, error, 50, 1.0, failed))


def test_settled_attempts_start_from_the_best_refit_focal():
    tried = [Attempt("a"), Attempt("b", focal_factor=0.87), Attempt("c", focal_factor=0.45)]
    results = [_result("a", 480.0, 0.95), _result("b", 330.0, 0.78), _result("c", 260.0, 0.45)]
    settled = _settled_attempts(results, tried, 512)
    assert [a.name for a in settled] == ["settled", "settled-dense"]
    assert all(a.focal_factor * 512 == pytest.approx(260.0) for a in settled)
    # a start from the best attempt's own settings differs enough to count as independent evidence
    assert all(_independent(a, tried[2]) for a in settled)
    # the lowest-error attempt that failed its checks is not followed
    failed = [_result("a", 480.0, 0.95), _result("b", 330.0, 0.78), _result("c", 260.0, 0.45, ("registered 5/60",))]
    assert settled_focal(_settled_attempts(failed, tried, 512)) == pytest.approx(330.0)
    # no re-map when some attempt already started within 5 % of that focal, or when nothing passed
    near = [_result("a", 600.0, 0.3), _result("b", 330.0, 0.78), _result("c", 260.0, 0.45)]
    assert _settled_attempts(near, tried, 512) == []
    assert _settled_attempts([_result("a", 480.0, 0.9, ("no model",))], tried[:1], 512) == []


def test_focal_determined_needs_a_clearly_worse_fit_at_other_focals():
    base = _result("a", 700.0, 0.3).report
    flat = dataclasses.replace(base, model_error_px=0.316, focal_profile_px=(0.319, 0.314))  # lucia's numbers
    sharp = dataclasses.replace(base, model_error_px=0.244, focal_profile_px=(0.349, 0.321))  # a generated clip
    diverged = dataclasses.replace(base, model_error_px=0.4, focal_profile_px=(float("inf"), 0.9))
    assert flat.focal_determined is False and sharp.focal_determined is True and diverged.focal_determined is True
    assert base.focal_determined is None  # not measured
    # the flag survives the cameras.json round trip
    from mcfx.cameras import _diagnostics_from_dict, ParallaxCheck, SolveDiagnostics

    diag = SolveDiagnostics("trusted", 700.0, 0.0, 0.3, 6.0, ParallaxCheck(5.0, 0.6, (8,), 1, 100), (flat,),
                            "a", {"with": "b", "focal_rel": 0.01, "path_rel": 0.01}, 1.0, focal_determined=False)
    back = _diagnostics_from_dict(json.loads(json.dumps(diag.to_dict())))
    assert back.focal_determined is False and back.attempts[0].focal_profile_px == (0.319, 0.314)


def settled_focal(attempts: list[Attempt]) -> float:
    return attempts[0].focal_factor * 512


def test_format_frame_ranges():
    assert format_frame_ranges([0, 1, 2, 5, 7, 8]) == "0-2, 5, 7-8"
    assert format_frame_ranges([]) == ""


def test_interpolated_pose_lies_between_neighbours():
    a, b = np.eye(4), np.eye(4)
    b[:3, 3] = [-2.0, 0.0, 0.0]  # centre at (2, 0, 0)
    mid = _interpolate_pose({0: a, 4: b}, 1)
    np.testing.assert_allclose(Camera(np.eye(3), mid).center, [0.5, 0, 0], atol=1e-12)
    np.testing.assert_allclose(_interpolate_pose({0: a, 4: b}, 6), b)


def test_bad_input():
    with pytest.raises(McfxError, match="only 3 frames"):
        solve_cameras(np.zeros((3, 32, 32, 3), np.uint8))
    with pytest.raises(ValueError):
        solve_cameras(np.zeros((10, 32, 32), np.uint8))
    with pytest.raises(McfxError, match="could be matched"):  # textureless: nothing to match
        solve_cameras(np.full((12, 64, 96, 3), 128, np.uint8))


def test_json_round_trip_and_malformed(tmp_path):
    K = np.array([[100.0, 0, 31.5], [0, 100.0, 23.5], [0, 0, 1]])
    cams = [Camera(K, np.eye(4)), Camera(K, np.diag([1.0, 1.0, 1.0, 1.0]))]
    solve = CameraSolve(64, 48, 24.0, cams, np.array([True, False]), np.zeros((2, 3)), np.zeros((2, 3), np.uint8),
                        np.array([0, 2, 2]), np.array([0, 1]), np.zeros((2, 2), np.float32))
    save_solve(tmp_path, solve)
    doc = json.loads((tmp_path / "cameras.json").read_text())
    assert set(doc) >= {"width", "height", "fps", "frames"}
    assert doc["frames"][1] == {"index": 1, "K": K.tolist(), "world_to_cam": np.eye(4).tolist(), "registered": False}
    back = load_solve(tmp_path)
    assert back.width == 64 and back.registered.tolist() == [True, False]
    np.testing.assert_array_equal(back.observed(0), [0, 1])
    doc["frames"][0]["K"] = [[1, 2], [3, 4]]
    with pytest.raises(McfxError, match="malformed"):
        CameraSolve.from_json(doc)


# ---------------------------------------------------------------- ground truth

def test_static_camera_gives_no_parallax_before_solving():
    clip = cached_clip(dataclasses.replace(SMALL_SYNTH_CONFIG, camera_motion="static"))
    with pytest.raises(NoParallaxError, match="does not move") as info:
        solve_cameras(clip.frames, clip.person_ids > 0, fps=clip.fps)
    assert not hasattr(info.value, "attempts")  # refused before any mapping attempt


@pytest.mark.slow
def test_synthetic_clip_every_frame_registers_and_matches_ground_truth(synth_clip, monkeypatch):
    import contextlib
    import types

    import pycolmap

    from mcfx import cameras

    seen = []  # the keyframe models the focal profile looked at
    full_profile = cameras._focal_profile
    monkeypatch.setattr(cameras, "_focal_profile", lambda rec, *a: seen.append((pycolmap.Reconstruction(rec), a))
                        or full_profile(rec, *a))
    solve = solve_cameras(synth_clip.frames, synth_clip.person_ids > 0, fps=synth_clip.fps)
    # A long clip's profile is measured on the middle keyframes only: on this clip's model, 8 of them give
    # the same answer (the focal is pinned) against their own re-adjusted reference error.
    rec, (camera_id, ba, _) = seen[0]
    args = (camera_id, ba, types.SimpleNamespace(quiet=contextlib.nullcontext))  # the solve's scratch is gone
    full, none = full_profile(rec, *args)
    monkeypatch.setattr(cameras, "FOCAL_PROFILE_MAX_IMAGES", 8)
    window, reference = full_profile(rec, *args)
    assert none is None and rec.num_reg_images() > 8 and np.isfinite(reference)
    assert min(full) > cameras.FOCAL_PROFILE_MARGIN * cameras._median_point_error(rec)
    assert min(window) > cameras.FOCAL_PROFILE_MARGIN * reference
    n = len(synth_clip.frames)
    assert solve.registered.all()
    err = _centre_errors(solve.cameras, synth_clip.cameras)
    assert err.max() < 0.01, err.max()
    assert solve.diagnostics.verdict == "trusted"
    assert abs(solve.cameras[0].K[0, 0] / synth_clip.K[0, 0] - 1) < 0.03
    assert solve.diagnostics.focal_determined is True  # a room seen from a moving camera pins the focal
    # rotations agree too (after the same alignment the relative rotations must match)
    for i in range(0, n - 5, 5):
        rel_est = solve.cameras[i + 5].world_to_cam[:3, :3] @ solve.cameras[i].world_to_cam[:3, :3].T
        rel_gt = synth_clip.cameras[i + 5].world_to_cam[:3, :3] @ synth_clip.cameras[i].world_to_cam[:3, :3].T
        angle = np.degrees(np.arccos(np.clip((np.trace(rel_est.T @ rel_gt) - 1) / 2, -1, 1)))
        assert angle < 0.3, (i, angle)
    # sparse anchors: every frame sees points, in front of the camera, at GT depth up to one global scale
    scales = []
    for i in range(0, n, 10):
        uv, z = solve.sparse_depth(i)
        assert len(z) >= 10 and (z > 0).all()
        u, v = np.round(uv).astype(int).T
        keep = (u >= 0) & (u < solve.width) & (v >= 0) & (v < solve.height)
        gt = synth_clip.depth[i][v[keep], u[keep]]
        scales.append(np.median(gt / z[keep]))
    assert np.std(scales) / np.mean(scales) < 0.02
    # the paper's pairs exist for every frame on a clip with good parallax
    pairs = select_pairs(solve)
    assert frames_without_pair(pairs, n) == []
    assert all(abs(p.ref - p.src) <= 10 and p.overlap >= 0.6 for p in pairs)


def test_a_clip_mapped_in_keyframe_windows_keeps_one_path_and_one_scale(synth_clip):
    """A long clip's keyframes are mapped window by window (bounded memory); windows of 10 keyframes force
    that on this short clip: the chained windows must still give one path, one lens and one scale."""
    solve = solve_cameras(synth_clip.frames, synth_clip.person_ids > 0, fps=synth_clip.fps,
                          options=SolveOptions(max_window_keyframes=10, window_overlap_keyframes=5))
    chosen = next(a for a in solve.diagnostics.attempts if a.name == solve.diagnostics.chosen_attempt)
    assert chosen.n_windows >= 3 and solve.registered.all()
    assert solve.diagnostics.verdict == "trusted"
    assert abs(solve.cameras[0].K[0, 0] / synth_clip.K[0, 0] - 1) < 0.03
    err = _centre_errors(solve.cameras, synth_clip.cameras)
    assert err.max() < 0.01, err.max()  # one model: 0.004; these windows: 0.004-0.006
    n = len(synth_clip.frames)
    for i in range(n - 5):  # no jump at a window's seam: every 5-frame relative rotation matches
        rel_est = solve.cameras[i + 5].world_to_cam[:3, :3] @ solve.cameras[i].world_to_cam[:3, :3].T
        rel_gt = synth_clip.cameras[i + 5].world_to_cam[:3, :3] @ synth_clip.cameras[i].world_to_cam[:3, :3].T
        assert np.degrees(np.arccos(np.clip((np.trace(rel_est.T @ rel_gt) - 1) / 2, -1, 1))) < 0.3, i
    scales = []  # the sparse points of every window at GT depth up to one scale (one model: 0.04 %; here ~1 %)
    for i in range(0, n, 5):
        uv, z = solve.sparse_depth(i)
        u, v = np.round(uv).astype(int).T
        keep = (u >= 0) & (u < solve.width) & (v >= 0) & (v < solve.height)
        scales.append(np.median(synth_clip.depth[i][v[keep], u[keep]] / z[keep]))
    assert np.std(scales) / np.mean(scales) < 0.03


# ---------------------------------------------------------------- real footage

@pytest.mark.slow
def test_real_clip_lucia_subset():
    folder = SHARED / "data" / "davis2016" / "lucia"
    if not folder.is_dir():
        pytest.skip(f"shared data not found at {folder}")
    import cv2

    files = sorted((folder / "JPEGImages").glob("*.jpg"))[:40]
    frames = np.stack([cv2.resize(cv2.imread(str(f))[:, :, ::-1], (512, 288), interpolation=cv2.INTER_AREA)
                       for f in files])
    solve = solve_cameras(frames, fps=24.0, options=SolveOptions())
    assert solve.registered.mean() >= 0.9
    d = solve.diagnostics
    assert d.agreement["focal_rel"] <= 0.1 and d.agreement["path_rel"] <= 0.03
    assert d.median_tri_angle_deg >= SolveOptions().low_parallax_tri_angle_deg and abs(d.k1) < 0.3


@pytest.mark.slow
def test_real_clip_parkour_wide_angle_lens():
    """An action-camera lens (~260 px at 512 px, ~89 deg): far below every fixed start but the wide-angle
    one; the settled re-map must confirm it. Person masks as the pipeline passes them (here DAVIS's);
    one thread, because COLMAP's threaded matching and mapping are not reproducible (single-threaded
    runs were bit-identical)."""
    folder = SHARED / "data" / "davis2016" / "parkour"
    if not folder.is_dir():
        pytest.skip(f"shared data not found at {folder}")
    import cv2

    files = sorted((folder / "JPEGImages").glob("*.jpg"))
    frames = np.stack([cv2.resize(cv2.imread(str(f))[:, :, ::-1], (512, 288), interpolation=cv2.INTER_AREA)
                       for f in files])
    masks = np.stack([cv2.resize(cv2.imread(str(folder / "Annotations" / (f.stem + ".png")), 0), (512, 288),
                                 interpolation=cv2.INTER_NEAREST) > 127 for f in files])
    solve = solve_cameras(frames, masks, fps=24.0, options=SolveOptions(num_threads=1))
    d = solve.diagnostics
    assert solve.registered.all()
    assert 240 <= d.focal <= 285, d.focal
    assert d.agreement["focal_rel"] <= 0.1 and d.agreement["path_rel"] <= 0.03
    # a smooth hand-held path, not the broken ones of start-biased solves (path 2.4-8.3x the span there)
    c = np.array([cam.center for cam in solve.cameras])
    assert np.linalg.norm(np.diff(c, axis=0), axis=1).sum() < 1.3 * np.linalg.norm(c[-1] - c[0])


def test_pure_rotation_is_refused_before_mapping_with_the_rotation_evidence():
    clip = cached_clip(dataclasses.replace(SMALL_SYNTH_CONFIG, camera_motion="rotation"))
    with pytest.raises(NoParallaxError, match=r"only rotates.*pure rotation.*explains the matches") as info:
        solve_cameras(clip.frames, clip.person_ids > 0, fps=clip.fps)
    assert not hasattr(info.value, "attempts")  # the wide-gap matches decided it: no mapping attempt ran
    ratio = float(info.value.problem.split("x their epipolar noise")[0].split(", ")[-1])
    assert ratio < SolveOptions().rotation_ratio


def test_rotation_only_fit_recovers_a_pan_and_not_a_dolly():
    from scipy.spatial.transform import Rotation

    from mcfx.geometry import fit_rotation_only

    rot = lambda v: Rotation.from_rotvec(v).as_matrix()  # noqa: E731

    rng = np.random.default_rng(3)
    K = np.array([[300.0, 0, 128], [0, 300.0, 72], [0, 0, 1]])
    pts = np.c_[rng.uniform(-3, 3, 400), rng.uniform(-1.5, 1.5, 400), rng.uniform(2, 8, 400)]

    def view(R, c):
        x = (pts - c) @ R.T @ K.T
        return x[:, :2] / x[:, 2:]

    ua = view(np.eye(3), np.zeros(3))
    pan = [(ua, view(rot([0.0, 0.15, 0.02]), np.zeros(3)) + rng.normal(0, 0.3, (400, 2)))]
    fit = fit_rotation_only(pan, 256, 144)
    assert abs(fit.focal / 300 - 1) < 0.03 and np.quantile(fit.residuals[0], 0.9) < 1.0
    dolly = [(ua, view(rot([0.0, 0.05, 0.0]), np.array([0.4, 0.0, 0.0])) + rng.normal(0, 0.3, (400, 2)))]
    assert np.quantile(fit_rotation_only(dolly, 256, 144).residuals[0], 0.9) > 5.0


def test_grades_name_every_reason():
    from mcfx.cameras import ParallaxCheck, _grade

    opts = SolveOptions()
    good = ParallaxCheck(20.0, 0.8, (8, 16), 8, 900, rotation_ratio=12.0)
    rep = dataclasses.replace(_result("a", 500.0, 0.3).report, median_tri_angle_deg=6.0)
    assert _grade(rep, rep, 0.02, good, opts) == ("trusted", ())
    verdict, warnings = _grade(rep, dataclasses.replace(rep, focal=420.0), 0.16, good, opts)
    assert verdict == "focal uncertain" and "--focal" in warnings[0]
    weak = dataclasses.replace(good, rotation_ratio=4.0)
    verdict, warnings = _grade(dataclasses.replace(rep, median_tri_angle_deg=2.0), rep, 0.16, weak, opts)
    assert verdict == "low parallax" and len(warnings) == 2  # the worse grade wins, both reasons are said
    flat = dataclasses.replace(rep, focal=237.0, model_error_px=0.193, focal_profile_px=(0.193, 0.192))
    assert flat.focal_profile_rise < 1.015  # generated sideways travel without rotation: 62 % off when refit
    verdict, warnings = _grade(dataclasses.replace(rep, focal=443.0), flat, 0.002, good, opts, prior_of=flat)
    assert verdict == "focal uncertain" and "held at the 60 deg prior (443 px)" in warnings[0]


@pytest.mark.slow
def test_pan_and_dolly_of_one_room_get_the_right_verdicts():
    from mcfx.synth import pan_and_dolly

    # the working resolution the thresholds were chosen at (parallax in pixels halves at 256 px); one thread:
    # COLMAP's threaded matching and mapping are not reproducible
    pan_cfg, dolly_cfg = pan_and_dolly(seed=2, width=512, height=288)
    pan, dolly = cached_clip(pan_cfg), cached_clip(dolly_cfg)
    options = SolveOptions(num_threads=1)
    with pytest.raises(NoParallaxError, match="only rotates"):
        solve_cameras(pan.frames, pan.person_ids > 0, fps=pan.fps, options=options)
    solve = solve_cameras(dolly.frames, dolly.person_ids > 0, fps=dolly.fps, options=options)
    assert solve.diagnostics.verdict in VERDICTS and solve.registered.all()  # delivered, whatever the grade
    assert _centre_errors(solve.cameras, dolly.cameras).mean() < 0.01


@pytest.mark.slow
def test_one_dominant_textured_plane_and_a_known_focal():
    """A mural covers the back wall: one homography explains most matches although the camera translates
    (the old gate refused such clips). With --focal the solve keeps the given focal exactly."""
    cfg = dataclasses.replace(SMALL_SYNTH_CONFIG, n_frames=40, width=512, height=288, back_wall="mural",
                              camera_motion="lateral", camera_travel=0.8, seed=5, room_depth=6.0)
    clip = cached_clip(cfg)
    solve = solve_cameras(clip.frames, clip.person_ids > 0, fps=clip.fps, options=SolveOptions(num_threads=1))
    # one homography explains the wide-gap matches about as well as the old gate's 0.45 px rotation limit
    # (measured 0.44 px), while the rotation test sees the translation
    assert solve.diagnostics.parallax.homography_residual_px < 0.6
    assert solve.diagnostics.parallax.rotation_ratio > SolveOptions().rotation_ratio
    assert solve.diagnostics.verdict != "refused" and _centre_errors(solve.cameras, clip.cameras).mean() < 0.01
    given = 1.1 * clip.K[0, 0]  # a slightly wrong lens: held, not re-estimated
    known = solve_cameras(clip.frames, clip.person_ids > 0, fps=clip.fps,
                          options=SolveOptions(focal_px=given, num_threads=1))
    assert known.cameras[0].K[0, 0] == pytest.approx(given, rel=1e-9)
    assert known.diagnostics.focal_source == "given" and known.diagnostics.focal_determined is None
    assert _centre_errors(known.cameras, clip.cameras).mean() < 0.02


# ---------------------------------------------------------------- command line

def test_cli_json_carries_the_verdict_grade_and_the_fov_option(tmp_path):
    from click.testing import CliRunner

    from mcfx.cli import main

    clip = cached_clip(dataclasses.replace(SMALL_SYNTH_CONFIG, n_frames=30, width=512, height=288, camera_travel=1.2))
    video = clip.write_video(tmp_path / "dolly.mp4")
    fov = 2 * np.degrees(np.arctan(clip.width / 2 / clip.K[0, 0]))
    result = CliRunner().invoke(main, ["cameras", str(video), "-o", str(tmp_path / "ws"), "-q", "--json",
                                       "--fov", f"{fov:.4f}"])
    assert result.exit_code == 0, result.output
    summary = json.loads(result.stdout)
    assert summary["verdict"] in ("trusted", "focal uncertain", "low parallax")
    assert summary["focal_px"] == pytest.approx(clip.K[0, 0], rel=1e-3) and summary["focal_source"] == "given"
    doc = json.loads((tmp_path / "ws" / "cameras.json").read_text())
    assert doc["solve"]["verdict"] == summary["verdict"] and "warnings" in doc["solve"]
    bad = CliRunner().invoke(main, ["cameras", str(video), "-o", str(tmp_path / "ws2"), "-q", "--fov", "200"])
    assert bad.exit_code == 2 and bad.stderr.startswith("error: --fov must be")




def test_cli_static_clip_one_line_error_and_consistent_workspace(tmp_path):
    from click.testing import CliRunner

    from mcfx.cli import main

    clip = cached_clip(dataclasses.replace(SMALL_SYNTH_CONFIG, camera_motion="static"))
    video = clip.write_video(tmp_path / "static.mp4")
    ws = tmp_path / "ws"
    result = CliRunner().invoke(main, ["cameras", str(video), "-o", str(ws), "-q"])
    assert result.exit_code == NoParallaxError.exit_code
    lines = [line for line in result.stderr.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: the camera does not move"), lines
    assert not (ws / "cameras.json").exists() and not (ws / "pairs.json").exists()
    manifest = json.loads((ws / "manifest.json").read_text())
    assert manifest["stages"]["cameras"]["complete"] is False


def test_cli_missing_file(tmp_path):
    from click.testing import CliRunner

    from mcfx.cli import main

    result = CliRunner().invoke(main, ["cameras", str(tmp_path / "nope.mp4"), "-q"])
    assert result.exit_code != 0 and result.stderr.startswith("error:")
