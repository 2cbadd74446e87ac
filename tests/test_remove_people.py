"""remove-people on the synthetic clip: ground-truth depth, cameras and masks; scored against the GT background."""

from __future__ import annotations

from dataclasses import replace

import cv2
import numpy as np
import pytest

from mcfx.effects.remove_people import (
    INPAINTED, NOT_HOLE, RemovePeopleParams, _consensus_pick,
    background_depth_estimate, fill_from_known, inpaint_only, remove_people,
)
from mcfx.people.views import median_of_valid, unexplained_by_views
from mcfx.render import Renderer, create_context

TARGETS = [4, 12, 19]


@pytest.fixture(scope="module")
def renderer():
    r = Renderer(create_context())
    yield r
    r.release()


def psnr(a: np.ndarray, b: np.ndarray, mask: np.ndarray) -> float:
    err = ((a.astype(np.float64) - b.astype(np.float64)) ** 2)[mask].mean()
    return float(10 * np.log10(255.0**2 / max(err, 1e-12)))


@pytest.fixture(scope="module")
def removed(small_synth_clip, renderer):
    clip = small_synth_clip
    masks = clip.person_ids > 0
    return list(remove_people(renderer, clip.frames, clip.depth, clip.cameras, masks, indices=TARGETS))


def test_fill_from_known_is_smooth_and_keeps_known_values():
    v, u = np.mgrid[0:40, 0:60].astype(np.float32)
    values = 2.0 + 0.05 * u + 0.02 * v
    known = np.ones_like(values, bool)
    known[10:30, 20:45] = False
    out = fill_from_known(np.where(known, values, 0.0), known)
    np.testing.assert_array_equal(out[known], values[known])
    assert np.abs(out - values)[~known].max() < 0.25 * np.ptp(values[~known])


def test_background_estimate_behind_people(small_synth_clip):
    clip = small_synth_clip
    i = 12
    hole = clip.person_ids[i] > 0
    est = background_depth_estimate(clip.depth[i], hole)
    ratio = est[hole] / clip.background_depth[i][hole]
    assert np.median(np.abs(np.log(ratio))) < 0.05  # people stand in front of a wall/floor the fill recovers
    assert (est[hole] >= clip.depth[i][hole] - 1e-5).all()


def test_beats_inpainting_in_person_regions(small_synth_clip, removed):
    clip = small_synth_clip
    masks = clip.person_ids > 0
    ours, base, filled = [], [], []
    for res in removed:
        t = res.index
        hole = res.hole
        assert hole.sum() > 100
        np.testing.assert_array_equal(res.image[~hole], clip.frames[t][~hole])  # only the hole changes
        ours.append(psnr(res.image, clip.background[t], hole))
        base.append(psnr(inpaint_only(clip.frames[t], masks[t]), clip.background[t], hole))
        filled.append(res.filled_fraction)
    print(f"\nremove-people PSNR in person regions: ours {np.mean(ours):.2f} dB, cv2.inpaint {np.mean(base):.2f} dB; "
          f"filled from other frames {np.mean(filled):.1%}")
    assert np.mean(ours) > np.mean(base) + 4.0
    assert min(o - b for o, b in zip(ours, base)) > 2.0
    assert np.mean(filled) > 0.55


def test_pixels_filled_from_frames_match_the_background(small_synth_clip, removed):
    clip = small_synth_clip
    for res in removed:
        from_frames = res.fill_source >= 0
        assert from_frames.sum() > 0
        assert psnr(res.image, clip.background[res.index], from_frames) > 26.0


def test_fill_source_map(removed):
    for res in removed:
        fs = res.fill_source
        assert (fs[~res.hole] == NOT_HOLE).all()
        assert ((fs[res.hole] >= 0) | (fs[res.hole] == INPAINTED)).all()
        used = set(np.unique(fs[fs >= 0]).tolist())
        assert used == set(res.sources) and res.index not in used
        assert all(abs(s - res.index) <= 200 for s in used)


def test_median_of_the_valid_renders_matches_numpy():
    rng = np.random.default_rng(0)
    values = rng.normal(size=(7, 300, 3)).astype(np.float32)
    valid = rng.random((7, 300)) < 0.5
    valid[3] = True  # every column has one
    expected = np.nanmedian(np.where(valid[..., None], values, np.nan), axis=0)
    np.testing.assert_allclose(median_of_valid(values, valid), expected, rtol=1e-6)
    np.testing.assert_allclose(median_of_valid(values[..., 0], valid), expected[..., 0], rtol=1e-6)


