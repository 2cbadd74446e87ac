"""`mcfx batch INPUTS... -o OUT --do STEP ...`: a chain of single-clip commands over many clips."""

from __future__ import annotations

import click

from mcfx.cli.common import emit, make_progress


@click.command("batch")
@click.argument("inputs", nargs=-1, required=True)
@click.option("-o", "--out", required=True, type=click.Path(path_type=str),
              help="Output folder: one sub-folder per clip (workspace, effect videos, log), batch.json, batch.csv.")
@click.option("--do", "steps", multiple=True, metavar="STEP",
              help='A step: a per-clip command and its options, e.g. --do depth --do "defocus --focus-person '
                   '--f-stop 2" (repeat for a chain; default: depth). The batch adds the clip, -o/--workspace, '
                   "--json and --quiet.")
@click.option("-j", "--jobs", type=click.IntRange(1), default=1, show_default=True,
              help="Clips processed at the same time (worker processes on this machine).")
@click.option("--threads", type=click.IntRange(1), default=None,
              help="Threads per clip (default: cores // jobs, so workers x threads <= cores; 2 per Ray task).")
@click.option("--retries", type=click.IntRange(0), default=1, show_default=True,
              help="Times a worker that died (killed, out of memory, node lost) is started again.")
@click.option("--ray", "ray_address", default=None, metavar="ADDRESS|auto",
              help="Run one task per clip on this Ray cluster (pip install 'mcfx[ray]'); the inputs and -o must "
                   "be on storage every node sees.")
@click.option("--overwrite", is_flag=True, help="OUT holds a batch with other steps: redo its clips with these.")
@click.option("--reports", is_flag=True,
              help="Also write each finished clip's `mcfx report` page, linked from OUT/index.html.")
@click.option("-q", "--quiet", is_flag=True, help="No progress on stderr.")
@click.option("--json", "as_json", is_flag=True, help="Print the summary as JSON on stdout.")
def batch_command(inputs, out, steps, jobs, threads, retries, ray_address, overwrite, reports, quiet, as_json):
    """Run STEPs over every clip in INPUTS: video files, folders, globs, list files (.txt, a path per line).

    A re-run (or a run after the batch was killed) skips finished clips and resumes the others from
    their finished stages. One refused or failed clip never stops the others. Prints a summary table
    (also OUT/batch.csv). Exit codes: 0 every clip done or skipped, 5 some refused (the others done),
    6 some failed, 2 bad usage or input, 4 OUT in use by another batch, 130 / 143 interrupted.
    """
    from mcfx.batch import BatchOptions, run_batch

    progress = make_progress(quiet, as_json)
    options = BatchOptions(jobs=jobs, threads=threads, retries=retries, overwrite=overwrite, ray=ray_address,
                           reports=reports)
    report = run_batch(list(inputs), out, list(steps) or ["depth"], options, progress)
    emit(report.as_dict(), as_json, [report.table(), f"details: {report.out}/batch.csv and index.html, "
                                                     f"logs: {report.out}/<clip>/log.txt"])
    click.get_current_context().exit(report.exit_code)
