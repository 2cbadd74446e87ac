"""`mcfx remove-people CLIP -o out.mp4`: the people removed, holes filled from other frames (paper Sec. 5.4).

Also holds the small helpers the effect commands share: opening the clip's workspace (running or reusing
`mcfx depth`), refusing to overwrite an output, and random access to source-resolution frames.
"""

from __future__ import annotations

import shutil
import tempfile
from pathlib import Path

import click
import numpy as np

from mcfx.cli.common import check_output_video, emit, fps_option, make_progress, parse_at
from mcfx.errors import McfxError


# -- helpers shared by the effect commands ------------------------------------------------------------

def open_effect_workspace(clip: str, workspace: str | None, fps: float | None, progress):
    """The workspace of `clip` (or `clip` itself when it is a workspace folder) with depth and cameras
    present, running / reusing `mcfx depth` first (the effects' shared `open_workspace_clip`)."""
    from mcfx.effects.clip_view import open_workspace_clip

    view = open_workspace_clip(clip, workspace, fps, window=1, progress=progress)
    view.close()
    return view.ws


def source_frame_store(ws, folder: Path, progress):
    """Random access to the clip's frames at the source resolution: (N, H, W, 3) uint8, decoded once into a
    memory-mapped file in `folder` (the OS pages it, so memory stays flat for long clips)."""
    from mcfx.effects import LazySequence
    from mcfx.video import _image_files

    src = ws.source_path
    n = ws.n_frames
    if src.is_dir():
        import cv2

        files = _image_files(src)[:n]

        def load(i):
            bgr = cv2.imread(str(files[i]), cv2.IMREAD_COLOR)
            if bgr is None:
                raise McfxError(f"{files[i]} is not a readable image", "remove or replace that file")
            return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)

        return LazySequence(n, load, cache=4)
    w, h = ws.source_size
    store = np.lib.format.open_memmap(folder / "source_frames.npy", mode="w+", dtype=np.uint8, shape=(n, h, w, 3))
    with progress.stage("decode", total=n) as tick:
        count = 0
        for i, frame in enumerate(ws.source_frames()):
            if i >= n:
                break
            store[i] = frame
            count += 1
            tick.advance()
    if count < n:
        raise McfxError(f"{src} decoded to {count} frames, the workspace expects {n}", "re-run `mcfx depth`")
    return store


def workspace_sequences(ws):
    """Lazy per-frame depth, people masks and the cameras of a workspace (working resolution)."""
    from mcfx.effects import LazySequence

    cams = ws.load_cameras()
    if len(cams) != ws.n_frames:
        raise McfxError(f"{ws.path}/cameras.json has {len(cams)} frames, the clip {ws.n_frames}",
                        "re-run `mcfx depth --force`")
    depths = LazySequence(ws.n_frames, ws.load_depth, cache=16)
    masks = LazySequence(ws.n_frames, ws.load_people_mask, cache=16)
    return cams, depths, masks


def moving_tracks(ws) -> tuple[list[int], list[int]]:
    """(ids of the tracks that move, ids of those that stand still) from people/tracks.json."""
    from mcfx.people.stage import load_tracks

    tracks = load_tracks(ws)
    if tracks is None:
        raise McfxError("this workspace's people stage does not say who stands still (no people/tracks.json)",
                        "re-run `mcfx people CLIP --force` (or `mcfx depth CLIP --force`), or pass --people all")
    return [t["id"] for t in tracks if not t["still"]], [t["id"] for t in tracks if t["still"]]


def removes_missed_people(specs: tuple[str, ...]) -> bool:
    """Whether people the masks missed (moving things other frames see past) are removed too: by default
    and with "all" or "moving", not when only chosen track ids or pixels are."""
    parts = [part.strip().lower() for spec in specs for part in spec.split(";") if part.strip()]
    return not parts or any(part in ("all", "moving") for part in parts)


def chosen_tracks(ws, specs: tuple[str, ...]) -> list[int] | None:
    """Track ids from --people values: None for everyone ("all"); "moving" is every person who does not
    stand still (the default when some do and someone moves; else everyone); an integer is a track id (the
    numbers of `mcfx people --preview`); FRAME:X,Y is whoever covers that source pixel of that frame."""
    if not specs:
        from mcfx.people.stage import load_tracks

        tracks = load_tracks(ws) or []
        if any(t["still"] for t in tracks) and any(not t["still"] for t in tracks):
            specs = ("moving",)
        else:
            return None
    if any(s.strip().lower() == "all" for s in specs):
        return None
    ids: list[int] = []
    for spec in specs:
        for part in spec.split(";"):
            part = part.strip()
            if not part:
                continue
            if part.lower() == "moving":
                ids += moving_tracks(ws)[0]
                continue
            if part.isdigit():
                ids.append(int(part))
                continue
            frame, x, y = parse_at(part)
            if not 0 <= frame < ws.n_frames:
                raise McfxError(f"--people {part}: frame {frame} is outside the clip (0..{ws.n_frames - 1})",
                                "pass a valid frame index")
            tracks = _tracks_or_fail(ws, frame)
            (w, h), (sw, sh) = ws.working_size, ws.source_size
            u, v = int(x * w / sw), int(y * h / sh)
            if not (0 <= u < w and 0 <= v < h):
                raise McfxError(f"--people {part}: pixel ({x:g}, {y:g}) is outside the {sw}x{sh} frame",
                                "pass X < width and Y < height")
            track = int(tracks[v, u]) - 1
            if track < 0:
                raise McfxError(f"--people {part}: nobody is at ({x:g}, {y:g}) in frame {frame}",
                                "pick a pixel on the person (see `mcfx people CLIP --preview`), or pass their id")
            ids.append(track)
    return sorted(set(ids))


