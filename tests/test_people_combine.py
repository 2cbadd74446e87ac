"""Combination rules, mattes, the optional learned source, and the workspace stage / CLI end to end."""

from pathlib import Path

import cv2
import numpy as np
import pytest

from mcfx.errors import McfxError
from mcfx.people.base import BoxMask, PeopleContext, Person, SourceResult
from mcfx.people.combine import CombineParams, combine, dilate, unexplained_motion
from mcfx.people.keypoints import JOINT_INDEX
from mcfx.people.mattes import MatteSource, read_mattes
from mcfx.people.tracking import TrackingParams

SHARED = Path(__file__).resolve().parents[2] / "shared"


def _box(h, w, v0, v1, u0, u1):
    m = np.zeros((h, w), bool)
    m[v0:v1, u0:u1] = True
    return m


def _result(name, per_frame, h, w):
    return SourceResult(name, tuple(tuple(f) for f in per_frame), h, w)


def test_motion_only_kept_when_steady_and_not_overlapping_learned():
    n, h, w = 8, 60, 80
    frames = [np.zeros((h, w, 3), np.uint8)] * n
    learned_mask = _box(h, w, 10, 50, 5, 20)
    joints = np.full((18, 2), np.nan, np.float32)
    joints[JOINT_INDEX["nose"]] = [12, 12]
    conf = np.zeros(18, np.float32)
    conf[JOINT_INDEX["nose"]] = 1
    learned = _result("learned", [[Person(mask=learned_mask, joints=joints, joint_conf=conf)]] * n, h, w)
    steady = _box(h, w, 10, 50, 50, 65)  # a moving person the detector missed
    overlapping = _box(h, w, 10, 50, 8, 24)  # motion on the detected person: redundant
    flicker = _box(h, w, 52, 58, 30, 40)
    motion_frames = [[Person(mask=steady), Person(mask=overlapping)] + ([Person(mask=flicker)] if t == 3 else [])
                     for t in range(n)]
    motion = _result("motion", motion_frames, h, w)
    out = combine([learned, motion], frames, CombineParams(dilate_px=0, snap=None))  # featureless frames
    for t in range(n):
        assert np.array_equal(out.masks[t], learned_mask | steady)
    assert {p.track_id for f in out.people for p in f} == {0, 1}
    assert out.keypoint_image(0, radius=2)[12, 12] == 1


def test_unexplained_motion_is_what_moves_apart_from_the_people_found():
    h, w = 60, 80
    person = _box(h, w, 10, 50, 5, 20)
    on_person = _box(h, w, 12, 48, 6, 18)  # motion on a detected person: explained
    beside = _box(h, w, 10, 50, 10, 40)  # reaches beyond the person, but touches them (their shadow, a limb)
    apart = _box(h, w, 10, 50, 50, 65)
    speck = _box(h, w, 55, 57, 70, 72)
    regions = unexplained_motion([[Person(mask=person)], []],
                                 [[Person(mask=on_person), Person(mask=beside), Person(mask=apart), Person(mask=speck)],
                                  [Person(mask=beside)]], h, w, min_area=0.02)
    assert len(regions[0]) == 1 and np.array_equal(regions[0][0].full(), apart)
    assert len(regions[1]) == 1 and np.array_equal(regions[1][0].full(), beside)  # nobody found: all of it


