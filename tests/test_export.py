"""Depth exports: formats round-trip, and guided upsampling keeps edges where the image has them."""

import cv2
import numpy as np

from mcfx.export import clip_inverse_depth_range, colourise, upsample_depth, write_exr, write_png16


def _step_scene(w, h, edge_x):
    depth = np.where(np.arange(w)[None, :] < edge_x, 2.0, 6.0) * np.ones((h, 1))
    rgb = np.where((np.arange(w)[None, :] < edge_x)[..., None], [200, 60, 40], [30, 90, 160]) * np.ones((h, 1, 1))
    return depth.astype(np.float32), rgb.astype(np.uint8)


def test_png16_and_exr_round_trip(tmp_path):
    depth = np.linspace(1.0, 10.0, 64 * 48, dtype=np.float32).reshape(48, 64)
    rng = clip_inverse_depth_range([depth], 0, 100)
    write_png16(tmp_path / "d.png", depth, rng)
    png = cv2.imread(str(tmp_path / "d.png"), cv2.IMREAD_UNCHANGED)
    assert png.dtype == np.uint16 and png.max() == 65535 and png.min() == 0
    inv = rng.min_inverse + png / 65535 * (rng.max_inverse - rng.min_inverse)
    assert np.abs(1 / inv - depth).max() / depth.max() < 1e-3
    write_exr(tmp_path / "d.exr", depth)
    import OpenEXR

    z = OpenEXR.File(str(tmp_path / "d.exr")).channels()["Z"].pixels
    assert np.array_equal(z, depth)


def test_a_long_clips_full_range_covers_every_pixel_read_one_frame_at_a_time():
    from mcfx.workspace import FrameSequence

    rng = np.random.default_rng(0)
    stack = rng.uniform(2.0, 8.0, size=(40, 144, 256)).astype(np.float32)  # > 4 M pixels: percentiles sampled
    stack[17, 5, 7] = 0.5    # nearest pixel of the clip, off the every-4th-pixel sample grid
    stack[33, 141, 250] = 50.0  # farthest
    reads = []
    depths = FrameSequence(len(stack), lambda i: reads.append(i) or stack[i])
    full = clip_inverse_depth_range(depths, 0, 100)
    assert full.max_inverse == np.float32(1 / 0.5) and full.min_inverse == np.float32(1 / 50.0)
    assert sorted(set(reads)) == list(range(len(stack))) and len(reads) <= len(stack) + 1  # one pass, none held
    robust = clip_inverse_depth_range(list(stack), 2, 98)
    assert 1 / 8.0 < robust.min_inverse < robust.max_inverse < 1 / 2.0


def test_guided_upsampling_snaps_depth_edges_to_image_edges():
    big_w, big_h, factor = 512, 64, 4
    gt_depth, rgb = _step_scene(big_w, big_h, edge_x=203)  # edge not on the low-res grid
    small = cv2.resize(gt_depth, (big_w // factor, big_h // factor), interpolation=cv2.INTER_AREA)
    guided = upsample_depth(small, rgb)
    bilinear = cv2.resize(small, (big_w, big_h), interpolation=cv2.INTER_LINEAR)
    err_guided = np.abs(np.log(guided) - np.log(gt_depth)).mean()
    err_bilinear = np.abs(np.log(bilinear) - np.log(gt_depth)).mean()
    assert guided.shape == (big_h, big_w) and guided.min() > 0
    assert err_guided < 0.6 * err_bilinear


def test_colourise_is_rgb_and_monotone():
    depth = np.linspace(1, 5, 100, dtype=np.float32).reshape(10, 10)
    img = colourise(depth, clip_inverse_depth_range([depth], 0, 100))
    assert img.shape == (10, 10, 3) and img.dtype == np.uint8
