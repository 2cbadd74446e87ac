"""remove-people and insert on a synthetic clip: seconds per frame and quality, vs baselines in the same run.

    python benchmarks/bench_effects_rp_insert.py [--frames 60] [--width 512 --height 288] [--targets 8] [--upscale 1]
    python benchmarks/bench_effects_rp_insert.py --temporal WORKSPACE PLATES   # after remove-people --export

Ground-truth depth, cameras and person masks (so the numbers isolate the effects from depth errors).
remove-people: PSNR in the person regions against the ground-truth background render, for mcfx (heightfields
from other frames, inpaint the rest) and the baseline cv2.inpaint (Telea) on the same dilated masks; also the
fraction of hole pixels filled from other frames and the sources rendered per frame. insert: seconds per frame
of the composited render (gift box, shadow, 2x supersampling) vs plain frame copy. `--upscale 2` renders at
twice the working resolution (frames upscaled) as the CLI does for source-resolution output.
Prints a markdown table (wall and process CPU time: the CPU column is steadier on a shared machine;
llvmpipe's render threads count towards it).
"""

from __future__ import annotations

import argparse
import platform
import time

import cv2
import numpy as np

from mcfx.effects.insert import (
    InsertParams, Plane, anchor_from_depth, camera_up, insert_object, load_mesh, place_object,
)
from mcfx.effects.remove_people import inpaint_only, remove_people
from mcfx.render import Renderer, create_context
from mcfx.synth import SceneConfig, generate_clip


def psnr(a, b, m):
    err = ((a.astype(np.float64) - b.astype(np.float64)) ** 2)[m].mean()
    return 10 * np.log10(255.0**2 / max(err, 1e-12))


