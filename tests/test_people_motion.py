"""Motion source: person-sized regions of low C_ep, from synthetic C_ep maps and from exact two-view flow."""

import numpy as np
import pytest

from mcfx.errors import McfxError
from mcfx.geometry import Camera, backproject, fundamental_matrix, project, relative_pose, transform_points
from mcfx.people.base import PeopleContext
from mcfx.people.motion import (
    MotionSource, epipolar_confidence_from_flow, fit_fundamental, homography_confidence, motion_regions,
)


def _iou(a, b):
    return (a & b).sum() / max(1, (a | b).sum())


def _person_blob(h, w, cx, cy, bw, bh):
    v, u = np.mgrid[0:h, 0:w]
    return ((u - cx) / (bw / 2)) ** 2 + ((v - cy) / (bh / 2)) ** 2 <= 1


def test_finds_person_sized_region_and_rejects_speckle_and_border_strip():
    rng = np.random.default_rng(0)
    h, w = 144, 256
    c = np.clip(1 - np.abs(rng.normal(0, 0.1, (h, w))), 0, 1).astype(np.float32)
    person = _person_blob(h, w, 120, 80, 30, 80)
    c[person] = rng.uniform(0, 0.3, person.sum())
    c[rng.uniform(size=(h, w)) < 0.01] = 0.0  # isolated flow failures
    c[:, :6] = 0.0  # strip that left the view
    c[10:13, 150:250] = 0.0  # thin streak along an edge
    c[5:9, 5:9] = np.nan  # unknown
    regions = motion_regions(c)
    assert len(regions) == 1
    mask, score = regions[0]
    assert _iou(mask, person) > 0.9 and score > 0.7


def test_area_limits():
    h, w = 100, 100
    c = np.ones((h, w), np.float32)
    c[40:44, 40:44] = 0  # 16 px < 0.4% of 10000
    assert motion_regions(c) == []
    c = np.zeros((h, w), np.float32)  # everything violates: not a person
    assert motion_regions(c) == []


def test_source_needs_epipolar_maps():
    frames = [np.zeros((10, 10, 3), np.uint8)]
    with pytest.raises(McfxError):
        MotionSource().detect(frames, PeopleContext())


def _two_view_scene(h=120, w=160):
    K = np.array([[150.0, 0, w / 2], [0, 150.0, h / 2], [0, 0, 1]])
    ref = Camera(K, np.eye(4))
    T = np.eye(4)
    T[:3, 3] = [-0.15, 0.02, 0.0]  # sideways translation -> horizontal parallax
    src = Camera(K, T)
    v, u = np.mgrid[0:h, 0:w]
    depth = 2.0 + 3.0 * (0.5 + 0.5 * np.sin(u / 13.0) * np.cos(v / 9.0))  # bumpy: F must be well defined
    pts = backproject(depth, K).reshape(-1, 3)
    uv, _ = project(transform_points(relative_pose(ref, src), pts), K)
    flow = (uv.reshape(h, w, 2) - np.stack([u, v], -1)).astype(np.float32)
    return ref, src, flow


def test_exact_flow_gives_high_c_ep_and_moving_person_is_found():
    ref, src, flow = _two_view_scene()
    h, w = flow.shape[:2]
    F = fundamental_matrix(ref, src)
    assert np.allclose(epipolar_confidence_from_flow(flow, F), 1.0, atol=1e-3)
    person = _person_blob(h, w, 60, 60, 24, 60)
    moved = flow.copy()
    moved[person, 1] += 4.0  # the person moves vertically, across the (horizontal) epipolar lines
    c = epipolar_confidence_from_flow(moved, F)
    assert c[person].max() < 0.1 and c[~person].min() > 0.99
    result = MotionSource().detect([np.zeros((h, w, 3), np.uint8)], PeopleContext(epipolar_confidence=[c]))
    assert len(result.people[0]) == 1 and _iou(result.mask(0), person) > 0.9
    # Without cameras: F fitted from the flow itself separates the person just as well.
    F_fit = fit_fundamental(moved, step=4)
    assert F_fit is not None
    c_fit = epipolar_confidence_from_flow(moved, F_fit)
    assert np.mean(c_fit[person] < 0.5) > 0.9 and np.mean(c_fit[~person] > 0.5) > 0.97


