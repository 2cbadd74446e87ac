"""`mcfx depth` end to end on a generated clip: accuracy against exact ground truth, caching, resume, errors."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest
from click.testing import CliRunner

from mcfx.cli import main
from mcfx.errors import NoParallaxError
from mcfx.pipeline import DepthOptions, run_depth
from mcfx.synth import SceneConfig, generate_clip

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def depth_run(small_synth_clip, tmp_path_factory):
    folder = tmp_path_factory.mktemp("pipeline")
    video = folder / "clip.mp4"
    small_synth_clip.write_video(video)
    summary = run_depth(video, folder / "clip.mcfx", DepthOptions(engine="geometric", exports=("png16",)))
    return small_synth_clip, video, summary


def _global_scale_errors(clip, ws_path):
    pred = np.stack([np.load(ws_path / "depth" / f"{i:05d}.npy") for i in range(len(clip.depth))])
    gt, people = clip.depth, clip.person_ids > 0
    scale = np.exp(np.median(np.log(gt[~people]) - np.log(pred[~people])))  # one scale for the whole clip
    rel = np.abs(pred * scale - gt) / gt
    return pred, rel, people


def test_depth_for_every_frame_matches_ground_truth(depth_run):
    clip, _, summary = depth_run
    ws = summary.workspace
    pred, rel, people = _global_scale_errors(clip, Path(ws))
    assert pred.shape == clip.depth.shape and np.isfinite(pred).all() and pred.min() > 0
    assert summary.registered == len(clip.depth)
    assert np.median(rel[~people]) < 0.04
    assert np.percentile(rel[~people], 75) < 0.10
    # people get their own depth (ground-contact prior), not the depth of the wall behind them
    wall_error = np.abs(clip.background_depth - clip.depth) / clip.depth
    print("people median rel", np.median(rel[people]), "wall behind", np.median(wall_error[people]))
    assert np.median(rel[people]) < 0.25
    assert np.median(rel[people]) < 0.5 * np.median(wall_error[people])
    assert summary.temporal_consistency is not None and summary.temporal_consistency < 0.05
    # both people walk: no track is taken for someone standing still (people/tracks.json)
    tracks = json.loads((Path(ws) / "people" / "tracks.json").read_text())["tracks"]
    assert tracks and not any(t["still"] for t in tracks)
    # every stage reports its peak memory, and the run's peak is the largest of them
    assert set(summary.peak_rss_mb) >= {"decode", "people_initial", "cameras", "parallax", "people", "depth", "total"}
    assert summary.peak_rss_mb["total"] >= max(v for k, v in summary.peak_rss_mb.items() if k != "total") > 50


def test_temporal_fusion_makes_static_depth_steadier_and_no_worse(depth_run):
    from mcfx.cameras import load_solve
    from mcfx.engines.temporal import temporal_consistency

    clip, _, summary = depth_run
    ws = Path(summary.workspace)
    engine = np.stack([np.load(ws / "depth_engine" / f"{i:05d}.npy") for i in range(len(clip.depth))])
    fused, rel, people = _global_scale_errors(clip, ws)
    scale = np.exp(np.median(np.log(clip.depth[~people]) - np.log(engine[~people])))
    rel_engine = np.abs(engine * scale - clip.depth) / clip.depth
    print("static median rel: engine", np.median(rel_engine[~people]), "fused", np.median(rel[~people]))
    assert np.median(rel[~people]) <= np.median(rel_engine[~people])
    import cv2

    found = np.stack([cv2.imread(str(ws / "people" / f"{i:05d}.png"), 0) > 127 for i in range(len(clip.depth))])
    # the people it found are not averaged with the static scene: each track keeps its engine depth up to one
    # scale per frame (its depth along the track, `temporal.along_tracks`)
    for i in range(len(clip.depth)):
        tracks = cv2.imread(str(ws / "people" / "tracks" / f"{i:05d}.png"), cv2.IMREAD_UNCHANGED)
        for k in np.unique(tracks[found[i] & (tracks > 0)]):
            ratio = fused[i][found[i] & (tracks == k)] / engine[i][found[i] & (tracks == k)]
            np.testing.assert_allclose(ratio, ratio[0], rtol=1e-5)
    # and those scales bring the people no farther from the truth
    on = found & people
    print("people median rel: engine", np.median(rel_engine[on]), "fused", np.median(rel[on]))
    assert np.median(rel[on]) <= 1.05 * np.median(rel_engine[on])  # (a 24-frame clip: 0.125 -> 0.127)
    cams = load_solve(ws).cameras
    static = [~p for p in people]
    assert temporal_consistency(list(fused), cams, static) < 0.5 * temporal_consistency(list(engine), cams, static)


def test_rerun_reuses_every_stage_and_a_changed_option_recomputes_downstream_only(depth_run):
    clip, video, summary = depth_run
    ws = Path(summary.workspace)
    stamp = {p: p.stat().st_mtime_ns for p in [ws / "cameras.json", ws / "depth" / "00003.npy"]}
    run_depth(video, ws, DepthOptions(engine="geometric", exports=("png16",)))
    assert all(p.stat().st_mtime_ns == t for p, t in stamp.items())
    run_depth(video, ws, DepthOptions(engine="geometric", n_sources=2))
    assert (ws / "cameras.json").stat().st_mtime_ns == stamp[ws / "cameras.json"]
    assert (ws / "depth" / "00003.npy").stat().st_mtime_ns != stamp[ws / "depth" / "00003.npy"]
    manifest = json.loads((ws / "manifest.json").read_text())
    assert manifest["stages"]["pairs"]["params"]["n_sources"] == 2


def test_interrupted_depth_stage_resumes(depth_run):
    clip, video, summary = depth_run
    ws = Path(summary.workspace)
    options = DepthOptions(engine="geometric", n_sources=2)
    run_depth(video, ws, options)  # a finished state for these options, whatever ran before on this worker
    manifest = json.loads((ws / "manifest.json").read_text())
    manifest["stages"]["depth"]["complete"] = False  # as if killed during the depth stage
    (ws / "manifest.json").write_text(json.dumps(manifest))
    kept = ws / "depth" / "00000.npy"
    kept_time = kept.stat().st_mtime_ns
    (ws / "depth" / "00005.npy").unlink()
    run_depth(video, ws, options)
    assert (ws / "depth" / "00005.npy").exists() and kept.stat().st_mtime_ns == kept_time


def test_cli_json_summary(depth_run):
    _, video, summary = depth_run
    result = CliRunner().invoke(main, ["depth", str(video), "-o", summary.workspace, "--engine", "geometric",
                                       "--sources", "2", "--json", "--quiet"])
    assert result.exit_code == 0, result.output
    doc = json.loads(result.stdout)
    assert doc["frames"] == 24 and doc["engine"] == "geometric" and doc["registered"] == 24


def test_static_camera_gets_layered_depth_unless_parallax_depth_is_asked_for(tmp_path, monkeypatch):
    """A tripod shot: `mcfx depth` solves it as `static` and gives it the layered engine's depth (people in
    front of what is behind them), labelled approximate; `--engine geometric` keeps the refusal."""
    monkeypatch.setenv("MCFX_HOME", str(tmp_path / "home"))  # no single-view checkpoint installed
    clip = generate_clip(SceneConfig(n_frames=16, width=256, height=144, seed=1, camera_motion="static"))
    video = tmp_path / "static.mp4"
    clip.write_video(video)
    with pytest.raises(NoParallaxError):
        run_depth(video, tmp_path / "ws", DepthOptions(engine="geometric"))
    result = CliRunner().invoke(main, ["depth", str(video), "-o", str(tmp_path / "ws"), "--quiet",
                                       "--engine", "geometric"])
    assert result.exit_code == 3
    assert "moving camera" in result.stderr or "parallax" in result.stderr
    assert len(result.stderr.strip().splitlines()) == 1

    result = CliRunner().invoke(main, ["depth", str(video), "-o", str(tmp_path / "ws"), "--json"])
    assert result.exit_code == 0, result.output
    summary = json.loads(result.stdout)
    assert summary["engine"] == "layered-approximate" and summary["verdict"] == "static"
    assert "approximate" in result.stderr
    manifest = json.loads((tmp_path / "ws" / "manifest.json").read_text())
    assert manifest["frames_by_engine"] == {"layered-approximate": list(range(16))}
    cameras = json.loads((tmp_path / "ws" / "cameras.json").read_text())
    assert cameras["solve"]["verdict"] == "static" and cameras["solve"]["focal_source"] == "prior"
    depth = np.stack([np.load(tmp_path / "ws" / "depth" / f"{i:05d}.npy") for i in range(16)])
    people = np.stack([cv2.imread(str(tmp_path / "ws" / "people" / f"{i:05d}.png"), cv2.IMREAD_GRAYSCALE) > 127
                       for i in range(16)])
    assert depth.min() > 0 and np.isfinite(depth).all()
    # the people stage's hand-offs: a soft matte and the track ids, consistent with the mask
    alpha = cv2.imread(str(tmp_path / "ws" / "people" / "alpha" / "00008.png"), cv2.IMREAD_UNCHANGED)
    tracks = cv2.imread(str(tmp_path / "ws" / "people" / "tracks" / "00008.png"), cv2.IMREAD_UNCHANGED)
    assert alpha.dtype == np.uint8 and tracks.dtype == np.uint16
    assert ((alpha >= 128) == people[8]).mean() > 0.99 and ((tracks > 0) <= people[8]).all()
    # wherever the detector found a person, that person is in front of the scene seen around them
    if people.any():
        truth = clip.person_ids > 0
        found = people & truth
        nearer = [np.median(depth[i][found[i]]) < np.median(depth[i][~truth[i]]) for i in range(16) if found[i].sum() > 50]
        assert nearer and np.mean(nearer) >= 0.9, nearer


def test_depth_without_the_person_detector(small_synth_clip, tmp_path, monkeypatch):
    """A machine without mediapipe still gets depth: people come from the motion source only."""
    import mcfx.people.learned

    monkeypatch.setattr(mcfx.people.learned, "learned_available", lambda: False)
    video = tmp_path / "clip.mp4"
    small_synth_clip.write_video(video)
    summary = run_depth(video, tmp_path / "ws", DepthOptions(engine="geometric", max_frames=12))
    manifest = json.loads((tmp_path / "ws" / "manifest.json").read_text())
    assert "people_initial" not in manifest["stages"]
    assert manifest["stages"]["people"]["params"]["sources"] == ["motion"]
    depth = np.stack([np.load(tmp_path / "ws" / "depth" / f"{i:05d}.npy") for i in range(12)])
    assert summary.frames == 12 and depth.min() > 0


def test_static_camera_falls_back_to_the_single_view_network(tmp_path, monkeypatch):
    """With inc_3 installed, a clip without parallax still gets depth for every frame, recorded as such."""
    import torch

    from mcfx.engines import checkpoints
    from mcfx.engines.hourglass import HourglassModel

    monkeypatch.setenv("MCFX_HOME", str(tmp_path / "home"))
    torch.manual_seed(0)
    weights = tmp_path / checkpoints.official_name(3)
    torch.save(HourglassModel(3).state_dict(), weights)  # the official layout, random values
    checkpoints.install(str(weights))
    clip = generate_clip(SceneConfig(n_frames=8, width=128, height=80, seed=1, camera_motion="static"))
    video = tmp_path / "static.mp4"
    clip.write_video(video)
    summary = run_depth(video, tmp_path / "ws", DepthOptions(learned_people=False))
    manifest = json.loads((tmp_path / "ws" / "manifest.json").read_text())
    assert summary.engine == "mannequin-inc3" and summary.verdict == "static"
    assert manifest["frames_by_engine"] == {"mannequin-inc3": list(range(8))}
    cameras = json.loads((tmp_path / "ws" / "cameras.json").read_text())
    assert cameras["solve"]["kind"] == "rotation"
    assert np.allclose([f["world_to_cam"] for f in cameras["frames"]], np.eye(4), atol=1e-2)
    depth = np.stack([np.load(tmp_path / "ws" / "depth" / f"{i:05d}.npy") for i in range(8)])
    assert depth.shape == (8, 80, 128) and np.isfinite(depth).all() and depth.min() > 0
    # each frame's scale is chained to its neighbours: the median depth must not jump between frames
    medians = np.median(depth.reshape(8, -1), axis=1)
    assert np.abs(np.diff(np.log(medians))).max() < 0.05


def test_a_refused_clip_whose_rotation_cannot_be_solved_gets_one_assumed_pose(tmp_path):
    """The last resort writes the same cameras.json as the rotation solve, a static verdict and a warning."""
    from types import SimpleNamespace

    from mcfx.pipeline import assumed_static, rotation_solve_from_json, still_verdict
    from mcfx.rotation_solve import prior_focal

    ws = SimpleNamespace(working_size=(256, 144), source_size=(1280, 720), n_frames=5, path=tmp_path, fps=25.0)
    solve = assumed_static(ws, DepthOptions(), "frames 2 and 3 could not be matched")
    doc = json.loads((tmp_path / "cameras.json").read_text())
    assert still_verdict(doc) and doc["solve"]["verdict"] == "static" and len(doc["frames"]) == 5
    back = rotation_solve_from_json(doc)
    assert back.focal == prior_focal(256) and back.focal_source == "prior" and "could not be matched" in back.warnings[0]
    assert np.allclose(back.rotations, np.eye(3)) and solve.cameras()[0].K[0, 0] == back.focal
    given = assumed_static(ws, DepthOptions(focal_px=1000.0), "no matches")
    assert given.focal == 200.0 and given.focal_source == "given"
