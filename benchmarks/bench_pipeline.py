"""`mcfx depth` stage by stage on a generated clip: seconds per stage and per frame, plus accuracy.

    python benchmarks/bench_pipeline.py [--frames 60] [--size 512x288]

Prints a markdown table of every stage's wall time (from the pipeline's own progress timings) and the
depth accuracy against the generator's exact ground truth (one scale for the whole clip). Timings on a
shared 2-core machine are noisy: compare rows of one run, not numbers across runs.
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

import numpy as np

from mcfx.metrics import clip_metrics
from mcfx.pipeline import DepthOptions, run_depth
from mcfx.synth import SceneConfig, generate_clip


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=60)
    parser.add_argument("--size", default="512x288")
    parser.add_argument("--engine", default="geometric")
    args = parser.parse_args()
    width, height = (int(v) for v in args.size.split("x"))
    clip = generate_clip(SceneConfig(n_frames=args.frames, width=width, height=height, seed=3, n_people=2,
                                     static_people=1))
    with tempfile.TemporaryDirectory() as tmp:
        video = Path(tmp) / "clip.mp4"
        clip.write_video(video)
        summary = run_depth(video, Path(tmp) / "ws", DepthOptions(engine=args.engine))
        pred = np.stack([np.load(Path(summary.workspace) / "depth" / f"{i:05d}.npy") for i in range(args.frames)])
    n = args.frames
    print(f"### `mcfx depth` on a generated clip ({n} frames, {width}x{height}, engine {summary.engine})\n")
    print("| stage | seconds | s/frame |\n|---|---|---|")
    for stage, seconds in summary.timings_s.items():
        if ":" in stage:  # sub-steps reported by a stage itself
            stage = f"&nbsp;&nbsp;{stage}"
        print(f"| {stage} | {seconds:.1f} | {seconds / n:.2f} |")
    people = clip.person_ids > 0
    scale = np.exp(np.median(np.log(clip.depth[~people]) - np.log(pred[~people])))
    rel = np.abs(pred * scale - clip.depth) / clip.depth
    m = clip_metrics(pred, clip.depth, people)
    print(f"\nregistered {summary.registered}/{n}, parallax coverage {summary.parallax_coverage:.1%}, "
          f"temporal consistency {summary.temporal_consistency:.2%}")
    print(f"median relative error (one scale per clip): environment {np.median(rel[~people]):.2%}, "
          f"people {np.median(rel[people]):.2%}")
    print("| si-full | si-env | si-hum | si-intra | si-inter | RMSE | Rel |\n|---|---|---|---|---|---|---|")
    print(f"| {m.si_full:.3f} | {m.si_env:.3f} | {m.si_hum:.3f} | {m.si_intra:.3f} | {m.si_inter:.3f} | "
          f"{m.rmse:.3f} | {m.rel:.3f} |")


if __name__ == "__main__":
    main()
