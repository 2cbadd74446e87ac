"""Camera solve: verdicts over a wide generated family and the real clips; time vs a plain COLMAP run.

    python benchmarks/bench_cameras.py [--part speed,family,real] [--frames 60] [--family-size 36]

Part "family" (`mcfx.synth.camera_family`: rooms 5-8 x 5-11 m, fov 40-90 deg, plaster or mural back walls,
pans, static cameras and 0-1.5 m of travel, shake on and off): every member is solved with the rotation
gate switched off, so each row shows what the solve would deliver, then the default gate
(`cameras._refuse_without_parallax`, a pure function of the pre-check numbers) is applied: the verdict
column is exactly what `mcfx cameras` says. Camera-centre error after a similarity alignment to ground
truth, % of the path. Rows are split into the members thresholds were chosen on ("tune") and the others
("report"); each part ends with median / worst. Part "real": the clips in ../shared/data with their
annotation masks (bedroom without). Raw rows also go to benchmarks/out/cameras_<part>.jsonl.

Part "speed" (one generated clip):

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


OUT = Path(__file__).resolve().parent / "out"
REAL_CLIPS = ("lucia", "parkour", "hike", "dance-twirl", "breakdance", "rollerblade", "dance-jump", "swing",
              "stroller", "bedroom")


def _solve_row(frames: np.ndarray, masks, fps: float, gt_centres=None, gt_focal=None) -> dict:
    """Solve with the rotation gate off, then apply the default gate to the pre-check numbers."""
    from mcfx.errors import McfxError

    defaults = C.SolveOptions()
    ungated = dataclasses.replace(defaults, rotation_ratio=0.0)
    row: dict = {}
    t0 = time.perf_counter()
    try:
        solve = C.solve_cameras(frames, masks, fps=fps, options=ungated)
        d = solve.diagnostics
        row.update(solved=True, verdict=d.verdict, focal=d.focal, tri=d.median_tri_angle_deg,
                   registered=int(solve.registered.sum()), warnings=list(d.warnings),
                   parallax=dataclasses.asdict(d.parallax), attempt=d.chosen_attempt, agreement=d.agreement)
        if gt_centres is not None:
            est = np.array([c.center for c in solve.cameras])
            row["centre_error_mean"], row["centre_error_max"] = centre_error(est, gt_centres)
        try:
            C._refuse_without_parallax(d.parallax, defaults)
        except McfxError as gate:
            row.update(verdict="refused", reason=gate.problem)
    except McfxError as err:
        p = getattr(err, "parallax", None)
        row.update(solved=False, verdict="refused", reason=err.problem,
                   parallax=dataclasses.asdict(p) if p is not None else None)
        if p is not None:
            try:
                C._refuse_without_parallax(p, defaults)
            except McfxError as gate:
                row["reason"] = gate.problem
    row["seconds"] = time.perf_counter() - t0
    if gt_focal is not None:
        row["gt_focal"] = float(gt_focal)
    return row


def _reason(row: dict) -> str:
    r = row.get("reason", "")
    for key, short in (("only rotates", "rotation only"), ("does not move", "static"),
                       ("translates too little", "low parallax"), ("camera solve failed", "solve failed")):
        if key in r:
            return short
    return r[:40]


def _fmt(x, spec=".2f") -> str:
    return "–" if x is None or (isinstance(x, float) and not np.isfinite(x)) else format(x, spec)


def family_part(size: int, pivot_pans: int, kinds: set[str] | None, append: bool) -> None:
    import json

    from conftest import cached_clip
    from mcfx.synth import camera_family

    OUT.mkdir(exist_ok=True)
    rows = []
    path = OUT / "cameras_family.jsonl"
    if append and path.exists():  # earlier rows (other kinds), so that the table covers the whole family
        rows = [json.loads(line) for line in path.read_text().splitlines() if line.strip()]
        rows = [r for r in rows if kinds is None or r["kind"] not in kinds]
    with open(path, "w") as log_file:
        for r in rows:
            log_file.write(json.dumps(r, default=float) + "\n")
        for m in camera_family(size, pivot_pans=pivot_pans):
            if kinds is not None and m.kind not in kinds:
                continue
            clip = cached_clip(m.config)
            row = {"name": m.name, "split": m.split, "kind": m.kind, "travel_m": m.travel_m,
                   **_solve_row(clip.frames, clip.person_ids > 0, clip.fps,
                                np.array([c.center for c in clip.cameras]), clip.K[0, 0])}
            rows.append(row)
            log_file.write(json.dumps(row, default=float) + "\n")
            log_file.flush()
            print(f"{m.name}: {row['verdict']} {_reason(row)} err {_fmt(row.get('centre_error_mean'))} "
                  f"ratio {_fmt((row.get('parallax') or {}).get('rotation_ratio'), '.1f')} {row['seconds']:.0f}s",
                  file=sys.stderr, flush=True)
    print("\n### Generated family: verdict vs ground truth\n")
    print("| clip | split | kind | travel (m) | rotation ratio | tri. angle | verdict | focal / GT (px) "
          "| centre error mean / max (% path) | s |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for r in sorted(rows, key=lambda r: (r["split"], r["kind"], r["travel_m"])):
        ratio = (r.get("parallax") or {}).get("rotation_ratio")
        err = (f"{_fmt(r.get('centre_error_mean'))} / {_fmt(r.get('centre_error_max'))}"
               if r.get("solved") else "–")
        verdict = r["verdict"] + (f" ({_reason(r)})" if r["verdict"] == "refused" else "")
        focal = f"{_fmt(r.get('focal'), '.0f')} / {r['gt_focal']:.0f}"
        print(f"| {r['name']} | {r['split']} | {r['kind']} | {r['travel_m']:.2f} | {_fmt(ratio, '.1f')} | "
              f"{_fmt(r.get('tri'), '.1f')} | {verdict} | {focal} | {err} | {r['seconds']:.0f} |")
    print("\n| split | group | clips | delivered | refused | centre error of delivered: median / worst (% path) "
          "| focal error of delivered: median / worst (%) |")
    print("|---|---|---|---|---|---|---|")
    for split in ("tune", "report"):
        groups = {"travel >= 0.5 m": lambda r: r["kind"] == "translating" and r["travel_m"] >= 0.5,
                  "travel < 0.5 m": lambda r: r["kind"] == "translating" and r["travel_m"] < 0.5,
                  "rotation / static": lambda r: r["kind"] in ("rotation", "static"),
                  "pivot pans (body turns)": lambda r: r["kind"] == "pivot"}
        for group, keep in groups.items():
            sel = [r for r in rows if r["split"] == split and keep(r)]
            delivered = [r for r in sel if r["verdict"] != "refused"]
            errs = [r["centre_error_mean"] for r in delivered]
            ferrs = [abs(r["focal"] / r["gt_focal"] - 1) * 100 for r in delivered]
            grades = ", ".join(f"{sum(r['verdict'] == v for r in delivered)} {v}" for v in C.VERDICTS
                               if any(r["verdict"] == v for r in delivered))
            print(f"| {split} | {group} | {len(sel)} | {len(delivered)}" + (f" ({grades})" if grades else "")
                  + f" | {len(sel) - len(delivered)} | "
                  + (f"{np.median(errs):.2f} / {np.max(errs):.2f} | {np.median(ferrs):.1f} / {np.max(ferrs):.1f}"
                     if errs else "– | –") + " |")


def _load_real(name: str):
    shared = Path(__file__).resolve().parents[2] / "shared" / "data"
    if name == "bedroom":
        files, masks_dir = sorted((shared / "sam2_bedroom" / "frames").glob("*.jpg")), None
    else:
        files = sorted((shared / "davis2016" / name / "JPEGImages").glob("*.jpg"))
        masks_dir = shared / "davis2016" / name / "Annotations"
    if not files:
        return None, None
    frames = np.stack([cv2.resize(cv2.imread(str(f))[:, :, ::-1], (512, 288), interpolation=cv2.INTER_AREA)
                       for f in files])
    masks = None if masks_dir is None else np.stack(
        [cv2.resize(cv2.imread(str(masks_dir / (f.stem + ".png")), 0), (512, 288),
                    interpolation=cv2.INTER_NEAREST) > 127 for f in files])
    return np.ascontiguousarray(frames), masks


def real_part() -> None:
    import json

    OUT.mkdir(exist_ok=True)
    print("\n### Real clips (annotation masks; bedroom without)\n")
    print("| clip | frames | rotation ratio (gap) | verdict | registered | focal (px) | tri. angle | agreement "
          "(focal / path) | warnings / reason | s |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    with open(OUT / "cameras_real.jsonl", "w") as log_file:
        for name in REAL_CLIPS:
            frames, masks = _load_real(name)
            if frames is None:
                continue
            row = {"name": name, "frames": len(frames), **_solve_row(frames, masks, 24.0)}
            log_file.write(json.dumps(row, default=float) + "\n")
            p = row.get("parallax") or {}
            ag = row.get("agreement") or {}
            notes = row.get("reason", "") if row["verdict"] == "refused" else "; ".join(row.get("warnings", []))
            print(f"| {name} | {len(frames)} | {_fmt(p.get('rotation_ratio'), '.1f')} ({p.get('rotation_gap', '–')}) | "
                  f"{row['verdict']} | {row.get('registered', '–')} | {_fmt(row.get('focal'), '.0f')} | "
                  f"{_fmt(row.get('tri'), '.1f')} | "
                  + (f"{ag['focal_rel']:.1%} / {ag['path_rel']:.2%}" if ag else "–")
                  + f" | {notes[:160]} | {row['seconds']:.0f} |", flush=True)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--part", default="speed,family,real", help="comma-separated: speed, family, real")
    ap.add_argument("--family-size", type=int, default=36)
    ap.add_argument("--baseline-rev", default="963f154", help="git revision of the solver to compare the demo "
                    "clip's camera stage with (default: the last one before the rotation test)")
    ap.add_argument("--pivot-pans", type=int, default=6, help="pans about an axis behind the camera (body turns)")
    ap.add_argument("--kinds", default=None, help="only these family kinds (comma-separated), keeping the "
                    "other rows of an earlier run in the table")
    ap.add_argument("--frames", type=int, default=60)
    ap.add_argument("--width", type=int, default=512)
    ap.add_argument("--height", type=int, default=288)
    args = ap.parse_args()
    parts = set(args.part.split(","))
    C._quiet_colmap()
    if "family" in parts:
        kinds = set(args.kinds.split(",")) if args.kinds else None
        family_part(args.family_size, args.pivot_pans, kinds, append=kinds is not None)
    if "real" in parts:
        real_part()
    if "speed" in parts:
        speed_part(args)


def _solver_at(rev: str):
    """mcfx/cameras.py as it was at git revision `rev`, imported as a separate module (None without git)."""
    import importlib.util
    import subprocess

    root = Path(__file__).resolve().parents[1]
    try:
        src = subprocess.run(["git", "show", f"{rev}:mcfx/cameras.py"], cwd=root, check=True, capture_output=True,
                             text=True).stdout
    except (OSError, subprocess.CalledProcessError):
        return None
    path = Path(tempfile.mkdtemp(prefix="bench_solver_")) / f"cameras_{rev}.py"
    path.write_text(src)
    spec = importlib.util.spec_from_file_location(f"cameras_{rev}", path)
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # dataclasses look their module up while the class is built
    spec.loader.exec_module(module)
    return module


def demo_camera_stage(rev: str, repeats: int = 2) -> None:
    """The camera stage on the README demo clip (examples/make_demo.py's config, person masks from ground
    truth): this solver vs the one at `rev`, runs interleaved so both see the same machine load."""
    from conftest import cached_clip

    cfg = SceneConfig(n_frames=60, width=512, height=288, seed=0, n_people=2, static_people=1,
                      camera_motion="handheld", camera_travel=1.5, shadows=True, noise=1.0)
    clip = cached_clip(cfg)
    old = _solver_at(rev)
    solvers = [("this solver", C)] + ([(f"solver at {rev}", old)] if old is not None else [])
    times: dict[str, list[float]] = {name: [] for name, _ in solvers}
    errors: dict[str, float] = {}
    for _ in range(repeats):
        for name, module in solvers:
            module._quiet_colmap()
            t0 = time.perf_counter()
            solve = module.solve_cameras(clip.frames, clip.person_ids > 0, fps=clip.fps)
            times[name].append(time.perf_counter() - t0)
            errors[name] = centre_error(np.array([c.center for c in solve.cameras]),
                                        np.array([c.center for c in clip.cameras]))[0]
    base = np.median(times[solvers[-1][0]])
    print("\n### Camera stage on the demo clip (60 frames 512x288, interleaved runs)\n")
    print("| solver | seconds (median of runs) | ratio | centre error mean (% path) |")
    print("|---|---|---|---|")
    for name, _ in solvers:
        print(f"| {name} | {np.median(times[name]):.1f} ({', '.join(f'{t:.1f}' for t in times[name])}) | "
              f"{np.median(times[name]) / base:.2f} | {errors[name]:.2f} |")


def speed_part(args) -> None:
    from conftest import cached_clip

    demo_camera_stage(args.baseline_rev)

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