def test_the_vote_takes_the_render_nearest_the_median():
    wall = np.full((2, 3, 3), 100, np.uint8)
    ghost = wall.copy()
    ghost[0, 0] = 20  # one source shows a person part its mask missed at pixel (0, 0)
    colors = [ghost, wall + 2, wall - 3, wall + 1]
    valid = [np.ones((2, 3), bool) for _ in colors]
    valid[3][1, 2] = valid[2][1, 2] = False  # (1, 2): only two renders see it, too few to vote
    where = np.ones((2, 3), bool)
    pick = _consensus_pick(colors, valid, where)
    assert pick[0, 0] in (2, 3)  # the ghost is outvoted: 97 and 101 are nearest the median of 20, 102, 97, 101
    assert pick[1, 2] == 0  # two renders: the first (nearest in time)
    assert (_consensus_pick(colors[:2], valid[:2], where) == 0).all()  # fewer than three renders: the first


def test_a_pixel_the_agreeing_renders_see_as_background_is_aunexplained_by_views():
    frame = np.full((2, 2, 3), 100, np.uint8)
    frame[0, 0] = 30  # a part of the person the mask missed
    frame[1, 1] = 40  # ... and where the renders disagree among themselves: not decided
    renders = [np.full((2, 2, 3), v, np.uint8) for v in (101, 99, 102)]
    renders[0][1, 1], renders[1][1, 1] = 10, 200
    valid = [np.ones((2, 2), bool)] * 3
    where = np.ones((2, 2), bool)
    missed = unexplained_by_views(frame, renders, valid, where, 20.0)
    assert missed.tolist() == [[True, False], [False, False]]
    assert not unexplained_by_views(frame, renders, valid, np.zeros((2, 2), bool), 20.0).any()
    assert not unexplained_by_views(frame, renders[:2], valid[:2], where, 20.0).any()  # two renders cannot tell


def test_masks_that_miss_the_outline_grow_onto_the_person(small_synth_clip, renderer):
    """People masks eroded by 4 px (a detector that misses the outline): growing the hole where the
    renders of other frames see background and the frame does not recovers much of what was missed, and
    nothing farther than 3 px from the people."""
    clip = small_synth_clip
    truth = clip.person_ids > 0
    eroded = np.stack([cv2.erode(m.astype(np.uint8), np.ones((9, 9), np.uint8)) > 0 for m in truth])
    runs = {grow: list(remove_people(renderer, clip.frames, clip.depth, clip.cameras, eroded,
                                     RemovePeopleParams(grow=grow, missed_offsets=()), indices=TARGETS))
            for grow in (0, 24)}
    for off, on in zip(runs[0], runs[24]):
        t, person = off.index, truth[off.index]
        cover_off, cover_on = ((r.hole & person).sum() / person.sum() for r in (off, on))
        print(f"frame {t}: hole covers {cover_off:.2f} of the people without growing, {cover_on:.2f} with")
        assert cover_on > cover_off + 0.15
        assert (on.hole & ~(cv2.dilate(person.astype(np.uint8), np.ones((7, 7), np.uint8)) > 0)).sum() == 0
        assert psnr(on.image, clip.background[t], person) > psnr(off.image, clip.background[t], person) + 1.0


def test_a_walker_the_masks_miss_altogether_is_found_and_removed(small_synth_clip, renderer):
    """The second walker left out of every mask: frames 4 and 8 away, rendered into the frame, see the
    background where he walks, so much of him joins the hole (with this 24-frame clip's offsets); the rest
    of the frame stays as it was."""
    clip = small_synth_clip
    ids = clip.person_ids
    masks = ids == 1
    # on this small clip he is found as small pieces (the grown hole spreads over him from them): removed
    # when pieces of 0.05 % of the frame may be holes; the default asks 0.25 % of pieces touching no mask
    params = RemovePeopleParams(missed_offsets=(4, 8), missed_hole_area=0.0005)
    runs = {offsets: list(remove_people(renderer, clip.frames, clip.depth, clip.cameras, masks,
                                        replace(params, missed_offsets=offsets), indices=TARGETS))
            for offsets in ((), (4, 8))}
    for off, on in zip(runs[()], runs[(4, 8)]):
        t, missed = off.index, ids[off.index] == 2
        cover_off, cover_on = ((r.hole & missed).sum() / missed.sum() for r in (off, on))
        print(f"frame {t}: the missed walker in the hole {cover_off:.2f} without the search, {cover_on:.2f} with")
        assert cover_on > cover_off + 0.15
        assert psnr(on.image, clip.background[t], missed) > psnr(off.image, clip.background[t], missed) + 1.0
        people = cv2.dilate((ids[t] > 0).astype(np.uint8), np.ones((7, 7), np.uint8)) > 0
        assert (on.hole & ~people).sum() <= 0.01 * on.hole.sum()
    missed = ids[TARGETS[0]] == 2
    for kept in (next(remove_people(renderer, clip.frames, clip.depth, clip.cameras, masks, params,
                                    indices=[TARGETS[0]], holes=masks, remove_missed=False)),  # chosen people only
                 next(remove_people(renderer, clip.frames, clip.depth, clip.cameras, masks,
                                    RemovePeopleParams(missed_offsets=(4, 8)), indices=[TARGETS[0]]))):  # pieces too small
        assert (kept.hole & missed).sum() < (runs[()][0].hole & missed).sum() + 0.05 * missed.sum()


