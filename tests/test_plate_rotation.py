"""Clean plates from homographies for a camera that only pans or stands still (no depth needed)."""

from __future__ import annotations

import numpy as np
import pytest

from mcfx.effects.plate_rotation import homography, remove_people_rotation
from mcfx.effects.remove_people import inpaint_only
from mcfx.rotation_solve import solve_rotation_only
from mcfx.synth import SceneConfig

from .conftest import cached_clip


def _psnr(a: np.ndarray, b: np.ndarray, mask: np.ndarray) -> float:
    err = float(((a.astype(float) - b.astype(float))[mask] ** 2).mean())
    return float("inf") if err == 0 else 10 * np.log10(255 ** 2 / err)


def test_homography_of_a_pan_maps_a_ray_to_its_rotated_image():
    K = np.array([[400.0, 0, 255.5], [0, 400.0, 143.5], [0, 0, 1]])
    c, s = np.cos(0.2), np.sin(0.2)
    R = np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])
    ray = np.array([0.1, -0.05, 1.0])  # a world direction, seen by the source (identity) and the target (R)
    x_src, x_tgt = K @ ray, K @ (R @ ray)
    mapped = homography(K, R, np.eye(3)) @ x_src
    np.testing.assert_allclose(mapped[:2] / mapped[2], x_tgt[:2] / x_tgt[2], atol=1e-9)


@pytest.mark.slow
def test_a_generated_pan_gets_clean_plates_from_other_frames():
    clip = cached_clip(SceneConfig(n_frames=30, width=512, height=288, seed=4, camera_motion="rotation",
                                   rotation_deg=25, fov_deg=70))
    masks = clip.person_ids > 0
    solve = solve_rotation_only(clip.frames, masks)  # the solved pan, not the true one
    ours, baseline = [], []
    for r in remove_people_rotation(clip.frames, masks, solve.cameras()[0].K, solve.rotations,
                                    indices=range(0, 30, 5)):
        if r.hole.any():
            assert r.filled_fraction > 0.98
            ours.append(_psnr(r.image, clip.background[r.index], r.hole))
            baseline.append(_psnr(inpaint_only(clip.frames[r.index], masks[r.index]), clip.background[r.index],
                                  r.hole))
    assert ours and min(ours) >= 30.0, ours
    assert np.median(ours) >= np.median(baseline) + 6.0, (ours, baseline)


def test_a_static_camera_fills_from_frames_where_the_background_was_seen():
    clip = cached_clip(SceneConfig(n_frames=16, width=256, height=144, seed=1, camera_motion="static"))
    masks = clip.person_ids > 0
    rotations = np.repeat(np.eye(3)[None], len(clip.frames), axis=0)
    r = next(remove_people_rotation(clip.frames, masks, clip.K, rotations, indices=[8]))
    seen = r.fill_source >= 0
    assert seen.sum() > 0.5 * r.hole.sum()  # walking people uncover most of their background within 16 frames
    assert _psnr(r.image, clip.background[8], seen) > 40.0


@pytest.mark.slow
def test_remove_people_command_on_a_pan_fills_through_homographies(tmp_path, monkeypatch):
    """A pan (no parallax, no single-view checkpoint installed): `mcfx remove-people` runs `mcfx depth`,
    which solves the camera as `rotation only`, and fills from the other frames through the rotation's
    homographies, not through the layered depth."""
    import json

    from click.testing import CliRunner

    from mcfx.cli import main
    from mcfx.people.learned import learned_available
    from mcfx.synth import pan_and_dolly
    from mcfx.video import read_frames

    if not learned_available():
        pytest.skip("the person detector (mediapipe) is not installed: no masks without mattes")
    monkeypatch.setenv("MCFX_HOME", str(tmp_path / "home"))  # no checkpoint installed
    pan = cached_clip(pan_and_dolly(seed=2)[0])
    video = pan.write_video(tmp_path / "pan.mp4")
    out = tmp_path / "clean.mp4"
    res = CliRunner().invoke(main, ["remove-people", str(video), "-o", str(out), "--quiet", "--json"])
    assert res.exit_code == 0, res.output
    summary = json.loads(res.stdout)
    assert summary["fill"].startswith("homographies") and summary["frames"] == pan.n_frames
    cameras = json.loads((video.parent / "pan.mcfx" / "cameras.json").read_text())
    assert cameras["solve"]["verdict"] == "rotation only"
    assert summary["filled_from_frames"] > 0.95
    frames = np.stack(list(read_frames(out)))
    people = pan.person_ids > 0
    before = np.abs(pan.frames.astype(int) - pan.background.astype(int))[people].mean()
    after = np.abs(frames.astype(int) - pan.background.astype(int))[people].mean()
    assert after < 0.35 * before, (before, after)  # the people are gone (what BlazePose misses stays)


