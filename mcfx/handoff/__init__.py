"""Hand-offs to compositing, tracking, photogrammetry and NeRF tools: the solved camera, the sparse points
and (for USD) depth meshes, converted to each format's axes, units and pixel conventions.

    from mcfx.handoff import export_handoffs
    summary = export_handoffs("clip.mcfx", ["usd", "chan"], "clip_export/")

One module per format (usd, gltf, chan, colmap, nerfstudio), all reading one `HandoffScene`
(`mcfx.handoff.scene`: the export world, y up, scaled to metres when a scale is known). Everything is
written into a temporary folder beside the output first and moved into place only when every format
succeeded, so a failure leaves no partial file; existing outputs are refused unless `overwrite`.
"""

from __future__ import annotations

import shutil
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import numpy as np

from mcfx.errors import McfxError
from mcfx.handoff.scene import HandoffScene, load_scene

# format -> (output name given the clip name, what it holds)
FORMATS: dict[str, tuple[str, str]] = {
    "usd": ("{name}.usdc", "animated camera, sparse points, optional depth meshes (Blender, Houdini, Nuke, Maya)"),
    "gltf": ("{name}.glb", "animated camera and sparse points (tools without USD)"),
    "chan": ("{name}.chan", "Nuke camera channels: frame, translate, rotate (ZXY), vertical field of view"),
    "colmap": ("colmap", "COLMAP model (pycolmap's writer) + images/"),
    "nerfstudio": ("nerfstudio", "transforms.json + images/ + people masks/ + sparse_pc.ply"),
}


@dataclass(frozen=True)
class HandoffOptions:
    """scale / median_depth_m / person_height_m: at most one sets metric units (`scene.choose_scale`);
    first_frame: frame number of the clip's first frame in USD and .chan; depth_mesh_frames: frames whose
    depth becomes a mesh in the USD file; depth_mesh_step: pixel step of those meshes; usda: text USD;
    verify: read the written files back and report their reprojection error against the solve (px)."""

    scale: float | None = None
    median_depth_m: float | None = None
    person_height_m: float | None = None
    first_frame: int = 1
    depth_mesh_frames: tuple[int, ...] = ()
    depth_mesh_step: int = 4
    usda: bool = False
    overwrite: bool = False
    verify: bool = True  # read every file back and measure its reprojection against the solve (`verify`)


def parse_formats(text: str | Sequence[str]) -> list[str]:
    """'usd,chan' or ['usd', 'chan'] -> ['usd', 'chan'] ('all' = every format); unknown names refused."""
    names = [n.strip().lower() for n in (text.split(",") if isinstance(text, str) else text) if n.strip()]
    if names == ["all"]:
        return list(FORMATS)
    unknown = [n for n in names if n not in FORMATS]
    if unknown or not names:
        raise McfxError(f"unknown export format {', '.join(unknown) or '(none)'}",
                        f"choose from {', '.join(FORMATS)} or all, e.g. --to usd,chan")
    return list(dict.fromkeys(names))


def output_paths(scene_name: str, formats: Sequence[str], out: Path, usda: bool = False) -> dict[str, Path]:
    paths = {f: out / FORMATS[f][0].format(name=scene_name) for f in formats}
    if usda and "usd" in paths:
        paths["usd"] = paths["usd"].with_suffix(".usda")
    return paths


