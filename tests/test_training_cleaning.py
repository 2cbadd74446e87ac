"""The paper's data cleaning (mcfx.training.cleaning): pixels, frames and clips removed exactly by the rules."""

from __future__ import annotations

import numpy as np
import pytest

from mcfx.training.cleaning import CleaningRules, clean_target, clip_kept, frame_kept, relative_difference


def test_relative_difference_is_eq_1():
    assert relative_difference(np.array([3.0]), np.array([1.0]))[0] == pytest.approx(0.5)
    assert relative_difference(np.array([1.0]), np.array([1.0]))[0] == 0.0


def test_pixels_are_removed_where_a_reliable_parallax_depth_disagrees_by_more_than_delta():
    # columns: agree | delta 0.23 | delta 0.2 exactly (kept: the rule is "> 0.2") | disagree wildly
    target = np.array([[1.0, 1.6, 1.5, 5.0]] * 3)
    parallax = np.ones((3, 4))
    # rows: reliable (C 0.9) | unreliable (C 0.5, not > 0.5) | no parallax depth at all
    conf = np.array([[0.9] * 4, [0.5] * 4, [0.9] * 4])
    parallax[2] = 0.0
    depth, valid = clean_target(target, parallax, confidence=conf)
    expected = np.array([[True, False, True, False], [True] * 4, [True] * 4])
    np.testing.assert_array_equal(valid, expected)
    np.testing.assert_array_equal(depth, np.where(expected, target, 0.0).astype(np.float32))


def test_with_lr_error_and_angle_maps_the_official_extra_conditions_apply():
    target = np.full((1, 5), 2.0)
    parallax = np.ones((1, 5))  # delta 1/3 everywhere
    lr = np.array([[0.5, 1.99, 2.0, 0.5, 0.5]])
    c_pa = np.array([[0.9, 0.9, 0.9, 0.5, 0.51]])
    _, valid = clean_target(target, parallax, lr_error=lr, angle_confidence=c_pa)
    # removed only where lr_error < 2 and C_pa > 0.5
    np.testing.assert_array_equal(valid, [[False, False, True, True, False]])


def test_missing_target_stays_missing_and_keypoints_are_filled_from_reliable_parallax():
    target = np.array([[0.0, 0.0, 0.0, np.nan, 2.0]])
    parallax = np.array([[3.0, 3.0, 3.0, 3.0, 0.0]])
    conf = np.array([[0.9, 0.9, 0.4, 0.9, 0.0]])
    c_ep = np.array([[1.0, 0.0, 1.0, 1.0, 1.0]])
    keypoints = np.array([[5, 5, 5, 0, 5]])
    depth, valid = clean_target(target, parallax, confidence=conf, epipolar_confidence=c_ep, keypoints=keypoints)
    # filled: keypoint, no target, reliable parallax, C_ep > 0 -> only pixel 0; pixel 4 keeps its target
    np.testing.assert_array_equal(valid, [[True, False, False, False, True]])
    np.testing.assert_allclose(depth, [[3.0, 0.0, 0.0, 0.0, 2.0]])
    _, no_fill = clean_target(target, parallax, confidence=conf, epipolar_confidence=c_ep, keypoints=keypoints,
                              rules=CleaningRules(keypoint_fill=False))
    np.testing.assert_array_equal(no_fill, [[False, False, False, False, True]])


def _K(f_over_w: float, w: int = 100) -> np.ndarray:
    return np.array([[f_over_w * w, 0, w / 2], [0, f_over_w * w, 30], [0, 0, 1.0]])


def test_frames_are_removed_by_valid_fraction_distortion_and_focal():
    valid = np.zeros((10, 10), bool)
    valid.flat[:20] = True  # exactly 20 %: kept
    assert frame_kept(valid, _K(0.9), 100)[0]
    valid.flat[19] = False  # 19 %: removed
    ok, why = frame_kept(valid, _K(0.9), 100)
    assert not ok and "valid" in why
    full = np.ones((10, 10), bool)
    assert frame_kept(full, _K(0.9), 100, k1=0.1)[0]
    assert not frame_kept(full, _K(0.9), 100, k1=-0.1001)[0]
    for f, kept in [(0.6, False), (0.6001, True), (1.1999, True), (1.2, False), (0.45, False), (1.5, False)]:
        assert frame_kept(full, _K(f), 100)[0] is kept, f


def test_clips_need_30_frames():
    assert not clip_kept(29)
    assert clip_kept(30)
    assert clip_kept(10, CleaningRules(min_clip_frames=10))