def test_smaller_window_fills_less(small_synth_clip, renderer, removed):
    clip = small_synth_clip
    masks = clip.person_ids > 0
    t = TARGETS[1]
    narrow = next(remove_people(renderer, clip.frames, clip.depth, clip.cameras, masks,
                                RemovePeopleParams(window=2), indices=[t]))
    assert all(abs(s - t) <= 2 for s in narrow.sources)
    assert narrow.filled_fraction < removed[1].filled_fraction


def test_frame_without_people_is_unchanged(small_synth_clip, renderer):
    clip = small_synth_clip
    masks = np.zeros(clip.person_ids.shape, bool)
    res = next(remove_people(renderer, clip.frames, clip.depth, clip.cameras, masks, indices=[3]))
    np.testing.assert_array_equal(res.image, clip.frames[3])
    assert res.hole_pixels == 0 and res.filled_fraction == 1.0 and res.sources == ()


def test_mismatched_inputs_raise(small_synth_clip, renderer):
    clip = small_synth_clip
    with pytest.raises(ValueError):
        next(remove_people(renderer, clip.frames, clip.depth[:-1], clip.cameras, clip.person_ids > 0))


# -- the command, on a workspace holding the synthetic clip's ground truth -----------------------------

def make_gt_workspace(clip, folder, people: bool = True):
    """A workspace in the public layout (cameras.json, depth/, people/) filled with the clip's ground truth."""
    from mcfx.workspace import Workspace, atomic_save_npy, atomic_write_image, atomic_write_json

    video = clip.write_video(folder / "clip.mp4", audio=True)
    ws = Workspace.open(video, folder / "clip.mcfx")
    assert ws.working_size == (clip.width, clip.height)
    atomic_write_json(ws.path / "cameras.json", {
        "width": clip.width, "height": clip.height, "fps": clip.fps,
        "frames": [{"index": i, "K": clip.K.tolist(), "world_to_cam": clip.world_to_cam[i].tolist(), "registered": True}
                   for i in range(clip.n_frames)]})
    for i in range(clip.n_frames):
        atomic_save_npy(ws.depth_path(i), clip.depth[i].astype(np.float32))
        mask = (clip.person_ids[i] > 0) if people else np.zeros(clip.person_ids[i].shape, bool)
        atomic_write_image(ws.people_path(i), mask.astype(np.uint8) * 255)
    return video, ws


@pytest.mark.slow
def test_command_end_to_end(small_synth_clip, tmp_path):
    from click.testing import CliRunner

    from mcfx.cli import main
    from mcfx.video import probe, read_frames

    clip = small_synth_clip
    video, ws = make_gt_workspace(clip, tmp_path)
    out = tmp_path / "out.mp4"
    export = tmp_path / "plates"
    runner = CliRunner()
    res = runner.invoke(main, ["remove-people", str(video), "-o", str(out), "--workspace", str(ws.path),
                               "--export", str(export), "--quiet", "--json"])
    assert res.exit_code == 0, res.output
    import json

    summary = json.loads(res.stdout)
    assert summary["frames"] == clip.n_frames and 0.3 < summary["filled_from_frames"] <= 1.0
    info = probe(out)
    assert (info.width, info.height, info.n_frames) == (clip.width, clip.height, clip.n_frames)
    assert abs(info.fps - clip.fps) < 0.01 and info.has_audio  # the clip's audio is carried over
    frames = np.stack(list(read_frames(out)))
    masks = clip.person_ids > 0
    hole_err = np.abs(frames.astype(int) - clip.background.astype(int))[masks].mean()
    person_err = np.abs(clip.frames.astype(int) - clip.background.astype(int))[masks].mean()
    assert hole_err < 0.4 * person_err  # the people are gone
    assert len(list((export / "clean").glob("*.png"))) == clip.n_frames
    import cv2

    fill = cv2.imread(str(export / "fill" / "00012.png"), cv2.IMREAD_UNCHANGED)
    assert fill.dtype == np.uint16 and (fill > 0).sum() > 0
    # no silent overwrite
    res = runner.invoke(main, ["remove-people", str(ws.path), "-o", str(out), "--quiet"])
    assert res.exit_code != 0 and "already exists" in res.output