def test_a_person_no_frame_saw_behind_is_left_in_place_not_smeared():
    """A tripod shot with a frozen person: the walkers are filled from other frames, the frozen person (whose
    background no frame saw) is kept as filmed unless inpainting is asked for."""
    from mcfx.effects.remove_people import INPAINTED, KEPT, keep_unseen_people

    clip = cached_clip(SceneConfig(n_frames=16, width=256, height=144, seed=1, camera_motion="static",
                                   static_people=1))
    ids = clip.person_ids
    frozen = ids[8] == clip.config.n_people + 1
    assert frozen.sum() > 100 and not clip.person_moving[-1]
    rotations = np.repeat(np.eye(3)[None], len(clip.frames), axis=0)
    raw = next(remove_people_rotation(clip.frames, ids > 0, clip.K, rotations, indices=[8]))
    assert (raw.fill_source[frozen] == INPAINTED).mean() > 0.9  # nothing saw behind them
    kept = keep_unseen_people(raw, clip.frames[8])
    unseen = frozen & (raw.fill_source == INPAINTED)
    assert (kept.fill_source[unseen] == KEPT).all() and (kept.image[unseen] == clip.frames[8][unseen]).all()
    walkers = (ids[8] > 0) & (ids[8] <= clip.config.n_people) & (raw.fill_source >= 0)
    assert walkers.sum() > 100 and (kept.fill_source[walkers] >= 0).all()
    assert kept.kept >= unseen.sum() and kept.filled_from_frames == raw.filled_from_frames


def test_only_the_chosen_person_is_removed_and_nobody_is_copied_in():
    from mcfx.effects.remove_people import select_people

    clip = cached_clip(SceneConfig(n_frames=16, width=256, height=144, seed=1, camera_motion="static"))
    ids = clip.person_ids
    tracks = ids.astype(np.int32)  # track k - 1 = person k
    rotations = np.repeat(np.eye(3)[None], len(clip.frames), axis=0)
    holes = [select_people(t, [0]) for t in tracks]  # person 1 only
    r = next(remove_people_rotation(clip.frames, ids > 0, clip.K, rotations, indices=[8], holes=holes))
    other = (ids[8] == 2) & ~r.hole  # (the hole is person 1 grown by 3 px)
    assert other.sum() > 100 and (r.image[other] == clip.frames[8][other]).all()  # the other walker stays
    gone = (ids[8] == 1) & (r.fill_source >= 0)
    assert gone.sum() > 100 and _psnr(r.image, clip.background[8], gone) > 35.0  # filled with background


def test_people_chosen_by_id_or_by_pixel():
    from types import SimpleNamespace

    from mcfx.cli.remove_people import chosen_tracks
    from mcfx.errors import McfxError

    tracks = np.zeros((9, 16), np.int32)
    tracks[2:6, 10:14] = 4  # track 3
    ws = SimpleNamespace(n_frames=5, working_size=(16, 9), source_size=(32, 18), path="ws",
                         load_people_tracks=lambda i: tracks)
    assert chosen_tracks(ws, ()) is None and chosen_tracks(ws, ("all",)) is None
    assert chosen_tracks(ws, ("2", "1;7")) == [1, 2, 7]
    assert chosen_tracks(ws, ("0:24,6",)) == [3]  # source pixel (24, 6) = working (12, 3)
    with pytest.raises(McfxError, match="nobody is at"):
        chosen_tracks(ws, ("0:2,2",))
    with pytest.raises(McfxError, match="outside the clip"):
        chosen_tracks(ws, ("9:24,6",))
