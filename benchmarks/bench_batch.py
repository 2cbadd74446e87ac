"""`mcfx batch` throughput on this machine: clips per hour and frames per second with 1 and 2 jobs.

    python benchmarks/bench_batch.py [--clips 4] [--frames 24] [--size 256x144] [--jobs 1,2] [--step depth]

Generates `--clips` clips with the scene generator (seeds 0..N-1, two walkers, hand-held camera), writes
them as mp4 and runs the real `mcfx batch FOLDER -o OUT --do STEP --jobs J --json` once per J, each into
its own output folder (nothing cached between runs). Reports wall time, clips per hour, frames per
second, the threads each worker got (cores // jobs) and each worker's peak RSS (from the clips'
result.json). Rows go to benchmarks/out/batch.jsonl.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--clips", type=int, default=4)
    parser.add_argument("--frames", type=int, default=24)
    parser.add_argument("--size", default="256x144")
    parser.add_argument("--jobs", default="1,2")
    parser.add_argument("--step", default="depth")
    args = parser.parse_args()
    sys.path.insert(0, str(ROOT))
    from mcfx.synth import SceneConfig, generate_clip
    from mcfx.parallel import available_cores

    w, h = (int(v) for v in args.size.split("x"))
    rows = []
    with tempfile.TemporaryDirectory(prefix="mcfx-bench-batch-") as tmp:
        footage = Path(tmp) / "footage"
        footage.mkdir()
        for seed in range(args.clips):
            generate_clip(SceneConfig(n_frames=args.frames, width=w, height=h, seed=seed)).write_video(
                footage / f"clip{seed}.mp4")
        env = {**os.environ, "PYTHONPATH": os.pathsep.join(filter(None, [str(ROOT), os.environ.get("PYTHONPATH")]))}
        for jobs in (int(j) for j in args.jobs.split(",")):
            out = Path(tmp) / f"out{jobs}"
            t0 = time.perf_counter()
            run = subprocess.run([sys.executable, "-m", "mcfx", "batch", str(footage), "-o", str(out), "--do", args.step,
                                  "--jobs", str(jobs), "--json", "--quiet"], env=env, capture_output=True, text=True)
            wall = time.perf_counter() - t0
            if run.returncode not in (0, 5):
                sys.exit(f"batch failed ({run.returncode}): {run.stderr[-2000:]}")
            report = json.loads(run.stdout)
            done = [c for c in report["clips"] if c["status"] == "done"]
            frames = sum(c["frames"] or 0 for c in done)
            rss = [c["peak_rss_mb"] for c in done if c.get("peak_rss_mb")]
            rows.append({"jobs": jobs, "threads": report["threads"], "cores": available_cores(), "clips": len(done),
                         "frames": frames, "wall_s": round(wall, 1), "clips_per_hour": round(len(done) / wall * 3600, 1),
                         "frames_per_s": round(frames / wall, 2), "peak_rss_mb_max": max(rss) if rss else None,
                         "step": args.step, "size": args.size, "frames_per_clip": args.frames,
                         "not_done": [f"{c['name']}: {c['status']} {c['reason']}" for c in report["clips"]
                                      if c["status"] != "done"]})
            print(json.dumps(rows[-1]), file=sys.stderr)
    base = rows[0]["wall_s"]
    print(f"`mcfx batch --do {args.step!r}` on {args.clips} generated clips of {args.frames} frames at {args.size}, "
          f"{rows[0]['cores']} cores\n")
    print("| jobs x threads | clips done | wall (s) | clips / hour | frames / s | speed-up | peak RSS per worker (MB) |")
    print("|---|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['jobs']} x {r['threads']} | {r['clips']} | {r['wall_s']} | {r['clips_per_hour']} | "
              f"{r['frames_per_s']} | {base / r['wall_s']:.2f}x | {r['peak_rss_mb_max']} |")
    for r in rows:
        for line in r["not_done"]:
            print(f"\nnot done with {r['jobs']} jobs: {line}")
    out_dir = ROOT / "benchmarks" / "out"
    out_dir.mkdir(exist_ok=True)
    with open(out_dir / "batch.jsonl", "a") as f:
        for r in rows:
            f.write(json.dumps(r) + "\n")


if __name__ == "__main__":
    main()