# -- the command --------------------------------------------------------------------------------------

@click.command("remove-people")
@click.argument("clip", type=click.Path(path_type=str))
@click.option("-o", "--output", required=True, type=click.Path(path_type=str), help="Output video (.mp4).")
@click.option("--workspace", default=None, type=click.Path(path_type=str),
              help="Workspace folder (default: <clip stem>.mcfx/ beside the clip).")
@fps_option
@click.option("--window", type=click.IntRange(1, None), default=200, show_default=True,
              help="Fill from frames at most this many frames away.")
@click.option("--max-sources", type=click.IntRange(1, None), default=12, show_default=True,
              help="Source frames rendered per output frame at most.")
@click.option("--dilate", type=click.IntRange(0, 50), default=3, show_default=True,
              help="Grow the person masks by this many pixels (masks miss hair, edges, shadows).")
@click.option("--export", "export_dir", type=click.Path(path_type=str), default=None,
              help="Also write the clean-plate frames (clean/%05d.png) and fill-source maps (fill/%05d.png, "
                   "uint16: 0 not a hole, 65535 inpainted, 65534 person left in place, else 1 + source frame) "
                   "to this folder.")
@click.option("--allow-empty", is_flag=True, help="When no people are found, copy the clip unchanged instead of failing.")
@click.option("--people", "people_specs", multiple=True, metavar="all|moving|ID|FRAME:X,Y",
              help="Whom to remove (repeatable): everyone, everyone who moves (the default when some people "
                   "stand still, else everyone), a track id shown by `mcfx people --preview`, or whoever covers "
                   "pixel X,Y (source resolution) of FRAME. The others stay as filmed.")
@click.option("--inpaint-unseen", is_flag=True,
              help="Also remove people whose background no other frame saw (inpainted, so smeared); by default "
                   "they are left in place with a warning.")
