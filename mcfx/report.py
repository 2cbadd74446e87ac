"""`mcfx report`: one self-contained HTML page to check a run at a glance (images embedded, so it can be mailed).

What it shows, all read from the workspace (nothing is recomputed but two cheap per-frame measures):

* the verdicts and warnings of the camera solve and the depth engines, the run's summary numbers;
* a strip of every k-th frame: the frame, its depth (turbo, near = warm), the people masks (one colour per
  track) and the parallax coverage (pixels with depth from parallax, tinted by confidence);
* the camera path seen from above with the sparse points (matplotlib), in the hand-off export world (y up);
* per-frame plots: parallax coverage of static pixels, temporal consistency to the next frame (median
  relative disagreement of static points moved with the poses, `engines.temporal`) and person count;
* the stage timings, every stage's options, and links to the exports found in the workspace.

`write_batch_index(entries, path)` writes the page that links many clips' reports with their status.
"""

from __future__ import annotations

import base64
import html
import io
import json
import os
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import cv2
import numpy as np

from mcfx import __version__
from mcfx.workspace import Workspace, atomic_write_bytes

TRACK_COLOURS = np.array([[230, 25, 75], [60, 180, 75], [255, 225, 25], [0, 130, 200], [245, 130, 48],
                          [145, 30, 180], [70, 240, 240], [240, 50, 230], [210, 245, 60], [250, 190, 212]], np.uint8)


@dataclass(frozen=True)
class FrameMeasures:
    """Per-frame series (NaN where the workspace has nothing for that frame)."""

    parallax_coverage: np.ndarray     # fraction of non-person pixels with depth from parallax
    temporal_consistency: np.ndarray  # frame i -> i + 1: median relative disagreement of static points
    person_count: np.ndarray          # tracked people in the frame


# ------------------------------------------------------------------------------------------ measures

def frame_measures(ws: Workspace, cameras=None) -> FrameMeasures:
    """The per-frame series of the report, from parallax/, depth/, people/ and cameras.json."""
    from mcfx.engines.temporal import reprojection_disagreement

    n = ws.n_frames
    coverage, consistency, count = np.full(n, np.nan), np.full(n, np.nan), np.full(n, np.nan)
    masks = [ws.load_people_mask(i) for i in range(n)]
    for i in range(n):
        if ws.parallax_path(i).exists():
            depth = ws.load_parallax(i)["depth"]
            env = ~masks[i] if masks[i].shape == depth.shape else np.ones(depth.shape, bool)
            coverage[i] = float((depth[env] > 0).mean()) if env.any() else 0.0
        tracks = ws.load_people_tracks(i)
        if tracks is not None:
            count[i] = len(np.unique(tracks[tracks > 0]))
    if cameras is not None:
        depth_next = ws.load_depth(0) if ws.depth_path(0).exists() else None
        for i in range(n - 1):
            depth_i, depth_next = depth_next, (ws.load_depth(i + 1) if ws.depth_path(i + 1).exists() else None)
            if depth_i is None or depth_next is None:
                continue
            d = reprojection_disagreement(depth_i, depth_next, cameras[i], cameras[i + 1], ~masks[i], ~masks[i + 1],
                                          max_points=5000, seed=i)
            if d.size:
                consistency[i] = float(np.median(d))
    return FrameMeasures(coverage, consistency, count)


# ------------------------------------------------------------------------------------------ images

def _data_uri(image_rgb: np.ndarray, quality: int = 82) -> str:
    ok, buf = cv2.imencode(".jpg", cv2.cvtColor(image_rgb, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, quality])
    if not ok:
        raise RuntimeError("could not encode a report image")
    return "data:image/jpeg;base64," + base64.b64encode(buf.tobytes()).decode()


def _figure_uri(fig) -> str:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=96, bbox_inches="tight")
    return "data:image/png;base64," + base64.b64encode(buf.getvalue()).decode()


