"""Pans and tripod shots: the rotation solve, the layered engine and homography clean plates, measured on
a generated family and on the real clips the parallax solve refuses.

    python benchmarks/bench_still.py [--part family,real] [--family-size 12] [--members 0,3,5]

Part "family" (`mcfx.synth.still_family`: pans of 2-45 degrees either way round with and without hand shake,
and tripod shots; rooms 5-8 x 5-11 m, lenses 40-90 deg, 1-3 walkers plus 0-1 frozen person, people 0.6-1.15 x
adult height, sensor noise): each member is written to a video and run through the real `mcfx depth`
pipeline (its own person masks from the learned detector, the parallax solve's refusal, the rotation solve,
the layered engine). Per member: verdict, focal error, and for every true person in every frame where they
cover >= 0.04 % of the image:
- nearer: the person's median depth below the median depth of the scene within 7 px around them;
- error: |median depth / true median depth - 1|, after one scale for the whole clip (median of the true /
  estimated depth ratio over people's pixels);
- jump: |frame-to-frame change of a person's median depth| (p90);
and clean plates (`plate_rotation.remove_people_rotation`, every 5th frame): PSNR in the walkers' true pixels
(frozen people's background is never seen; `mcfx remove-people` leaves them in place) against the true
background, with the pipeline's masks and with the true masks, against cv2.inpaint with the same masks. The "oracle" columns repeat the depth measures with the true masks and keypoints (the
engine alone, without the detector's misses). Rows are split into the members the thresholds were chosen
on ("tune") and the others ("report"), each ending with median / worst.

Part "real": the DAVIS clips in ../shared/data that the parallax solve refuses, with their annotation
masks as the person: verdict, focal, rotation span, nearer and jump of the annotated person.

Raw rows go to benchmarks/out/still_<part>.jsonl.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

OUT = Path(__file__).resolve().parent / "out"
DATA = Path(__file__).resolve().parents[2] / "shared" / "data" / "davis2016"
MIN_FRACTION = 4e-4  # a person counts in a frame from this share of the image on


def _psnr(a: np.ndarray, b: np.ndarray, mask: np.ndarray) -> float:
    err = float(((a.astype(float) - b.astype(float))[mask] ** 2).mean())
    return float("inf") if err == 0 else 10 * np.log10(255 ** 2 / err)


def person_measures(est: np.ndarray, gt: np.ndarray | None, ids: np.ndarray, masks: np.ndarray) -> dict:
    """nearer / error / jump over true people (ids (N, H, W), 0 = none); gt None: no error column."""
    n, h, w = ids.shape
    people = ids > 0
    scale = 1.0
    if gt is not None:
        scale = float(np.exp(np.median(np.log(gt[people]) - np.log(est[people]))))
    errors, nearer, jumps = [], [], []
    ring = np.ones((15, 15), np.uint8)
    for person in range(1, int(ids.max()) + 1):
        previous = None
        for i in range(n):
            mine = ids[i] == person
            if mine.sum() < MIN_FRACTION * h * w:
                previous = None
                continue
            z = float(np.median(est[i][mine])) * scale
            around = cv2.dilate(mine.astype(np.uint8), ring).astype(bool) & ~people[i] & ~masks[i]
            if around.any():
                nearer.append(z < float(np.median(est[i][around])) * scale)
            if gt is not None:
                errors.append(abs(z / float(np.median(gt[i][mine])) - 1))
            if previous is not None:
                jumps.append(abs(z / previous - 1))
            previous = z
    return {"nearer": float(np.mean(nearer)) if nearer else None,
            "error_median": float(np.median(errors)) if errors else None,
            "error_p90": float(np.percentile(errors, 90)) if errors else None,
            "jump_p90": float(np.percentile(jumps, 90)) if jumps else None}


def plates(frames, masks, gt_masks, walkers, background, K, rotations) -> dict:
    """Median PSNR over every 5th frame in the walkers' true pixels (a frozen person's background is never
    seen: `mcfx remove-people` leaves them in place), with the given masks and the true ones."""
    from mcfx.effects.plate_rotation import remove_people_rotation
    from mcfx.effects.remove_people import inpaint_only

    out = {}
    for name, use in (("own", masks), ("true", gt_masks)):
        ours, base = [], []
        for r in remove_people_rotation(frames, use, K, rotations, indices=range(0, len(frames), 5)):
            region = walkers[r.index]
            if region.sum() < 50:
                continue
            ours.append(_psnr(r.image, background[r.index], region))
            base.append(_psnr(inpaint_only(frames[r.index], use[r.index]), background[r.index], region))
        out[f"psnr_{name}"] = float(np.median(ours)) if ours else None
        out[f"inpaint_{name}"] = float(np.median(base)) if base else None
    return out


def oracle_depth(clip, cams) -> np.ndarray:
    from mcfx.engines.base import FrameInputs
    from mcfx.engines.layered import LayeredEngine, plan_layers

    masks = clip.person_ids > 0
    joints = np.where(clip.joint_visible[..., None], clip.joints2d, np.nan)
    engine = LayeredEngine(plan_layers(masks, cams, [list(j) for j in joints]))
    n, h, w = masks.shape
    zeros = np.zeros((h, w), np.float32)
    return np.stack([engine.predict_frame(FrameInputs(clip.frames[i], zeros, zeros, masks[i],
                                                      np.zeros((h, w), np.int32), cams[i], index=i))
                     for i in range(n)])


def family_row(member) -> dict:
    from conftest import cached_clip

    from mcfx.pipeline import DepthOptions, rotation_solve_from_json, run_depth
    from mcfx.workspace import Workspace

    clip = cached_clip(member.config)
    row = {"name": member.name, "split": member.split, "kind": member.kind,
           "pan_deg": member.config.rotation_deg if member.kind == "rotation" else 0.0}
    with tempfile.TemporaryDirectory(prefix="bench_still_") as tmp:
        video = clip.write_video(Path(tmp) / "clip.mp4")
        t0 = time.perf_counter()
        summary = run_depth(video, Path(tmp) / "ws", DepthOptions())
        row["seconds"] = round(time.perf_counter() - t0, 1)
        ws = Workspace.existing(Path(tmp) / "ws")
        est = np.stack([ws.load_depth(i) for i in range(ws.n_frames)])
        masks = np.stack([ws.load_people_mask(i) for i in range(ws.n_frames)])
        solve = rotation_solve_from_json(ws.load_camera_json())
    row.update(engine=summary.engine, verdict=summary.verdict, focal_source=solve.focal_source,
               focal_error=solve.focal / float(clip.K[0, 0]) - 1)
    truth = clip.person_ids > 0
    inter = (masks & truth).sum()
    row["mask_iou"] = float(inter / max(1, (masks | truth).sum()))
    row.update(person_measures(est, clip.depth, clip.person_ids, masks))
    oracle = person_measures(oracle_depth(clip, solve.cameras()), clip.depth, clip.person_ids, truth)
    row.update({f"oracle_{k}": v for k, v in oracle.items()})
    walkers = (clip.person_ids > 0) & (clip.person_ids <= member.config.n_people)
    row.update(plates(clip.frames, masks, truth, walkers, clip.background, solve.cameras()[0].K, solve.rotations))
    return row


def _fmt(x, spec=".3f") -> str:
    return "-" if x is None else format(x, spec)


COLUMNS = [("verdict", None), ("focal_error", "+.2%"), ("mask_iou", ".2f"), ("nearer", ".2f"),
           ("error_median", ".3f"), ("jump_p90", ".3f"), ("oracle_nearer", ".2f"), ("oracle_error_median", ".3f"),
           ("oracle_jump_p90", ".3f"), ("psnr_own", ".1f"), ("inpaint_own", ".1f"), ("psnr_true", ".1f"),
           ("inpaint_true", ".1f")]


def print_table(rows: list[dict]) -> None:
    print("| member | split | " + " | ".join(c for c, _ in COLUMNS) + " |")
    print("|" + "---|" * (len(COLUMNS) + 2))
    for split in ("tune", "report"):
        part = [r for r in rows if r["split"] == split]
        for r in part:
            cells = [str(r[c]) if spec is None else _fmt(r.get(c), spec) for c, spec in COLUMNS]
            print(f"| {r['name']} | {split} | " + " | ".join(cells) + " |")
        for label, fn, worst_high in (("median", np.median, None), ("worst", None, True)):
            cells = []
            for c, spec in COLUMNS:
                vals = [r[c] for r in part if isinstance(r.get(c), (int, float)) and r.get(c) is not None]
                if spec is None or not vals:
                    cells.append("")
                    continue
                if fn is not None:
                    v = float(fn(vals))
                else:  # worst: the far end for each measure
                    high_bad = c in ("error_median", "jump_p90", "oracle_error_median", "oracle_jump_p90")
                    v = max(vals, key=abs) if c == "focal_error" else (max(vals) if high_bad else min(vals))
                cells.append(_fmt(v, spec))
            print(f"| **{label} ({split})** | | " + " | ".join(cells) + " |")


def family_part(size: int, members: list[int] | None) -> None:
    from mcfx.synth.family import still_family

    OUT.mkdir(exist_ok=True)
    rows = []
    with open(OUT / "still_family.jsonl", "w") as log:
        for i, member in enumerate(still_family(size)):
            if members is not None and i not in members:
                continue
            row = family_row(member)
            print(json.dumps(row), file=log, flush=True)
            print(f"{member.name}: {row['verdict']} nearer {_fmt(row['nearer'], '.2f')} "
                  f"error {_fmt(row['error_median'])} jump {_fmt(row['jump_p90'])} ({row['seconds']} s)",
                  file=sys.stderr, flush=True)
            rows.append(row)
    print_table(rows)


def _davis(name: str):
    from mcfx.video import read_frames

    folder = DATA / name
    files = sorted((folder / "Annotations").glob("*.png"))
    return folder / "JPEGImages", files


def real_part(names: list[str]) -> None:
    from mcfx.errors import McfxError
    from mcfx.pipeline import DepthOptions, run_depth
    from mcfx.workspace import Workspace

    OUT.mkdir(exist_ok=True)
    print("| clip | verdict | engine | focal px | pan span deg | person nearer | person jump p90 | s |")
    print("|---|---|---|---|---|---|---|---|")
    with open(OUT / "still_real.jsonl", "w") as log:
        for name in names:
            images, annotations = _davis(name)
            with tempfile.TemporaryDirectory(prefix="bench_still_real_") as tmp:
                t0 = time.perf_counter()
                try:
                    summary = run_depth(images, Path(tmp) / "ws", DepthOptions(fps=24.0))
                except McfxError as err:  # e.g. a solve whose attempts disagree: not a still camera either
                    print(json.dumps({"clip": name, "verdict": f"refused: {err.problem}"}), file=log, flush=True)
                    print(f"| {name} | refused: {err.problem[:120]} | - | - | - | - | - | - |", flush=True)
                    continue
                seconds = time.perf_counter() - t0
                ws = Workspace.existing(Path(tmp) / "ws")
                est = np.stack([ws.load_depth(i) for i in range(ws.n_frames)])
                masks = np.stack([ws.load_people_mask(i) for i in range(ws.n_frames)])
                doc = ws.load_camera_json()
            h, w = est.shape[1:]
            ids = np.stack([cv2.resize((cv2.imread(str(f), cv2.IMREAD_GRAYSCALE) > 127).astype(np.uint8), (w, h),
                                       interpolation=cv2.INTER_NEAREST) for f in annotations[:len(est)]])
            m = person_measures(est, None, ids, masks)
            solve = doc.get("solve", {})
            row = {"clip": name, "verdict": summary.verdict, "engine": summary.engine,
                   "focal_px": summary.focal_px, "span_deg": solve.get("rotation_span_deg"),
                   "seconds": round(seconds, 1), **m}
            print(json.dumps(row), file=log, flush=True)
            print(f"| {name} | {row['verdict']} | {row['engine']} | {_fmt(row['focal_px'], '.0f')} | "
                  f"{_fmt(row['span_deg'], '.1f')} | {_fmt(m['nearer'], '.2f')} | {_fmt(m['jump_p90'])} | "
                  f"{row['seconds']:.0f} |", flush=True)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--part", default="family,real")
    ap.add_argument("--family-size", type=int, default=12)
    ap.add_argument("--members", default=None, help="comma-separated member indices (default: all)")
    ap.add_argument("--real", default="breakdance,rollerblade,swing")
    args = ap.parse_args()
    parts = set(args.part.split(","))
    if "family" in parts:
        family_part(args.family_size, [int(x) for x in args.members.split(",")] if args.members else None)
    if "real" in parts:
        real_part(args.real.split(","))


if __name__ == "__main__":
    main()