def test_a_find_that_lies_flat_on_static_scene_is_dropped_before_tracking():
    """The detector's sure "body lying on a floor pattern" (people_family member 5: frames 20-26 and 46-48,
    box 0.44-0.59 as tall as wide, C_ep 0.90-1.00) is static scene and is dropped once C_ep, cameras and
    depth are known (the final pass). Kept: a flat find that moves off the epipolar lines (the head and
    shoulders of a walker behind a table), a flat find that moves where C_ep cannot see it (a clip without
    parallax: a leaping dancer's legs, DAVIS dance-jump), upright walkers; and everything in the first pass."""
    from mcfx.geometry import Camera
    from mcfx.people.frozen import FrozenParams

    n, h, w = 8, 60, 80
    rng = np.random.default_rng(0)
    background = cv2.GaussianBlur(rng.integers(0, 255, (h, w, 3), dtype=np.uint8), (3, 3), 0)
    walker = [_box(h, w, 10, 45, 5 + 2 * t, 15 + 2 * t) for t in range(n)]
    behind_table = [_box(h, w, 20, 30, 50 + t, 70 + t) for t in range(n)]  # 10 px tall, 20 wide, moving
    leaping = [_box(h, w, 2, 10, 20 + 4 * t, 45 + 4 * t) for t in range(n)]  # 8 px tall, 25 wide, moving
    lying = _box(h, w, 46, 54, 30, 55)  # 8 px tall, 25 wide, static: the floor's own pattern
    legs = rng.integers(0, 255, (8, 25, 3), dtype=np.uint8)
    frames = []
    for t in range(n):
        f = background.copy()
        f[leaping[t]] = legs.reshape(-1, 3)
        frames.append(f)
    learned = _result("learned", [[Person(mask=walker[t]), Person(mask=behind_table[t]), Person(mask=leaping[t])]
                                  + ([Person(mask=lying)] if 2 <= t <= 4 else []) for t in range(n)], h, w)
    c_ep = []
    for t in range(n):
        c = np.ones((h, w), np.float32)
        c[walker[t] | behind_table[t]] = 0.2  # these two move off the epipolar lines; the legs do not show
        c_ep.append(c)
    K = np.array([[60.0, 0, 39.5], [0, 60.0, 29.5], [0, 0, 1]])
    context = PeopleContext(epipolar_confidence=c_ep, cameras=[Camera(K, np.eye(4))] * n,
                            scene_depth=[np.full((h, w), 4.0, np.float32)] * n)
    params = CombineParams(snap=None)
    out = combine([learned], frames, params, context=context)
    for t in range(n):
        assert np.array_equal(out.masks[t], walker[t] | behind_table[t] | leaping[t])
    first_pass = combine([learned], frames, params)
    assert all(first_pass.masks[t][lying].all() for t in (2, 3, 4))
    kept = combine([learned], frames, CombineParams(snap=None, frozen=FrozenParams(min_aspect=0.0)), context=context)
    assert all(kept.masks[t][lying].all() for t in (2, 3, 4))  # the box's shape is one of the tests


def test_gap_in_learned_is_filled_and_dilation_grows_by_radius():
    n, h, w = 7, 40, 40
    frames = [np.zeros((h, w, 3), np.uint8)] * n
    m = _box(h, w, 10, 30, 10, 20)
    learned = _result("learned", [[Person(mask=m)] if t != 3 else [] for t in range(n)], h, w)
    out = combine([learned], frames, CombineParams(dilate_px=2, tracking=TrackingParams(max_gap=2), snap=None))
    assert out.masks[3].any()
    assert np.array_equal(out.masks[0], dilate(m, 2))
    assert out.masks[0][8:32, 15].all() and out.masks[0][20, 8:22].all()
    assert not out.masks[0][7, 15] and not out.masks[0][20, 7]


def test_mattes_replace_automatic_masks_and_get_joints(tmp_path):
    n, h, w = 3, 30, 40
    frames = [np.zeros((h, w, 3), np.uint8)] * n
    matte = _box(h, w, 5, 25, 5, 15)
    for t in range(n):
        cv2.imwrite(str(tmp_path / f"m{t:03d}.png"), (matte * 255).astype(np.uint8))
    joints = np.full((18, 2), np.nan, np.float32)
    joints[JOINT_INDEX["left_wrist"]] = [8, 8]
    conf = np.zeros(18, np.float32)
    conf[JOINT_INDEX["left_wrist"]] = 1
    learned = _result("learned", [[Person(mask=_box(h, w, 4, 20, 4, 30), joints=joints, joint_conf=conf)]] * n, h, w)
    mattes = MatteSource(tmp_path).detect(frames, PeopleContext())
    out = combine([mattes, learned], frames, CombineParams(dilate_px=0))
    assert np.array_equal(out.masks[1], matte)
    assert out.keypoint_image(1, radius=1)[8, 8] == 11


