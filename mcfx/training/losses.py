"""The paper's training loss in log depth (Sec. 4.3), with the weights and scales of the official code
(official-spec 4.1-4.2).

Shapes: P (predicted log depth), G (target log depth), M (target validity, 0/1) are (B, H, W);
the image I is (B, 3, H, W) in [0, 1]. (B, 1, H, W) is accepted for P, G and M.

    L = w_data * L_mse                                    (full resolution only)
      + w_grad * sum_k L_grad(k)                          (k = 0..scales-1, the same weight at every scale)
      + sum_k 2^-k (w_sm1 * L_sm1(k) + w_sm2 * L_sm2(k))  (edge-aware smoothness, halving per scale)

Scale k is strided decimation ``[::2**k, ::2**k]`` of P, G, M and I (not pooling), as coded. Every term is
invariant to adding a constant to P (a global depth scale): L_mse by construction, the others because they
only see differences of P.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import torch

EPS = 1e-6
_LAPLACIAN = ((0.0, -1.0, 0.0), (-1.0, 4.0, -1.0), (0.0, -1.0, 0.0))


@dataclass(frozen=True)
class LossWeights:
    """Effective weights of the official code (official-spec 4.2); the paper's alpha_1, alpha_2."""

    data: float = 1.5  # scale-invariant MSE
    gradient: float = 0.75  # multi-scale gradient L1, per scale
    smooth_first: float = 0.075  # first-order edge-aware smoothness, times 2^-k
    smooth_second: float = 0.1  # second-order (Laplacian) edge-aware smoothness, times 2^-k
    scales: int = 5

    def as_dict(self) -> dict:
        return asdict(self)


def _bhw(x: torch.Tensor, name: str) -> torch.Tensor:
    if x.ndim == 4 and x.shape[1] == 1:
        x = x[:, 0]
    if x.ndim != 3:
        raise ValueError(f"{name} must be (B, H, W) or (B, 1, H, W), got {tuple(x.shape)}")
    return x


def scale_invariant_mse(pred: torch.Tensor, target: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Eigen's scale-invariant MSE with lambda = 1, per image, averaged over the batch.

    With d = (P - G) * M and N = sum(M) + EPS: ``sum(d^2) / N - (sum d)^2 / N^2`` (half the mean of
    (d_i - d_j)^2 over all pairs of valid pixels). Example:
        >>> p = torch.tensor([[[0.0, 1.0]]]); g = torch.zeros(1, 1, 2); m = torch.ones(1, 1, 2)
        >>> round(float(scale_invariant_mse(p, g, m)), 4)   # 1/2 - 1/4
        0.25
    """
    pred, target, mask = _bhw(pred, "pred"), _bhw(target, "target"), _bhw(mask, "mask")
    d = (pred - target) * mask
    n = mask.sum(dim=(1, 2)) + EPS
    per_image = d.square().sum(dim=(1, 2)) / n - d.sum(dim=(1, 2)).square() / n.square()
    return per_image.mean()


def gradient_loss(pred: torch.Tensor, target: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """L1 of the residual's differences two pixels apart, vertical and horizontal, counted where both
    ends are valid; normalised by the number of valid pairs over the whole batch (official GradientLoss)."""
    pred, target, mask = _bhw(pred, "pred"), _bhw(target, "target"), _bhw(mask, "mask")
    d = pred - target
    mv = mask[:, 2:, :] * mask[:, :-2, :]
    mh = mask[:, :, 2:] * mask[:, :, :-2]
    v = ((d[:, 2:, :] - d[:, :-2, :]).abs() * mv).sum()
    h = ((d[:, :, 2:] - d[:, :, :-2]).abs() * mh).sum()
    return (v + h) / (mv.sum() + mh.sum() + EPS)


def first_order_smoothness(pred: torch.Tensor, image: torch.Tensor) -> torch.Tensor:
    """mean over the (H-1) x (W-1) overlap of |dP/dx| exp(-mean_c |dI/dx|) + |dP/dy| exp(-mean_c |dI/dy|),
    forward differences, every pixel (no mask)."""
    pred = _bhw(pred, "pred")
    dx = (pred[:, :, 1:] - pred[:, :, :-1]).abs()
    dy = (pred[:, 1:, :] - pred[:, :-1, :]).abs()
    wx = torch.exp(-(image[:, :, :, 1:] - image[:, :, :, :-1]).abs().mean(dim=1))
    wy = torch.exp(-(image[:, :, 1:, :] - image[:, :, :-1, :]).abs().mean(dim=1))
    return (dx[:, :-1, :] * wx[:, :-1, :] + dy[:, :, :-1] * wy[:, :, :-1]).mean()


def _laplacian(x: torch.Tensor) -> torch.Tensor:
    """(B, C, H, W) -> (B, C, H-2, W-2): the 3x3 Laplacian per channel, no padding."""
    k = torch.tensor(_LAPLACIAN, dtype=x.dtype, device=x.device).view(1, 1, 3, 3).repeat(x.shape[1], 1, 1, 1)
    return torch.nn.functional.conv2d(x, k, groups=x.shape[1])


def second_order_smoothness(pred: torch.Tensor, image: torch.Tensor) -> torch.Tensor:
    """mean(exp(-mean_c |Lap(I)|) * |Lap(P)|) with valid padding, every pixel (no mask)."""
    pred = _bhw(pred, "pred")
    lap_p = _laplacian(pred[:, None])[:, 0].abs()
    weight = torch.exp(-_laplacian(image).abs().mean(dim=1))
    return (weight * lap_p).mean()


def total_loss(pred: torch.Tensor, target: torch.Tensor, mask: torch.Tensor, image: torch.Tensor,
               weights: LossWeights = LossWeights()) -> tuple[torch.Tensor, dict[str, float]]:
    """The training loss and its terms (as floats, for the loss log)."""
    pred, target, mask = _bhw(pred, "pred"), _bhw(target, "target"), _bhw(mask, "mask")
    if image.ndim != 4 or image.shape[1] != 3 or image.shape[-2:] != pred.shape[-2:]:
        raise ValueError(f"image must be (B, 3, H, W) matching pred, got {tuple(image.shape)}")
    mse = scale_invariant_mse(pred, target, mask)
    grad = pred.new_zeros(())
    sm1 = pred.new_zeros(())
    sm2 = pred.new_zeros(())
    for k in range(weights.scales):
        s = 2**k
        p, g, m, im = pred[:, ::s, ::s], target[:, ::s, ::s], mask[:, ::s, ::s], image[:, :, ::s, ::s]
        if min(p.shape[-2:]) < 3:
            break
        grad = grad + gradient_loss(p, g, m)
        sm1 = sm1 + first_order_smoothness(p, im) / s
        sm2 = sm2 + second_order_smoothness(p, im) / s
    total = weights.data * mse + weights.gradient * grad + weights.smooth_first * sm1 + weights.smooth_second * sm2
    terms = {"loss": float(total.detach()), "mse": float(mse.detach()), "gradient": float(grad.detach()),
             "smooth_first": float(sm1.detach()), "smooth_second": float(sm2.detach())}
    return total, terms
