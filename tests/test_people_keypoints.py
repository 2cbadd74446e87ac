"""The official 18-label keypoint encoding: label values, left/right order, flip symmetry, json round trip."""

import numpy as np
import pytest

from mcfx.people.base import PeopleResult, Person
from mcfx.people.keypoints import (
    FLIP_JOINTS, FLIP_LABELS, JOINT_INDEX, JOINT_LABELS, JOINT_NAMES, encode_channel, flip_joints, flip_label_map,
    from_blazepose, from_named, render_label_map,
)
from mcfx.people.stage import keypoint_maps_from_json, keypoints_json


def test_names_are_openpose_coco18_order():
    assert len(JOINT_NAMES) == 18
    assert JOINT_NAMES[:5] == ("nose", "neck", "right_shoulder", "right_elbow", "right_wrist")
    assert JOINT_NAMES[14:] == ("right_eye", "left_eye", "right_ear", "left_ear")


def test_label_values_cover_1_to_17_with_adjacent_pairs():
    assert set(JOINT_LABELS.tolist()) == set(range(1, 18))
    assert JOINT_LABELS[JOINT_INDEX["nose"]] == JOINT_LABELS[JOINT_INDEX["neck"]] == 1
    for name in JOINT_NAMES:
        if name.startswith("right_"):
            right = JOINT_LABELS[JOINT_INDEX[name]]
            left = JOINT_LABELS[JOINT_INDEX[name.replace("right_", "left_")]]
            assert right % 2 == 0 and left == right + 1, name


def test_flip_dict_matches_official():
    official = {0: 0, 1: 1, **{k: k + 1 if k % 2 == 0 else k - 1 for k in range(2, 18)}}
    assert {i: int(v) for i, v in enumerate(FLIP_LABELS)} == official
    assert np.array_equal(FLIP_LABELS[FLIP_LABELS], np.arange(18))
    # A flipped joint keeps its part and changes side.
    for j, name in enumerate(JOINT_NAMES):
        assert FLIP_LABELS[JOINT_LABELS[j]] == JOINT_LABELS[FLIP_JOINTS[j]]
        other = JOINT_NAMES[FLIP_JOINTS[j]]
        assert other.split("_")[-1] == name.split("_")[-1]


def test_blazepose_left_right_mapping_and_neck():
    marks = np.stack([np.arange(33, dtype=np.float32), np.zeros(33, np.float32)], axis=1)  # u = landmark index
    joints, conf = from_blazepose(marks, np.ones(33, np.float32))
    expect = {"nose": 0, "left_eye": 2, "right_eye": 5, "left_ear": 7, "right_ear": 8, "left_shoulder": 11,
              "right_shoulder": 12, "left_wrist": 15, "right_wrist": 16, "left_hip": 23, "right_ankle": 28}
    for name, idx in expect.items():
        assert joints[JOINT_INDEX[name], 0] == idx, name
    assert joints[JOINT_INDEX["neck"], 0] == pytest.approx(11.5)
    assert np.all(conf == 1)


def test_from_named_fills_neck_and_ignores_unknown():
    names = ["Left-Shoulder", "right shoulder", "pelvis"]
    pts = np.array([[10, 20], [30, 40], [0, 0]], np.float32)
    joints, conf = from_named(names, pts, np.array([1, 1, 1]))
    assert np.allclose(joints[JOINT_INDEX["neck"]], [20, 30])
    assert conf[JOINT_INDEX["neck"]] == 1 and np.isnan(joints[JOINT_INDEX["nose"]]).all()


def _random_person(rng, w, h):
    joints = np.stack([rng.uniform(-5, w + 5, 18), rng.uniform(-5, h + 5, 18)], axis=1).astype(np.float32)
    conf = rng.uniform(0, 1, 18).astype(np.float32)
    return joints, conf


def test_flip_symmetry_of_rendered_map():
    rng = np.random.default_rng(3)
    h, w = 40, 57
    people = [_random_person(rng, w, h) for _ in range(3)]
    labels = render_label_map([j for j, _ in people], [c for _, c in people], h, w, radius=4.0)
    flipped = [flip_joints(j, c, w) for j, c in people]
    labels_of_flipped = render_label_map([j for j, _ in flipped], [c for _, c in flipped], h, w, radius=4.0)
    assert labels.any()
    assert np.array_equal(flip_label_map(labels), labels_of_flipped)
    # Without the label swap the flip would be wrong wherever a paired joint is drawn.
    assert (labels >= 2).any()
    assert not np.array_equal(labels[:, ::-1], labels_of_flipped)


def test_render_disks_values_and_overlap():
    h, w = 30, 30
    joints = np.full((18, 2), np.nan, np.float32)
    conf = np.zeros(18, np.float32)
    joints[JOINT_INDEX["left_wrist"]] = [10, 10]
    joints[JOINT_INDEX["right_wrist"]] = [14, 10]
    joints[JOINT_INDEX["nose"]] = [25, 25]
    conf[[JOINT_INDEX["left_wrist"], JOINT_INDEX["right_wrist"]]] = 0.9
    conf[JOINT_INDEX["nose"]] = 0.2  # below min_conf: not drawn
    labels = render_label_map([joints], [conf], h, w, radius=3.0)
    assert labels[10, 10] == 11 and labels[10, 14] == 10
    assert labels[10, 11] == 11 and labels[10, 13] == 10  # overlap goes to the nearer centre
    assert labels[25, 25] == 0 and labels.dtype == np.int32
    assert np.count_nonzero(labels == 11) <= 29 and np.count_nonzero(labels) > 40  # disks of radius 3: 29 px each
    assert encode_channel(labels).max() == pytest.approx(11 / 18)


def test_keypoints_json_round_trip():
    rng = np.random.default_rng(0)
    h, w = 36, 64
    joints, conf = _random_person(rng, w, h)
    conf[:] = 0.9
    person = Person(mask=np.zeros((h, w), bool), joints=joints, joint_conf=conf, track_id=4, source="learned")
    result = PeopleResult(masks=np.zeros((2, h, w), bool), people=((person,), ()), sources=("learned",))
    doc = keypoints_json(result)
    assert doc["frames"][0]["people"][0]["track_id"] == 4 and doc["frames"][1]["people"] == []
    maps = keypoint_maps_from_json(doc, radius=2.0)
    assert len(maps) == 2 and maps[0].shape == (h, w) and maps[0].dtype == np.int32
    # Rounding joints to 0.01 px can move a disk-edge pixel; everything else must agree.
    assert np.mean(maps[0] == result.keypoint_image(0, radius=2.0)) > 0.995
    assert not maps[1].any()
