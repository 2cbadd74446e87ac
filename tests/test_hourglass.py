"""The hourglass network (layout, counts, forward) and its fast inference path (BN folding, bf16)."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch
import torch.nn.functional as F
from torch import nn

from mcfx.engines.fast import FastHourglass, cpu_bf16_supported, fold_batchnorm
from mcfx.engines.hourglass import HourglassModel, count_parameters

SPEC = Path(__file__).resolve().parents[2] / "shared" / "spec" / "official-state-dict.txt"
PARAMS = {3: 5_357_730, 6: 5_376_546, 7: 5_382_818}  # official-spec 1.5


def official_rows() -> list[tuple[str, tuple[int, ...]]]:
    if not SPEC.is_file():
        pytest.skip(f"official key table not found at {SPEC}")
    rows = []
    for line in SPEC.read_text().splitlines():
        if line.startswith("#") or not line.strip():
            continue
        _, key, shape, *_ = line.split("\t")
        rows.append((key, () if shape == "scalar" else tuple(int(s) for s in shape.split("x"))))
    return rows


def calibrated(num_input: int, seed: int = 0) -> HourglassModel:
    """Random weights with BN running statistics measured on smooth random inputs, so that every
    layer's activations are normalised like in a trained network (default stats make outputs ~0)."""
    torch.manual_seed(seed)
    model = HourglassModel(num_input)
    for module in model.modules():
        if isinstance(module, nn.BatchNorm2d):
            module.momentum = None  # cumulative average
    model.train()
    with torch.no_grad():
        model(smooth_input(2, num_input, 64, 64, seed + 1))
    return model.eval()


def smooth_input(b: int, c: int, h: int, w: int, seed: int = 0) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    coarse = torch.rand(b, c, max(1, h // 8), max(1, w // 8), generator=g)
    return F.interpolate(coarse, size=(h, w), mode="bilinear", align_corners=True)


@pytest.mark.parametrize("num_input", [3, 6, 7])
def test_state_dict_matches_official_table(num_input):
    rows = official_rows()
    rows[0] = ("seq.0.weight", (128, num_input, 7, 7))  # only the input conv differs between variants
    ours = [(k, tuple(v.shape)) for k, v in HourglassModel(num_input).state_dict().items()]
    assert ours == rows  # same names, same shapes, same registration order


@pytest.mark.parametrize("num_input", [3, 6, 7])
def test_counts(num_input):
    model = HourglassModel(num_input)
    state = model.state_dict()
    assert count_parameters(model) == PARAMS[num_input]
    assert len(state) == 781
    assert sum(not k.endswith("num_batches_tracked") for k in state) == 626
    assert sum(1 for _ in model.parameters()) == 316
    bns = [m for m in model.modules() if isinstance(m, nn.BatchNorm2d)]
    assert len(bns) == 155 and sum(m.affine for m in bns) == 1 and model.seq[1].affine
    assert sum(isinstance(m, nn.Conv2d) for m in model.modules()) == 157


def test_pool_and_upsample_are_the_official_kinds():
    model = HourglassModel(3)
    pools = [m for m in model.modules() if isinstance(m, nn.AvgPool2d)]
    ups = [m for m in model.modules() if isinstance(m, nn.UpsamplingBilinear2d)]
    assert len(pools) == 4 and len(ups) == 4
    assert all(p.kernel_size == 2 and p.stride == 2 and p.padding == 0 for p in pools)
    x = torch.rand(1, 2, 3, 5)
    # UpsamplingBilinear2d is bilinear with align_corners=True; the F.interpolate default would differ
    assert torch.allclose(ups[0](x), F.interpolate(x, scale_factor=2, mode="bilinear", align_corners=True))
    assert not torch.allclose(ups[0](x), F.interpolate(x, scale_factor=2, mode="bilinear"))


@pytest.mark.parametrize("num_input", [3, 7])
def test_forward_shapes_and_size_rule(num_input):
    model = HourglassModel(num_input).eval()
    with torch.no_grad():
        log_depth, conf = model(torch.rand(2, num_input, 48, 80))
    assert log_depth.shape == conf.shape == (2, 1, 48, 80)
    assert torch.isfinite(log_depth).all() and ((conf >= 0) & (conf <= 1)).all()
    with pytest.raises(ValueError, match="divisible by 16"):
        model(torch.rand(1, num_input, 50, 64))
    with pytest.raises(ValueError, match="expected"):
        model(torch.rand(1, num_input + 1, 64, 64))


def test_fully_convolutional_batch_independence():
    # eval-mode BN: a frame's output must not depend on the other frames of the batch
    model = calibrated(7)
    x = smooth_input(3, 7, 32, 48, seed=5)
    with torch.no_grad():
        batched, _ = model(x)
        single, _ = model(x[1:2])
    assert torch.allclose(batched[1:2], single, atol=1e-5)


def test_fold_batchnorm_removes_bns_and_matches_fp32():
    model = calibrated(7)
    folded = fold_batchnorm(model)
    assert not any(isinstance(m, nn.BatchNorm2d) for m in folded.modules())
    assert any(isinstance(m, nn.BatchNorm2d) for m in model.modules())  # original untouched
    x = smooth_input(1, 7, 48, 64, seed=3)
    with torch.no_grad():
        ref, ref_conf = model(x)
    out, conf = FastHourglass(model, dtype="fp32")(x)  # folded + channels_last, fp32
    assert ref.std() > 0.1  # calibrated: a real spread of log depths, so the bound below means something
    assert (out - ref).abs().max() < 1e-4
    assert (conf - ref_conf).abs().max() < 1e-5


def test_bf16_fast_path_matches_fp32_within_bound():
    """bf16 autocast (forced, so it also runs where the CPU emulates bf16).

    Bound with default-initialised random weights (as measured in the issue): max |d log depth| < 5e-3
    (measured ~5e-4 at 64x96, 6e-4 at 512x288). Random weights with calibrated BN statistics are chaotic -- a 0.1 %
    input change moves their output by ~0.1 -- so they cannot bound bf16 meaningfully; see docs/network.md.
    """
    torch.manual_seed(0)
    model = HourglassModel(7).eval()
    x = smooth_input(1, 7, 64, 96, seed=2)
    with torch.no_grad():
        ref, _ = model(x)
    runner = FastHourglass(model, dtype="bf16")
    out, _ = runner(x)
    assert out.dtype == torch.float32 and out.shape == ref.shape
    assert (out - ref).abs().max() < 5e-3
    assert runner.dtype == "bf16"


def test_auto_precision_follows_cpu_support():
    runner = FastHourglass(HourglassModel(3), dtype="auto")
    assert runner.dtype == ("bf16" if cpu_bf16_supported() else "fp32")
