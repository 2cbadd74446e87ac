"""People found, and depth edges where the image edges are (issue 12): per-person recall, mask IoU and
boundary F-measure, the depth error by region (halos around people), and remove-people clean plates, on a
generated family and on the DAVIS clips.

    python benchmarks/bench_people_edges.py [--part family,davis] [--family-size 10] [--members 0,1]
                                            [--davis hike,lucia] [--keep DIR]

Part "family" (`mcfx.synth.family.people_family`: hand-held cameras travelling 0.6-1.5 m, 2-4 people of
0.6-1.15 x adult height, walking and frozen, rooms 5-8 x 5.5-11 m, lenses 45-80 deg, contact shadows and a
foreground object on some, sensor noise): each member is written to a video and run through the real
`mcfx depth` pipeline (`run_depth`, `DepthOptions()`: its own camera solve, people masks and engine), then
the final workspace (`people/`, `depth/`, `parallax/`) is compared with the clip's ground truth.
- Recall per person: in every frame where the person's true pixels are taller than 40 px (row span), the
  fraction of them inside the predicted people mask. Per person: the share of those frames with recall
  >= 0.9 and the median recall; the clip's columns give the worst person (the lowest share), `pf>=0.9` the
  share over all (person, frame) pairs and `ok people` how many people reach >= 0.9 in >= 95 % of frames.
- Mask IoU of all people together (mean over frames with a person in the truth or the prediction) and
  precision (predicted person pixels that are a true person, pooled over the clip).
- Boundary F at 2 px (DAVIS style): the boundary pixels of each mask (the mask minus its 3x3 erosion); a
  predicted boundary pixel is right when a true one lies within 2 px (Euclidean), and vice versa for recall;
  F = 2PR / (P + R) per frame (1 when both masks are empty, 0 when one is), mean over frames.
- Depth by region, one scale per clip (median over all pixels of all frames of log(true) - log(est)), then
  |log error| median and p90 in a partition of the pixels: `band` static pixels within 7 px of a true person,
  `covered` the other static pixels where the workspace's parallax has depth (`parallax/%05d.npz` depth > 0),
  `uncovered` the remaining static pixels, `people` true person pixels (share = the region's part of all
  pixels). si-full and si-hum: `mcfx.metrics.clip_metrics` with the true person masks (the project's and
  the paper's definitions; frames without people count as the official code counts them).
- remove-people on every 10th frame with >= 50 pixels of walking people: `mcfx.effects.remove_people.remove_people`
  called as `mcfx remove-people` calls it by default (working-resolution frames decoded from the video, the
  workspace's depth and cameras, registered frames as sources, default RemovePeopleParams, the default choice
  of whom to remove: those who move when some stand still, `chosen_tracks`, and `keep_unseen_people`), so
  people standing still stay as filmed and the score is the PSNR in the true pixels of the walking people
  against the clip's true background (`rp own`, mean over frames); `rp true` the same with the true masks
  (walkers removed, everyone kept out of the sources: the fill alone); `inpaint` cv2.inpaint (Telea) given
  the walkers' true masks; `from frames` the share of hole pixels filled from other frames; `ring change`
  how much the own run moved the PSNR of the background within 16 px of people (a hole grown onto the
  background, a bad fill there: negative); `rp all` everyone in the own masks removed and inpainted where
  unseen, scored in every true person's pixels (the measure of rows before session 11); `floor` the PSNR
  of the decoded frame itself against the true background on pixels farther than 16 px from people (the
  video codec's and the sensor noise's share: what a perfect copy of other frames would score).
- insert behind people: the gift box (`examples/meshes/gift_box.glb`, 0.15 x its distance, no shadow) anchored
  on the background behind a walker (the wall point behind the torso of the walker at their largest, taken
  at the workspace's depth in the frame farthest from that one where no person covers it, as `mcfx insert
  --at F:X,Y` does) and composited into every frame; `insert` the share of changed pixels that lie on true
  person pixels (the issue's <= 2 %), with the workspace's depth and cameras and with the true ones. Without an OpenGL
  context these columns are skipped and the reason printed.
Rows are split into "tune" and "report" members, each ending with median / worst.

Part "davis": the DAVIS 2016 clips in ../shared/data/davis2016 (annotation = the main person only) through
`run_depth(JPEGImages, ws, DepthOptions(fps=24.0))`; mean over frames of the final masks' IoU "main"
(predicted regions that touch the annotated person, `bench_people.iou_main`) and plain IoU, with the
camera verdict and engine (a clip the parallax solve refuses gets the rotation solve and the layered
engine; its masks are measured all the same).

Raw rows go to benchmarks/out/people_edges_<part>.jsonl; `--keep DIR` keeps each clip's video and workspace
under DIR/<member or clip>/ (default: a temporary folder, deleted); `--reuse DIR` scores the family
workspaces such a run left again without running the pipeline (changes to remove-people or the measures),
and runs `run_depth` again on the kept DAVIS workspaces, so that only the stages whose parameters changed
are recomputed (a change to the final people pass: cameras and parallax stay as they were). Each member
takes one pipeline run (1-3 min on two cores) plus the clip's generation (cached under tests/.cache) and
the clean plates.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import sys
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
sys.path.insert(0, str(Path(__file__).resolve().parent))

OUT = Path(__file__).resolve().parent / "out"
DAVIS = Path(__file__).resolve().parents[2] / "shared" / "data" / "davis2016"
MIN_HEIGHT = 40  # px: a person counts in a frame when taller than this
RECALL_OK = 0.9
FRAMES_OK = 0.95
BOUNDARY_PX = 2.0
BAND_PX = 7.0
PLATE_STEP = 10
RING_PX = 16  # the background next to people that a plate must not spoil
REGIONS = ("covered", "uncovered", "band", "people")


# ------------------------------------------------------------------------------------------ measures


def person_recall(pred: np.ndarray, ids: np.ndarray, moving: np.ndarray | None = None) -> list[dict]:
    """Per true person (ids (N, H, W), 0 = none): frames counted (taller than MIN_HEIGHT), share of them
    with recall >= RECALL_OK, median recall, median height."""
    out = []
    for person in range(1, int(ids.max()) + 1):
        recalls, heights = [], []
        for i in range(len(ids)):
            mine = ids[i] == person
            rows = np.flatnonzero(mine.any(axis=1))
            if rows.size == 0 or rows[-1] - rows[0] + 1 <= MIN_HEIGHT:
                continue
            heights.append(int(rows[-1] - rows[0] + 1))
            recalls.append(float(np.count_nonzero(pred[i] & mine) / np.count_nonzero(mine)))
        r = np.asarray(recalls)
        out.append({"id": person, "moving": None if moving is None else bool(moving[person - 1]),
                    "frames": int(r.size), "height_px": float(np.median(heights)) if heights else 0.0,
                    "share_ok": float((r >= RECALL_OK).mean()) if r.size else None,
                    "median_recall": float(np.median(r)) if r.size else None, "recalls": recalls})
    return out


def boundary(mask: np.ndarray) -> np.ndarray:
    m = mask.astype(np.uint8)
    return (m - cv2.erode(m, np.ones((3, 3), np.uint8))).astype(bool)


def boundary_f(pred: np.ndarray, gt: np.ndarray, tol: float = BOUNDARY_PX) -> float:
    """DAVIS-style boundary F-measure of one frame at `tol` px (Euclidean)."""
    bp, bg = boundary(pred), boundary(gt)
    if not bp.any() and not bg.any():
        return 1.0
    if not bp.any() or not bg.any():
        return 0.0
    def near(b: np.ndarray) -> np.ndarray:
        return cv2.distanceTransform((~b).astype(np.uint8), cv2.DIST_L2, cv2.DIST_MASK_PRECISE) <= tol

    precision = np.count_nonzero(bp & near(bg)) / np.count_nonzero(bp)
    recall = np.count_nonzero(bg & near(bp)) / np.count_nonzero(bg)
    return 0.0 if precision + recall == 0 else float(2 * precision * recall / (precision + recall))


def mask_measures(pred: np.ndarray, truth: np.ndarray) -> dict:
    ious, bfs = [], []
    for p, g in zip(pred, truth):
        union = np.count_nonzero(p | g)
        if union == 0:
            continue
        ious.append(np.count_nonzero(p & g) / union)
        bfs.append(boundary_f(p, g))
    n_pred = np.count_nonzero(pred)
    return {"iou": float(np.mean(ious)) if ious else None,
            "precision": float(np.count_nonzero(pred & truth) / n_pred) if n_pred else None,
            "recall_px": float(np.count_nonzero(pred & truth) / max(1, np.count_nonzero(truth))),
            "boundary_f": float(np.mean(bfs)) if bfs else None}


def depth_regions(est: np.ndarray, gt: np.ndarray, truth: np.ndarray, covered: np.ndarray) -> dict:
    """|log error| after one scale per clip, median / p90 / share per region (see the module docstring)."""
    from mcfx.metrics import clip_metrics

    valid = np.isfinite(gt) & (gt > 1e-8) & np.isfinite(est) & (est > 0)
    scale = float(np.median(np.log(gt[valid]) - np.log(est[valid])))
    err = np.abs(np.log(np.where(valid, est, 1.0)) + scale - np.log(np.where(valid, gt, 1.0)))
    band = np.stack([cv2.distanceTransform((~t).astype(np.uint8), cv2.DIST_L2, cv2.DIST_MASK_PRECISE) <= BAND_PX
                     for t in truth]) & ~truth
    regions = {"people": truth, "band": band, "covered": ~truth & ~band & covered,
               "uncovered": ~truth & ~band & ~covered}
    out = {"log_scale": scale}
    for name, region in regions.items():
        e = err[region & valid]
        out[f"{name}_share"] = float(region.mean())
        out[f"{name}_median"] = float(np.median(e)) if e.size else None
        out[f"{name}_p90"] = float(np.percentile(e, 90)) if e.size else None
    m = clip_metrics(list(est), list(gt), list(truth))
    out.update(si_full=m.si_full, si_hum=m.si_hum)
    return out


def _psnr(a: np.ndarray, b: np.ndarray, region: np.ndarray) -> float:
    err = float(((a.astype(np.float64) - b.astype(np.float64))[region] ** 2).mean())
    return float("inf") if err == 0 else float(10 * np.log10(255.0 ** 2 / err))


def plates(ws, frames: np.ndarray, masks: np.ndarray, ids: np.ndarray, moving: np.ndarray,
           background: np.ndarray) -> dict:
    """Clean plates as `mcfx remove-people` makes them (see the module docstring)."""
    from mcfx.cli.remove_people import _tracks_or_fail, chosen_tracks
    from mcfx.effects.remove_people import inpaint_only, keep_unseen_people, remove_people, select_people
    from mcfx.pipeline import rotation_solve_from_json, still_verdict

    truth = ids > 0
    walkers = np.isin(ids, np.flatnonzero(moving) + 1)
    targets = [t for t in range(0, len(frames), PLATE_STEP) if np.count_nonzero(walkers[t]) >= 50]
    out = {"plate_frames": len(targets)}
    out["inpaint_true"] = float(np.mean([_psnr(inpaint_only(frames[t], walkers[t]), background[t], walkers[t])
                                         for t in targets])) if targets else None
    # what copying the decoded video perfectly would score: the codec's and the noise's error on the
    # background far from people
    far = [cv2.distanceTransform((~truth[t]).astype(np.uint8), cv2.DIST_L2, 3) > RING_PX for t in targets]
    out["floor"] = float(np.mean([_psnr(frames[t], background[t], f) for t, f in zip(targets, far)])) if targets else None
    doc = ws.load_camera_json()
    depths = [ws.load_depth(i) for i in range(ws.n_frames)]
    chosen = chosen_tracks(ws, ())  # the CLI's default: the people who move when some stand still
    own_holes = None if chosen is None else [select_people(_tracks_or_fail(ws, i), chosen)
                                             for i in range(ws.n_frames)]
    renderer = None
    try:
        if still_verdict(doc):  # a pan or a tripod shot: the CLI fills through the homographies
            from mcfx.effects.plate_rotation import remove_people_rotation

            pan = rotation_solve_from_json(doc)
            run = lambda m, holes, missed: remove_people_rotation(frames, m, pan.cameras()[0].K,  # noqa: E731
                                                                  pan.rotations, indices=targets, holes=holes)
        else:
            from mcfx.render import Renderer, create_context

            try:
                renderer = Renderer(create_context())
            except Exception as err:  # no OpenGL here: skip only these columns
                out["plate_error"] = f"no renderer: {type(err).__name__}: {err}"
                return out
            cams = ws.load_cameras()
            registered = [bool(f.get("registered", True)) for f in doc["frames"]]
            run = lambda m, holes, missed: remove_people(renderer, frames, depths, cams, m,  # noqa: E731
                                                         indices=targets, usable_sources=registered, holes=holes,
                                                         remove_missed=missed)
        # own: the CLI's default run; true: the true masks (walkers removed, everyone kept out of the
        # sources), the fill alone; all: everyone in the own masks removed, scored on every true person
        # (the true masks miss nobody: no search for missed people there)
        for label, use, holes, missed, region, keep in (("own", masks, own_holes, True, walkers, True),
                                                        ("true", truth, walkers, False, walkers, True),
                                                        ("all", masks, None, True, truth, False)):
            results = [keep_unseen_people(r, frames[r.index]) if keep else r for r in run(use, holes, missed)]
            out[f"rp_{label}"] = float(np.mean([_psnr(r.image, background[r.index], region[r.index])
                                                for r in results])) if results else None
            hole = sum(r.hole_pixels for r in results)
            out[f"from_frames_{label}"] = sum(r.filled_from_frames for r in results) / hole if hole else None
            if label == "own" and results:
                # what the plate did to the background next to people (a hole grown too far, a bad fill)
                before, after = [], []
                for r in results:
                    near = (cv2.distanceTransform((~truth[r.index]).astype(np.uint8), cv2.DIST_L2, 3)
                            <= RING_PX) & ~truth[r.index]
                    before.append(_psnr(frames[r.index], background[r.index], near))
                    after.append(_psnr(r.image, background[r.index], near))
                out["ring_change"] = float(np.mean(after) - np.mean(before))
    finally:
        if renderer is not None:
            renderer.release()
    return out


INSERT_MESH = Path(__file__).resolve().parents[1] / "examples" / "meshes" / "gift_box.glb"


def insert_behind_people(ws, frames: np.ndarray, clip) -> dict:
    """`mcfx insert` of the gift box on the background behind a walker: its share of changed pixels that
    fall on true person pixels, with the workspace's depth and cameras (`insert own`) and with the true
    ones (`insert true`: the object's own overlap with people, e.g. where it stands in front of someone)."""
    from mcfx.effects.insert import anchor_from_depth, camera_up, insert_object, load_mesh, place_object
    from mcfx.export import upsample_depth
    from mcfx.geometry import project, transform_points
    from mcfx.render import Renderer, create_context

    ids, moving = clip.person_ids, clip.person_moving
    walkers = [p + 1 for p in range(len(moving)) if moving[p]]
    if not walkers:
        return {}
    # the walker at their largest, the wall behind their torso; then a frame where that wall point is free
    t0, person = max(((t, k) for t in range(len(ids)) for k in walkers), key=lambda tk: (ids[tk[0]] == tk[1]).sum())
    ys, xs = np.nonzero(ids[t0] == person)
    v, u = int(np.median(ys)), int(np.median(xs))
    true_cams = clip.cameras
    z = float(clip.background_depth[t0][v, u])
    point = transform_points(true_cams[t0].cam_to_world, np.linalg.solve(true_cams[t0].K, [u, v, 1.0]) * z)
    h, w = ids.shape[1:]
    free = []
    for t in range(len(ids)):
        uv, zz = project(transform_points(true_cams[t].world_to_cam, point[None]), true_cams[t].K)
        x, y = np.round(uv[0]).astype(int)
        if zz[0] > 0 and 8 <= x < w - 8 and 8 <= y < h - 8 and not (ids[t][y - 4:y + 5, x - 4:x + 5] > 0).any():
            free.append((abs(t - t0), t, float(uv[0, 0]), float(uv[0, 1])))
    if not free:
        return {"insert_note": "the wall behind the walker is never free"}
    _, t1, x1, y1 = max(free)
    mesh = load_mesh(INSERT_MESH)
    truth = ids > 0
    out = {}
    renderer = Renderer(create_context())
    try:
        for label, cams, depths in (("own", ws.load_cameras(), [ws.load_depth(i) for i in range(ws.n_frames)]),
                                    ("true", true_cams, list(clip.depth))):
            anchor = anchor_from_depth(depths[t1], cams[t1], x1, y1)
            up = np.mean([camera_up(c) for c in cams], axis=0)
            size = 0.15 * float(np.linalg.norm(anchor - cams[t1].center))
            placement = place_object(mesh, anchor, up, cams[t1].center - anchor, size)
            changed = inside = 0
            for i, image in enumerate(insert_object(renderer, frames, depths, cams, mesh, placement, None,
                                                    depth_upsample=upsample_depth)):
                diff = (image != frames[i]).any(-1)
                changed += int(diff.sum())
                inside += int((diff & truth[i]).sum())
            out[f"insert_{label}"] = inside / changed if changed else None
            out[f"insert_changed_{label}"] = changed
    finally:
        renderer.release()
    return out


# ------------------------------------------------------------------------------------------ parts


def _work_dir(keep: Path | None, name: str, prefix: str):
    """A folder for one clip's video and workspace: DIR/name kept (emptied first), else a temporary one."""
    import shutil

    if keep is None:
        return tempfile.TemporaryDirectory(prefix=prefix)
    folder = Path(keep) / name
    shutil.rmtree(folder, ignore_errors=True)
    folder.mkdir(parents=True)
    return contextlib.nullcontext(str(folder))


def family_row(member, keep: Path | None = None, reuse: Path | None = None) -> dict:
    from conftest import cached_clip

    from mcfx.errors import McfxError
    from mcfx.pipeline import DepthOptions, run_depth
    from mcfx.workspace import Workspace

    t0 = time.perf_counter()
    clip = cached_clip(member.config)
    cfg = member.config
    row = {"name": member.name, "split": member.split, "walkers": cfg.n_people, "frozen": cfg.static_people,
           "person_scale": cfg.person_scale, "travel_m": cfg.camera_travel,
           "generate_s": round(time.perf_counter() - t0, 1)}
    truth = clip.person_ids > 0

    reused = None if reuse is None else Path(reuse) / member.name
    if reused is not None and not (reused / "ws" / "depth").is_dir():
        raise SystemExit(f"--reuse {reuse}: no workspace {reused / 'ws'}; run with --keep {reuse} first")
    with (_work_dir(keep, member.name, "bench_people_edges_") if reused is None
          else contextlib.nullcontext(str(reused))) as tmp:
        if reused is None:
            video = clip.write_video(Path(tmp) / "clip.mp4")
            t0 = time.perf_counter()
            try:
                summary = run_depth(video, Path(tmp) / "ws", DepthOptions())
            except McfxError as err:
                row.update(verdict=f"refused: {err.problem}", seconds=round(time.perf_counter() - t0, 1))
                return row
            row.update(seconds=round(time.perf_counter() - t0, 1), verdict=summary.verdict,
                       engine=summary.engine, parallax_coverage=summary.parallax_coverage)
        else:
            row.update(verdict="reused")
        ws = Workspace.existing(Path(tmp) / "ws")
        n = ws.n_frames
        masks = np.stack([ws.load_people_mask(i) for i in range(n)])
        est = np.stack([ws.load_depth(i) for i in range(n)])
        covered = np.stack([ws.load_parallax(i)["depth"] > 0 if ws.parallax_path(i).exists()
                            else np.zeros(masks.shape[1:], bool) for i in range(n)])
        if masks.shape != truth.shape:
            raise RuntimeError(f"workspace masks {masks.shape} do not match the clip {truth.shape}")
        people = person_recall(masks, clip.person_ids, clip.person_moving)
        counted = [p for p in people if p["frames"]]
        all_r = np.concatenate([p["recalls"] for p in counted]) if counted else np.zeros(0)
        worst = min(counted, key=lambda p: (p["share_ok"], p["median_recall"]), default=None)
        row.update(people=[{k: v for k, v in p.items() if k != "recalls"} for p in people],
                   worst_share_ok=worst["share_ok"] if worst else None,
                   worst_median_recall=worst["median_recall"] if worst else None,
                   worst_person=(f"p{worst['id']} {'walking' if worst['moving'] else 'frozen'} "
                                 f"{worst['height_px']:.0f}px: {worst['share_ok']:.2f} / "
                                 f"{worst['median_recall']:.2f}") if worst else "-",
                   min_median_recall=min((p["median_recall"] for p in counted), default=None),
                   pf_ok=float((all_r >= RECALL_OK).mean()) if all_r.size else None,
                   ok_people=f"{sum(p['share_ok'] >= FRAMES_OK for p in counted)}/{len(counted)}")
        row.update(mask_measures(masks, truth))
        row.update(depth_regions(est, clip.depth, truth, covered))
        t1 = time.perf_counter()
        frames = np.asarray(ws.frames())  # decoded once for the plates and the insert
        row.update(plates(ws, frames, masks, clip.person_ids, clip.person_moving, clip.background))
        row.update(insert_behind_people(ws, frames, clip))
        row["plates_s"] = round(time.perf_counter() - t1, 1)
    return row


def _fmt(x, spec=".3f") -> str:
    if x is None or (isinstance(x, float) and not np.isfinite(x)):
        return "-"
    return x if isinstance(x, str) else format(x, spec)


# (key, header, format, which end is worse: "low", "high" or None for no summary)
MASK_COLUMNS = [("people_desc", "people", None, None), ("verdict", "verdict", None, None),
                ("worst_share_ok", "worst person: frames >= 0.9", ".2f", "low"),
                ("min_median_recall", "lowest median recall", ".2f", "low"),
                ("pf_ok", "pf>=0.9", ".2f", "low"), ("ok_people", "ok people", None, None),
                ("worst_person", "worst person (share / median)", None, None),
                ("iou", "IoU", ".3f", "low"), ("precision", "precision", ".3f", "low"),
                ("boundary_f", "BF@2px", ".3f", "low"), ("seconds", "s", ".0f", "high")]
DEPTH_COLUMNS = [(f"{r}_{s}", f"{r} {s}", ".3f", "high") for r in REGIONS for s in ("median", "p90")] + [
    ("band_share", "band share", ".1%", None), ("covered_share", "covered share", ".1%", None),
    ("si_full", "si-full", ".3f", "high"), ("si_hum", "si-hum", ".3f", "high")]
PLATE_COLUMNS = [("rp_own", "rp own (dB)", ".1f", "low"), ("rp_true", "rp true masks (dB)", ".1f", "low"),
                 ("inpaint_true", "cv2.inpaint true masks (dB)", ".1f", "low"),
                 ("rp_gain", "rp own - inpaint (dB)", "+.1f", "low"),
                 ("from_frames_own", "from frames (own)", ".0%", "low"),
                 ("ring_change", f"ring {RING_PX} px change (dB)", "+.2f", "low"),
                 ("rp_all", "rp all removed (dB)", ".1f", "low"),
                 ("floor", "decoded frame vs background (dB)", ".1f", "low"),
                 ("insert_own", "insert: changed px on people", ".1%", "high"),
                 ("insert_true", "... true depth", ".1%", "high"), ("plate_error", "note", None, None)]


def print_table(title: str, rows: list[dict], columns) -> None:
    print(f"\n**{title}**\n")
    print("| member | split | " + " | ".join(h for _, h, _, _ in columns) + " |")
    print("|" + "---|" * (len(columns) + 2))
    for split in ("tune", "report"):
        part = [r for r in rows if r["split"] == split]
        if not part:
            continue
        for r in part:
            cells = [str(r.get(k, "")) if spec is None else _fmt(r.get(k), spec) for k, _, spec, _ in columns]
            print(f"| {r['name']} | {split} | " + " | ".join(cells) + " |")
        for label in ("median", "worst"):
            cells = []
            for k, _, spec, bad in columns:
                vals = [r[k] for r in part if isinstance(r.get(k), (int, float)) and np.isfinite(r[k])]
                if spec is None or bad is None or not vals:
                    cells.append("")
                    continue
                v = float(np.median(vals)) if label == "median" else (max(vals) if bad == "high" else min(vals))
                cells.append(_fmt(v, spec))
            print(f"| **{label} ({split})** | | " + " | ".join(cells) + " |")


def family_part(size: int, members: list[int] | None, keep: Path | None = None, reuse: Path | None = None) -> None:
    from mcfx.synth.family import people_family

    OUT.mkdir(exist_ok=True)
    rows = []
    with open(OUT / "people_edges_family.jsonl", "w") as log:
        for i, member in enumerate(people_family(size)):
            if members is not None and i not in members:
                continue
            row = family_row(member, keep, reuse)
            row["people_desc"] = f"{row['walkers']}+{row['frozen']} x{row['person_scale']:.2f}"
            if row.get("rp_own") is not None and row.get("inpaint_true") is not None:
                row["rp_gain"] = row["rp_own"] - row["inpaint_true"]
            print(json.dumps(row), file=log, flush=True)
            print(f"{member.name}: {row['verdict']}, worst person {row.get('worst_person')}, IoU "
                  f"{_fmt(row.get('iou'))}, BF {_fmt(row.get('boundary_f'))}, band p90 {_fmt(row.get('band_p90'))}, "
                  f"rp own {_fmt(row.get('rp_own'), '.1f')} dB ({row.get('seconds', '-')} s pipeline, "
                  f"{row.get('plates_s', 0)} s plates)", file=sys.stderr, flush=True)
            rows.append(row)
    print_table("Masks: per-person recall (people taller than 40 px), IoU, boundary F", rows, MASK_COLUMNS)
    print_table("Depth: |log error| by region (one scale per clip), si-full, si-hum", rows, DEPTH_COLUMNS)
    print_table(f"remove-people, every {PLATE_STEP}th frame: PSNR in true person pixels vs the true background",
                rows, PLATE_COLUMNS)
    notes = {r.get("plate_error") for r in rows if r.get("plate_error")}
    for note in notes:
        print(f"\nremove-people columns skipped: {note}")


def davis_part(names: list[str], keep: Path | None = None, reuse: Path | None = None) -> None:
    from bench_people import iou, iou_main

    from mcfx.errors import McfxError
    from mcfx.pipeline import DepthOptions, run_depth, still_verdict
    from mcfx.workspace import Workspace

    OUT.mkdir(exist_ok=True)
    rows = []
    with open(OUT / "people_edges_davis.jsonl", "w") as log:
        for name in names:
            folder = DAVIS / name
            if not (folder / "JPEGImages").is_dir():
                print(f"{name}: no {folder}/JPEGImages, skipped", file=sys.stderr)
                continue
            row = {"clip": name}
            if reuse is not None and not (Path(reuse) / name / "ws").is_dir():
                raise SystemExit(f"--reuse {reuse}: no workspace {Path(reuse) / name / 'ws'}; run with --keep first")
            with (_work_dir(keep, name, "bench_people_edges_davis_") if reuse is None
                  else contextlib.nullcontext(str(Path(reuse) / name))) as tmp:
                t0 = time.perf_counter()
                try:
                    summary = run_depth(folder / "JPEGImages", Path(tmp) / "ws", DepthOptions(fps=24.0))
                except McfxError as err:
                    row.update(verdict=f"refused: {err.problem}", seconds=round(time.perf_counter() - t0, 1))
                    rows.append(row)
                    print(json.dumps(row), file=log, flush=True)
                    continue
                row.update(verdict=summary.verdict, engine=summary.engine,
                           seconds=round(time.perf_counter() - t0, 1))
                ws = Workspace.existing(Path(tmp) / "ws")
                row["still"] = still_verdict(ws.load_camera_json())
                w, h = ws.working_size
                files = sorted((folder / "JPEGImages").glob("*.jpg"))[:ws.n_frames]
                main_ious, all_ious = [], []
                for i, f in enumerate(files):
                    ann = cv2.imread(str(folder / "Annotations" / (f.stem + ".png")), cv2.IMREAD_GRAYSCALE)
                    gt = cv2.resize(ann, (w, h), interpolation=cv2.INTER_NEAREST) > 127
                    pred = ws.load_people_mask(i)
                    main_ious.append(iou_main(pred, gt))
                    all_ious.append(iou(pred, gt))
                row.update(frames=len(files), iou_main=float(np.mean(main_ious)), iou_all=float(np.mean(all_ious)))
            print(json.dumps(row), file=log, flush=True)
            print(f"{name}: {row['verdict']} IoU main {row['iou_main']:.3f} all {row['iou_all']:.3f} "
                  f"({row['seconds']} s)", file=sys.stderr, flush=True)
            rows.append(row)
    print("\n**DAVIS: final people masks vs the annotation (main person)**\n")
    print("| clip | verdict | engine | frames | IoU main | IoU all | s |")
    print("|---|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['clip']} | {r['verdict']} | {r.get('engine', '-')} | {r.get('frames', '-')} | "
              f"{_fmt(r.get('iou_main'))} | {_fmt(r.get('iou_all'))} | {_fmt(r.get('seconds'), '.0f')} |")
    done = [r for r in rows if r.get("iou_main") is not None]
    moving = [r for r in done if not r["still"]]
    for label, sel in (("mean, parallax-solved (moving camera)", moving), ("mean, all", done)):
        if sel:
            clips = f"{len(sel)} clip" + ("s" if len(sel) > 1 else "")
            print(f"| **{label}** | | | {clips} | {np.mean([r['iou_main'] for r in sel]):.3f} | "
                  f"{np.mean([r['iou_all'] for r in sel]):.3f} | |")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--part", default="family,davis")
    ap.add_argument("--family-size", type=int, default=10)
    ap.add_argument("--members", default=None, help="comma-separated member indices (default: all)")
    ap.add_argument("--davis", default=None,
                    help="comma-separated DAVIS clips (folders of ../shared/data/davis2016; default: all there)")
    ap.add_argument("--keep", type=Path, default=None, help="keep videos and workspaces under this folder")
    ap.add_argument("--reuse", type=Path, default=None,
                    help="score the family workspaces a --keep run left in this folder again, without re-running "
                         "the pipeline (for changes to the measures or to remove-people only); the DAVIS ones are "
                         "run again, only their stages whose parameters changed recomputed")
    args = ap.parse_args()
    parts = set(args.part.split(","))
    if "family" in parts:
        family_part(args.family_size, [int(x) for x in args.members.split(",")] if args.members else None, args.keep,
                    args.reuse)
    if "davis" in parts:
        names = (args.davis.split(",") if args.davis else
                 sorted(p.name for p in DAVIS.iterdir() if (p / "JPEGImages").is_dir()) if DAVIS.is_dir() else [])
        davis_part([n for n in names if n], args.keep, args.reuse)


if __name__ == "__main__":
    main()
