"""The paper's depth network: the hourglass of Chen et al. 2016 as used by Li et al. 2019.

Module names and registration order reproduce the official `models/hourglass.py` exactly, so the
authors' released `best_depth_Ours_Bilinear_inc_{3,6,7}_net_G.pth` state dicts load with strict=True
(781 keys; see ``shared/spec/official-state-dict.txt``). Two details matter for numerical parity:
upsampling is bilinear with ``align_corners=True`` (``nn.UpsamplingBilinear2d``) and every batch norm
inside an inception block is non-affine.

Input: (B, C_in, H, W) float32 with H, W divisible by 16 and C_in in {3, 6, 7} (channel order in
``mcfx.engines.mannequin``). Output: ``(log_depth, confidence)``, both (B, 1, H, W).
"""

from __future__ import annotations

import torch
from torch import nn

# Per-branch inception configs: [[c0], [k1, a1, b1], [k2, a2, b2], [k3, a3, b3]]
# (branch 0 is a 1x1 conv to c0 channels; branch j is 1x1 to a_j then k_j x k_j to b_j).
_B = [[32], [3, 32, 32], [5, 32, 32], [7, 32, 32]]
_E = [[64], [3, 32, 64], [5, 32, 64], [7, 32, 64]]
_F = [[64], [3, 64, 64], [7, 64, 64], [11, 64, 64]]
_C = [[32], [3, 64, 32], [7, 64, 32], [11, 64, 32]]
_G = _B
_TOP_DOWN_A = [[32], [3, 64, 32], [5, 64, 32], [7, 64, 32]]
_TOP_DOWN_B = [[16], [3, 32, 16], [7, 32, 16], [11, 32, 16]]
_TOP_SKIP = [[16], [3, 64, 16], [7, 64, 16], [11, 64, 16]]

SUPPORTED_INPUT_CHANNELS = (3, 6, 7)
SIZE_MULTIPLE = 16  # four 2x poolings: H and W must be divisible by 2**4


class Inception(nn.Module):
    """Four parallel branches concatenated along channels; BNs are non-affine, convs have bias."""

    def __init__(self, in_channels: int, config: list[list[int]]):
        super().__init__()
        (c0,), *rest = config
        branches = [nn.Sequential(nn.Conv2d(in_channels, c0, 1), nn.BatchNorm2d(c0, affine=False), nn.ReLU(True))]
        for k, a, b in rest:
            branches.append(
                nn.Sequential(
                    nn.Conv2d(in_channels, a, 1),
                    nn.BatchNorm2d(a, affine=False),
                    nn.ReLU(True),
                    nn.Conv2d(a, b, k, padding=(k - 1) // 2),
                    nn.BatchNorm2d(b, affine=False),
                    nn.ReLU(True),
                )
            )
        self.convs = nn.ModuleList(branches)
        self.out_channels = c0 + sum(b for _, _, b in rest)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return torch.cat([branch(x) for branch in self.convs], dim=1)


def _down(*inner: nn.Module) -> list[nn.Module]:
    """AvgPool -> inner -> bilinear x2 (align_corners=True). Pool/upsample occupy Sequential indices."""
    return [nn.AvgPool2d(2), *inner, nn.UpsamplingBilinear2d(scale_factor=2)]


class _SumOfTwo(nn.Module):
    """`list[0](x) + list[1](x)`, no activation after the sum (the official ChannelsN)."""

    def __init__(self, first: nn.Sequential, second: nn.Sequential):
        super().__init__()
        self.list = nn.ModuleList([first, second])

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.list[0](x) + self.list[1](x)


def _channels1() -> _SumOfTwo:
    # 256 ch at 1/8 -> skip (list.0) + down to 1/16 (list.1)
    skip = nn.Sequential(Inception(256, _E), Inception(256, _E))
    down = nn.Sequential(*_down(Inception(256, _E), Inception(256, _E), Inception(256, _E)))
    return _SumOfTwo(skip, down)


def _channels2() -> _SumOfTwo:
    # 256 ch at 1/4 -> skip (list.0) + down to 1/8 (list.1)
    skip = nn.Sequential(Inception(256, _E), Inception(256, _F))
    down = nn.Sequential(
        *_down(Inception(256, _E), Inception(256, _E), _channels1(), Inception(256, _E), Inception(256, _F))
    )
    return _SumOfTwo(skip, down)


def _channels3() -> _SumOfTwo:
    # 128 ch at 1/2 -> down to 1/4 (list.0) + skip (list.1); note the branch order flips here
    down = nn.Sequential(
        *_down(Inception(128, _B), Inception(128, _E), _channels2(), Inception(256, _E), Inception(256, _G))
    )
    skip = nn.Sequential(Inception(128, _B), Inception(128, _C))
    return _SumOfTwo(down, skip)


def _channels4() -> _SumOfTwo:
    # 128 ch at full resolution -> 64 ch: down to 1/2 (list.0) + skip (list.1)
    down = nn.Sequential(
        *_down(
            Inception(128, _B),
            Inception(128, _B),
            _channels3(),
            Inception(128, _TOP_DOWN_A),
            Inception(128, _TOP_DOWN_B),
        )
    )
    skip = nn.Sequential(Inception(128, _TOP_SKIP))
    return _SumOfTwo(down, skip)


class HourglassModel(nn.Module):
    """The MannequinChallenge network for ``num_input`` in {3, 6, 7} channels.

    forward(x: (B, num_input, H, W)) -> (log_depth (B, 1, H, W), confidence (B, 1, H, W) in [0, 1]).
    H and W must be multiples of 16. The confidence head was never trained by the official loss
    (spec 1.6); it exists for key compatibility.

    Example:
        >>> net = HourglassModel(3).eval()
        >>> log_d, conf = net(torch.rand(1, 3, 64, 64))
        >>> tuple(log_d.shape)
        (1, 1, 64, 64)
    """

    def __init__(self, num_input: int):
        super().__init__()
        if num_input not in SUPPORTED_INPUT_CHANNELS:
            raise ValueError(f"num_input must be one of {SUPPORTED_INPUT_CHANNELS}, got {num_input}")
        self.num_input = num_input
        self.seq = nn.Sequential(
            nn.Conv2d(num_input, 128, 7, padding=3),
            nn.BatchNorm2d(128),
            nn.ReLU(True),
            _channels4(),
        )
        self.uncertainty_layer = nn.Sequential(nn.Conv2d(64, 1, 3, padding=1), nn.Sigmoid())
        self.pred_layer = nn.Conv2d(64, 1, 3, padding=1)

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        if x.ndim != 4 or x.shape[1] != self.num_input:
            raise ValueError(f"expected (B, {self.num_input}, H, W), got {tuple(x.shape)}")
        if x.shape[2] % SIZE_MULTIPLE or x.shape[3] % SIZE_MULTIPLE:
            raise ValueError(f"H and W must be divisible by {SIZE_MULTIPLE}, got {tuple(x.shape[2:])}")
        feat = self.seq(x)
        return self.pred_layer(feat), self.uncertainty_layer(feat)


def count_parameters(model: nn.Module) -> int:
    """Number of learnable scalars (5,357,730 / 5,376,546 / 5,382,818 for 3 / 6 / 7 channels)."""
    return sum(p.numel() for p in model.parameters() if p.requires_grad)
