"""Fast inference for HourglassModel: batch norm folded into the convolutions, channels_last memory
layout, bf16 autocast where the CPU has native bf16 (AVX512-BF16 / AMX), batched frames.

Measured deviation from the plain fp32 model (tests/test_hourglass.py, benchmarks/bench_network.py):
- folding + channels_last, fp32: max |d log depth| < 1e-4 (random weights, calibrated BN statistics,
  output std 0.4): rounding only.
- + bf16 autocast, default-initialised random weights: max 6.1e-4, median 8.5e-5 at 512x288
  (test bound 5e-3 at 64x96). Random weights with calibrated BN statistics are chaotic (a 0.1 % input
  change moves their fp32 output by up to 0.13), so there bf16 differs by up to 0.33; trained weights
  were not available to measure. ``dtype="fp32"`` is the exact fast path.
Speed at 512x288, one core: 0.34-0.40 s/frame vs 2.05 s plain fp32 (4.6-6.0x).
"""

from __future__ import annotations

import copy
import platform
from functools import lru_cache
from pathlib import Path
from typing import Literal

import torch
from torch import nn

from mcfx.engines.hourglass import HourglassModel

Precision = Literal["auto", "bf16", "fp32"]


@lru_cache(maxsize=1)
def _cpu_flags() -> frozenset[str]:
    try:
        text = Path("/proc/cpuinfo").read_text()
    except OSError:
        return frozenset()
    for line in text.splitlines():
        if line.startswith("flags"):
            return frozenset(line.split(":", 1)[1].split())
    return frozenset()


def cpu_bf16_supported() -> bool:
    """True when oneDNN can run bf16 convolutions natively on this CPU.

    Without AVX512-BF16 or AMX, oneDNN emulates bf16 and is slower than fp32, so we require the
    hardware flag (Linux /proc/cpuinfo) as well as torch's own check.
    """
    if not torch.backends.mkldnn.is_available():
        return False
    try:
        if not torch.ops.mkldnn._is_mkldnn_bf16_supported():
            return False
    except (AttributeError, RuntimeError):
        return False
    flags = _cpu_flags()
    if flags:
        return bool({"avx512_bf16", "amx_bf16"} & flags)
    return platform.system() != "Linux"  # no cpuinfo to check: trust torch


def fold_batchnorm(model: nn.Module) -> nn.Module:
    """A copy of `model` (eval semantics) where every Conv2d -> BatchNorm2d pair inside a Sequential
    becomes one Conv2d with rescaled weights and bias; the BN is replaced by Identity.

    w' = w * g / sqrt(var + eps), b' = (b - mean) * g / sqrt(var + eps) + beta, with g = 1, beta = 0
    for the non-affine BNs. Valid only for inference (running statistics).
    """
    folded = copy.deepcopy(model).eval()
    for module in folded.modules():
        if not isinstance(module, nn.Sequential):
            continue
        for i in range(len(module) - 1):
            conv, bn = module[i], module[i + 1]
            if not (isinstance(conv, nn.Conv2d) and isinstance(bn, nn.BatchNorm2d)):
                continue
            with torch.no_grad():
                inv_std = torch.rsqrt(bn.running_var.double() + bn.eps)
                gamma = bn.weight.double() if bn.affine else torch.ones_like(inv_std)
                beta = bn.bias.double() if bn.affine else torch.zeros_like(inv_std)
                scale = gamma * inv_std
                bias = conv.bias.double() if conv.bias is not None else torch.zeros_like(inv_std)
                new_w = conv.weight.double() * scale.view(-1, 1, 1, 1)
                new_b = (bias - bn.running_mean.double()) * scale + beta
                conv.weight.copy_(new_w.to(conv.weight.dtype))
                if conv.bias is None:
                    conv.bias = nn.Parameter(new_b.to(conv.weight.dtype))
                else:
                    conv.bias.copy_(new_b.to(conv.bias.dtype))
            module[i + 1] = nn.Identity()
    return folded


class FastHourglass:
    """Inference-only runner: ``runner(x (B, C, H, W) float32) -> (log_depth, confidence)`` as float32
    (B, 1, H, W) tensors on CPU.

    dtype: "auto" uses bf16 autocast when ``cpu_bf16_supported()`` (or on CUDA), else fp32;
    "bf16" forces it; "fp32" keeps full precision (folding and channels_last only).
    """

    def __init__(
        self,
        model: HourglassModel,
        *,
        dtype: Precision = "auto",
        channels_last: bool = True,
        fold_bn: bool = True,
        device: str | torch.device = "cpu",
    ):
        self.device = torch.device(device)
        net = fold_batchnorm(model) if fold_bn else copy.deepcopy(model).eval()
        self.channels_last = channels_last
        memory_format = torch.channels_last if channels_last else torch.contiguous_format
        self.net = net.to(self.device, memory_format=memory_format)
        if dtype == "auto":
            dtype = "bf16" if (self.device.type == "cuda" or cpu_bf16_supported()) else "fp32"
        self.dtype: str = dtype
        self.num_input = model.num_input

    def __call__(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        memory_format = torch.channels_last if self.channels_last else torch.contiguous_format
        x = x.to(self.device, torch.float32).contiguous(memory_format=memory_format)
        with torch.inference_mode():
            if self.dtype == "bf16":
                with torch.autocast(self.device.type, dtype=torch.bfloat16):
                    log_depth, confidence = self.net(x)
            else:
                log_depth, confidence = self.net(x)
        return (
            log_depth.float().contiguous().cpu(),
            confidence.float().contiguous().cpu(),
        )
