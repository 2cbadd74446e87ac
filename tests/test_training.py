"""End to end: a synthetic clip through `mcfx depth` into the dataset format, `mcfx train` on it, `mcfx eval`,
and the trained checkpoint in `mcfx depth --weights`."""

from __future__ import annotations

import json

import numpy as np
import pytest
from click.testing import CliRunner

from mcfx.cli import main
from mcfx.synth import SceneConfig
from mcfx.training.cleaning import CleaningRules
from mcfx.training.dataset import load_dataset, write_clip, write_synthetic_clip
from mcfx.workspace import Workspace
from tests.conftest import cached_clip

CONFIG = SceneConfig(n_frames=32, width=224, height=128, seed=17, n_people=2, static_people=1)
SPLIT = CleaningRules(min_clip_frames=10)  # one short clip split in two; the 30-frame rule is tested below
EPOCHS = 8  # ~6.5 s an epoch on a free 2-core CPU


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    root = tmp_path_factory.mktemp("training")
    clip = cached_clip(CONFIG)
    ws = root / "clip.mcfx"
    train = write_synthetic_clip(clip, root / "train" / "a", ws, rules=SPLIT, frame_indices=range(0, 22))
    val = write_clip(ws, root / "val" / "a", list(clip.depth), target_source="rendered", align_scale=True,
                     human_masks_true=list(clip.person_ids > 0), frame_indices=range(22, 32), rules=SPLIT)
    assert train.kept and val.kept
    return root, clip, ws, train


def test_the_dataset_holds_the_workspace_inputs_and_the_scaled_true_depth(data):
    root, clip, ws_path, report = data
    ws = Workspace.existing(ws_path)
    frames = load_dataset(root / "train")["a"]
    assert [f.index for f in frames] == list(range(22)) and report.frames_kept == 22
    f = frames[5]
    np.testing.assert_array_equal(f.image, ws.frames()[5])
    np.testing.assert_array_equal(f.human_mask, ws.load_people_mask(5))
    np.testing.assert_array_equal(f.human_mask_true, clip.person_ids[5] > 0)
    np.testing.assert_allclose(f.camera.K, ws.load_cameras()[5].K)
    # the target is the exact depth in the solve's units: it agrees with confident D_pp (median within 2 %)
    ok = (f.parallax_depth > 0) & f.target_valid & (f.confidence > 0.5)
    assert ok.sum() > 1000
    assert abs(np.median(np.log(f.parallax_depth[ok] / f.target_depth[ok]))) < 0.02
    v = f.target_valid
    np.testing.assert_allclose(f.target_depth[v], clip.depth[5][v] * report.target_scale, rtol=1e-5)
    # cleaning removed only pixels where a confident D_pp disagrees with it by Delta > 0.2
    assert 0 < report.rejected_pixel_fraction < 0.05


def test_frames_and_clips_are_dropped_by_the_rules(data, tmp_path):
    root, clip, ws, _ = data
    targets = [d.copy() for d in clip.depth]
    targets[3][:, :] = 0.0  # no target: 0 % valid
    targets[4][:, 40:] = 0.0  # 40 of 224 columns valid: ~17.9 % (< 20 %)
    targets[6][:, 50:] = 0.0  # 50 columns: 22.3 %, kept
    r = write_clip(ws, tmp_path / "c", targets, target_source="rendered", align_scale=True,
                   frame_indices=range(12), rules=SPLIT)
    assert sorted(r.dropped_frames) == [3, 4] and r.frames_kept == 10 and r.kept
    assert json.loads((tmp_path / "c" / "clip.json").read_text())["frames"] == [0, 1, 2, 5, 6, 7, 8, 9, 10, 11]
    # the paper's 30-frame rule: 30 of 32 frames left is a clip, 29 is not (nothing written)
    targets[5][:, :] = 0.0
    assert write_clip(ws, tmp_path / "d", targets[:], target_source="rendered", align_scale=True).frames_kept == 29
    assert not (tmp_path / "d").exists()
    kept = write_clip(ws, tmp_path / "e", list(clip.depth), target_source="rendered", align_scale=True)
    assert kept.kept and kept.frames_kept == 32 and (tmp_path / "e" / "clip.json").exists()
    with pytest.raises(Exception, match="already exists"):
        write_clip(ws, tmp_path / "e", list(clip.depth), target_source="rendered")


def test_dataset_command_reads_a_folder_of_depth_maps(data, tmp_path):
    root, clip, ws, _ = data
    targets = tmp_path / "depth"
    targets.mkdir()
    for i, d in enumerate(clip.depth):
        np.save(targets / f"{i:05d}.npy", d)
    out = tmp_path / "ds" / "clip"
    args = ["dataset", str(ws), "--target", str(targets), "-o", str(out), "--source", "rendered", "--align-scale",
            "--json", "--quiet"]
    result = CliRunner().invoke(main, args)
    assert result.exit_code == 0, result.output
    report = json.loads(result.stdout)
    assert report["kept"] and report["frames_kept"] == 32 and report["target_scale"] > 0
    assert len(load_dataset(tmp_path / "ds")["clip"]) == 32
    again = CliRunner().invoke(main, args)
    assert again.exit_code != 0 and "already exists" in again.output
    np.save(targets / "00031.npy", np.zeros((3, 3, 3)))
    bad = CliRunner().invoke(main, args[:5] + [str(tmp_path / "other")])
    assert bad.exit_code != 0 and "not a 2-D float depth map" in bad.output


