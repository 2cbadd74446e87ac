"""Seconds per frame of the paper's network (HourglassModel) at 512x288: plain fp32 NCHW vs channels_last vs
the fast path (BN folded + channels_last + bf16 autocast), batch 1 and 4, for 3 / 6 / 7 input channels.

    python benchmarks/bench_network.py [--channels 3,6,7] [--batches 1,4] [--repeats 1] [--size 512x288]
                                       [--threads N] [--clock wall|cpu]

Ratios are against the plain fp32 NCHW model of the same channel count and batch, measured in the same run.
Random weights (no checkpoint is needed for timing). A second table gives the fast path's deviation from
plain fp32 (max and median |d log depth|) for default-initialised weights and for weights with calibrated
BN statistics, with the fp32 model's own sensitivity to a 0.1 % input change as a yardstick.
"""

from __future__ import annotations

import argparse
import os
import platform
import time

import torch
import torch.nn.functional as F
from torch import nn

from mcfx.engines.fast import FastHourglass, cpu_bf16_supported
from mcfx.engines.hourglass import HourglassModel


def smooth_input(b: int, c: int, h: int, w: int, seed: int = 0) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    coarse = torch.rand(b, c, h // 8, w // 8, generator=g)
    return F.interpolate(coarse, size=(h, w), mode="bilinear", align_corners=True)


class PlainRunner:
    """The reference: the model as defined, fp32, optionally channels_last, no folding."""

    def __init__(self, model: nn.Module, channels_last: bool):
        self.channels_last = channels_last
        fmt = torch.channels_last if channels_last else torch.contiguous_format
        self.model = model.eval().to(memory_format=fmt)

    def __call__(self, x: torch.Tensor):
        fmt = torch.channels_last if self.channels_last else torch.contiguous_format
        with torch.inference_mode():
            return self.model(x.contiguous(memory_format=fmt))


def seconds_per_frame(runner, x: torch.Tensor, repeats: int, clock) -> float:
    runner(x[:1])  # warm-up: oneDNN primitive creation, autocast weight casts
    best = float("inf")
    for _ in range(repeats):
        start = clock()
        runner(x)
        best = min(best, clock() - start)
    return best / x.shape[0]


def calibrate(model: HourglassModel, h: int, w: int) -> HourglassModel:
    for m in model.modules():
        if isinstance(m, nn.BatchNorm2d):
            m.momentum = None
    model.train()
    with torch.no_grad():
        model(smooth_input(1, model.num_input, h, w, seed=11))
    return model.eval()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--channels", default="3,6,7")
    parser.add_argument("--batches", default="1,4")
    parser.add_argument("--repeats", type=int, default=1)
    parser.add_argument("--size", default="512x288", help="WxH, multiples of 16")
    parser.add_argument("--no-accuracy", action="store_true", help="skip the deviation table")
    parser.add_argument("--threads", type=int, default=None, help="torch threads (default: torch's choice)")
    parser.add_argument("--clock", choices=["wall", "cpu"], default="wall",
                        help="wall: elapsed seconds; cpu: CPU seconds of this process (use with --threads 1 "
                             "when other jobs share the cores, so their load does not enter the figure)")
    args = parser.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    clock = time.perf_counter if args.clock == "wall" else time.process_time
    w, h = (int(v) for v in args.size.split("x"))
    channels = [int(c) for c in args.channels.split(",")]
    batches = [int(b) for b in args.batches.split(",")]

    print(f"CPU: {platform.processor() or platform.machine()}, torch {torch.__version__}, "
          f"{torch.get_num_threads()} threads, native bf16: {cpu_bf16_supported()}, size {w}x{h}, "
          f"load average at start {os.getloadavg()[0]:.1f} (other processes share the cores), "
          f"clock: {args.clock} seconds\n")
    print("| channels | batch | plain fp32 NCHW s/frame | channels_last s/frame | ratio | "
          "folded+bf16+channels_last s/frame | ratio |")
    print("|---|---|---|---|---|---|---|")
    for c in channels:
        torch.manual_seed(c)
        model = HourglassModel(c).eval()
        plain = PlainRunner(model, channels_last=False)
        cl = PlainRunner(HourglassModel(c).eval(), channels_last=True)
        cl.model.load_state_dict(model.state_dict())
        fast = FastHourglass(model, dtype="bf16")
        for b in batches:
            x = smooth_input(b, c, h, w)
            t_plain = seconds_per_frame(plain, x, args.repeats, clock)
            t_cl = seconds_per_frame(cl, x, args.repeats, clock)
            t_fast = seconds_per_frame(fast, x, args.repeats, clock)
            print(f"| {c} | {b} | {t_plain:.3f} | {t_cl:.3f} | {t_plain / t_cl:.2f}x | {t_fast:.3f} | "
                  f"{t_plain / t_fast:.2f}x |", flush=True)

    if args.no_accuracy:
        return
    print("\nFast path (folded + channels_last + bf16) vs plain fp32, 7 channels, one frame:\n")
    print("| weights | output std | max abs d log depth | median abs d | fp32 itself, input x1.001: max / median |")
    print("|---|---|---|---|---|")
    for label in ("default init", "calibrated BN stats"):
        torch.manual_seed(0)
        model = HourglassModel(7).eval()
        if label != "default init":
            model = calibrate(model, h, w)
        x = smooth_input(1, 7, h, w, seed=5)
        with torch.inference_mode():
            ref, _ = model(x)
            nudged, _ = model(x * 1.001)
        out, _ = FastHourglass(model, dtype="bf16")(x)
        d = (out - ref).abs()
        s = (nudged - ref).abs()
        print(f"| {label} | {ref.std():.4f} | {d.max():.2e} | {d.median():.2e} | {s.max():.2e} / {s.median():.2e} |")


if __name__ == "__main__":
    main()
