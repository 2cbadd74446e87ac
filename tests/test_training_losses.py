"""The paper's training losses (mcfx.training.losses) against hand-computed values, invariances and gradients."""

from __future__ import annotations

import math

import pytest
import torch

from mcfx.training.losses import (EPS, LossWeights, first_order_smoothness, gradient_loss, scale_invariant_mse,
                                  second_order_smoothness, total_loss)


def t(rows):
    return torch.tensor(rows, dtype=torch.float64)[None]


def test_scale_invariant_mse_by_hand():
    p = t([[0.0, 1.0], [2.0, 3.0]])
    m = t([[1.0, 1.0], [1.0, 0.0]])
    # masked residuals 0, 1, 2 over N = 3: 5/3 - 3^2/3^2
    n = 3 + EPS
    assert float(scale_invariant_mse(p, torch.zeros_like(p), m)) == pytest.approx(5 / n - 9 / n**2, abs=1e-12)
    # the batch mean of per-image values, (B, 1, H, W) accepted
    g = torch.zeros(2, 1, 2, 2, dtype=torch.float64)
    both = torch.cat([p, t([[1.0, 1.0], [1.0, 1.0]])])[:, None]
    assert float(scale_invariant_mse(both, g, torch.ones_like(g))) == pytest.approx(
        0.5 * ((0 + 1 + 4 + 9) / 4 - (6 / 4) ** 2 + 0.0), abs=1e-5)


def test_scale_invariant_mse_ignores_a_constant_added_to_the_log_prediction():
    gen = torch.Generator().manual_seed(0)
    p, g = torch.randn(3, 8, 9, generator=gen), torch.randn(3, 8, 9, generator=gen)
    m = (torch.rand(3, 8, 9, generator=gen) > 0.3).double()
    p, g = p.double(), g.double()
    base = float(scale_invariant_mse(p, g, m))
    assert base > 0.5
    # exact but for the official EPS in N = sum(M) + EPS: a shift c changes the value by
    # (2 c sum(d) + c^2 n) * EPS / N^2, ~1e-7 relative here
    for c in (-3.0, 0.7, 12.0):
        assert float(scale_invariant_mse(p + c, g, m)) == pytest.approx(base, rel=1e-5)
    # a different constant per image too (each image has its own unknown scale)
    shift = torch.tensor([1.0, -2.0, 5.0], dtype=torch.float64)[:, None, None]
    assert float(scale_invariant_mse(p + shift, g, m)) == pytest.approx(base, rel=1e-5)


def test_gradient_loss_by_hand():
    p = t([[0.0, 1.0, 3.0, 6.0]])
    g = torch.zeros_like(p)
    # horizontal pairs two apart: |3 - 0| and |6 - 1|; no vertical pairs in one row
    assert float(gradient_loss(p, g, torch.ones_like(p))) == pytest.approx(8 / (2 + EPS))
    # only the pair (1, 3) has both ends valid
    assert float(gradient_loss(p, g, t([[1.0, 1.0, 0.0, 1.0]]))) == pytest.approx(5 / (1 + EPS))
    # vertical: a column
    col = torch.tensor([[[0.0], [2.0], [1.0]]], dtype=torch.float64)
    assert float(gradient_loss(col, torch.zeros_like(col), torch.ones_like(col))) == pytest.approx(1 / (1 + EPS))


def test_first_order_smoothness_by_hand():
    p = t([[0.0, 1.0], [2.0, 4.0]])
    flat = torch.zeros(1, 3, 2, 2, dtype=torch.float64)
    # overlap 1 x 1: |dx| at (0, 0) = 1, |dy| at (0, 0) = 2, image flat -> weights 1
    assert float(first_order_smoothness(p, flat)) == pytest.approx(3.0)
    edge = flat.clone()
    edge[:, :, :, 1] = 0.3  # an image edge between the columns: the x term is down-weighted by exp(-0.3)
    assert float(first_order_smoothness(p, edge)) == pytest.approx(math.exp(-0.3) + 2.0)


def test_second_order_smoothness_by_hand():
    p = torch.zeros(1, 3, 3, dtype=torch.float64)
    p[0, 1, 1] = 1.0
    flat = torch.zeros(1, 3, 3, 3, dtype=torch.float64)
    assert float(second_order_smoothness(p, flat)) == pytest.approx(4.0)  # |Lap| at the one valid pixel
    spot = flat.clone()
    spot[:, :, 1, 1] = 0.5  # image Laplacian 2 there -> weight exp(-2)
    assert float(second_order_smoothness(p, spot)) == pytest.approx(4.0 * math.exp(-2.0))


def test_total_loss_weights_and_scales_as_the_official_code():
    gen = torch.Generator().manual_seed(1)
    p, g = torch.randn(2, 48, 40, generator=gen).double(), torch.randn(2, 48, 40, generator=gen).double()
    m = (torch.rand(2, 48, 40, generator=gen) > 0.2).double()
    img = torch.rand(2, 3, 48, 40, generator=gen).double()
    total, terms = total_loss(p, g, m, img)
    by_hand = 1.5 * scale_invariant_mse(p, g, m)
    for k in range(5):  # 48x40 down to 3x3; strided decimation, grad weight 0.75 at every scale, smoothness halving
        s = 2**k
        pk, gk, mk, ik = p[:, ::s, ::s], g[:, ::s, ::s], m[:, ::s, ::s], img[:, :, ::s, ::s]
        by_hand = by_hand + 0.75 * gradient_loss(pk, gk, mk)
        by_hand = by_hand + 2.0**-k * (0.075 * first_order_smoothness(pk, ik) + 0.1 * second_order_smoothness(pk, ik))
    assert float(total) == pytest.approx(float(by_hand), rel=1e-12)
    assert terms["loss"] == pytest.approx(float(total))
    # configurable: only the data term
    only_mse, _ = total_loss(p, g, m, img, LossWeights(data=1.0, gradient=0.0, smooth_first=0.0, smooth_second=0.0))
    assert float(only_mse) == pytest.approx(float(scale_invariant_mse(p, g, m)))
    # the whole loss is blind to a global depth scale too
    shifted, _ = total_loss(p + 4.2, g, m, img)
    assert float(shifted) == pytest.approx(float(total), rel=1e-5)


def test_losses_pass_gradcheck():
    gen = torch.Generator().manual_seed(2)
    g = torch.randn(2, 7, 9, generator=gen).double()
    m = (torch.rand(2, 7, 9, generator=gen) > 0.3).double()
    img = torch.rand(2, 3, 7, 9, generator=gen).double()
    p = torch.randn(2, 7, 9, generator=gen).double().requires_grad_(True)
    weights = LossWeights(scales=3)
    assert torch.autograd.gradcheck(lambda x: scale_invariant_mse(x, g, m), (p,))
    assert torch.autograd.gradcheck(lambda x: gradient_loss(x, g, m), (p,))
    assert torch.autograd.gradcheck(lambda x: first_order_smoothness(x, img), (p,))
    assert torch.autograd.gradcheck(lambda x: second_order_smoothness(x, img), (p,))
    assert torch.autograd.gradcheck(lambda x: total_loss(x, g, m, img, weights)[0], (p,))


def test_bad_shapes_are_refused():
    with pytest.raises(ValueError):
        scale_invariant_mse(torch.zeros(4, 4), torch.zeros(4, 4), torch.ones(4, 4))
    with pytest.raises(ValueError):
        total_loss(torch.zeros(1, 4, 4), torch.zeros(1, 4, 4), torch.ones(1, 4, 4), torch.zeros(1, 1, 4, 4))
