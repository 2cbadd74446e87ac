"""The paper's network as a DepthEngine: encode inputs exactly as the official code, run the hourglass,
and express its log depth in the camera solve's units.

Input encoding (official-spec 2.1-2.6), stacked along channels:
  3 ch: R, G, B
  6 ch: R, G, B, human_mask, input_log_depth, input_confidence
  7 ch: R, G, B, human_mask, keypoints, input_log_depth, input_confidence
with RGB in [0, 1] (no mean/std), human_mask 1 on people, keypoints = label / 18, input_log_depth =
(log D_pp - median over valid of log D_pp) * valid (valid: D_pp > 1e-8 and not human; 0 elsewhere),
input_confidence = C * valid. Frames whose size is not a multiple of 16 are padded (RGB by edge
replication, the other channels with zeros = "no data") and the output is cropped back.

Output: log depth -> per-frame offset from ``mcfx.engines.align`` (C-weighted median against D_pp, or
temporal chaining when a frame has no usable D_pp) -> depth = exp(aligned log depth) > 0.
"""

from __future__ import annotations

import os
from collections import deque
from dataclasses import dataclass
from typing import Sequence

import numpy as np
import torch

from mcfx.engines.align import Alignment, align_sequence, align_to_parallax
from mcfx.engines.base import FrameInputs
from mcfx.engines.checkpoints import Checkpoint, build_model, find_installed, official_name
from mcfx.engines.fast import FastHourglass, Precision
from mcfx.engines.hourglass import SIZE_MULTIPLE, HourglassModel
from mcfx.errors import McfxError
from mcfx.progress import Progress

KEYPOINT_FACTOR = 18.0


def input_log_depth(parallax_depth: np.ndarray, human_mask: np.ndarray,
                    percentile: float = 50.0) -> tuple[np.ndarray, np.ndarray]:
    """(log D - m) * valid, and valid, both (H, W); m = median of log D over valid pixels (spec 2.4; m = 0 with
    no valid pixel). Training draws another percentile for m (40..59, spec 2.4 step 6)."""
    valid = (parallax_depth > 1e-8) & ~human_mask.astype(bool)
    log_d = np.log(np.where(valid, parallax_depth, 1.0).astype(np.float64))
    if not valid.any():
        m = 0.0
    elif percentile == 50.0:
        m = float(np.median(log_d[valid]))
    else:
        m = float(np.percentile(log_d[valid], percentile))
    return ((log_d - m) * valid).astype(np.float32), valid


def encode_frame(frame: FrameInputs, num_input: int, percentile: float = 50.0) -> np.ndarray:
    """Network input (num_input, H, W) float32 for one frame, channel order as in the official code
    (``percentile``: the log-depth reference of the depth channel, see input_log_depth)."""
    rgb = np.moveaxis(frame.image.astype(np.float32) / 255.0, -1, 0)
    if num_input == 3:
        return np.ascontiguousarray(rgb)
    human = frame.human_mask.astype(bool)
    log_d, valid = input_log_depth(frame.parallax_depth, human, percentile)
    confidence = (np.clip(frame.confidence, 0.0, 1.0) * valid).astype(np.float32)
    channels = [rgb, human.astype(np.float32)[None]]
    if num_input == 7:
        channels.append((frame.keypoints_img.astype(np.float32) / KEYPOINT_FACTOR)[None])
    channels += [log_d[None], confidence[None]]
    return np.concatenate(channels, axis=0)


def pad_to_multiple(x: torch.Tensor, multiple: int = SIZE_MULTIPLE) -> tuple[torch.Tensor, tuple[int, int]]:
    """Pad (B, C, H, W) at the bottom/right up to multiples of ``multiple``: channels 0-2 (RGB) by edge
    replication, the rest with zeros. Returns the padded tensor and the original (H, W)."""
    h, w = x.shape[-2:]
    ph, pw = (-h) % multiple, (-w) % multiple
    if ph == 0 and pw == 0:
        return x, (h, w)
    rgb = torch.nn.functional.pad(x[:, :3], (0, pw, 0, ph), mode="replicate")
    rest = torch.nn.functional.pad(x[:, 3:], (0, pw, 0, ph), value=0.0)
    return torch.cat([rgb, rest], dim=1), (h, w)