def people_overlay(rgb: np.ndarray, mask: np.ndarray, tracks: np.ndarray | None) -> np.ndarray:
    """The frame dimmed, people tinted by track colour (white where a mask has no track)."""
    out = (rgb.astype(np.float32) * 0.45).astype(np.uint8)
    colour = np.zeros_like(rgb)
    colour[mask] = 255
    if tracks is not None and tracks.shape == mask.shape:
        ids = tracks[tracks > 0]
        colour[tracks > 0] = TRACK_COLOURS[(ids - 1) % len(TRACK_COLOURS)]
    person = mask | (tracks > 0 if tracks is not None and tracks.shape == mask.shape else False)
    out[person] = (0.35 * rgb[person] + 0.65 * colour[person]).astype(np.uint8)
    return out


def parallax_overlay(rgb: np.ndarray, parallax: dict | None) -> np.ndarray:
    """Grey frame; pixels with depth from parallax tinted green (confident) to yellow (weak)."""
    grey = cv2.cvtColor(cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY), cv2.COLOR_GRAY2RGB)
    out = (grey.astype(np.float32) * 0.5).astype(np.uint8)
    if parallax is None:
        return out
    valid = parallax["depth"] > 0
    conf = np.clip(parallax["confidence"], 0, 1)[valid][:, None]
    tint = (1 - conf) * np.array([255, 220, 0]) + conf * np.array([40, 200, 60])
    out[valid] = (0.4 * grey[valid] + 0.6 * tint).astype(np.uint8)
    return out


def strip_rows(ws: Workspace, frames: np.ndarray | None, indices: Sequence[int], thumb_width: int = 320) -> list[dict]:
    """One row per frame index: {"index", "cells": [(title, data uri)]} (frame, depth, people, parallax)."""
    from mcfx.export import clip_inverse_depth_range, colourise

    depths = {i: ws.load_depth(i) for i in indices if ws.depth_path(i).exists()}
    depth_range = clip_inverse_depth_range(list(depths.values()), 2.0, 98.0) if depths else None
    rows = []
    for i in indices:
        rgb = np.asarray(frames[i]) if frames is not None else None
        cells = []
        if rgb is not None:
            cells.append(("frame", rgb))
        if i in depths:
            cells.append(("depth", colourise(depths[i], depth_range)))
        if rgb is not None and (ws.people_path(i).exists() or ws.people_tracks_path(i).exists()):
            cells.append(("people", people_overlay(rgb, ws.load_people_mask(i), ws.load_people_tracks(i))))
        if rgb is not None and ws.parallax_path(i).exists():
            cells.append(("parallax coverage", parallax_overlay(rgb, ws.load_parallax(i))))
        out = []
        for title, image in cells:
            h, w = image.shape[:2]
            if w > thumb_width:
                image = cv2.resize(image, (thumb_width, round(h * thumb_width / w)), interpolation=cv2.INTER_AREA)
            out.append((title, _data_uri(image)))
        rows.append({"index": i, "cells": out})
    return rows


