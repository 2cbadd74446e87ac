"""Camera solve on a generated clip: time and accuracy of mcfx's strategy vs a plain COLMAP run.

    python benchmarks/bench_cameras.py [--frames 60] [--width 512 --height 288]

Rows (all measured in this run, on the same clip):
- plain COLMAP: every frame, SIFT first_octave=0, `match_sequential` defaults, default incremental mapping
  (the straightforward baseline; ratio 1.00);
- one mcfx attempt ("base": motion-based keyframes + quadratic pairs + absolute-pose registration);
- the full `solve_cameras` (attempts until two agree), without and with person masks;
- the static-camera pre-check (a static version of the clip; time to the NoParallaxError).
Accuracy: camera-centre error after a similarity alignment to ground truth, in % of the path length.
Prints a markdown table.
"""

from __future__ import annotations

import argparse
import dataclasses
import platform
import shutil
import sys
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

from mcfx import cameras as C  # noqa: E402
from mcfx.errors import NoParallaxError  # noqa: E402
from mcfx.geometry import umeyama_similarity  # noqa: E402
from mcfx.synth import SceneConfig  # noqa: E402


def centre_error(est: np.ndarray, gt: np.ndarray) -> tuple[float, float]:
    """(mean, max) centre error in % of the GT path after similarity alignment; est/gt (N, 3)."""
    s, R, t = umeyama_similarity(est, gt)
    path = np.linalg.norm(np.diff(gt, axis=0), axis=1).sum()
    err = np.linalg.norm(s * est @ R.T + t - gt, axis=1) / path * 100
    return float(err.mean()), float(err.max())


def plain_colmap(frames: np.ndarray) -> tuple[dict[int, np.ndarray], float]:
    """Baseline: default pycolmap pipeline on every frame. Returns ({frame: centre}, focal)."""
    import pycolmap

    root = Path(tempfile.mkdtemp(prefix="bench_colmap_"))
    try:
        (root / "images").mkdir()
        for i, f in enumerate(frames):
            cv2.imwrite(str(root / "images" / f"{i:05d}.png"), cv2.cvtColor(f, cv2.COLOR_RGB2BGR))
        ext = pycolmap.FeatureExtractionOptions()
        ext.sift.first_octave = 0
        reader = pycolmap.ImageReaderOptions()
        reader.camera_model = "SIMPLE_RADIAL"
        pycolmap.extract_features(root / "db.db", root / "images", camera_mode=pycolmap.CameraMode.SINGLE,
                                  reader_options=reader, extraction_options=ext, device=pycolmap.Device.cpu)
        pycolmap.match_sequential(root / "db.db", device=pycolmap.Device.cpu)
        (root / "sparse").mkdir()
        models = pycolmap.incremental_mapping(root / "db.db", root / "images", root / "sparse")
        if not models:
            return {}, float("nan")
        rec = max(models.values(), key=lambda r: r.num_reg_images())
        centres = {int(im.name[:5]): np.asarray(im.projection_center()) for im in rec.images.values() if im.has_pose}
        return centres, float(next(iter(rec.cameras.values())).params[0])
    finally:
        shutil.rmtree(root, ignore_errors=True)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=60)
    ap.add_argument("--width", type=int, default=512)
    ap.add_argument("--height", type=int, default=288)
    args = ap.parse_args()
    from conftest import cached_clip

    C._quiet_colmap()
    cfg = SceneConfig(n_frames=args.frames, width=args.width, height=args.height, seed=0, n_people=2, static_people=0)
    clip = cached_clip(cfg)
    gt = np.array([c.center for c in clip.cameras])
    f_gt = clip.K[0, 0]
    n = len(clip.frames)
    rows = []

    t = time.perf_counter()
    centres, focal = plain_colmap(clip.frames)
    base_s = time.perf_counter() - t
    idx = sorted(centres)
    e = centre_error(np.array([centres[i] for i in idx]), gt[idx]) if len(idx) >= 3 else (float("nan"),) * 2
    rows.append(("plain COLMAP (all frames, sequential)", base_s, len(idx), e, focal))

    def run(name: str, masks, options: C.SolveOptions) -> None:
        t0 = time.perf_counter()
        solve = C.solve_cameras(clip.frames, masks, fps=clip.fps, options=options)
        s = time.perf_counter() - t0
        est = np.array([c.center for c in solve.cameras])
        rows.append((name, s, int(solve.registered.sum()), centre_error(est, gt), solve.cameras[0].K[0, 0]))

    # one attempt alone (what each attempt of the full solve costs), via the module's internals
    t0 = time.perf_counter()
    root = Path(tempfile.mkdtemp(prefix="bench_attempt_"))
    try:
        opts = C.SolveOptions()
        scratch = C._Scratch(clip.frames, None, opts, root)
        feat = (0, False)
        scratch.match(feat, [(i, i + 1) for i in range(n - 1)])
        motion = np.array([C._median_motion(scratch, feat, i, i + 1) for i in range(n - 1)])
        res = C._run_attempt(scratch, C.DEFAULT_ATTEMPTS[0], motion, opts)
    finally:
        shutil.rmtree(root, ignore_errors=True)
    idx = sorted(res.poses)
    rows.append(("one mcfx attempt (base), no masks", time.perf_counter() - t0, len(idx),
                 centre_error(np.array([C._center(res.poses[i]) for i in idx]), gt[idx]), res.report.focal))
    run("solve_cameras, no masks", None, C.SolveOptions())
    run("solve_cameras, person masks", clip.person_ids > 0, C.SolveOptions())

    static = cached_clip(dataclasses.replace(cfg, camera_motion="static"))
    t0 = time.perf_counter()
    try:
        C.solve_cameras(static.frames, fps=static.fps)
        verdict = "solved (wrong!)"
    except NoParallaxError:
        verdict = "NoParallaxError"
    static_s = time.perf_counter() - t0

    print(f"Camera solve, synthetic clip {n} frames {args.width}x{args.height}, {platform.processor() or platform.machine()}, "
          f"GT focal {f_gt:.1f} px\n")
    print("| configuration | seconds | ratio vs plain | registered | centre error mean / max (% path) | focal (px) |")
    print("|---|---|---|---|---|---|")
    for name, s, reg, (mean, mx), f in rows:
        print(f"| {name} | {s:.1f} | {s / base_s:.2f} | {reg}/{n} | {mean:.2f} / {mx:.2f} | {f:.1f} |")
    print(f"| static-camera pre-check ({verdict}) | {static_s:.1f} | {static_s / base_s:.2f} | - | - | - |")


if __name__ == "__main__":
    main()