def temporal_check(workspace: str, plates: str) -> None:
    """Temporal stability of a finished `mcfx remove-people --export PLATES` run: each clean plate t-1 is
    rendered into frame t (heightfield of its background depth) and compared with clean plate t, inside the
    filled hole vs a ring of ordinary background around it (median abs difference, 8-bit grey levels)."""
    from pathlib import Path

    from mcfx.effects.remove_people import _dilate, background_depth_estimate
    from mcfx.geometry import relative_pose, scale_intrinsics
    from mcfx.workspace import Workspace

    ws = Workspace.existing(workspace)
    cams = ws.load_cameras()
    (W, H), (w, h) = ws.source_size, ws.working_size
    renderer = Renderer(create_context())
    plate = lambda i: cv2.cvtColor(cv2.imread(str(Path(plates) / "clean" / f"{i:05d}.png")), cv2.COLOR_BGR2RGB)
    hole_err, ring_err = [], []
    for t in range(1, ws.n_frames):
        fill = cv2.imread(str(Path(plates) / "fill" / f"{t:05d}.png"), cv2.IMREAD_UNCHANGED)
        hole = fill > 0
        if not hole.any():
            continue
        depth = background_depth_estimate(ws.load_depth(t - 1), _dilate(ws.load_people_mask(t - 1), 2))
        hf = renderer.heightfield(depth, cams[t - 1].K, plate(t - 1))
        r = renderer.render_heightfield(hf, relative_pose(cams[t - 1], cams[t]),
                                        scale_intrinsics(cams[t].K, W / w, H / h), (W, H))
        hf.release()
        err = np.abs(r.color.astype(float) - plate(t).astype(float)).mean(-1)
        ring = _dilate(hole, 30) & ~_dilate(hole, 5)
        hole_err.append(np.median(err[r.valid & hole]))
        ring_err.append(np.median(err[r.valid & ring]))
    renderer.release()
    print("| region | median abs difference, previous output warped into the current frame |")
    print("|---|---|")
    print(f"| filled hole | {np.mean(hole_err):.2f} |")
    print(f"| background ring around it | {np.mean(ring_err):.2f} |")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--frames", type=int, default=60)
    ap.add_argument("--width", type=int, default=512)
    ap.add_argument("--height", type=int, default=288)
    ap.add_argument("--targets", type=int, default=8, help="frames to process (spread over the clip)")
    ap.add_argument("--upscale", type=int, default=1, help="output resolution = working resolution x this")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--temporal", nargs=2, metavar=("WORKSPACE", "PLATES"), default=None,
                    help="instead: temporal stability of a real `mcfx remove-people --export PLATES` run")
    args = ap.parse_args()
    if args.temporal:
        temporal_check(*args.temporal)
        return

    clip = generate_clip(SceneConfig(n_frames=args.frames, width=args.width, height=args.height, seed=args.seed))
    masks = clip.person_ids > 0
    s = args.upscale
    if s > 1:
        frames = np.stack([cv2.resize(f, None, fx=s, fy=s, interpolation=cv2.INTER_CUBIC) for f in clip.frames])
        background = np.stack([cv2.resize(f, None, fx=s, fy=s, interpolation=cv2.INTER_CUBIC) for f in clip.background])
    else:
        frames, background = clip.frames, clip.background
    targets = np.linspace(2, clip.n_frames - 3, args.targets).round().astype(int).tolist()
    renderer = Renderer(create_context())

    t0, c0 = time.perf_counter(), time.process_time()
    results = list(remove_people(renderer, frames, clip.depth, clip.cameras, masks, indices=targets))
    t_ours, c_ours = (time.perf_counter() - t0) / len(targets), (time.process_time() - c0) / len(targets)
    t0, c0 = time.perf_counter(), time.process_time()
    baseline = [inpaint_only(frames[t], masks[t]) for t in targets]
    t_base, c_base = (time.perf_counter() - t0) / len(targets), (time.process_time() - c0) / len(targets)
    ours_psnr = np.mean([psnr(r.image, background[r.index], r.hole) for r in results])
    base_psnr = np.mean([psnr(b, background[r.index], r.hole) for b, r in zip(baseline, results)])
    filled = sum(r.filled_from_frames for r in results) / max(1, sum(r.hole_pixels for r in results))
    framed = [psnr(r.image, background[r.index], r.fill_source >= 0) for r in results if r.filled_from_frames]
    n_src = np.mean([len(r.sources) for r in results])

    # insert: a gift box on the floor of frame 0, shadow on, 2x supersampling
    mesh = load_mesh("examples/meshes/gift_box.glb")
    cam0 = clip.cameras[0]
    anchor = anchor_from_depth(clip.depth[0], cam0, 0.3 * clip.width, 0.85 * clip.height)
    up = clip.floor_plane[:3] * np.sign(clip.floor_plane[:3] @ camera_up(cam0))
    pl = place_object(mesh, anchor, up, cam0.center - anchor, size=0.4)
    t0, c0 = time.perf_counter(), time.process_time()
    n_ins = 0
    for _ in insert_object(renderer, iter(frames), clip.depth, clip.cameras, mesh, pl, Plane(up, float(up @ anchor)),
                           InsertParams()):
        n_ins += 1
    t_ins, c_ins = (time.perf_counter() - t0) / n_ins, (time.process_time() - c0) / n_ins
    t0, c0 = time.perf_counter(), time.process_time()
    for f in frames:
        f.copy()
    t_copy, c_copy = (time.perf_counter() - t0) / len(frames), (time.process_time() - c0) / len(frames)
    renderer.release()

    H, W = frames.shape[1:3]
    print(f"Synthetic clip {args.frames} frames, output {W}x{H} (depth {clip.width}x{clip.height}), "
          f"GT depth/cameras/masks; {platform.processor() or platform.machine()}, renderer llvmpipe (CPU).\n")
    print("| effect | method | wall s / frame | CPU s / frame | PSNR in person regions (dB) | filled from frames | sources / frame |")
    print("|---|---|---|---|---|---|---|")
    print(f"| remove-people | mcfx (heightfields + inpaint rest) | {t_ours:.3f} | {c_ours:.3f} | {ours_psnr:.2f} | {filled:.1%} | {n_src:.1f} |")
    print(f"| remove-people | cv2.inpaint (Telea) baseline | {t_base:.3f} | {c_base:.3f} | {base_psnr:.2f} | 0% | - |")
    print(f"| remove-people | mcfx, frame-filled pixels only | - | - | {np.mean(framed):.2f} | - | - |")
    print(f"| insert | mcfx (box + shadow, 2x SS) | {t_ins:.3f} | {c_ins:.3f} | - | - | - |")
    print(f"| insert | frame copy (floor) | {t_copy:.5f} | {c_copy:.5f} | - | - | - |")
    print(f"\nremove-people / cv2.inpaint time ratio (wall): {t_ours / t_base:.1f}x; "
          f"insert / frame copy: {t_ins / max(t_copy, 1e-9):.0f}x")


if __name__ == "__main__":
    main()
