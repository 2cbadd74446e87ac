"""`mcfx eval DATASET|FILE.h5... --weights CKPT`: the paper's depth metrics per sequence and overall."""

from __future__ import annotations

from pathlib import Path

import click

from mcfx.cli.common import emit, make_progress


@click.command("eval")
@click.argument("data", nargs=-1, required=True, type=click.Path(exists=True))
@click.option("--weights", type=click.Path(exists=True, dir_okay=False), default=None,
              help="Checkpoint of the paper's network to evaluate.")
@click.option("--engine", type=click.Choice(["mannequin", "geometric"]), default="mannequin", show_default=True,
              help="mannequin: the network of --weights; geometric: the weight-free engine.")
@click.option("--empty", type=click.Choice(["official", "skip"]), default="official", show_default=True,
              help="Frames without people (or environment): count as 0 (official) or leave out of that average.")
@click.option("--device", default="auto", show_default=True, help="auto (CUDA when present), cpu or cuda.")
@click.option("--json", "as_json", is_flag=True, help="Print the metrics as JSON.")
@click.option("-q", "--quiet", is_flag=True, help="No progress on stderr.")
def eval_command(data, weights, engine, empty, device, as_json, quiet):
    """Score depth against DATA: a dataset folder (from `mcfx dataset`) or the authors' TUM .h5 files.

    Prints si-full, si-env, si-hum, si-intra, si-inter, RMSE and Rel (least-squares scale) per sequence and
    over all frames, as the official evaluation computes them.
    """
    from mcfx.errors import McfxError
    from mcfx.evaluation import evaluate, geometric_predictor, network_predictor
    from mcfx.metrics import format_table
    from mcfx.training.dataset import load_dataset
    from mcfx.training.readers import read_tum_files
    from mcfx.training.trainer import choose_device

    paths = [Path(p) for p in data]
    if all(p.is_file() and p.suffix.lower() in (".h5", ".hdf5") for p in paths):
        clips = read_tum_files(paths)
    elif len(paths) == 1 and paths[0].is_dir():
        clips = load_dataset(paths[0])
    else:
        raise McfxError("DATA must be one dataset folder or TUM .h5 files", "e.g. mcfx eval dataset/ --weights w.pth")
    if engine == "mannequin":
        from mcfx.engines.checkpoints import build_model

        if weights is None:
            raise McfxError("--weights is needed to evaluate the network", "pass a checkpoint, or --engine geometric")
        predict, name = network_predictor(build_model(weights), device=str(choose_device(device))), Path(weights).name
    else:
        predict, name = geometric_predictor(), "geometric"
    report = evaluate(clips, predict, name=name, empty=empty, progress=make_progress(quiet, as_json))
    rows = {**report.per_sequence, "overall": report.overall}
    emit(report.as_dict(), as_json, [format_table(rows), f"{sum(report.frames.values())} frames, "
                                                         f"{len(report.frames)} sequences ({name})"])
