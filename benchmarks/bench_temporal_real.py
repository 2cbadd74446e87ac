"""Does depth hold together over time on real footage? Static points 10 frames apart, every real clip.

    python benchmarks/bench_temporal_real.py [--clips lucia,parkour,...] [--keep DIR]

Each clip in ../shared/data (DAVIS 2016 image folders at 24 fps, sam2_bedroom's video) runs through
`run_depth` with the default options (a workspace already in --keep is reused: the workspace cache skips
finished stages). Clips the camera solve refuses are listed as refused. For the others: the static pixels
(outside the people masks grown by the parallax stage's ring) of a frame's depth, reprojected into the
frame 10 on (and the next frame) with the solved cameras (`mcfx.engines.temporal.reprojection_disagreement`,
every other frame pair, 5000 points each), and the share that agree within 5 % (issue 12's measure).
Columns: the engine's depth (`depth_engine/`), one fusion pass with a reach of 4 frames (frames i+-1, 2, 4)
and tolerance 0.1, re-run here on `depth_engine/` with `pipeline.fusion_pass` (close to the earlier
default, one pass over i+-1..4), and `depth/` (the default: two passes reaching 16 frames, tolerance 0.15).
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

import numpy as np

from mcfx.engines.temporal import reprojection_disagreement
from mcfx.errors import McfxError
from mcfx.parallax import ParallaxParams, grow_person_mask
from mcfx.pipeline import DepthOptions, fusion_pass, run_depth
from mcfx.progress import Progress
from mcfx.workspace import Workspace

SHARED = Path(__file__).resolve().parents[2] / "shared" / "data"
# the real clips whose camera solve is accepted (the others get the rotation solve: no parallax to hold)
CLIPS = ("lucia", "dance-twirl", "dance-jump", "sam2_bedroom", "hike", "stroller", "parkour")


def clip_source(name: str) -> tuple[Path, DepthOptions]:
    if name == "sam2_bedroom":
        return SHARED / "sam2_bedroom" / "bedroom.mp4", DepthOptions()
    return SHARED / "davis2016" / name / "JPEGImages", DepthOptions(fps=24.0)


def agreement(depths, cams, static, gap: int) -> tuple[float, float]:
    """(median relative disagreement, share within 5 %) of static points `gap` frames apart."""
    d = np.concatenate([reprojection_disagreement(depths[i], depths[i + gap], cams[i], cams[i + gap], static[i],
                                                  static[i + gap], max_points=5000)
                        for i in range(0, len(depths) - gap, 2)])
    return float(np.median(d)), float(np.mean(d <= 0.05))


def measure(ws: Workspace) -> dict:
    n, cams = ws.n_frames, ws.load_cameras()
    masks = [ws.load_people_mask(i) for i in range(n)]
    grow = ParallaxParams().human_dilate_px
    static = [~grow_person_mask(m, grow) for m in masks]
    engine = [np.load(ws.engine_depth_path(i)) for i in range(n)]
    with tempfile.TemporaryDirectory() as tmp:
        fusion_pass(n, ws.engine_depth_path, lambda i: Path(tmp) / f"{i:05d}.npy", cams, masks, grow, 4, 0.1,
                    Progress(quiet=True), "one pass, reach 4")
        earlier = [np.load(Path(tmp) / f"{i:05d}.npy") for i in range(n)]
    final = [ws.load_depth(i) for i in range(n)]
    return {"engine": agreement(engine, cams, static, 10)[1], "earlier": agreement(earlier, cams, static, 10)[1],
            "final": agreement(final, cams, static, 10)[1], "final_next": agreement(final, cams, static, 1)[1]}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--clips", default=",".join(CLIPS))
    ap.add_argument("--keep", type=Path, default=None, help="workspaces here (reused when present)")
    args = ap.parse_args()
    root = args.keep or Path(tempfile.mkdtemp(prefix="mcfx_temporal_real_"))
    rows = []
    for name in args.clips.split(","):
        source, options = clip_source(name)
        try:
            summary = run_depth(source, root / f"{name}.mcfx", options)
        except McfxError as err:
            print(f"{name}: refused: {err.problem}", file=sys.stderr, flush=True)
            rows.append((name, f"refused: {err.problem}", None))
            continue
        row = measure(Workspace.existing(root / f"{name}.mcfx"))
        print(f"{name}: {summary.verdict}, {row}", file=sys.stderr, flush=True)
        rows.append((name, f"{summary.verdict}, parallax {summary.parallax_coverage:.0%}", row))
    print("| clip | verdict | engine | one pass, reach 4 | depth/ | depth/, next frame |")
    print("|---|---|---|---|---|---|")
    for name, verdict, row in rows:
        cells = ["-"] * 4 if row is None else [f"{row[k]:.2f}" for k in ("engine", "earlier", "final", "final_next")]
        print(f"| {name} | {verdict} | " + " | ".join(cells) + " |")
    done = [r for _, _, r in rows if r is not None]
    if done:
        print("| **median** | | " + " | ".join(f"{np.median([r[k] for r in done]):.2f}"
                                             for k in ("engine", "earlier", "final", "final_next")) + " |")


if __name__ == "__main__":
    main()
