"""Training the paper's network on synthetic clips (issue 17): does a short CPU run learn, and does the result
beat the weight-free geometric engine on held-out clips, for the scene and for people?

    python benchmarks/bench_training.py [--train-clips 3] [--val-clips 2] [--frames 32] [--size 224x128]
                                        [--minutes 4] [--crop 32x48] [--keep DIR]

Clips: generated hand-held rooms (mcfx.synth, seeds 1700+i), 2 walking people and 1 frozen one, lenses of
50-75 degrees, 1.2-1.5 m of camera travel (a clip whose camera solve is refused is skipped). Each goes through the real `mcfx depth` pipeline (camera solve,
parallax, motion people masks; `write_synthetic_clip`) into the dataset format, with the generator's exact
depth (scaled into the solve's units) as the target and the paper's cleaning applied. The first clips train,
the last ones are held out. Training: `mcfx.training.trainer.train` (7 channels, random crops, the official
augmentations and losses, Adam lr 1e-3 as a short-run choice instead of 4e-4), resumed epoch by epoch until
the time budget is spent. Scores: `mcfx.evaluation.evaluate` over every held-out frame, the exact people
masks, the official averaging; the geometric engine on the same frames and inputs.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from mcfx.engines.checkpoints import build_model  # noqa: E402
from mcfx.errors import McfxError  # noqa: E402
from mcfx.training.cleaning import CleaningRules  # noqa: E402
from mcfx.evaluation import evaluate, geometric_predictor, network_predictor  # noqa: E402
from mcfx.metrics import format_table  # noqa: E402
from mcfx.synth import SceneConfig, generate_clip  # noqa: E402
from mcfx.training.dataset import load_dataset, write_synthetic_clip  # noqa: E402
from mcfx.training.trainer import TrainOptions, train  # noqa: E402


def configs(n: int, frames: int, width: int, height: int) -> list[SceneConfig]:
    rng = np.random.default_rng(17)
    return [SceneConfig(n_frames=frames, width=width, height=height, seed=1700 + i, n_people=2, static_people=1,
                        fov_deg=round(float(rng.uniform(50, 75)), 1), camera_travel=round(float(rng.uniform(1.2, 1.5)), 2),
                        camera_motion="handheld", jitter=1.0) for i in range(n)]


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--train-clips", type=int, default=3)
    ap.add_argument("--val-clips", type=int, default=2)
    ap.add_argument("--frames", type=int, default=32)
    ap.add_argument("--size", default="224x128")
    ap.add_argument("--minutes", type=float, default=4.0)
    ap.add_argument("--crop", default="32x48")
    ap.add_argument("--steps-per-epoch", type=int, default=8)
    ap.add_argument("--keep", default=None)
    args = ap.parse_args()
    w, h = (int(v) for v in args.size.split("x"))
    ch, cw = (int(v) for v in args.crop.split("x"))
    root = Path(args.keep or tempfile.mkdtemp(prefix="mcfx-bench-training-"))
    t0 = time.perf_counter()
    cfgs = configs(3 * (args.train_clips + args.val_clips), args.frames, w, h)
    rows, have = [], {"train": 0, "val": 0}
    rules = CleaningRules(min_clip_frames=min(30, args.frames))
    for i, cfg in enumerate(cfgs):
        split = "train" if have["train"] < args.train_clips else "val"
        if have["val"] >= args.val_clips:
            break
        out = root / split / f"clip{i}"
        if not (out / "clip.json").exists():
            try:
                r = write_synthetic_clip(generate_clip(cfg), out, root / "ws" / f"clip{i}.mcfx", rules=rules)
            except McfxError as err:  # the camera solve refuses some tiny clips; the pipeline says why
                rows.append((split, cfg.seed, cfg.fov_deg, "-", f"refused: {err.problem[:60]}..."))
                continue
            rows.append((split, cfg.seed, cfg.fov_deg, f"{r.frames_kept}/{r.frames_in}",
                         f"{r.rejected_pixel_fraction:.2%} cleaned" + ("" if r.kept else ", dropped")))
            if not r.kept:
                continue
        have[split] += 1
    t_data = time.perf_counter() - t0
    print(f"data: {have} clips in {t_data:.0f} s")
    print("| split | seed | fov | frames kept | |\n|---|---|---|---|---|")
    for row in rows:
        print("| " + " | ".join(str(v) for v in row) + " |")

    run = root / "run"
    options = TrainOptions(channels=7, epochs=1, batch_size=8, crop=(ch, cw), steps_per_epoch=args.steps_per_epoch,
                           lr=1e-3, val_max_frames=6)
    t1 = time.perf_counter()
    summary = train(root / "train", run, options, root / "val", overwrite=True)
    epoch = 1
    while time.perf_counter() - t1 < 60 * args.minutes:
        epoch += 1
        summary = train(root / "train", run, replace(options, epochs=epoch), root / "val", resume=True)
    t_train = time.perf_counter() - t1
    print(f"\ntraining: {epoch} epochs x {args.steps_per_epoch} steps of 8 crops {ch}x{cw} in {t_train:.0f} s")
    print("| epoch | train loss | val si-full (6 frames/clip) | val si-hum |\n|---|---|---|---|")
    for r in summary.history:
        print(f"| {r['epoch']} | {r.get('train', {}).get('loss', float('nan')):.4f} | {r['val']['si_full']:.4f} | "
              f"{r['val']['si_hum']:.4f} |")

    val = load_dataset(root / "val")
    net = evaluate(val, network_predictor(build_model(summary.best or summary.latest)), name="trained")
    geo = evaluate(val, geometric_predictor(), name="geometric")
    print(f"\nheld-out clips ({sum(net.frames.values())} frames, exact people masks, official averaging):")
    print(format_table({"trained network (inc_7 layout)": net.overall, "geometric engine (weight-free)": geo.overall}))
    (root / "bench_training.json").write_text(json.dumps({"trained": net.as_dict(), "geometric": geo.as_dict(),
                                                          "history": summary.history, "train_s": t_train}, indent=1))
    print(f"\nfiles in {root}; total {time.perf_counter() - t0:.0f} s")


if __name__ == "__main__":
    main()
