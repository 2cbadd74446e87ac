"""People found as what other frames' static scene does not explain (`mcfx.people.views`)."""

from __future__ import annotations

import cv2
import numpy as np

from mcfx.geometry import Camera
from mcfx.people.views import (
    ViewsParams, filled_depth, grown_onto_unexplained, regions_apart, splat_view, unexplained_maps,
)


def test_a_frame_splatted_into_its_own_camera_is_itself_and_people_left_out_stay_unseen():
    rng = np.random.default_rng(0)
    img = rng.integers(0, 255, (30, 40, 3), np.uint8)
    depth = np.full((30, 40), 3.0, np.float32)
    cam = Camera(np.array([[40.0, 0, 19.5], [0, 40.0, 14.5], [0, 0, 1]]), np.eye(4))
    person = np.zeros((30, 40), bool)
    person[10:20, 15:25] = True
    color, valid = splat_view(img, depth, cam, cam, exclude=person)
    assert not valid[12:18, 17:23].any()  # behind the person nothing is known
    assert (color[~person & valid] == img[~person & valid]).all() and valid[~cv2.dilate(
        person.astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool)].all()


def test_filled_depth_takes_the_nearest_known_value():
    d = np.zeros((5, 5), np.float32)
    d[0, 0], d[4, 4] = 2.0, 7.0
    f = filled_depth(d)
    assert f[1, 0] == 2.0 and f[3, 4] == 7.0 and filled_depth(np.zeros((3, 3), np.float32)) is None


def test_a_walker_left_out_of_the_masks_is_found_and_nothing_else(synth_clip):
    """Walker 2 is in no mask: the frames 10-30 away, splatted into each frame with the static depth, show
    the background where they walk, so they are found as a region apart from walker 1 (who is masked) in
    most frames, and the regions found lie on people."""
    clip = synth_clip
    ids, n = clip.person_ids, clip.n_frames
    static = [np.where(ids[t] > 0, 0, clip.depth[t]).astype(np.float32) for t in range(n)]
    found = [ids[t] == 1 for t in range(n)]
    maps = unexplained_maps(clip.frames, static, clip.cameras, found, ViewsParams(), threads=2)
    near_people = lambda t: cv2.dilate((ids[t] > 0).astype(np.uint8), np.ones((7, 7), np.uint8)) > 0  # noqa: E731
    coverage, stray = [], []
    for t in range(n):
        apart = regions_apart(maps[t], found[t])
        region = np.zeros(ids.shape[1:], bool)
        for p in apart:
            assert p.source == "views"
            region |= p.mask
        walker = ids[t] == 2
        if walker.sum() >= 500:  # in view
            coverage.append((region & walker).sum() / walker.sum())
        stray.append((region & ~near_people(t)).sum() / max(1, region.sum()))
        # growing walker 1's mask onto what is unexplained next to it takes nothing away from people
        grown = grown_onto_unexplained(found[t], maps[t], 16)
        assert (grown >= found[t]).all() and ((grown & ~found[t]) & ~near_people(t)).sum() <= 0.05 * max(
            1, (grown & ~found[t]).sum())
    # measured: median 0.26 of the walker, more than 5 % of them in 80 % of the frames (none where they pass
    # walker 1 or at the clip's end, where the frames 10 and 20 back still show them nearly there)
    assert np.median(coverage) > 0.2 and np.mean(np.array(coverage) > 0.05) > 0.7, np.round(coverage, 2)
    assert max(stray) < 0.05, np.round(stray, 3)