def test_no_parallax_flow_has_no_fundamental_but_a_homography():
    h, w = 90, 120
    flow = np.zeros((h, w, 2), np.float32)
    flow[..., 0] = 3.0  # a pure pan: one homography explains everything
    person = _person_blob(h, w, 60, 45, 20, 50)
    flow[person] = [-2.0, 1.0]
    assert fit_fundamental(flow, step=4) is None
    c = homography_confidence(flow, step=4)
    assert c[person].max() == 0.0 and c[~person].min() > 0.99


def _smooth_texture(rng, h, w):
    import cv2

    return cv2.GaussianBlur(rng.uniform(0, 255, (h, w, 3)).astype(np.float32), (0, 0), 2.0).clip(0, 255).astype(np.uint8)


def test_flow_motion_source_finds_a_mover_under_a_panning_camera():
    """No cameras: the pan is one homography; the person moving against it is what the flow leaves unexplained."""
    from mcfx.people.motion import FlowMotionSource

    rng = np.random.default_rng(2)
    h, w, n = 144, 256, 6
    world = _smooth_texture(rng, h, w + 40)
    person_tex = _smooth_texture(rng, 60, 26)
    frames, truth = [], []
    for t in range(n):
        img = world[:, 2 * t:2 * t + w].copy()  # the camera pans 2 px / frame
        v0, u0 = 40, 100 + 3 * t  # the person walks the other way
        img[v0:v0 + 60, u0:u0 + 26] = person_tex
        m = np.zeros((h, w), bool)
        m[v0:v0 + 60, u0:u0 + 26] = True
        frames.append(img)
        truth.append(m)
    result = FlowMotionSource().detect(frames, PeopleContext())
    ious = [_iou(result.mask(t), truth[t]) for t in range(n)]
    # The region also holds the strip the person just uncovered (no valid flow there), hence IoU ~0.6.
    assert np.mean(ious) > 0.5, ious
    assert all(len(result.people[t]) == 1 for t in range(n))
    recall = np.mean([(result.mask(t) & truth[t]).sum() / truth[t].sum() for t in range(n)])
    assert recall > 0.6  # DIS follows the background on part of a small fast mover


def test_static_scene_test_tells_flow_failures_from_moving_people(small_synth_clip):
    """A background patch (as a flow failure on a wall would be) is explained by the static scene around it;
    a walking person is not."""
    from mcfx.people.motion import explained_by_static_scene, grey_frames

    clip = small_synth_clip
    people = clip.person_ids > 0
    scene_depth = [np.where(p, 0, d).astype(np.float32) for p, d in zip(people, clip.depth)]
    grey = grey_frames(clip.frames)
    t = 8
    ys, xs = np.nonzero(people[t])
    walker = clip.person_ids[t] == clip.person_ids[t][ys[0], xs[0]]
    assert walker.sum() > 150
    assert not explained_by_static_scene(walker, t, grey, clip.cameras, scene_depth)
    # the same silhouette moved onto background the people never cover in frames t and t+3
    free = ~(people[t] | people[t + 3])
    for dx in range(-100, 101, 10):
        moved = np.roll(walker, dx, axis=1)
        if dx and not (moved & ~free).any() and not moved[:, :2].any() and not moved[:, -2:].any():
            break
    else:
        pytest.skip("no free background for the patch in this clip")
    assert explained_by_static_scene(moved, t, grey, clip.cameras, scene_depth)
    # without depth around the region the test cannot be made, so nothing is dropped
    assert not explained_by_static_scene(moved, t, grey, clip.cameras, [np.zeros_like(d) for d in scene_depth])
