"""`mcfx eval`: the paper's metrics (mcfx.metrics) of a depth predictor over a dataset, per sequence and overall.

A predictor maps a clip's frames (mcfx.training.dataset.TrainFrame) to one (H, W) predicted log depth per
frame, any global offset (depth scale) allowed: the si metrics are scale invariant and RMSE/Rel fit one
least-squares scale per image, as the official TUM evaluation does (official-spec 4.3, 6.1). Overall values
average over all frames of all sequences (the official protocol), per-sequence values over that
sequence's frames. The people mask is the dataset's exact one when it has it (synthetic clips), else the
network's input mask.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Sequence

import numpy as np

from mcfx.metrics import DepthMetrics, EmptyRule, average_metrics, depth_metrics
from mcfx.progress import Progress

Predictor = Callable[[Sequence], list[np.ndarray]]


@dataclass(frozen=True)
class EvalReport:
    """Metrics per sequence and over all frames; frames per sequence."""

    per_sequence: dict[str, DepthMetrics]
    overall: DepthMetrics
    frames: dict[str, int]
    predictor: str

    def as_dict(self) -> dict:
        return {"predictor": self.predictor, "overall": self.overall.as_dict(),
                "frames": dict(self.frames), "sequences": {k: m.as_dict() for k, m in self.per_sequence.items()}}


def network_predictor(model, device: str = "cpu", batch_size: int = 4) -> Predictor:
    """Raw log depth of an HourglassModel (inputs encoded as the official code, see mcfx.engines.mannequin)."""
    from mcfx.engines.mannequin import MannequinEngine

    engine = MannequinEngine(model, precision="fp32", device=device, batch_size=batch_size)

    def predict(frames: Sequence) -> list[np.ndarray]:
        logs, _ = engine.run_network([f.inputs() for f in frames])
        return logs

    return predict


def geometric_predictor() -> Predictor:
    """The weight-free geometric engine (mcfx.engines.weight_free), prepared on the clip's frames."""
    from mcfx.engines.weight_free import GeometricEngine

    def predict(frames: Sequence) -> list[np.ndarray]:
        engine = GeometricEngine()
        inputs = [f.inputs() for f in frames]
        engine.prepare(inputs)
        return [np.log(d.astype(np.float64)) for d in engine.predict(inputs)]

    return predict


def evaluate(clips: dict[str, list], predict: Predictor, name: str = "model", empty: EmptyRule = "official",
             progress: Progress | None = None) -> EvalReport:
    """Run ``predict`` on every clip and score each frame against its target depth."""
    progress = progress or Progress(quiet=True)
    per_seq: dict[str, DepthMetrics] = {}
    everything: list[DepthMetrics] = []
    counts: dict[str, int] = {}
    total = sum(len(v) for v in clips.values())
    with progress.stage(f"eval {name}", total=total) as tick:
        for clip, frames in clips.items():
            logs = predict(frames)
            rows = [depth_metrics(log_d, f.target_depth, f.target_valid, f.eval_human_mask, pred_is_log=True)
                    for log_d, f in zip(logs, frames)]
            per_seq[clip] = average_metrics(rows, empty=empty)
            counts[clip] = len(rows)
            everything += rows
            tick.advance(len(frames))
    return EvalReport(per_sequence=per_seq, overall=average_metrics(everything, empty=empty), frames=counts,
                      predictor=name)
