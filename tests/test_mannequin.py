"""MannequinEngine: the official input encoding, size handling, scene units, temporal fallback."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from mcfx.engines.base import FrameInputs
from mcfx.engines.hourglass import HourglassModel
from mcfx.engines.mannequin import MannequinEngine, encode_frame, input_log_depth, pad_to_multiple
from mcfx.errors import McfxError
from mcfx.geometry import Camera

H, W = 40, 56  # deliberately not multiples of 16
CAM = Camera(np.array([[50.0, 0, 27.5], [0, 50.0, 19.5], [0, 0, 1]]), np.eye(4))


def make_frame(seed: int = 0, scale: float = 1.0, parallax: bool = True, index: int = 0) -> FrameInputs:
    rng = np.random.default_rng(seed)
    image = rng.integers(0, 256, (H, W, 3), dtype=np.uint8)
    human = np.zeros((H, W), bool)
    human[8:32, 20:32] = True
    depth = (2.0 + np.linspace(0, 1, W)[None, :] + 0.2 * rng.random((H, W))).astype(np.float32) * scale
    depth[human] = 0.0
    depth[:3, :5] = 0.0  # a hole
    if not parallax:
        depth[:] = 0.0
    confidence = np.where(depth > 0, 0.8, 0.0).astype(np.float32)
    keypoints = np.zeros((H, W), np.int32)
    keypoints[10, 25], keypoints[20, 26] = 1, 17
    return FrameInputs(image, depth, confidence, human, keypoints, CAM, index=index)


def test_input_log_depth_is_median_normalised_and_zero_off_valid():
    d = np.array([[1.0, 2.0, 4.0], [0.0, 8.0, 16.0]], np.float32)
    human = np.array([[False, False, False], [False, False, True]])
    log_d, valid = input_log_depth(d, human)
    # valid: 1, 2, 4, 8 -> logs 0, .69, 1.39, 2.08, median = (0.69 + 1.39) / 2 = log(2 * sqrt 2)
    m = np.log(2.0 * np.sqrt(2.0))
    expected = np.array([[0 - m, np.log(2) - m, np.log(4) - m], [0, np.log(8) - m, 0]])
    np.testing.assert_allclose(log_d, expected, atol=1e-6)
    assert valid.tolist() == [[True, True, True], [False, True, False]]
    empty, none_valid = input_log_depth(np.zeros((2, 2), np.float32), np.zeros((2, 2), bool))
    assert not none_valid.any() and (empty == 0).all()


@pytest.mark.parametrize("num_input", [3, 6, 7])
def test_encoding_channel_order(num_input):
    f = make_frame()
    x = encode_frame(f, num_input)
    assert x.shape == (num_input, H, W) and x.dtype == np.float32
    np.testing.assert_allclose(x[:3], np.moveaxis(f.image, -1, 0) / 255.0, atol=1e-7)  # RGB in [0, 1]
    if num_input == 3:
        return
    np.testing.assert_array_equal(x[3], f.human_mask.astype(np.float32))  # 1 on people
    if num_input == 7:
        assert x[4, 10, 25] == pytest.approx(1 / 18) and x[4, 20, 26] == pytest.approx(17 / 18)
        assert np.count_nonzero(x[4]) == 2
    log_d, conf = x[-2], x[-1]
    valid = f.parallax_depth > 0
    assert np.median(log_d[valid]) == pytest.approx(0.0, abs=1e-6)
    assert (log_d[~valid] == 0).all() and (conf[f.human_mask] == 0).all()
    np.testing.assert_allclose(conf[valid], 0.8)


def test_pad_to_multiple_replicates_rgb_and_zeros_the_rest():
    x = torch.rand(1, 7, H, W)
    padded, size = pad_to_multiple(x)
    assert padded.shape == (1, 7, 48, 64) and size == (H, W)
    assert torch.equal(padded[:, :, :H, :W], x)
    assert torch.equal(padded[0, :3, -1, -1], x[0, :3, -1, -1])
    assert (padded[:, 3:, H:, :] == 0).all() and (padded[:, 3:, :, W:] == 0).all()


@pytest.fixture(scope="module")
def engine7():
    torch.manual_seed(0)
    return MannequinEngine(HourglassModel(7), precision="fp32", batch_size=2)


def test_depth_is_positive_full_size_and_in_parallax_units(engine7):
    engine7.reset()
    frames = [make_frame(0), make_frame(1)]
    outs = engine7.predict_detailed(frames)
    for out, f in zip(outs, frames):
        assert out.depth.shape == (H, W) and out.depth.dtype == np.float32 and (out.depth > 0).all()
        assert out.alignment.method == "parallax"
        valid = (f.parallax_depth > 0) & (f.confidence >= 0.1)
        # the C-weighted median of the log ratio to D_pp is 0 after alignment: scene units
        ratio = np.log(f.parallax_depth[valid]) - np.log(out.depth[valid])
        assert abs(np.median(ratio)) < 1e-3


def test_scaling_the_scene_scales_the_depth_exactly(engine7):
    # the input depth channel is median-normalised, so only the alignment sees the scene's scale
    engine7.reset()
    a = engine7.predict_detailed([make_frame(3)])[0]
    engine7.reset()
    b = engine7.predict_detailed([make_frame(3, scale=4.5)])[0]
    np.testing.assert_allclose(a.raw_log_depth, b.raw_log_depth, atol=1e-5)
    np.testing.assert_allclose(b.depth / a.depth, 4.5, rtol=1e-4)


def test_frames_without_parallax_chain_temporally(engine7):
    engine7.reset()
    frames = [make_frame(5, index=0), make_frame(5, parallax=False, index=1), make_frame(5, parallax=False, index=2)]
    outs = engine7.predict_detailed(frames[:2])
    outs += engine7.predict_detailed(frames[2:])  # a second call continues the chain
    assert [o.alignment.method for o in outs] == ["parallax", "temporal-reprojected", "temporal-reprojected"]
    assert not np.allclose(outs[0].raw_log_depth, outs[1].raw_log_depth)  # D_pp input channel changed
    # same view, same static scene: the chained frames keep frame 0's scale on static pixels
    static = ~frames[0].human_mask
    for o in outs[1:]:
        assert abs(np.median(np.log(o.depth[static]) - np.log(outs[0].depth[static]))) < 1e-3


def test_single_view_without_any_parallax_uses_reference_scale():
    torch.manual_seed(1)
    engine = MannequinEngine(HourglassModel(3), precision="fp32", reference_depth=3.0, fast=False)
    outs = engine.predict_detailed([make_frame(7, parallax=False), make_frame(7, parallax=False)])
    assert [o.alignment.method for o in outs] == ["reference", "temporal"]
    static = ~make_frame(7).human_mask
    assert np.median(outs[0].depth[static]) == pytest.approx(3.0, rel=1e-3)
    np.testing.assert_allclose(outs[1].depth, outs[0].depth, rtol=1e-5)  # identical frames: no flicker


def test_fast_and_plain_engines_agree():
    torch.manual_seed(2)
    model = HourglassModel(6)
    frames = [make_frame(9)]
    plain = MannequinEngine(model, fast=False).predict(frames)[0]
    fast = MannequinEngine(model, precision="fp32").predict(frames)[0]
    np.testing.assert_allclose(np.log(fast), np.log(plain), atol=1e-4)


def test_missing_checkpoint_is_a_user_error(tmp_path):
    with pytest.raises(McfxError, match="no .* is installed"):
        MannequinEngine(weights_dir=tmp_path)
    with pytest.raises(McfxError, match="best_depth_Ours_Bilinear_inc_6_net_G.pth"):
        MannequinEngine(num_input=6, weights_dir=tmp_path)


def test_installed_checkpoint_is_found(tmp_path):
    from mcfx.engines.checkpoints import install

    torch.manual_seed(3)
    src = tmp_path / "some_name.pth"
    torch.save(HourglassModel(3).state_dict(), src)
    install(src, tmp_path / "w")
    engine = MannequinEngine(weights_dir=tmp_path / "w", precision="fp32")
    assert engine.num_input == 3 and engine.name == "mannequin"
    with pytest.raises(McfxError, match="not the requested 7"):
        MannequinEngine(src, num_input=7)


def test_auto_bf16_is_verified_against_fp32_once():
    from mcfx.engines.fast import cpu_bf16_supported
    from tests.test_hourglass import calibrated

    if not cpu_bf16_supported():
        pytest.skip("no native bf16 on this CPU: auto precision is fp32 already")
    torch.manual_seed(4)
    calm = MannequinEngine(HourglassModel(6), precision="auto")  # default init: bf16 error ~5e-4
    calm.predict([make_frame(11)])
    assert calm.precision == "bf16" and calm.precision_check["precision"] == "bf16"
    model = calibrated(6)
    chaotic = MannequinEngine(model, precision="auto")  # bf16 error ~0.1: must fall back
    chaotic.predict([make_frame(11)])
    assert chaotic.precision == "fp32" and chaotic.precision_check["p99_abs_log_depth"] > 0.01
    assert MannequinEngine(model, precision="bf16").bf16_tolerance is None  # an explicit choice is obeyed