def test_command_without_people(small_synth_clip, tmp_path):
    from click.testing import CliRunner

    from mcfx.cli import main

    clip = small_synth_clip
    video, ws = make_gt_workspace(clip, tmp_path, people=False)
    out = tmp_path / "out.mp4"
    runner = CliRunner()
    res = runner.invoke(main, ["remove-people", str(ws.path), "-o", str(out), "--quiet"])
    assert res.exit_code != 0 and "no people" in res.output and "--allow-empty" in res.output
    assert not out.exists()
    res = runner.invoke(main, ["remove-people", str(ws.path), "-o", str(out), "--quiet", "--allow-empty"])
    assert res.exit_code == 0, res.output
    assert out.exists()


def test_unregistered_frames_are_never_sources(small_synth_clip, renderer):
    clip = small_synth_clip
    usable = np.ones(clip.n_frames, bool)
    usable[8:17] = False
    res = next(remove_people(renderer, clip.frames, clip.depth, clip.cameras, clip.person_ids > 0,
                             indices=[12], usable_sources=usable))
    assert res.sources and not any(8 <= s < 17 for s in res.sources)


def test_lazy_sequence_loads_on_demand_and_caches():
    from mcfx.effects import LazySequence

    calls = []
    seq = LazySequence(5, lambda i: calls.append(i) or i * 10, cache=2)
    assert len(seq) == 5 and seq[3] == 30 and seq[3] == 30 and seq[-1] == 40
    assert calls == [3, 4]
    seq[0], seq[1]
    assert seq[3] == 30 and calls == [3, 4, 0, 1, 3]  # evicted (cache of 2), loaded again
    with pytest.raises(IndexError):
        seq[5]


def test_whom_to_remove_moving_by_default_when_someone_stands_still(tmp_path):
    """people/tracks.json says who stands still: the default removes the others, `all` everyone, and a
    workspace without the file is told how to get it."""
    import json
    from types import SimpleNamespace

    from mcfx.cli.remove_people import chosen_tracks, removes_missed_people
    from mcfx.errors import McfxError
    from mcfx.people.base import MaskStack, PeopleResult, Person
    from mcfx.people.stage import tracks_json

    box = np.zeros((8, 8), bool)
    box[2:5, 2:5] = True
    people = ((Person(mask=box, track_id=0, source="learned"), Person(mask=box, track_id=2, source="motion")),
              (Person(mask=box, track_id=0, source="learned+frozen"),))
    result = PeopleResult(masks=MaskStack([box, box], (8, 8)), people=people, sources=("learned", "motion"),
                          still_tracks=frozenset({0}))
    doc = tracks_json(result)
    assert doc["tracks"] == [
        {"id": 0, "first": 0, "last": 1, "frames": 2, "still": True, "sources": ["learned", "learned+frozen"]},
        {"id": 2, "first": 0, "last": 0, "frames": 1, "still": False, "sources": ["motion"]}]
    ws = SimpleNamespace(path=tmp_path, n_frames=2)
    with pytest.raises(McfxError, match="tracks.json"):
        chosen_tracks(ws, ("moving",))
    assert chosen_tracks(ws, ()) is None  # nothing known about who stands still: everyone
    # people the masks missed are moving: removed with everyone or everyone moving, not with chosen ids
    assert removes_missed_people(()) and removes_missed_people(("moving",)) and removes_missed_people(("all",))
    assert not removes_missed_people(("2",)) and not removes_missed_people(("3:10,20",))
    assert removes_missed_people(("2; moving",))
    (tmp_path / "people").mkdir()
    (tmp_path / "people" / "tracks.json").write_text(json.dumps(doc))
    assert chosen_tracks(ws, ()) == [2]
    assert chosen_tracks(ws, ("moving",)) == [2]
    assert chosen_tracks(ws, ("all",)) is None
    assert chosen_tracks(ws, ("0",)) == [0]
    doc["tracks"][1]["still"] = True  # everyone stands still: the default is everyone again
    (tmp_path / "people" / "tracks.json").write_text(json.dumps(doc))
    assert chosen_tracks(ws, ()) is None