def camera_path_figure(ws: Workspace) -> str | None:
    """Top view (export world X right, -Z up the page) of the camera centres coloured by time, their
    viewing directions and the sparse points; None without cameras.json."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from mcfx.handoff.scene import load_scene

    if not (ws.path / "cameras.json").exists():
        return None
    scene = load_scene(ws.path, scale=1.0)  # solve units: the figure needs no metric scale
    centres = np.array([scene.cam_to_world(i)[:3, 3] for i in range(scene.n_frames)])
    looks = np.array([scene.cam_to_world(i)[:3, 2] for i in range(scene.n_frames)])
    fig, ax = plt.subplots(figsize=(6.4, 5.0))
    extent = np.ptp(centres[:, [0, 2]], axis=0).max() if scene.n_frames > 1 else 0.0
    if len(scene.points):
        pts = scene.points
        lo, hi = np.percentile(pts[:, [0, 2]], [2, 98], axis=0)
        keep = np.all((pts[:, [0, 2]] >= lo) & (pts[:, [0, 2]] <= hi), axis=1)
        ax.scatter(pts[keep, 0], pts[keep, 2], s=4, c=scene.colors[keep] / 255.0, alpha=0.8, linewidths=0,
                   label=f"sparse points ({len(pts)})")
        extent = max(extent, float(np.ptp(pts[keep][:, [0, 2]], axis=0).max()) if keep.sum() > 1 else 1.0)
    arrow = 0.08 * (extent if extent > 0 else 1.0)
    t = np.arange(scene.n_frames)
    ax.plot(centres[:, 0], centres[:, 2], "-", color="0.3", lw=1)
    sc = ax.scatter(centres[:, 0], centres[:, 2], c=t, cmap="viridis", s=14, zorder=3, label="camera centres")
    step = max(1, scene.n_frames // 12)
    for i in range(0, scene.n_frames, step):
        ax.plot([centres[i, 0], centres[i, 0] + arrow * looks[i, 0]], [centres[i, 2], centres[i, 2] + arrow * looks[i, 2]],
                color=plt.cm.viridis(i / max(1, scene.n_frames - 1)), lw=1.2)
    fig.colorbar(sc, ax=ax, label="frame")
    ax.set_aspect("equal", adjustable="datalim")
    ax.invert_yaxis()  # -Z (where frame 0 looks) up the page
    ax.set_xlabel("x (solve units)")
    ax.set_ylabel("z (solve units; frame 0 looks up the page)")
    title = "camera path from above"
    if scene.kind == "rotation":
        title += " (the camera only rotates: one centre, viewing directions shown)"
    ax.set_title(title, fontsize=10)
    ax.legend(loc="best", fontsize=8)
    ax.grid(alpha=0.3)
    uri = _figure_uri(fig)
    plt.close(fig)
    return uri


def frame_plots_figure(measures: FrameMeasures) -> str:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    n = len(measures.person_count)
    t = np.arange(n)
    fig, axes = plt.subplots(3, 1, figsize=(8.0, 6.0), sharex=True)
    series = [(measures.parallax_coverage * 100, "parallax coverage: % of static pixels with depth from parallax",
               "tab:green"),
              (measures.temporal_consistency * 100, "temporal consistency: % disagreement of static points, "
               "frame i -> i + 1 (lower is steadier)", "tab:blue"),
              (measures.person_count, "people tracked", "tab:red")]
    for ax, (values, label, colour) in zip(axes, series):
        if np.isfinite(values).any():
            style = "-o" if n <= 60 else "-"
            ax.plot(t, values, style, color=colour, ms=3, lw=1.2)
        else:
            ax.text(0.5, 0.5, "not recorded in this workspace", ha="center", va="center", transform=ax.transAxes,
                    color="0.4")
        ax.set_title(label, fontsize=9, loc="left")
        ax.grid(alpha=0.3)
    axes[2].set_xlabel("frame")
    axes[2].yaxis.get_major_locator().set_params(integer=True)
    fig.tight_layout()
    uri = _figure_uri(fig)
    plt.close(fig)
    return uri


# ------------------------------------------------------------------------------------------ the page

CSS = """
body{font-family:system-ui,-apple-system,Segoe UI,Helvetica,Arial,sans-serif;margin:24px auto;max-width:1400px;
color:#222;padding:0 16px}
h1{font-size:22px;margin-bottom:4px}h2{font-size:17px;margin-top:28px;border-bottom:1px solid #ddd;padding-bottom:4px}
.sub{color:#666;font-size:13px}.verdict{display:inline-block;padding:3px 10px;border-radius:4px;font-weight:600;
margin-right:8px}.good{background:#dff3e3;color:#1c6b2b}.warn{background:#fff1cc;color:#7a5600}
.bad{background:#fde0e0;color:#8a1c1c}ul.warnings li{color:#7a5600;margin:3px 0}
table{border-collapse:collapse;font-size:13px}td,th{border:1px solid #ddd;padding:3px 8px;text-align:left}
th{background:#f4f4f4}td.num{text-align:right;font-variant-numeric:tabular-nums}
.strip td{border:none;padding:2px}.strip img{display:block;border-radius:2px}.strip th{background:none;border:none;
font-weight:500;color:#555}details{margin:4px 0}pre{background:#f7f7f7;padding:8px;font-size:12px;overflow:auto}
.figs img{max-width:100%}.figs{display:flex;flex-wrap:wrap;gap:16px;align-items:flex-start}
"""

# Counts the embedded images the browser decoded, so a headless browser (and a reader) can tell the page
# rendered completely: <body data-decoded="k/n">, and the footer says it.
DECODE_CHECK = """
window.addEventListener('load',function(){var im=document.images,k=0;for(var i=0;i<im.length;i++){
if(im[i].complete&&im[i].naturalWidth>0)k++;}document.body.setAttribute('data-decoded',k+'/'+im.length);
var f=document.getElementById('decoded');if(f)f.textContent=k+' of '+im.length+' images decoded';});
"""


def stage_seconds(manifest: dict) -> dict[str, float]:
    """Seconds each finished stage took, from its "started" / "finished" times in the manifest (1 s steps)."""
    out = {}
    for name, rec in manifest.get("stages", {}).items():
        try:
            a = time.mktime(time.strptime(rec["started"], "%Y-%m-%dT%H:%M:%S"))
            b = time.mktime(time.strptime(rec["finished"], "%Y-%m-%dT%H:%M:%S"))
        except (KeyError, TypeError, ValueError):
            continue
        out[name] = float(b - a)
    return out


def _verdict_class(verdict: str) -> str:
    if verdict in ("trusted",):
        return "good"
    if verdict in ("focal uncertain", "low parallax", "rotation only", "static"):
        return "warn"
    return "bad"


def _fmt(value, digits: int = 3) -> str:
    if value is None:
        return "–"
    if isinstance(value, float):
        if not np.isfinite(value):
            return "–"
        return f"{value:.{digits}g}"
    return html.escape(str(value))


def _export_links(ws: Workspace, report_dir: Path) -> list[tuple[str, str]]:
    """(label, relative href) of the exports found in the workspace."""
    found = []
    for rel, label in (("depth.mp4", "depth preview video"), ("png16", "16-bit PNG depth"), ("exr", "EXR depth"),
                       ("fullres", "source-resolution EXR depth"), ("people/alpha", "soft person mattes"),
                       ("cameras.json", "cameras.json"), ("sparse.npz", "sparse.npz")):
        if (ws.path / rel).exists():
            found.append((label, rel))
    handoff = ws.path / "handoff"
    if handoff.is_dir():
        for p in sorted(handoff.iterdir()):
            if not p.name.startswith("."):
                found.append((f"hand-off: {p.name}", f"handoff/{p.name}"))
    return [(label, os.path.relpath(ws.path / rel, report_dir)) for label, rel in found]


def build_report(workspace: str | Path, out: str | Path | None = None, every: int | None = None,
                 max_rows: int = 8, overwrite: bool = False, progress=None) -> dict:
    """Write the report of `workspace` to `out` (default `<workspace>/report.html`); returns a summary
    {"report", "frames_shown", "images", "bytes", "verdict", "warnings"}. every: strip every k-th frame
    (default: about `max_rows` rows)."""
    from mcfx.errors import McfxError

    ws = Workspace.existing(workspace)
    out = Path(out) if out is not None else ws.path / "report.html"
    if out.exists() and not overwrite:
        raise McfxError(f"{out} already exists", "pass --overwrite to replace it, or choose another -o")
    if out.suffix.lower() not in (".html", ".htm"):
        raise McfxError(f"report {out} must be an .html file", "pass -o report.html")
    if every is not None and every < 1:
        raise McfxError("--every must be >= 1", "e.g. --every 10")
    start = time.perf_counter()
    manifest = ws.manifest
    n = ws.n_frames
    cams_doc = json.loads((ws.path / "cameras.json").read_text()) if (ws.path / "cameras.json").exists() else None
    cameras = ws.load_cameras() if cams_doc is not None else None
    try:
        frames = ws.frames()
    except (McfxError, OSError, RuntimeError):  # the source moved and frames.npy is gone: report without frames
        frames = None
    every = every or max(1, int(np.ceil(n / max_rows)))
    indices = list(range(0, n, every))

    def note(text):
        if progress is not None:
            progress.message(text)

    note(f"report: {len(indices)} strip rows, per-frame measures of {n} frames")
    measures = frame_measures(ws, cameras)
    rows = strip_rows(ws, frames, indices)
    path_fig = camera_path_figure(ws)
    plots_fig = frame_plots_figure(measures)

    summary = manifest.get("summary", {})
    solve = (cams_doc or {}).get("solve", {}) or {}
    verdict = solve.get("verdict") or summary.get("verdict") or "no camera solve"
    warnings = list(solve.get("warnings", []))
    by_engine = manifest.get("frames_by_engine", {})
    for engine, frames_of in by_engine.items():
        if "approximate" in engine:
            k = len(frames_of) if isinstance(frames_of, list) else frames_of
            warnings.append(f"{k} frames have approximate depth from the {engine} engine (no parallax)")
    if cams_doc is None:
        warnings.append("no camera solve in this workspace: run `mcfx depth` or `mcfx cameras`")
    if not ws.depth_path(0).exists():
        warnings.append("no depth in this workspace yet: run `mcfx depth`")
    name = ws.path.name[:-5] if ws.path.name.endswith(".mcfx") else ws.path.name

    e = html.escape
    parts = [f"<!DOCTYPE html><html lang='en'><head><meta charset='utf-8'><title>mcfx report: {e(name)}</title>"
             f"<style>{CSS}</style><script>{DECODE_CHECK}</script></head><body>"]
    src = manifest.get("source", {})
    w, h = ws.working_size
    parts.append(f"<h1>mcfx report: {e(name)}</h1><div class='sub'>{e(str(src.get('path', '')))} · {n} frames at "
                 f"{_fmt(ws.fps)} fps · source {ws.source_size[0]}x{ws.source_size[1]} · working {w}x{h} · mcfx "
                 f"{e(manifest.get('mcfx_version', __version__))} · report written {time.strftime('%Y-%m-%d %H:%M')}</div>")
    parts.append("<h2>Verdict</h2><p>")
    parts.append(f"<span class='verdict {_verdict_class(verdict)}' id='verdict'>camera: {e(verdict)}</span>")
    for engine, frames_of in by_engine.items():
        k = len(frames_of) if isinstance(frames_of, list) else frames_of
        cls = "warn" if "approximate" in engine else "good"
        parts.append(f"<span class='verdict {cls}'>depth: {e(engine)} ({k} frames)</span>")
    parts.append("</p>")
    if warnings:
        parts.append("<ul class='warnings'>" + "".join(f"<li>{e(str(x))}</li>" for x in warnings) + "</ul>")
    facts = [("frames registered", summary.get("registered")), ("focal (px, working)", summary.get("focal_px")),
             ("focal source", solve.get("focal_source")),
             ("mean reprojection error (px)", solve.get("mean_reprojection_error_px")),
             ("median triangulation angle (deg)", solve.get("median_tri_angle_deg")),
             ("parallax coverage (mean)", summary.get("parallax_coverage")),
             ("temporal consistency (median, next frame)", summary.get("temporal_consistency")),
             ("sparse points", manifest.get("stages", {}).get("cameras", {}).get("summary", {}).get("points"))]
    parts.append("<table>" + "".join(f"<tr><th>{e(k)}</th><td class='num'>{_fmt(v, 4)}</td></tr>"
                                     for k, v in facts if v is not None) + "</table>")

    parts.append(f"<h2>Frames ({'every frame' if every == 1 else f'every {every} frames'})</h2>")
    if rows and rows[0]["cells"]:
        titles = [t for t, _ in max(rows, key=lambda r: len(r["cells"]))["cells"]]
        parts.append("<table class='strip'><tr><th></th>" + "".join(f"<th>{e(t)}</th>" for t in titles) + "</tr>")
        for row in rows:
            cells = "".join(f"<td><img alt='{e(t)} {row['index']}' src='{uri}'></td>" for t, uri in row["cells"])
            parts.append(f"<tr><th>{row['index']}</th>{cells}</tr>")
        parts.append("</table>")
    else:
        parts.append("<p>No frames could be read (the source clip moved and frames.npy is missing).</p>")

    parts.append("<h2>Camera and per-frame measures</h2><div class='figs'>")
    if path_fig is not None:
        parts.append(f"<img alt='camera path from above' src='{path_fig}'>")
    parts.append(f"<img alt='per-frame plots' src='{plots_fig}'></div>")

    timings = summary.get("timings_s", {})
    computed = stage_seconds(manifest)
    if timings or computed:
        parts.append("<h2>Stage timings</h2><p class='sub'>computed: from each stage's start and finish in the "
                     "manifest (when its result was made); last run: the latest command, where cached stages take "
                     "no time</p><table><tr><th>stage</th><th>computed (s)</th><th>last run (s)</th>"
                     "<th>last run s/frame</th></tr>")
        for stage in list(dict.fromkeys([*timings, *computed])):
            sec = timings.get(stage)
            indent = "&nbsp;&nbsp;&nbsp;&nbsp;" if ":" in stage else ""
            parts.append(f"<tr><td>{indent}{e(stage)}</td><td class='num'>{_fmt(computed.get(stage))}</td>"
                         f"<td class='num'>{_fmt(None if sec is None else float(sec))}</td><td class='num'>"
                         f"{'' if sec is None else f'{float(sec) / max(1, n):.3f}'}</td></tr>")
        parts.append("</table>")
    stages = manifest.get("stages", {})
    if stages:
        parts.append("<h2>Stages and options</h2>")
        for stage, rec in stages.items():
            state = "complete" if rec.get("complete") else "incomplete"
            when = rec.get("finished") or rec.get("started") or ""
            parts.append(f"<details><summary><b>{e(stage)}</b> · {state} · {e(when)}</summary><pre>"
                         f"{e(json.dumps({'params': rec.get('params'), 'summary': rec.get('summary')}, indent=1, default=str))}"
                         "</pre></details>")
    links = _export_links(ws, out.resolve().parent)
    if links:
        parts.append("<h2>Exports</h2><ul>" + "".join(f"<li><a href='{e(href)}'>{e(label)}</a></li>"
                                                      for label, href in links) + "</ul>")
    parts.append(f"<p class='sub'>Generated by mcfx {e(__version__)} in {time.perf_counter() - start:.1f} s · "
                 "<span id='decoded'></span></p></body></html>")
    page = "".join(parts).encode()
    atomic_write_bytes(out, page)
    n_images = sum(len(r["cells"]) for r in rows) + 1 + (path_fig is not None)
    return {"report": str(out), "frames_shown": indices, "images": n_images, "bytes": len(page), "verdict": verdict,
            "warnings": warnings}


# ------------------------------------------------------------------------------------------ batch index

@dataclass(frozen=True)
class BatchEntry:
    """One clip of a batch: its name, status ("done", "refused", "failed", ...), report path (or None), and a
    short detail (the verdict or the error line)."""

    clip: str
    status: str
    report: str | Path | None = None
    detail: str = ""


def write_batch_index(entries: Sequence[BatchEntry | dict], path: str | Path) -> Path:
    """Write one HTML page listing the clips of a batch with their status, each linking its report
    (relative links, so the folder can be moved). entries: BatchEntry or dicts with the same keys."""
    path = Path(path)
    rows = [e if isinstance(e, BatchEntry) else BatchEntry(**e) for e in entries]
    counts: dict[str, int] = {}
    for r in rows:
        counts[r.status] = counts.get(r.status, 0) + 1
    esc = html.escape
    parts = [f"<!DOCTYPE html><html lang='en'><head><meta charset='utf-8'><title>mcfx batch</title><style>{CSS}"
             "</style></head><body><h1>mcfx batch</h1><div class='sub'>"
             + " · ".join(f"{k} {esc(s)}" for s, k in sorted(counts.items())) + "</div>"
             "<table><tr><th>clip</th><th>status</th><th>report</th><th>detail</th></tr>"]
    for r in rows:
        cls = "good" if r.status in ("done", "ok", "trusted") else ("bad" if r.status in ("failed", "error") else "warn")
        link = "–"
        if r.report is not None:
            href = os.path.relpath(Path(r.report).resolve(), path.resolve().parent)
            link = f"<a href='{esc(href)}'>report</a>"
        parts.append(f"<tr><td>{esc(r.clip)}</td><td><span class='verdict {cls}'>{esc(r.status)}</span></td>"
                     f"<td>{link}</td><td>{esc(r.detail)}</td></tr>")
    parts.append("</table></body></html>")
    atomic_write_bytes(path, "".join(parts).encode())
    return path