def test_read_mattes_alpha_resize_and_errors(tmp_path):
    rgba = np.zeros((60, 80, 4), np.uint8)
    rgba[..., :3] = 255  # white everywhere: only alpha says where the person is
    rgba[10:50, 20:40, 3] = 255
    cv2.imwrite(str(tmp_path / "a.png"), rgba)
    cv2.imwrite(str(tmp_path / "b.png"), rgba)
    masks = read_mattes(tmp_path, 2, (40, 30))
    assert masks.shape == (2, 30, 40) and masks[0, 15, 15] and not masks[0, 15, 5]
    with pytest.raises(McfxError, match="2 mattes but the clip has 3"):
        read_mattes(tmp_path, 3, (40, 30))
    with pytest.raises(McfxError, match="does not exist"):
        read_mattes(tmp_path / "nope", 1, (40, 30))


def test_matte_video(tmp_path):
    from mcfx.video import VideoWriter

    h, w = 64, 96
    with VideoWriter(tmp_path / "matte.mp4", 24, (w, h)) as writer:
        for t in range(4):
            frame = np.zeros((h, w, 3), np.uint8)
            frame[10:50, 10 + 5 * t:40 + 5 * t] = 255
            writer.write(frame)
    masks = read_mattes(tmp_path / "matte.mp4", 4, (w, h))
    truth = _box(h, w, 10, 50, 25, 55)
    assert (masks[3] & truth).sum() / (masks[3] | truth).sum() > 0.95
    with pytest.raises(McfxError, match="has 4 frames"):
        read_mattes(tmp_path / "matte.mp4", 5, (w, h))


def test_without_mediapipe_mattes_still_work_and_message_says_how_to_install(monkeypatch, tmp_path):
    import mcfx.people.learned as learned
    from mcfx.people.stage import build_sources
    from mcfx.progress import Progress

    monkeypatch.setattr(learned, "learned_available", lambda: False)
    messages = []

    class Capture(Progress):
        def message(self, text):
            messages.append(text)

    sources = build_sources(["learned"], tmp_path, Capture(quiet=True))
    assert [s.name for s in sources] == ["mattes"]
    assert any("pip install --no-deps mediapipe==0.10.21" in m for m in messages)
    with pytest.raises(McfxError, match="mediapipe is not installed") as err:
        build_sources(["learned"], None, Capture(quiet=True))
    assert "mediapipe==0.10.21" in err.value.hint
    with pytest.raises(McfxError, match="needs the optional package"):
        monkeypatch.setattr(learned.importlib.util, "find_spec", lambda name: None)
        learned.MediapipeSource().detect([np.zeros((8, 8, 3), np.uint8)], PeopleContext())


def _davis(seq, n):
    root = SHARED / "data" / "davis2016" / seq
    if not root.exists():
        pytest.skip(f"shared DAVIS data not found at {root}")
    size = (512, 288)
    frames = [cv2.cvtColor(cv2.resize(cv2.imread(str(root / "JPEGImages" / f"{i:05d}.jpg")), size,
                                      interpolation=cv2.INTER_AREA), cv2.COLOR_BGR2RGB) for i in range(n)]
    gts = [cv2.resize(cv2.imread(str(root / "Annotations" / f"{i:05d}.png"), 0), size,
                      interpolation=cv2.INTER_NEAREST) > 127 for i in range(n)]
    return root, frames, gts


