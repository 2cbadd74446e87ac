"""Seconds per frame of `mcfx defocus` and `mcfx stereo` at 512x288 and 1080p, plus quality on the synthetic clip.

Frames come from the synthetic generator (mcfx.synth); for 1080p they are upscaled, while depth and cameras
stay at the 512x288 working resolution exactly as in a real run (the effects upsample depth edge-aware /
render the working-resolution heightfield at the output size). Baselines measured in the same run:
defocus vs a naive per-pixel blur-by-depth (gather, leaks across edges), stereo vs a naive per-pixel forward
warp without any fill. Prints markdown tables.

    python benchmarks/bench_effects_defocus_stereo.py [--frames 6]
"""

from __future__ import annotations

import argparse
import time

import cv2
import numpy as np

from mcfx.effects.clip_view import ArrayClip, upsample_depth_to
from mcfx.effects.defocus import (
    DefocusParams, bokeh_kernel, defocus_frame, linear_to_srgb, signed_coc, srgb_to_linear,
)
from mcfx.effects.stereo import (
    BASELINE_FRACTION, EyeRenderer, StereoParams, clip_depth_stats, eye_cameras, naive_forward_warp,
)
from mcfx.geometry import Camera, relative_pose, scale_intrinsics
from mcfx.synth import SceneConfig, generate_clip


def naive_gather(rgb: np.ndarray, depth: np.ndarray, focus: float, params: DefocusParams) -> np.ndarray:
    """Per-pixel blur-by-depth: every pixel takes the average of its own CoC disk (the leaky baseline)."""
    w = depth.shape[1]
    coc = np.abs(signed_coc(depth, focus, params.radius_at_infinity(w), params.radius_cap(w)))
    lin = srgb_to_linear(rgb)
    out = lin.copy()
    levels = np.round(coc).astype(int)
    for r in np.unique(levels):
        if r == 0:
            continue
        sel = levels == r
        out[sel] = cv2.filter2D(lin, -1, bokeh_kernel(float(r)))[sel]
    return linear_to_srgb(out)


def psnr(a: np.ndarray, b: np.ndarray) -> float:
    return float(10 * np.log10(255.0**2 / max(np.mean((a.astype(float) - b.astype(float)) ** 2), 1e-12)))


def timed(fn, repeats: int) -> tuple[float, object]:
    out = fn()  # warm-up (GL programs, FFT plans)
    t = time.perf_counter()
    for _ in range(repeats):
        out = fn()
    return (time.perf_counter() - t) / repeats, out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=4, help="frames timed per configuration")
    args = ap.parse_args()
    clip = generate_clip(SceneConfig(n_frames=24, width=512, height=288, seed=0, n_people=2, static_people=0))
    n, h, w = clip.depth.shape
    idx = list(range(n // 2 - args.frames // 2, n // 2 - args.frames // 2 + args.frames))
    median = clip_depth_stats(list(clip.depth))

    # Ground truth for stereo quality first (the generator holds its own GL context).
    eye_gt = {}
    for i in idx:
        _, right = eye_cameras(clip.cameras[i], BASELINE_FRACTION * median, median)
        eye_gt[i] = (right, clip.render(right.K, right.world_to_cam, i, people=True)[0])
    clip.close()

    rows_dof, rows_st = [], []
    for label, size in (("512x288", (w, h)), ("1920x1080", (1920, 1080))):
        frames = np.stack([cv2.resize(f, size, interpolation=cv2.INTER_CUBIC) if size != (w, h) else f
                           for f in clip.frames])
        params = DefocusParams()  # f/2.8 default: 1.2 % of the width at infinity
        person = clip.person_ids > 0
        t_ours, t_naive, t_up = [], [], []
        for i in idx:
            focus = float(np.median(clip.depth[i][person[i]])) if person[i].any() else median
            tu, full = timed(lambda: upsample_depth_to(clip.depth[i], frames[i]), 1)
            to, _ = timed(lambda: defocus_frame(frames[i], full, focus, params), 1)
            tn, _ = timed(lambda: naive_gather(frames[i], full, focus, params), 1)
            t_ours.append(to), t_naive.append(tn), t_up.append(tu)
        rows_dof.append((label, np.mean(t_up), np.mean(t_ours), np.mean(t_naive), params.radius_at_infinity(size[0])))

        view = ArrayClip(frames, clip.depth, clip.cameras, person)
        t_eye, t_warp, q = [], [], []
        with EyeRenderer(view, StereoParams()) as er:
            for i in idx:
                right_work, gt = eye_gt[i]
                eye = Camera(scale_intrinsics(right_work.K, size[0] / w, size[1] / h), right_work.world_to_cam)
                te, v = timed(lambda: er.render(i, eye, size), 1)
                t_eye.append(te)
                if size == (w, h):
                    tw, (warped, _) = timed(lambda: naive_forward_warp(clip.frames[i], clip.depth[i], clip.cameras[i].K,
                                                                       relative_pose(clip.cameras[i], eye), eye.K), 1)
                    t_warp.append(tw)
                    q.append((psnr(v.rgb, gt), psnr(warped, gt), v.filled.mean(), v.inpainted.mean()))
                else:
                    full = upsample_depth_to(clip.depth[i], frames[i])
                    K_full = scale_intrinsics(clip.cameras[i].K, size[0] / w, size[1] / h)
                    tw, _ = timed(lambda: naive_forward_warp(frames[i], full, K_full,
                                                             relative_pose(clip.cameras[i], eye), eye.K), 1)
                    t_warp.append(tw)
        rows_st.append((label, np.mean(t_eye), np.mean(t_warp), q))

    print(f"### defocus, seconds per frame ({args.frames} frames of the synthetic clip, 2-core CPU)\n")
    print("| size | depth upsample | layered defocus (ours) | naive blur-by-depth | ours / naive | blur radius at inf |")
    print("|---|---|---|---|---|---|")
    for label, tu, to, tn, r in rows_dof:
        print(f"| {label} | {tu:.3f} | {to:.3f} | {tn:.3f} | {to / tn:.2f}x | {r:.1f} px |")
    print(f"\n### stereo, seconds per eye view (fill from up to 8 other frames)\n")
    print("| size | ours (heightfield + temporal fill) | naive forward warp, no fill | ours / naive |")
    print("|---|---|---|---|")
    for label, te, tw, _ in rows_st:
        print(f"| {label} | {te:.3f} | {tw:.3f} | {te / tw:.2f}x |")
    q = np.array(rows_st[0][3])
    print(f"\n### stereo quality at 512x288: right eye vs the generator's render from the shifted camera\n")
    print("| method | PSNR (dB) |\n|---|---|")
    print(f"| ours | {q[:, 0].mean():.2f} |\n| naive forward warp, no fill | {q[:, 1].mean():.2f} |")
    print(f"\nfilled from other frames: {100 * q[:, 2].mean():.2f} % of pixels; inpainted: {100 * q[:, 3].mean():.2f} %")


if __name__ == "__main__":
    main()