def depth_mesh(scene: HandoffScene, index: int, depth: np.ndarray, rgb: np.ndarray | None, step: int = 4,
               max_jump: float = 0.1) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Frame `index`'s depth (H, W, solve units) as a world-space triangle mesh in the export world:
    vertices on every `step`-th pixel, triangles dropped where corner depths differ by more than
    `max_jump` (relative), so depth edges tear instead of stretching skins between people and walls."""
    h, w = depth.shape
    vs, us = np.mgrid[0:h:step, 0:w:step]
    z = depth[vs, us].astype(np.float64) * scene.scale.scale
    K = scene.K[index]
    cam = np.stack([(us - K[0, 2]) / K[0, 0] * z, (vs - K[1, 2]) / K[1, 1] * z, z], axis=-1).reshape(-1, 3)
    c2w = scene.cam_to_world(index)
    vertices = cam @ c2w[:3, :3].T + c2w[:3, 3]
    gh, gw = vs.shape
    idx = np.arange(gh * gw).reshape(gh, gw)
    a, b, c, d = idx[:-1, :-1].ravel(), idx[:-1, 1:].ravel(), idx[1:, :-1].ravel(), idx[1:, 1:].ravel()
    faces = np.concatenate([np.stack([a, c, b], 1), np.stack([b, c, d], 1)])
    zf = z.ravel()[faces]
    faces = faces[(zf.max(1) / np.maximum(zf.min(1), 1e-12)) <= 1 + max_jump]
    colours = (np.asarray(rgb)[vs, us].reshape(-1, 3) if rgb is not None else np.full((len(vertices), 3), 180)
               ).astype(np.uint8)
    return vertices, faces, colours


def export_handoffs(workspace: str | Path, formats: str | Sequence[str], out: str | Path | None = None,
                    options: HandoffOptions = HandoffOptions()) -> dict:
    """Export the workspace's solve to each of `formats` in folder `out` (default `<workspace>/handoff/`).

    Returns {"outputs": {format: path}, "scale", "units", "scale_source", "kind", "verdict", "warnings", per
    format summaries}. Raises McfxError (one line) for a missing solve, an unknown format, an existing
    output (unless options.overwrite) or a frame number out of range; nothing is written then.
    """
    from mcfx.workspace import Workspace

    names = parse_formats(formats)
    scene = load_scene(workspace, options.scale, options.median_depth_m, options.person_height_m)
    out = Path(out) if out is not None else scene.workspace / "handoff"
    targets = output_paths(scene.name, names, out, options.usda)
    existing = [str(p) for p in targets.values() if p.exists()]
    if existing and not options.overwrite:
        raise McfxError(f"{existing[0]} already exists", "pass --overwrite to replace it, or choose another -o")
    bad = [i for i in options.depth_mesh_frames if not 0 <= i < scene.n_frames]
    if bad:
        raise McfxError(f"--depth-mesh frame {bad[0]} is not in the clip (0-{scene.n_frames - 1})",
                        "pass frame indices of the workspace")
    if options.depth_mesh_frames and "usd" not in names:
        raise McfxError("--depth-mesh needs the usd format", "add usd to --to")
    if out.exists() and not out.is_dir():
        raise McfxError(f"{out} is a file, not a folder", "pass a folder with -o")
    ws = Workspace.existing(workspace)
    needs_frames = bool({"colmap", "nerfstudio"} & set(names)) or bool(options.depth_mesh_frames)
    frames = ws.frames() if needs_frames else None

    created = not out.exists()
    out.mkdir(parents=True, exist_ok=True)
    summary: dict = {"outputs": {}, "scale": scene.scale.scale, "units": "metres" if scene.scale.metres else
                     "solve units", "scale_source": scene.scale.source, "kind": scene.kind, "verdict": scene.verdict,
                     "frames": scene.n_frames, "points": int(len(scene.points)), "warnings": list(scene.warnings)}
    try:
        with tempfile.TemporaryDirectory(prefix=".mcfx-handoff-", dir=out) as tmp:
            staged = {fmt: _write_format(fmt, scene, ws, Path(tmp) / targets[fmt].name, frames, options, summary)
                      for fmt in names}
            for fmt, src in staged.items():  # every format succeeded: move them into place
                dst = targets[fmt]
                if dst.is_dir():
                    shutil.rmtree(dst)
                elif dst.exists():
                    dst.unlink()
                src.replace(dst)
                summary["outputs"][fmt] = str(dst)
    except BaseException:
        if created and not any(out.iterdir()):
            out.rmdir()
        raise
    if options.verify and len(scene.points):
        from mcfx.handoff.verify import round_trip_errors

        checks = round_trip_errors(scene.workspace, summary["outputs"], scene.scale.scale,
                                   first_frame=options.first_frame)
        summary["round_trip"] = checks
        summary["round_trip_max_px"] = max((c["max_px"] for c in checks.values() if c["max_px"] is not None),
                                           default=None)
    return summary


def _write_format(fmt: str, scene: HandoffScene, ws, target: Path, frames, options: HandoffOptions,
                  summary: dict) -> Path:
    """Write one format to `target` (inside the staging folder); its summary goes to summary[fmt]."""
    if fmt == "usd":
        from mcfx.handoff.usd import write_usd

        meshes = {i: depth_mesh(scene, i, ws.load_depth(i), frames[i], options.depth_mesh_step)
                  for i in options.depth_mesh_frames}
        summary["usd"] = write_usd(scene, target, options.first_frame, meshes)
    elif fmt == "gltf":
        from mcfx.handoff.gltf import write_gltf

        summary["gltf"] = write_gltf(scene, target)
    elif fmt == "chan":
        from mcfx.handoff.chan import write_chan

        summary["chan"] = write_chan(scene, target, options.first_frame)
    elif fmt == "colmap":
        from mcfx.handoff.colmap import write_colmap

        summary["colmap"] = write_colmap(scene, target, frames)
    elif fmt == "nerfstudio":
        from mcfx.handoff.nerfstudio import write_nerfstudio

        has_people = (ws.path / "people").is_dir()
        summary["nerfstudio"] = write_nerfstudio(scene, target, frames, ws.load_people_mask if has_people else None)
    return target
