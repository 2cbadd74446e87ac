"""People-stage quality and speed: mean IoU per source and for the combination, plus ms/frame.

    python benchmarks/bench_people.py [--frames N] [--synth-frames N] [--no-synth]

Data: the DAVIS 2016 sequences in ../shared/data/davis2016 (masks mark the main person only; dance-twirl and
breakdance have an unmasked audience) and synthetic clips from `mcfx.synth` (every person masked).
IoU "main" counts only predicted regions that touch the annotated person (so an unannotated audience is not
counted as error); "all" is the plain IoU against the annotation.
C_ep for the motion source: synthetic clips use the ground-truth cameras (F from `mcfx.geometry`) and DIS flow;
DAVIS has no cameras, so F is fitted to the flow by RANSAC, and where the flow has no usable parallax the
homography residual stands in (same formula, d = distance to the homography's prediction).
Prints a markdown table.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import cv2
import numpy as np

from mcfx.flow import DISFlow
from mcfx.people.base import PeopleContext
from mcfx.people.combine import CombineParams, combine
from mcfx.people.learned import MediapipeSource, SelfieSource, learned_available
from mcfx.people.motion import MotionSource, epipolar_confidence_from_flow, flow_confidence_maps

SHARED = Path(__file__).resolve().parents[2] / "shared"
DAVIS = ("hike", "lucia", "parkour", "dance-twirl", "breakdance")
SIZE = (512, 288)
GAP = 2  # frames between the two views of C_ep


def iou(pred: np.ndarray, gt: np.ndarray) -> float:
    union = np.count_nonzero(pred | gt)
    return np.count_nonzero(pred & gt) / union if union else 1.0


def iou_main(pred: np.ndarray, gt: np.ndarray) -> float:
    """IoU after dropping predicted connected regions that do not touch the annotated person."""
    n, comp = cv2.connectedComponents(pred.astype(np.uint8), connectivity=8)
    touching = np.unique(comp[gt & pred])
    return iou(np.isin(comp, touching[touching > 0]), gt)


def load_davis(seq: str, max_frames: int | None):
    root = SHARED / "data" / "davis2016" / seq
    files = sorted((root / "JPEGImages").glob("*.jpg"))[:max_frames]
    frames = [cv2.cvtColor(cv2.resize(cv2.imread(str(f)), SIZE, interpolation=cv2.INTER_AREA), cv2.COLOR_BGR2RGB)
              for f in files]
    gts = [cv2.resize(cv2.imread(str(root / "Annotations" / (f.stem + ".png")), 0), SIZE,
                      interpolation=cv2.INTER_NEAREST) > 127 for f in files]
    return frames, np.stack(gts)


def c_ep_maps(frames, F_of=None):
    """Per-frame C_ep from DIS flow to the frame GAP ahead (behind at the end), under the true F_of(a, b);
    without cameras, the library's no-camera path (`flow_confidence_maps`: fitted F or homography)."""
    if F_of is None:
        return flow_confidence_maps(frames, DISFlow("medium"), gap=GAP)
    backend = DISFlow("medium")
    maps = []
    for t in range(len(frames)):
        s = t + GAP if t + GAP < len(frames) else t - GAP
        maps.append(epipolar_confidence_from_flow(backend.flow(frames[t], frames[s]), F_of(t, s)))
    return maps


def evaluate(name, frames, gts, maps, rows, fps=24.0):
    n = len(frames)
    context = PeopleContext(epipolar_confidence=maps, fps=fps)
    results, ms = {}, {}
    sources = [MotionSource()]
    if learned_available():
        sources = [MediapipeSource(), SelfieSource()] + sources
    for src in sources:
        t0 = time.perf_counter()
        results[src.name] = src.detect(frames, context)
        ms[src.name] = 1000 * (time.perf_counter() - t0) / n
    combos = {}
    if "learned" in results:
        combos["learned+tracking"] = [results["learned"]]
        combos["learned+motion (default)"] = [results["learned"], results["motion"]]
    combos["motion+tracking"] = [results["motion"]]
    out = {k: results[k].masks() for k in results}
    for label, parts in combos.items():
        t0 = time.perf_counter()
        out[label] = np.asarray(combine(parts, frames, CombineParams(dilate_px=0)).masks)
        ms[label] = sum(ms[p.name] for p in parts) + 1000 * (time.perf_counter() - t0) / n
    if "learned" in results:
        t0 = time.perf_counter()
        final = combine(combos["learned+motion (default)"], frames, CombineParams())
        out["default, dilated 2 px"] = np.asarray(final.masks)
        ms["default, dilated 2 px"] = ms["learned+motion (default)"]
        results["final"] = final
    for label, masks in out.items():
        rows.append((name, label, float(np.mean([iou(m, g) for m, g in zip(masks, gts)])),
                     float(np.mean([iou_main(m, g) for m, g in zip(masks, gts)])), ms[label]))
    return results