def test_train_lowers_validation_si_full_eval_reports_it_and_depth_loads_the_weights(data, tmp_path):
    root, clip, ws, _ = data
    run = tmp_path / "run"
    runner = CliRunner()
    args = ["train", str(root / "train"), "-o", str(run), "--val", str(root / "val"), "--channels", "7",
            "--epochs", str(EPOCHS), "--steps-per-epoch", "8", "--batch-size", "8", "--crop", "32x48", "--lr", "1e-3",
            "--quiet", "--json"]
    result = runner.invoke(main, args)
    assert result.exit_code == 0, result.output
    summary = json.loads(result.stdout)
    vals = [r["val"]["si_full"] for r in summary["history"]]
    start, best = vals[0], min(vals[1:])
    # the flat start (zero head) is the clip's spread of log depth; runs differ slightly from machine to machine
    # (threaded float sums in the backward pass), the best epoch measured 0.77-0.86 of the start
    assert best < 0.9 * start, vals
    log = [json.loads(line) for line in (run / "log.jsonl").read_text().splitlines()]
    assert [r["epoch"] for r in log] == list(range(EPOCHS + 1)) and all("mse" in r["train"] for r in log[1:])

    # the same run again is refused (nothing lost); --resume with nothing left to do changes nothing
    again = runner.invoke(main, args)
    assert again.exit_code != 0 and "already holds a training run" in again.output
    before = (run / "latest_net_G.pth").read_bytes()
    assert runner.invoke(main, args + ["--resume"]).exit_code == 0
    assert (run / "latest_net_G.pth").read_bytes() == before

    # mcfx eval on the validation clip reports the best epoch's number (the same frames, the same network)
    ev = runner.invoke(main, ["eval", str(root / "val"), "--weights", summary["best"], "--json", "--quiet"])
    assert ev.exit_code == 0, ev.output
    overall = json.loads(ev.stdout)["overall"]
    assert set(overall) == {"si_full", "si_env", "si_hum", "si_intra", "si_inter", "rmse", "rel"}
    assert overall["si_full"] == pytest.approx(best, rel=1e-5)
    table = runner.invoke(main, ["eval", str(root / "val"), "--weights", summary["best"], "--quiet"])
    assert "si-full" in table.output and "overall" in table.output

    # the checkpoint is in the official layout: `mcfx depth --weights` runs the network with it
    dep = runner.invoke(main, ["depth", str(ws.parent / f"{ws.name}.mp4"), "-o", str(ws), "--engine", "mannequin",
                               "--weights", summary["best"], "--long-side", "224", "--no-learned-people",
                               "--temporal-window", "0", "--quiet", "--json"])
    assert dep.exit_code == 0, dep.output
    assert json.loads(dep.stdout)["engine"] == "mannequin-inc7"
    depth = Workspace.existing(ws).load_depth(0)
    assert depth.shape == (128, 224) and np.all(np.isfinite(depth)) and depth.min() > 0


def test_train_refuses_bad_options_with_one_line(data, tmp_path):
    root = data[0]
    result = CliRunner().invoke(main, ["train", str(root / "train"), "-o", str(tmp_path / "r"), "--crop", "50x80"])
    assert result.exit_code != 0 and "multiple of 16" in result.output
    result = CliRunner().invoke(main, ["eval", str(tmp_path)])
    assert result.exit_code != 0 and "no dataset clips" in result.output


def test_multiview_target_without_cuda_matches_the_true_depth_of_the_static_scene(data, tmp_path):
    from mcfx.training.dataset import multiview_targets

    root, clip, ws, _ = data
    def scored(depths):  # static-scene coverage and |log error| (median, p90) after one scale for the clip
        static = [(clip.person_ids[i] == 0) & (depths[i] > 0) for i in range(len(depths))]
        ratio = np.concatenate([np.log(depths[i][m] / clip.depth[i][m]) for i, m in enumerate(static)])
        err = np.abs(ratio - np.median(ratio))
        return np.mean([m.sum() / (clip.person_ids[i] == 0).sum() for i, m in enumerate(static)]), \
            np.median(err), np.percentile(err, 90)

    workspace = Workspace.existing(ws)
    pp = scored([workspace.load_parallax(i)["depth"] for i in range(workspace.n_frames)])
    mv = scored(multiview_targets(ws, n_sources=6))
    # measured at 224x128: the 3-source D_pp covers 0.69 at 2.7 % / 10.4 %, six sources 0.76 at 2.7 % / 10.8 %
    assert mv[0] > pp[0] + 0.04 and mv[1] < 0.04 and mv[1] < 1.1 * pp[1] and mv[2] < 1.2 * pp[2], (mv, pp)
    out = tmp_path / "mv" / "clip"
    result = CliRunner().invoke(main, ["dataset", str(ws), "--target", "mvs:6", "-o", str(out), "--json", "--quiet",
                                       "--min-clip-frames", "10"])
    assert result.exit_code == 0, result.output
    assert json.loads(result.stdout)["kept"]
    assert json.loads((out / "clip.json").read_text())["target"]["source"] == "mcfx-multiview-6"
    bad = CliRunner().invoke(main, ["dataset", str(ws), "--target", "mvs:many", "-o", str(tmp_path / "x")])
    assert bad.exit_code != 0 and "whole number" in bad.output
