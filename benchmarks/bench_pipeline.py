"""`mcfx depth` stage by stage on a generated clip: seconds per stage and per frame, plus accuracy.

    python benchmarks/bench_pipeline.py [--clip seed3|demo] [--frames 60] [--size 512x288] [--threads N]
                                        [--runs 3] [--profile 25]

Prints a markdown table of every stage's wall time (from the pipeline's own progress timings) and the
depth accuracy against the generator's exact ground truth (one scale for the whole clip), for the final
`depth/` and for the engine's output before temporal fusion (`depth_engine/`), with temporal consistency
for the next frame and for the frame 10 on. `--clip demo` is the README demo clip's scene
(`examples/make_demo.py`), `seed3` another generated clip (two walkers, one person standing still). Timings on a
shared 2-core machine are noisy (the same code's total drifted by 20 % within half an hour in session 10):
compare rows of one run, not numbers across runs. `--runs N` runs the pipeline N times from scratch, one
after the other, and gives each stage's median with every run's total (the accuracy tables are the last
run's). `--profile N` runs the
pipeline under cProfile and prints its N most expensive functions (own time) after the tables.
"""

from __future__ import annotations

import argparse
import cProfile
import io
import pstats
import tempfile
from pathlib import Path

import cv2
import numpy as np

from mcfx.cameras import load_solve
from mcfx.engines.temporal import temporal_consistency
from mcfx.metrics import clip_metrics
from mcfx.pipeline import DepthOptions, run_depth
from mcfx.synth import SceneConfig, generate_clip


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=60)
    parser.add_argument("--size", default="512x288")
    parser.add_argument("--engine", default="geometric")
    parser.add_argument("--clip", choices=("seed3", "demo"), default="seed3")
    parser.add_argument("--threads", type=int, default=None, help="cores for the run (default: all)")
    parser.add_argument("--profile", type=int, default=0, metavar="N", help="print the profile's top N entries")
    parser.add_argument("--runs", type=int, default=1, help="pipeline runs from scratch (stage medians)")
    args = parser.parse_args()
    width, height = (int(v) for v in args.size.split("x"))
    if args.clip == "demo":
        config = _demo_module().demo_config(argparse.Namespace(frames=args.frames, width=width, height=height, seed=0))
    else:
        config = SceneConfig(n_frames=args.frames, width=width, height=height, seed=3, n_people=2, static_people=1)
    clip = generate_clip(config)
    with tempfile.TemporaryDirectory() as tmp:
        video = Path(tmp) / "clip.mp4"
        clip.write_video(video)
        profiler = cProfile.Profile() if args.profile else None
        if profiler:
            profiler.enable()
        timings = []
        for run in range(max(1, args.runs)):
            summary = run_depth(video, Path(tmp) / f"ws{run}", DepthOptions(engine=args.engine, threads=args.threads))
            timings.append(summary.timings_s)
        if profiler:
            profiler.disable()
        ws = Path(summary.workspace)
        outputs = {sub: np.stack([np.load(ws / sub / f"{i:05d}.npy") for i in range(args.frames)])
                   for sub in ("depth", "depth_engine")}
        cams = load_solve(ws).cameras
        found = [~(cv2.imread(str(ws / "people" / f"{i:05d}.png"), cv2.IMREAD_GRAYSCALE) > 127)
                 for i in range(args.frames)]
    pred = outputs["depth"]
    n = args.frames
    print(f"### `mcfx depth` on a generated clip ({n} frames, {width}x{height}, engine {summary.engine})\n")
    runs = f" (median of {len(timings)} runs)" if len(timings) > 1 else ""
    print(f"| stage | seconds{runs} | s/frame |\n|---|---|---|")
    for stage in summary.timings_s:
        seconds = float(np.median([t.get(stage, 0.0) for t in timings]))
        label = f"&nbsp;&nbsp;{stage}" if ":" in stage else stage  # sub-steps reported by a stage itself
        print(f"| {label} | {seconds:.1f} | {seconds / n:.2f} |")
    if len(timings) > 1:
        print("\nevery run's total: " + ", ".join(f"{t['total']:.1f} s" for t in timings))
    people = clip.person_ids > 0
    print(f"\nregistered {summary.registered}/{n}, focal {summary.focal_px:.0f} px (true {clip.K[0, 0]:.0f}), "
          f"parallax coverage {summary.parallax_coverage:.1%}\n")
    print("| depth | environment: median rel. error | environment: p90 | people: median rel. error | si-full | "
          "si-env | si-hum | si-intra | si-inter | RMSE | Rel | temporal consistency (next frame / 10 frames on) |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|")
    for sub, pred in outputs.items():
        scale = np.exp(np.median(np.log(clip.depth[~people]) - np.log(pred[~people])))
        rel = np.abs(pred * scale - clip.depth) / clip.depth
        m = clip_metrics(pred, clip.depth, people)
        tc = [temporal_consistency(list(pred), cams, found, gap=g) for g in (1, 10)]
        print(f"| `{sub}/` | {np.median(rel[~people]):.2%} | {np.percentile(rel[~people], 90):.2%} | "
              f"{np.median(rel[people]):.2%} | {m.si_full:.3f} | {m.si_env:.3f} | {m.si_hum:.3f} | {m.si_intra:.3f} | "
              f"{m.si_inter:.3f} | {m.rmse:.3f} | {m.rel:.3f} | {tc[0]:.2%} / {tc[1]:.2%} |")
    if profiler:
        text = io.StringIO()
        pstats.Stats(profiler, stream=text).sort_stats("tottime").print_stats(args.profile)
        print(f"\n### Profile: top {args.profile} by own time (cProfile slows the run; read the shares)\n")
        print("```\n" + text.getvalue().strip() + "\n```")


def _demo_module():
    """examples/make_demo.py (not a package), for the demo clip's scene configuration."""
    import importlib.util

    path = Path(__file__).resolve().parents[1] / "examples" / "make_demo.py"
    spec = importlib.util.spec_from_file_location("make_demo", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


if __name__ == "__main__":
    main()