def keypoint_scores(result, clip) -> tuple[float, float, float]:
    """(person recall, PCK@0.1 of the person's box height, left/right swap rate) of a learned SourceResult
    against the synthetic clip's 2-D joints. A GT person is matched to the detection whose mask overlaps it
    most (IoU >= 0.3); PCK counts visible in-image joints within 0.1 x box height; a pair is swapped when
    exchanging the detected left and right joints brings both closer to the truth."""
    from mcfx.people.keypoints import FLIP_JOINTS, JOINT_NAMES, from_named

    found = total = hits = joints = pairs = swaps = 0
    for t in range(clip.n_frames):
        for k in range(clip.joints2d.shape[1]):
            gt_mask = clip.person_ids[t] == k + 1
            if gt_mask.sum() < 500:
                continue
            total += 1
            best = max(result.people[t], key=lambda p: iou(p.mask, gt_mask), default=None)
            if best is None or iou(best.mask, gt_mask) < 0.3 or not best.has_joints:
                continue
            found += 1
            gj, gv = from_named(clip.joint_names, clip.joints2d[t, k], clip.joint_visible[t, k])
            rows = np.flatnonzero(gt_mask.any(axis=1))
            tol = 0.1 * (rows[-1] - rows[0] + 1)
            ok = (gv > 0) & np.isfinite(best.joints).all(axis=1)
            err = np.linalg.norm(best.joints - gj, axis=1)
            joints += ok.sum()
            hits += (err[ok] <= tol).sum()
            for j, name in enumerate(JOINT_NAMES):
                o = FLIP_JOINTS[j]
                if name.startswith("right_") and ok[j] and ok[o] and np.linalg.norm(gj[j] - gj[o]) > tol:
                    pairs += 1
                    swapped = np.linalg.norm(best.joints[o] - gj[j]) + np.linalg.norm(best.joints[j] - gj[o])
                    swaps += swapped < err[j] + err[o]
    return found / max(total, 1), hits / max(joints, 1), swaps / max(pairs, 1)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=None, help="frames per DAVIS sequence (default: all)")
    ap.add_argument("--synth-frames", type=int, default=40)
    ap.add_argument("--no-synth", action="store_true")
    args = ap.parse_args()
    rows: list[tuple[str, str, float, float, float]] = []
    kp_rows: list[tuple[str, float, float, float]] = []
    if (SHARED / "data" / "davis2016").exists():
        for seq in DAVIS:
            frames, gts = load_davis(seq, args.frames)
            evaluate(f"DAVIS {seq}", frames, gts, c_ep_maps(frames), rows)
    if not args.no_synth:
        from mcfx.geometry import fundamental_matrix
        from mcfx.synth import SceneConfig, generate_clip

        for cfg in (SceneConfig(n_frames=args.synth_frames, seed=0),
                    SceneConfig(n_frames=args.synth_frames, seed=3, n_people=3, camera_motion="lateral")):
            clip = generate_clip(cfg)
            cams = clip.cameras
            frames = list(clip.frames)
            maps = c_ep_maps(frames, lambda a, b: fundamental_matrix(cams[a], cams[b]))
            name = f"synth seed {cfg.seed} ({cfg.n_people} people, {cfg.camera_motion})"
            results = evaluate(name, frames, clip.person_ids > 0, maps, rows, fps=clip.fps)
            if "learned" in results:
                kp_rows.append((name + ", raw BlazePose", *keypoint_scores(results["learned"], clip)))
                kp_rows.append((name + ", tracked (final)", *keypoint_scores(results["final"], clip)))
    print("| clip | source | mean IoU (all) | mean IoU (main person) | ms/frame |")
    print("|---|---|---|---|---|")
    for clip, label, a, m, t in rows:
        print(f"| {clip} | {label} | {a:.3f} | {m:.3f} | {t:.1f} |")
    if kp_rows:
        print()
        print("| clip | people found (learned) | joint PCK@0.1 | left/right swapped pairs |")
        print("|---|---|---|---|")
        for clip_name, rec, pck, swap in kp_rows:
            print(f"| {clip_name} | {rec:.2f} | {pck:.2f} | {swap:.2f} |")
    moving = [r for r in rows if r[0] in ("DAVIS hike", "DAVIS lucia", "DAVIS parkour", "DAVIS dance-twirl")]
    print()
    for label in dict.fromkeys(r[1] for r in moving):
        sel = [r for r in moving if r[1] == label]
        print(f"moving-camera DAVIS mean, {label}: IoU all {np.mean([r[2] for r in sel]):.3f}, "
              f"main {np.mean([r[3] for r in sel]):.3f}")


if __name__ == "__main__":
    main()