def test_learned_source_on_real_footage():
    pytest.importorskip("mediapipe", reason="optional learned source not installed")
    from mcfx.people.learned import MediapipeSource

    _, frames, gts = _davis("lucia", 8)
    result = MediapipeSource().detect(frames, PeopleContext())
    ious = [(result.mask(i) & g).sum() / (result.mask(i) | g).sum() for i, g in enumerate(gts)]
    assert np.mean(ious) > 0.8
    person = result.people[0][0]
    ok = person.joint_conf > 0.5
    assert ok.sum() >= 10
    # Confident joints lie on (or next to) the annotated person.
    near = dilate(gts[0], 6)
    uv = np.round(person.joints[ok]).astype(int)
    assert np.mean(near[uv[:, 1].clip(0, 287), uv[:, 0].clip(0, 511)]) > 0.9


def test_learned_source_finds_a_person_again_in_a_crop_where_something_moves():
    """`find_again` on real footage: a crop around where the person moves finds them when the frame's own
    passes had not (here: pretended), a region on bare background finds nobody, and a person already found
    is not found twice."""
    pytest.importorskip("mediapipe", reason="optional learned source not installed")
    from mcfx.people.learned import MediapipeSource

    _, frames, gts = _davis("lucia", 2)
    h, w = gts[0].shape
    rows, cols = np.flatnonzero(gts[0].any(1)), np.flatnonzero(gts[0].any(0))
    moving = np.zeros((h, w), bool)  # motion evidence covers only part of a walker (here her middle 60 %)
    top, bottom = rows[0] + int(0.2 * (rows[-1] - rows[0])), rows[0] + int(0.8 * (rows[-1] - rows[0]))
    moving[top:bottom] = gts[0][top:bottom]
    bare = _box(h, w, 10, 60, 10, 60) & ~dilate(gts[0], 20)
    source = MediapipeSource()
    nobody = _result("learned", [[], []], h, w)
    again = source.find_again(frames, nobody, [[BoxMask.of(moving)], [BoxMask.of(bare)]])
    assert len(again.people[0]) == 1 and again.people[0][0].source == "learned"
    found = again.people[0][0].mask
    assert (found & gts[0]).sum() / (found | gts[0]).sum() > 0.7
    assert again.people[1] == ()  # nothing moves there but the background
    twice = source.find_again(frames, _result("learned", [[Person(mask=gts[0])], []], h, w), [[BoxMask.of(moving)], []])
    assert len(twice.people[0]) == 1  # the person given, nobody added


@pytest.mark.slow
def test_cli_people_with_mattes_writes_public_layout(tmp_path):
    from click.testing import CliRunner

    from mcfx.cli import main

    root, _, _ = _davis("hike", 6)
    clip = tmp_path / "clip"
    clip.mkdir()
    mattes = tmp_path / "mattes"
    mattes.mkdir()
    for i in range(6):
        (clip / f"{i:05d}.jpg").write_bytes((root / "JPEGImages" / f"{i:05d}.jpg").read_bytes())
        (mattes / f"{i:05d}.png").write_bytes((root / "Annotations" / f"{i:05d}.png").read_bytes())
    ws = tmp_path / "ws"
    res = CliRunner().invoke(main, ["people", str(clip), "-o", str(ws), "--mattes", str(mattes), "--dilate", "0",
                                    "--preview", "-q", "--json"])
    assert res.exit_code == 0, res.output
    gt = cv2.resize(cv2.imread(str(mattes / "00003.png"), 0), (512, 288), interpolation=cv2.INTER_AREA) > 127
    out = cv2.imread(str(ws / "people" / "00003.png"), cv2.IMREAD_UNCHANGED)
    assert out.dtype == np.uint8 and set(np.unique(out)) <= {0, 255}
    assert np.array_equal(out > 127, gt)
    assert (ws / "people" / "keypoints.json").exists() and (ws / "people_preview.mp4").exists()
    # An edited matte invalidates the cached stage.
    import os
    cv2.imwrite(str(mattes / "00003.png"), np.zeros((480, 854), np.uint8))
    os.utime(mattes / "00003.png", ns=(1, 1))
    res = CliRunner().invoke(main, ["people", str(clip), "-o", str(ws), "--mattes", str(mattes), "--dilate", "0",
                                    "--preview", "-q"])
    assert res.exit_code == 0, res.output
    assert not cv2.imread(str(ws / "people" / "00003.png"), cv2.IMREAD_UNCHANGED).any()
    bad = CliRunner().invoke(main, ["people", str(clip), "-o", str(tmp_path / "ws2"), "--mattes",
                                    str(tmp_path / "missing"), "-q"])
    assert bad.exit_code != 0 and "does not exist" in bad.output