@dataclass(frozen=True)
class MannequinOutput:
    """One frame: depth (H, W) float32 > 0 in scene units, the raw network log depth (H, W) and the
    network's confidence head (H, W, untrained in the official model), and the scale alignment used."""

    depth: np.ndarray
    raw_log_depth: np.ndarray
    raw_confidence: np.ndarray
    alignment: Alignment


class MannequinEngine:
    """DepthEngine running the MannequinChallenge hourglass.

    checkpoint: a path, a verified ``Checkpoint``, a ready ``HourglassModel`` (tests), or None to use
        the installed official checkpoint (``num_input`` if given, else the best available: 7, 6, 3).
    precision: "auto" (bf16 autocast if the CPU has native bf16), "bf16" or "fp32" (fast path only).
    fast: BN folding + channels_last (+ bf16 per ``precision``); False runs the plain fp32 model.
    batch_size: frames per forward pass. device: "cpu" or e.g. "cuda".
    min_align_pixels / min_align_confidence: a frame is aligned to D_pp only with at least this many
        non-human pixels of C >= min_align_confidence; otherwise temporally (see ``align_sequence``).
    poses_known: whether ``FrameInputs.camera`` poses can be used to reproject static pixels in the
        temporal fallback; None = once some frame of the clip had usable D_pp (a real solve).
    reference_depth: median depth given to the first frame when nothing fixes the scale.
    bf16_tolerance: with precision "auto" and bf16 chosen, the first frame is also run in fp32; if the
        99th percentile of |d log depth| exceeds this (0.01 = 1 % depth), the engine switches to fp32
        for good (bf16 accuracy with the real weights could not be measured in advance).
        ``precision_check`` records the outcome.

    ``predict`` keeps the last few aligned frames so consecutive calls on one clip chain smoothly;
    call ``reset()`` before another clip.
    """

    name = "mannequin"

    def __init__(
        self,
        checkpoint: str | os.PathLike | Checkpoint | HourglassModel | None = None,
        *,
        num_input: int | None = None,
        weights_dir: str | os.PathLike | None = None,
        precision: Precision = "auto",
        fast: bool = True,
        batch_size: int = 4,
        device: str = "cpu",
        min_align_pixels: int = 64,
        min_align_confidence: float = 0.1,
        temporal_window: int = 3,
        poses_known: bool | None = None,
        reference_depth: float = 1.0,
        bf16_tolerance: float = 0.01,
        progress: Progress | None = None,
    ):
        model = self._resolve_model(checkpoint, num_input, weights_dir)
        if num_input is not None and model.num_input != num_input:
            raise McfxError(
                f"the checkpoint has {model.num_input} input channels, not the requested {num_input}",
                f"install {official_name(num_input)} or drop the channel request",
            )
        self.num_input = model.num_input
        self.device = torch.device(device)
        self.model = model.eval().to(self.device)
        self.runner = FastHourglass(model, dtype=precision, device=self.device) if fast else None
        self.precision = self.runner.dtype if self.runner is not None else "fp32"
        # "auto" bf16 is checked once against fp32 on the first frame seen (see _check_bf16)
        self.bf16_tolerance = bf16_tolerance if precision == "auto" else None
        self.precision_check: dict | None = None
        self.batch_size = max(1, int(batch_size))
        self.min_align_pixels = min_align_pixels
        self.min_align_confidence = min_align_confidence
        self.temporal_window = temporal_window
        self.poses_known = poses_known
        self.reference_log_depth = float(np.log(reference_depth))
        self.progress = progress or Progress(quiet=True)
        self._history: deque = deque(maxlen=temporal_window)
        self._solve_seen = False

    @staticmethod
    def _resolve_model(checkpoint, num_input, weights_dir) -> HourglassModel:
        if isinstance(checkpoint, HourglassModel):
            return checkpoint
        if checkpoint is not None:
            return build_model(checkpoint)
        for channels in [num_input] if num_input else [7, 6, 3]:
            path = find_installed(channels, weights_dir)
            if path is not None:
                return build_model(path)
        wanted = official_name(num_input) if num_input else "a MannequinChallenge checkpoint"
        raise McfxError(
            f"no {wanted} is installed",
            "run `mcfx weights install PATH|URL` (see models/checkpoints.json) or use --engine geometric",
        )

    def reset(self) -> None:
        """Forget the frames kept for temporal chaining (call between clips)."""
        self._history.clear()
        self._solve_seen = False

    def prepare(self, frames: Sequence[FrameInputs]) -> None:
        """A new clip: per-frame scale alignment needs no clip-wide estimate, only a fresh chain."""
        self.reset()

    def run_network(self, frames: Sequence[FrameInputs]) -> tuple[list[np.ndarray], list[np.ndarray]]:
        """Raw network outputs per frame: log depth (H, W) and confidence (H, W), float32."""
        logs, confs = [], []
        with self.progress.stage("network", total=len(frames)) as tick:
            for start in range(0, len(frames), self.batch_size):
                chunk = frames[start : start + self.batch_size]
                shapes = {f.image.shape[:2] for f in chunk}
                if len(shapes) != 1:
                    raise ValueError(f"frames of one batch must share a size, got {sorted(shapes)}")
                x = torch.from_numpy(np.stack([encode_frame(f, self.num_input) for f in chunk]))
                x, (h, w) = pad_to_multiple(x)
                if self.precision == "bf16" and self.bf16_tolerance is not None and self.precision_check is None:
                    self._check_bf16(x[:1])
                if self.runner is not None:
                    log_depth, conf = self.runner(x)
                else:
                    with torch.inference_mode():
                        log_depth, conf = self.model(x.to(self.device))
                logs += list(log_depth[:, 0, :h, :w].float().cpu().numpy())
                confs += list(conf[:, 0, :h, :w].float().cpu().numpy())
                tick.advance(len(chunk))
        return logs, confs

    def _check_bf16(self, x: torch.Tensor) -> None:
        """Compare the bf16 fast path with fp32 on one input; fall back to fp32 if it deviates too much."""
        fast, _ = self.runner(x)
        exact = FastHourglass(self.model, dtype="fp32", device=self.device)
        ref, _ = exact(x)
        deviation = (fast - ref).abs().flatten()
        p99 = float(torch.quantile(deviation, 0.99))
        keep = p99 <= self.bf16_tolerance
        self.precision_check = {"p99_abs_log_depth": p99, "max_abs_log_depth": float(deviation.max()),
                                "tolerance": self.bf16_tolerance, "precision": "bf16" if keep else "fp32"}
        if not keep:
            self.runner, self.precision = exact, "fp32"
            self.progress.message(f"bf16 deviates by {p99:.3g} in log depth (p99) on this checkpoint; using fp32")

    def predict_detailed(self, frames: Sequence[FrameInputs]) -> list[MannequinOutput]:
        """Depth plus raw outputs and the alignment of every frame, in order."""
        frames = list(frames)
        if not frames:
            return []
        logs, confs = self.run_network(frames)
        anchors = [
            align_to_parallax(
                log_d,
                f.parallax_depth,
                f.confidence,
                f.human_mask,
                min_confidence=self.min_align_confidence,
                min_pixels=self.min_align_pixels,
            )
            for log_d, f in zip(logs, frames)
        ]
        # a frame aligned to D_pp proves the clip has a real camera solve; remember it for later batches
        self._solve_seen = self._solve_seen or any(a is not None for a in anchors)
        poses_known = self.poses_known if self.poses_known is not None else self._solve_seen
        static = [~f.human_mask.astype(bool) for f in frames]
        alignments = align_sequence(
            logs,
            static,
            anchors,
            cameras=[f.camera for f in frames] if poses_known else None,
            window=self.temporal_window,
            reference_log_depth=self.reference_log_depth,
            history=[(h_log, h_mask, h_cam if poses_known else None) for h_log, h_mask, h_cam in self._history],
        )
        outputs = []
        for log_d, conf, alignment, f, mask in zip(logs, confs, alignments, frames, static):
            aligned = log_d.astype(np.float64) + alignment.log_scale
            # float32 exp of a finite log depth is > 0 except for absurd values; clamp to keep the contract
            depth = np.clip(np.exp(aligned), 1e-6, 1e12).astype(np.float32)
            outputs.append(MannequinOutput(depth, log_d, conf, alignment))
            self._history.append((aligned, mask, f.camera))
        return outputs

    def predict(self, frames: Sequence[FrameInputs]) -> list[np.ndarray]:
        """DepthEngine: (H, W) float32 depth > 0 in the solve's units for each frame."""
        return [out.depth for out in self.predict_detailed(frames)]
