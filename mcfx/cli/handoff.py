"""`mcfx export WORKSPACE --to usd,gltf,chan,colmap,nerfstudio -o FOLDER`: hand-offs of the camera solve."""

from __future__ import annotations

import click

from mcfx.handoff import FORMATS


def _frames(text: str | None) -> tuple[int, ...]:
    from mcfx.errors import McfxError

    if not text:
        return ()
    try:
        return tuple(int(x) for x in text.split(",") if x.strip())
    except ValueError:
        raise McfxError(f"--depth-mesh {text!r} is not a list of frame indices", "e.g. --depth-mesh 0,30") from None


@click.command("export")
@click.argument("workspace", type=click.Path(path_type=str))
@click.option("--to", "formats", required=True, metavar="FORMAT[,FORMAT]",
              help="Formats, comma-separated, or 'all': " + "; ".join(f"{k}: {v[1]}" for k, v in FORMATS.items()))
@click.option("-o", "--out", type=click.Path(path_type=str), default=None,
              help="Output folder (default: WORKSPACE/handoff/); files are named after the clip.")
@click.option("--scale", type=float, default=None, help="Metres per solve unit (sets the scale directly).")
@click.option("--median-depth", "median_depth_m", type=float, default=None, metavar="M",
              help="The clip's median depth in metres (sets the scale).")
@click.option("--person-height", "person_height_m", type=float, default=None, metavar="M",
              help="Height of the people in the clip in metres (sets the scale; default 1.70 when people are "
                   "seen head to feet, else the solve's own units).")
@click.option("--first-frame", type=int, default=1, show_default=True,
              help="Frame number of the clip's first frame in USD and .chan.")
@click.option("--depth-mesh", "depth_mesh", default=None, metavar="I[,I]",
              help="Frames whose depth map becomes a world-space mesh in the USD file.")
@click.option("--usda", is_flag=True, help="Write USD as text (.usda) instead of binary (.usdc).")
@click.option("--no-verify", is_flag=True, help="Skip reading the files back (round trip against the solve).")
@click.option("--overwrite", is_flag=True, help="Replace existing outputs.")
@click.option("-q", "--quiet", is_flag=True, help="No messages on stderr.")
@click.option("--json", "as_json", is_flag=True, help="Print a machine-readable summary on stdout.")
def export_command(workspace, formats, out, scale, median_depth_m, person_height_m, first_frame, depth_mesh, usda,
                   no_verify, overwrite, quiet, as_json):
    """Export the camera solve (animated camera, sparse points, optional depth meshes) to compositing,
    tracking, photogrammetry and NeRF tools, in each format's own axes, units and pixel conventions."""
    from mcfx.cli.common import emit
    from mcfx.handoff import HandoffOptions, export_handoffs

    options = HandoffOptions(scale=scale, median_depth_m=median_depth_m, person_height_m=person_height_m,
                             first_frame=first_frame, depth_mesh_frames=_frames(depth_mesh), usda=usda,
                             overwrite=overwrite, verify=not no_verify)
    summary = export_handoffs(workspace, formats, out, options)
    if not quiet and not as_json:
        for warning in summary["warnings"]:
            click.echo(f"warning: {warning}", err=True)
    emit(summary, as_json, [
        f"exported {summary['frames']} frames, {summary['points']} points ({summary['kind']} solve, "
        f"{summary['verdict']}); units: {summary['units']} (scale {summary['scale']:.4g}, {summary['scale_source']})",
        *[f"  {fmt}: {path}" + (f"  (read back: max {summary['round_trip'][fmt]['max_px']:.2g} px from the solve)"
                                 if summary.get("round_trip", {}).get(fmt, {}).get("max_px") is not None else "")
          for fmt, path in summary["outputs"].items()],
    ])