def test_source_result_round_trip(tmp_path):
    from mcfx.people.stage import load_source_result, save_source_result

    h, w = 13, 17
    rng = np.random.default_rng(0)
    p = Person(mask=rng.uniform(size=(h, w)) > 0.5, joints=rng.uniform(0, 10, (18, 2)).astype(np.float32),
               joint_conf=rng.uniform(size=18).astype(np.float32), score=0.5, source="learned")
    res = _result("learned", [[p], [], [p, p]], h, w)
    save_source_result(tmp_path / "r.npz", res)
    back = load_source_result(tmp_path / "r.npz", "learned")
    assert [len(f) for f in back.people] == [1, 0, 2]
    assert np.array_equal(back.people[2][1].mask, p.mask) and np.allclose(back.people[0][0].joints, p.joints)


def test_learned_results_cached_between_passes(tmp_path, monkeypatch):
    pytest.importorskip("mediapipe", reason="optional learned source not installed")
    from mcfx.people.learned import MediapipeSource
    from mcfx.people.stage import run_workspace_stage
    from mcfx.workspace import Workspace

    root, _, _ = _davis("hike", 4)
    clip = tmp_path / "clip"
    clip.mkdir()
    for i in range(4):
        (clip / f"{i:05d}.jpg").write_bytes((root / "JPEGImages" / f"{i:05d}.jpg").read_bytes())
    calls = []
    original = MediapipeSource.detect
    monkeypatch.setattr(MediapipeSource, "detect", lambda self, f, c: calls.append(1) or original(self, f, c))
    ws = Workspace.open(clip, tmp_path / "ws")
    run_workspace_stage(ws, sources=("learned",), stage_name="people_initial", extras=False)  # the pipeline's
    # first pass: no outline snap, and none in its cache key (camera solves made before the snap stay valid)
    assert "snap" not in ws.manifest["stages"]["people_initial"]["params"]["combine"]
    first = ws.load_people_mask(2)
    run_workspace_stage(ws, sources=("learned",), params=CombineParams(dilate_px=3), stage_name="people")
    second = ws.load_people_mask(2)
    assert len(calls) == 1
    assert first.any() and not (first & ~second).any() and second.sum() > first.sum()


def test_final_masks_snap_onto_the_colour_edges_but_mattes_do_not():
    # a detector's mask spilling 2 px all round a person in front of a wall of another colour
    n, h, w = 3, 72, 128
    frame = np.full((h, w, 3), (90, 140, 200), np.uint8)
    person = _box(h, w, 16, 60, 50, 70)
    frame[person] = (200, 80, 60)
    frames = [frame] * n
    spilled = dilate(person, 2)
    learned = _result("learned", [[Person(mask=spilled)]] * n, h, w)
    out = combine([learned], frames, CombineParams())
    iou = np.count_nonzero(out.masks[0] & person) / np.count_nonzero(out.masks[0] | person)
    assert iou > 0.97  # the spilled mask's own IoU: 0.78
    assert np.count_nonzero(spilled & person) / np.count_nonzero(spilled | person) < 0.8
    mattes = _result("mattes", [[Person(mask=spilled)]] * n, h, w)
    assert np.array_equal(combine([mattes], frames, CombineParams()).masks[0], spilled)  # an editor's roto as given
