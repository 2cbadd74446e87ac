"""Flow, parallax and fusion: time per frame and accuracy on a synthetic clip with exact ground truth.

    python benchmarks/bench_parallax.py [--frames 6] [--sources 3]

Prints markdown tables: (1) DIS flow ms per flow field per preset, with ratios to MEDIUM measured in the
same run, and flow end-point error against the exact flow; (2) parallax ms per frame (flows, geometry,
fusion) and D_pp accuracy on static pixels with the ground-truth cameras, for edge clean-up on/off and
1 vs N fused sources.
"""

from __future__ import annotations

import argparse
import time
from dataclasses import replace

import cv2
import numpy as np

from mcfx.flow import PRESETS, DISFlow
from mcfx.geometry import backproject, pixel_grid, project, relative_pose, transform_points
from mcfx.parallax import ParallaxParams, SourceView, clip_parallax, combine_pairs, frame_parallax, pair_parallax
from mcfx.synth import SceneConfig, generate_clip


def exact_flow(clip, r: int, s: int) -> np.ndarray:
    """(H, W, 2) flow of the static scene (people removed) from frame r to s."""
    depth = clip.background_depth[r]
    pts = transform_points(relative_pose(clip.cameras[r], clip.cameras[s]), backproject(depth, clip.K))
    uv, _ = project(pts, clip.K)
    return uv - pixel_grid(*depth.shape)


def edge_band(depth: np.ndarray, radius: int = 6, log_jump: float = 0.1) -> np.ndarray:
    """(H, W) bool: pixels within `radius` of a ground-truth depth discontinuity (log-depth jump)."""
    grad = cv2.morphologyEx(np.log(depth).astype(np.float32), cv2.MORPH_GRADIENT, np.ones((3, 3), np.uint8))
    return cv2.dilate((grad > log_jump).astype(np.uint8), np.ones((2 * radius + 1,) * 2, np.uint8)) > 0


