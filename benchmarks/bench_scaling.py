"""Does `mcfx depth` cost grow linearly with the clip, and its memory not at all? 60 vs 600 frames.

    python benchmarks/bench_scaling.py [--seed 3] [--long 600] [--threads N] [--keep DIR]

The footage is one kind: a generated 120-frame hand-held clip (two walkers, one person standing still,
512x288, the camera moving 1.5 m per 60 frames as in every generated clip). The short clip is its first
60 frames; the long clip plays it forwards, backwards, forwards, ... (a person filming while walking up and
down the room) until it has `--long` frames, without repeating a frame at the turns. Each clip runs as its own
`mcfx depth` process, from scratch, one after the other in the same run: the short clip before and after the
long one (this machine's speed drifts by 20 % within minutes; the long clip is compared with the mean of the
two short runs, and both are printed); the table gives wall time, time per frame, peak resident memory
(the process's maxrss) and the long/short ratios, plus each stage's time and peak resident memory (`mcfx depth --json`'s `peak_rss_mb`: the high-water mark reset at the stage's start).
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

import numpy as np

from mcfx.synth import SceneConfig, generate_clip
from mcfx.video import VideoWriter


def pingpong(n_base: int, n: int) -> list[int]:
    """Frame indices 0, 1, ..., n_base - 1, n_base - 2, ..., 1, 0, 1, ... (n of them)."""
    cycle = list(range(n_base)) + list(range(n_base - 2, 0, -1))
    return [cycle[i % len(cycle)] for i in range(n)]


def run_depth(video: Path, workspace: Path, threads: int | None) -> dict:
    """`mcfx depth` in a child process: its --json summary plus wall seconds and peak RSS (MB)."""
    cmd = [sys.executable, "-m", "mcfx", "depth", str(video), "-o", str(workspace), "--json", "--quiet"]
    if threads:
        cmd += ["--threads", str(threads)]
    t0 = time.perf_counter()
    with tempfile.TemporaryFile() as out, tempfile.TemporaryFile() as err:
        proc = subprocess.Popen(cmd, stdout=out, stderr=err)
        _, status, usage = os.wait4(proc.pid, 0)  # the child's own rusage: its peak RSS
        proc.returncode = os.waitstatus_to_exitcode(status)
        wall = time.perf_counter() - t0
        out.seek(0), err.seek(0)
        out, err = out.read(), err.read()
    if proc.returncode:
        raise SystemExit(f"mcfx depth failed on {video}: {err.decode()[-2000:]}")
    summary = json.loads(out)
    summary["wall_s"] = wall
    # the pipeline resets the kernel's high-water mark at each stage, so wait4's maxrss is the last stage's:
    # the process's own account of its peak over the run is the "total"
    summary["process_peak_mb"] = max(summary["peak_rss_mb"]["total"], usage.ru_maxrss / 1024)  # Linux: KiB
    return summary


def _mean_run(a: dict, b: dict) -> dict:
    """Two runs of the same clip as one: mean wall time and stage times, the higher peak memory."""
    out = dict(a)
    out["wall_s"] = (a["wall_s"] + b["wall_s"]) / 2
    out["timings_s"] = {k: (v + b["timings_s"].get(k, v)) / 2 for k, v in a["timings_s"].items()}
    out["process_peak_mb"] = max(a["process_peak_mb"], b["process_peak_mb"])
    out["peak_rss_mb"] = {k: max(v, b.get("peak_rss_mb", {}).get(k, v)) for k, v in a.get("peak_rss_mb", {}).items()}
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seed", type=int, default=3)
    parser.add_argument("--short", type=int, default=60)
    parser.add_argument("--long", type=int, default=600)
    parser.add_argument("--threads", type=int, default=None)
    parser.add_argument("--keep", type=Path, default=None, help="keep the clips and workspaces here")
    args = parser.parse_args()
    config = SceneConfig(n_frames=120, width=512, height=288, seed=args.seed, n_people=2, static_people=1,
                         camera_travel=3.0)
    clip = generate_clip(config)
    root = args.keep or Path(tempfile.mkdtemp(prefix="mcfx_scaling_"))
    root.mkdir(parents=True, exist_ok=True)
    rows = []
    for run, n in enumerate((args.short, args.long, args.short)):
        video = root / f"clip{n}.mp4"
        if not video.exists():
            with VideoWriter(video, config.fps, (config.width, config.height)) as writer:
                for i in pingpong(len(clip.frames), n):
                    writer.write(clip.frames[i])
        summary = run_depth(video, root / f"clip{n}_run{run}.mcfx", args.threads)
        rows.append((n, summary))
        print(f"{n} frames: {summary['wall_s']:.1f} s, peak RSS {summary['process_peak_mb']:.0f} MB", file=sys.stderr)
    (n0, before), (n1, s1), (_, after) = rows
    s0 = _mean_run(before, after)
    print(f"### `mcfx depth` on {n0} and {n1} frames of one generated clip (seed {args.seed}, 512x288)\n")
    print("| frames | wall s | s/frame | peak RSS MB | registered | parallax coverage |\n|---|---|---|---|---|---|")
    for (n, s), label in zip(rows, ("before", "", "after")):
        print(f"| {n}{f' ({label})' if label else ''} | {s['wall_s']:.1f} | {s['wall_s'] / n:.2f} | "
              f"{s['process_peak_mb']:.0f} | {s['registered']}/{n} | {s['parallax_coverage']:.1%} |")
    print(f"\n{n1}/{n0} frames (against the mean of the two {n0}-frame runs): "
          f"time x{s1['wall_s'] / s0['wall_s']:.2f} (linear: x{n1 / n0:.1f}), "
          f"peak RSS x{s1['process_peak_mb'] / s0['process_peak_mb']:.2f}\n")
    stages = [k for k in s1["timings_s"] if k != "total"]
    print(f"| stage | {n0} frames s | {n1} frames s | ratio | {n0} frames peak MB | {n1} frames peak MB | ratio |\n"
          "|---|---|---|---|---|---|---|")
    for k in stages:
        a, b = s0["timings_s"].get(k, 0.0), s1["timings_s"][k]
        m0, m1 = s0.get("peak_rss_mb", {}).get(k), s1.get("peak_rss_mb", {}).get(k)
        mem = f"{m0:.0f} | {m1:.0f} | {m1 / m0:.2f}" if m0 and m1 else "- | - | -"
        print(f"| {k} | {a:.1f} | {b:.1f} | {b / a if a > 0.05 else float('nan'):.1f} | {mem} |")
    if args.keep is None:
        import shutil

        shutil.rmtree(root, ignore_errors=True)


if __name__ == "__main__":
    main()
