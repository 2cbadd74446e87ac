"""The depth stage alone on workspaces kept by `bench_people_edges.py --keep DIR`: the geometric engine and
the temporal fusion rerun in memory (nothing in the workspace changes) on the workspace's own cameras,
people masks and parallax, and the depth compared with the member's ground truth by region, as
`bench_people_edges.depth_regions` does. For iterating on the engine without the camera solve and people.

    python benchmarks/edges_engine.py DIR [--members 0,2] [--family-size 10] [--set name=value ...]

--set overrides GeometricParams fields (e.g. --set ring=0.02). Prints one line per member: the region
table's medians / p90, si-full, si-hum, and the engine and fusion seconds (wall and this process's CPU:
on a shared machine compare the CPU seconds).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
sys.path.insert(0, str(Path(__file__).resolve().parent))


def rerun_depth(ws, params, threads: int = 1, step: int = 1) -> tuple[np.ndarray, dict]:
    """(N, H, W) fused depth of the workspace with GeometricParams `params`, and the stage's timings.
    step > 1: the engine on every step-th frame only, no fusion (quick; returns those frames' raw depth)."""
    from mcfx.engines.base import FrameInputs
    from mcfx.engines.temporal import fuse_static_depth
    from mcfx.engines.weight_free import GeometricEngine
    from mcfx.parallax import ParallaxParams, grow_person_mask
    from mcfx.pipeline import DepthOptions, parallax_inputs, solve_and_pair
    from mcfx.people.stage import load_keypoint_maps
    from mcfx.progress import Progress

    solve, _ = solve_and_pair(ws, DepthOptions(), Progress(quiet=True))
    cams = solve.cameras
    frames = ws.frames()
    n = ws.n_frames
    people = np.stack([ws.load_people_mask(i) for i in range(n)])
    keypoints = load_keypoint_maps(ws)
    grow_px = ParallaxParams().human_dilate_px
    h, w = people.shape[1:]

    def inputs_of(i: int) -> FrameInputs:
        if ws.parallax_path(i).exists():
            depth_pp, conf, c_ep, human_pp = parallax_inputs(ws.load_parallax(i), people[i], grow_px)
        else:
            depth_pp, conf = np.zeros((h, w), np.float32), np.zeros((h, w), np.float32)
            c_ep, human_pp = None, None
        return FrameInputs(image=np.asarray(frames[i]), parallax_depth=depth_pp, confidence=conf,
                           human_mask=people[i], keypoints_img=keypoints[i], camera=cams[i],
                           sparse_points=solve.points3d[solve.observed(i)], epipolar_confidence=c_ep,
                           human_parallax_depth=human_pp, index=i)

    inputs = [inputs_of(i) for i in range(n)]
    engine = GeometricEngine(params, threads=threads)
    t0, c0 = time.perf_counter(), time.process_time()
    sample = np.unique(np.linspace(0, n - 1, min(n, 24)).round().astype(int))
    engine.prepare([inputs[int(i)] for i in sample])
    raw = []
    chosen = inputs[::step]
    for start in range(0, len(chosen), 4 * threads):
        raw += engine.predict(chosen[start:start + 4 * threads])
    t_engine, c_engine = time.perf_counter() - t0, time.process_time() - c0
    if step > 1:
        return np.stack(raw), {"engine_s": t_engine, "engine_cpu_s": c_engine, "fusion_s": 0.0,
                               "fusion_cpu_s": 0.0, "raw": np.stack(raw)}
    t0, c0 = time.perf_counter(), time.process_time()
    depths = dict(enumerate(raw))
    static = {i: ~grow_person_mask(people[i], grow_px) for i in range(n)}
    fused = np.stack([fuse_static_depth(i, depths, cams, static, 4, 0.1) for i in range(n)])
    return fused, {"engine_s": t_engine, "engine_cpu_s": c_engine, "fusion_s": time.perf_counter() - t0,
                   "fusion_cpu_s": time.process_time() - c0, "raw": np.stack(raw)}


def main() -> None:
    from bench_people_edges import depth_regions
    from conftest import cached_clip

    from mcfx.engines.weight_free import GeometricParams
    from mcfx.synth.family import people_family
    from mcfx.workspace import Workspace

    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("dir", type=Path)
    ap.add_argument("--members", default="0,2")
    ap.add_argument("--family-size", type=int, default=10)
    ap.add_argument("--set", action="append", default=[], help="GeometricParams field=value")
    ap.add_argument("--raw", action="store_true", help="also score the engine's depth before fusion")
    ap.add_argument("--step", type=int, default=1, help="quick: every step-th frame, engine only, no fusion")
    args = ap.parse_args()
    over = {}
    for item in args.set:
        k, v = item.split("=", 1)
        default = getattr(GeometricParams(), k)
        over[k] = type(default)(v) if not isinstance(default, bool) else v.lower() in ("1", "true", "yes")
    params = GeometricParams(**over)
    wanted = {int(x) for x in args.members.split(",")}
    for i, member in enumerate(people_family(args.family_size)):
        if i not in wanted:
            continue
        clip = cached_clip(member.config)
        ws = Workspace.existing(args.dir / member.name / "ws")
        fused, t = rerun_depth(ws, params, step=args.step)
        frames = range(0, ws.n_frames, args.step)
        truth = clip.person_ids[::args.step] > 0
        covered = np.stack([ws.load_parallax(j)["depth"] > 0 if ws.parallax_path(j).exists()
                            else np.zeros(truth.shape[1:], bool) for j in frames])
        for label, est in (("fused", fused), ("raw", t["raw"])) if args.raw else (("fused", fused),):
            r = depth_regions(est, clip.depth[::args.step], truth, covered)
            print(f"{member.name} ({member.split}) {label}: band {r['band_median']:.3f}/{r['band_p90']:.3f} "
                  f"covered {r['covered_median']:.3f}/{r['covered_p90']:.3f} "
                  f"uncovered {r['uncovered_median']:.3f}/{r['uncovered_p90']:.3f} "
                  f"people {r['people_median']:.3f}/{r['people_p90']:.3f} si-full {r['si_full']:.3f} "
                  f"si-hum {r['si_hum']:.3f} | engine {t['engine_s']:.1f} s ({t['engine_cpu_s']:.1f} s CPU) "
                  f"fusion {t['fusion_s']:.1f} s ({t['fusion_cpu_s']:.1f} s CPU)",
                  flush=True)


if __name__ == "__main__":
    main()
