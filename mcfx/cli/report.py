"""`mcfx report WORKSPACE`: one self-contained HTML page (images embedded) to check a run at a glance."""

from __future__ import annotations

import click


@click.command("report")
@click.argument("workspace", type=click.Path(path_type=str))
@click.option("-o", "--out", type=click.Path(path_type=str), default=None,
              help="Report file (default: WORKSPACE/report.html).")
@click.option("--every", type=int, default=None, metavar="K",
              help="Show every K-th frame in the strip (default: about 8 rows).")
@click.option("--overwrite", is_flag=True, help="Replace an existing report.")
@click.option("-q", "--quiet", is_flag=True, help="No messages on stderr.")
@click.option("--json", "as_json", is_flag=True, help="Print a machine-readable summary on stdout.")
def report_command(workspace, out, every, overwrite, quiet, as_json):
    """Write a report of the workspace: verdicts and warnings, a strip of frames with depth, people and
    parallax coverage, the camera path from above, per-frame plots, stage timings, options and exports."""
    from mcfx.cli.common import emit, make_progress
    from mcfx.report import build_report

    summary = build_report(workspace, out, every=every, overwrite=overwrite, progress=make_progress(quiet, as_json))
    emit(summary, as_json, [
        f"report: {summary['report']} ({summary['bytes'] / 1e6:.1f} MB, {summary['images']} images, camera: "
        f"{summary['verdict']})",
        *[f"warning: {w}" for w in summary["warnings"]],
    ])