def timed(fn, repeat: int = 3):
    best, out = np.inf, None
    for _ in range(repeat):
        t = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t)
    return best, out


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--frames", type=int, default=6, help="reference frames evaluated")
    ap.add_argument("--sources", type=int, default=3)
    ap.add_argument("--gap", type=int, default=6, help="frame gap to the first source")
    args = ap.parse_args()
    clip = generate_clip(SceneConfig(n_frames=40, width=512, height=288, seed=0))
    n = len(clip.frames)
    refs = np.linspace(args.gap, n - 1 - args.gap, args.frames).astype(int)
    static = clip.person_ids == 0

    # ---- flow presets
    print(f"## DIS flow at {clip.frames.shape[2]}x{clip.frames.shape[1]} (static pixels, exact flow from GT)\n")
    print("| preset | ms / flow | vs medium | EPE median px | EPE p90 px |")
    print("|---|---|---|---|---|")
    rows = {}
    for preset in PRESETS:
        be = DISFlow(preset)
        times, epes = [], []
        for r in refs:
            s = r + args.gap
            dt, f = timed(lambda: be.flow(clip.frames[r], clip.frames[s]))
            times.append(dt)
            gt = exact_flow(clip, r, s)
            h, w = gt.shape[:2]
            tgt = pixel_grid(h, w) + gt
            inside = (tgt[..., 0] >= 0) & (tgt[..., 0] <= w - 1) & (tgt[..., 1] >= 0) & (tgt[..., 1] <= h - 1)
            e = np.linalg.norm(f - gt, axis=-1)[static[r] & inside]
            epes.append(e)
        e = np.concatenate(epes)
        rows[preset] = (np.mean(times) * 1e3, np.median(e), np.percentile(e, 90))
    for preset, (ms, med, p90) in rows.items():
        print(f"| {preset} | {ms:.1f} | {ms / rows['medium'][0]:.2f}x | {med:.3f} | {p90:.3f} |")

    # ---- parallax per frame
    offsets = [args.gap, -args.gap, 2 * args.gap, -2 * args.gap][: args.sources]
    print(f"\n## Parallax per frame ({args.sources} sources at offsets {offsets}, GT cameras)\n")
    print("| flow | edge clean-up | sources | ms / frame (flow + geometry + fusion) | coverage (static) "
          "| median rel err | p90 | p99 | edge band: coverage | edge band: p90 |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    base = ParallaxParams()
    for preset in ("medium", "fine"):
        for edge in (False, True):
            params = replace(base, flow_preset=preset) if edge else replace(
                base, flow_preset=preset, edge_radius_px=0, occlusion_radius_px=0.0)
            be = DISFlow(preset)
            for k in sorted({1, args.sources}):
                errs, covs, band_errs, band_covs, t_total = [], [], [], [], 0.0
                for r in refs:
                    srcs = [r + o for o in offsets[:k] if 0 <= r + o < n]
                    t0 = time.perf_counter()
                    pairs = [pair_parallax(clip.cameras[r], clip.cameras[s], be.flow(clip.frames[r], clip.frames[s]),
                                           be.flow(clip.frames[s], clip.frames[r]), params) for s in srcs]
                    res = combine_pairs(pairs, srcs, clip.person_ids[r] > 0, params)
                    t_total += time.perf_counter() - t0
                    ok = res.depth > 0
                    st = static[r]
                    covs.append(ok[st].mean())
                    errs.append(np.abs(res.depth[ok & st] / clip.depth[r][ok & st] - 1))
                    band = edge_band(clip.depth[r]) & st
                    band_covs.append(ok[band].mean())
                    band_errs.append(np.abs(res.depth[ok & band] / clip.depth[r][ok & band] - 1))
                e = np.concatenate(errs)
                eb = np.concatenate(band_errs)
                print(f"| {preset} | {'on' if edge else 'off'} | {k} | {t_total / len(refs) * 1e3:.0f} | "
                      f"{np.mean(covs):.1%} | {np.median(e):.2%} | {np.percentile(e, 90):.2%} | "
                      f"{np.percentile(e, 99):.1%} | {np.mean(band_covs):.1%} | {np.percentile(eb, 90):.1%} |")

    # ---- the geometry + fusion part alone (flows precomputed)
    be = DISFlow("medium")
    r = refs[len(refs) // 2]
    srcs = [r + o for o in offsets if 0 <= r + o < n]
    flows = [(be.flow(clip.frames[r], clip.frames[s]), be.flow(clip.frames[s], clip.frames[r])) for s in srcs]
    dt_pair, pairs = timed(lambda: [pair_parallax(clip.cameras[r], clip.cameras[s], f, b, base)
                                    for s, (f, b) in zip(srcs, flows)])
    dt_fuse, _ = timed(lambda: combine_pairs(pairs, srcs, clip.person_ids[r] > 0, base))
    print(f"\nGeometry + confidence: {dt_pair / len(srcs) * 1e3:.1f} ms per pair; fusion of {len(srcs)}: "
          f"{dt_fuse * 1e3:.1f} ms.")

    # ---- whole-clip iteration: symmetric pairs share their flows
    span = range(args.gap, n - args.gap)
    sources_of = {r: [s for s in (r - args.gap, r + args.gap) if 0 <= s < n] for r in span}
    t0 = time.perf_counter()
    for r in span:
        frame_parallax(clip.frames[r], clip.cameras[r], [SourceView(s, clip.frames[s], clip.cameras[s])
                                                          for s in sources_of[r]], None, be, base)
    t_frame = (time.perf_counter() - t0) / len(span)
    t0 = time.perf_counter()
    for _ in clip_parallax(clip.frames, clip.cameras, sources_of, None, be, base):
        pass
    t_clip = (time.perf_counter() - t0) / len(span)
    print(f"Per frame with sources r-{args.gap}, r+{args.gap} (medium): frame_parallax {t_frame * 1e3:.0f} ms, "
          f"clip_parallax {t_clip * 1e3:.0f} ms ({t_clip / t_frame:.2f}x, flows of symmetric pairs reused).")


def acceptance() -> None:
    """The numbers of tests/test_parallax.py's synth checks (60-frame clip, refs 12/24/36/48, sources r+5, r-5,
    r+10), per flow preset, plus the error by confidence bin with person masks applied."""
    clip = generate_clip(SceneConfig(n_frames=60, width=512, height=288, seed=0, n_people=2, static_people=0))
    print("\n## Acceptance configuration (tests/test_parallax.py)\n")
    print("| flow | median err | p90 | p99 | coverage fused | best single | err C>=0.75 / C<0.5 (median) "
          "| moving-person pixels C<0.25 |")
    print("|---|---|---|---|---|---|---|---|")
    bins = {}
    for preset in ("medium", "fine"):
        params = replace(ParallaxParams(), flow_preset=preset)
        be = DISFlow(preset)
        errs, confs, people, cov, single, masked_e, masked_c = [], [], [], [], [], [], []
        for r in (12, 24, 36, 48):
            srcs = [r + 5, r - 5, r + 10]
            pairs = [pair_parallax(clip.cameras[r], clip.cameras[s], be.flow(clip.frames[r], clip.frames[s]),
                                   be.flow(clip.frames[s], clip.frames[r]), params) for s in srcs]
            st = clip.person_ids[r] == 0
            res = combine_pairs(pairs, srcs, None, params)
            ok = (res.depth > 0) & st
            errs.append(np.abs(res.depth[ok] / clip.depth[r][ok] - 1))
            confs.append(res.confidence[ok])
            people.append(res.confidence_unmasked[~st])
            cov.append(ok[st].mean())
            single.append(max(((p.confidence >= params.min_confidence) & (p.depth > 0))[st].mean() for p in pairs))
            masked = combine_pairs(pairs, srcs, ~st, params)
            okm = masked.depth > 0
            masked_e.append(np.abs(masked.depth[okm] / clip.depth[r][okm] - 1))
            masked_c.append(masked.confidence[okm])
        e, c, pc = np.concatenate(errs), np.concatenate(confs), np.concatenate(people)
        print(f"| {preset} | {np.median(e):.2%} | {np.percentile(e, 90):.2%} | {np.percentile(e, 99):.1%} | "
              f"{np.mean(cov):.1%} | {np.mean(single):.1%} | {np.median(e[c >= 0.75]):.2%} / "
              f"{np.median(e[c < 0.5]):.2%} | {(pc < 0.25).mean():.1%} |")
        bins[preset] = (np.concatenate(masked_e), np.concatenate(masked_c))
    e, c = bins["medium"]
    print("\nError by confidence (medium, person masks applied):\n")
    print("| C | share of valid | median err | p90 |")
    print("|---|---|---|---|")
    for lo, hi in ((0.25, 0.5), (0.5, 0.75), (0.75, 0.9), (0.9, 1.01)):
        m = (c >= lo) & (c < hi)
        print(f"| {lo:.2f}-{min(hi, 1.0):.2f} | {m.mean():.1%} | {np.median(e[m]):.2%} | {np.percentile(e[m], 90):.2%} |")


if __name__ == "__main__":
    main()
    acceptance()