@click.option("--overwrite", is_flag=True, help="Replace an existing output.")
@click.option("-q", "--quiet", is_flag=True, help="No progress on stderr.")
@click.option("--json", "as_json", is_flag=True, help="Print a machine-readable summary on stdout.")
def remove_people_command(clip, output, workspace, fps, window, max_sources, dilate, export_dir, allow_empty,
                          people_specs, inpaint_unseen, overwrite, quiet, as_json):
    """Remove the people of CLIP; holes are filled with what other frames saw behind them.

    A camera that only pans or stands still (the camera verdict `rotation only` / `static`) has its holes
    filled through the homographies between frames (`mcfx.effects.plate_rotation`), which need no depth."""
    from mcfx.effects.plate_rotation import RotationPlateParams, remove_people_rotation
    from mcfx.effects import LazySequence
    from mcfx.effects.remove_people import (INPAINTED, KEPT, RemovePeopleParams, any_people, keep_unseen_people,
                                            remove_people, select_people)
    from mcfx.geometry import scale_intrinsics
    from mcfx.pipeline import rotation_solve_from_json, still_verdict
    from mcfx.render import Renderer, create_context
    from mcfx.video import VideoWriter
    from mcfx.workspace import atomic_write_image, atomic_write_json

    progress = make_progress(quiet, as_json)
    out = check_output_video(output, overwrite)
    export = Path(export_dir) if export_dir else None
    if export is not None and export.exists() and any(export.iterdir()) and not overwrite:
        raise McfxError(f"export folder {export} is not empty", "pass --overwrite or choose another --export")
    pan = None
    ws = open_effect_workspace(clip, workspace, fps, progress)
    doc = ws.load_camera_json()
    if still_verdict(doc):
        # a pan or a tripod shot: other frames map onto each frame exactly by homographies, no depth needed
        pan = rotation_solve_from_json(doc)
        progress.message(f"remove-people: the camera's verdict is {pan.verdict!r}; filling from other frames "
                         "through the homographies of its rotation")
        masks = LazySequence(ws.n_frames, ws.load_people_mask, cache=16)
    else:
        cams, depths, masks = workspace_sequences(ws)
    if not any_people(masks):
        if not allow_empty:
            raise McfxError(f"no people were found in {clip}",
                            "check `mcfx people`, give --mattes to `mcfx depth`, or pass --allow-empty to copy the clip")
        with VideoWriter(out, ws.fps, ws.source_size, audio_from=ws.source_path) as writer:
            for frame in ws.source_frames():
                writer.write(frame)
        emit({"output": str(out), "frames": ws.n_frames, "people": False}, as_json,
             [f"no people found; copied {ws.n_frames} frames unchanged to {out}"])
        return
    ids = chosen_tracks(ws, people_specs)
    if not people_specs and ids is not None:
        still = moving_tracks(ws)[1]
        progress.message(f"remove-people: {len(still)} people stand still (tracks {', '.join(map(str, still))}) and "
                         "stay as filmed; pass --people all to remove them too")
    holes = None if ids is None else LazySequence(
        ws.n_frames, lambda i: select_people(_tracks_or_fail(ws, i), ids), cache=16)
    params = RemovePeopleParams(window=window, max_sources=max_sources, dilate=dilate)
    tmp = Path(tempfile.mkdtemp(prefix=".remove_people.", dir=ws.path))
    renderer = Renderer(create_context()) if pan is None else None
    per_frame = []
    try:
        frames = source_frame_store(ws, tmp, progress)
        if pan is None:
            registered = [bool(f.get("registered", True)) for f in ws.load_camera_json()["frames"]]
            results = remove_people(renderer, frames, depths, cams, masks, params, progress=progress,
                                    usable_sources=registered, holes=holes,
                                    remove_missed=removes_missed_people(people_specs))
        else:
            (w, h), (sw, sh) = ws.working_size, ws.source_size
            K = scale_intrinsics(pan.cameras()[0].K, sw / w, sh / h)
            results = _with_progress(remove_people_rotation(frames, masks, K, pan.rotations,
                                                            RotationPlateParams(dilate=dilate, window=window),
                                                            holes=holes),
                                     ws.n_frames, progress)
        with VideoWriter(out, ws.fps, ws.source_size, audio_from=ws.source_path) as writer:
            for res in results:
                if not inpaint_unseen:
                    res = keep_unseen_people(res, np.asarray(frames[res.index]))
                writer.write(res.image)
                per_frame.append({"index": res.index, "hole_pixels": res.hole_pixels,
                                  "filled_from_frames": res.filled_from_frames, "inpainted": res.inpainted,
                                  "kept": res.kept, "sources": list(res.sources)})
                if export is not None:
                    atomic_write_image(export / "clean" / f"{res.index:05d}.png", res.image)
                    fill = np.select([res.fill_source == INPAINTED, res.fill_source == KEPT],
                                     [65535, 65534], res.fill_source + 1).astype(np.uint16)
                    atomic_write_image(export / "fill" / f"{res.index:05d}.png", fill)
    finally:
        if renderer is not None:
            renderer.release()
        shutil.rmtree(tmp, ignore_errors=True)
    hole = sum(f["hole_pixels"] for f in per_frame)
    from_frames = sum(f["filled_from_frames"] for f in per_frame)
    inpainted = sum(f["inpainted"] for f in per_frame)
    kept = sum(f["kept"] for f in per_frame)
    kept_frames = [f["index"] for f in per_frame if f["kept"]]
    summary = {"output": str(out), "frames": len(per_frame), "hole_pixels": hole,
               "filled_from_frames": from_frames / hole if hole else 1.0,
               "inpainted": inpainted / hole if hole else 0.0, "kept": kept / hole if hole else 0.0,
               "people": "all" if ids is None else ids,
               "frames_with_people_kept": len(kept_frames),
               "warnings": [f"in {len(kept_frames)} frames (first: {kept_frames[0]}) people were left in place: no "
                            "other frame saw the background behind them (they stand still, or stay in front of it); "
                            "pass --inpaint-unseen to inpaint them anyway"] if kept_frames else [],
               "mean_sources": float(np.mean([len(f["sources"]) for f in per_frame])),
               "fill": ("depth heightfields" if pan is None
                        else "homographies (the camera only rotates or stands still)"),
               "export": str(export) if export else None}
    if export is not None:
        atomic_write_json(export / "summary.json", {**summary, "per_frame": per_frame})
    emit(summary, as_json, [
        f"remove-people: {len(per_frame)} frames -> {out}",
        f"hole pixels filled from other frames: {summary['filled_from_frames']:.1%}, inpainted "
        f"{summary['inpainted']:.1%}, left in place {summary['kept']:.1%}; "
        f"{summary['mean_sources']:.1f} source frames per frame",
    ] + [f"warning: {w}" for w in summary["warnings"]] + ([f"clean plates and fill maps: {export}"] if export else []))


def _tracks_or_fail(ws, i: int) -> np.ndarray:
    tracks = ws.load_people_tracks(i)
    if tracks is None:
        raise McfxError(f"{ws.path} has no people/tracks/ (made by an older mcfx)", "re-run `mcfx depth CLIP --force`")
    return tracks


def _with_progress(results, total: int, progress):
    """Progress (frame i/N, rate, ETA) around a generator of RemovedFrames."""
    with progress.stage("remove-people", total=total) as tick:
        for res in results:
            tick.note(f"{len(res.sources)} sources, {100 * res.filled_fraction:.0f}% from frames")
            tick.advance()
            yield res
