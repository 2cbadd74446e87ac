"""`mcfx train DATASET -o RUN`: train or fine-tune the paper's network on an mcfx dataset (resumable)."""

from __future__ import annotations

import click

from mcfx.cli.common import emit, make_progress


def _parse_crop(text: str | None):
    if text is None:
        return None
    from mcfx.errors import McfxError

    try:
        h, w = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise McfxError(f"--crop {text!r} is not HxW", "e.g. --crop 288x512") from None
    return h, w


@click.command("train")
@click.argument("dataset", type=click.Path(exists=True, file_okay=False))
@click.option("-o", "--out", "run_dir", required=True, type=click.Path(), help="Run folder (checkpoints, log).")
@click.option("--val", "val_dataset", type=click.Path(exists=True, file_okay=False), default=None,
              help="Validation dataset folder (si-full after every epoch; picks best_net_G.pth).")
@click.option("--channels", type=click.Choice(["3", "6", "7"]), default="7", show_default=True,
              help="Network inputs: 3 image; 6 + mask, depth, confidence; 7 + keypoints.")
@click.option("--epochs", type=click.IntRange(1), default=20, show_default=True)
@click.option("--batch-size", type=click.IntRange(1), default=8, show_default=True)
@click.option("--lr", type=float, default=4e-4, show_default=True, help="Adam learning rate (halved every 8 epochs).")
@click.option("--lr-decay-epochs", type=click.IntRange(1), default=8, show_default=True)
@click.option("--crop", default=None, metavar="HxW", help="Random crop, multiples of 16 (default: whole frame).")
@click.option("--steps-per-epoch", type=click.IntRange(1), default=None, help="Cap on optimizer steps per epoch.")
@click.option("--weights", type=click.Path(exists=True, dir_okay=False), default=None,
              help="Start from this checkpoint (fine-tuning).")
@click.option("--val-max-frames", type=click.IntRange(1), default=None, help="Validate on at most N frames per clip.")
@click.option("--device", default="auto", show_default=True, help="auto (CUDA when present), cpu or cuda.")
@click.option("--seed", type=int, default=0, show_default=True)
@click.option("--resume", is_flag=True, help="Continue the run in --out from its last finished epoch.")
@click.option("--overwrite", is_flag=True, help="Start again in an --out that holds a run.")
@click.option("--json", "as_json", is_flag=True, help="Print the run summary as JSON.")
@click.option("-q", "--quiet", is_flag=True, help="No progress on stderr.")
def train_command(dataset, run_dir, val_dataset, channels, epochs, batch_size, lr, lr_decay_epochs, crop,
                  steps_per_epoch, weights, val_max_frames, device, seed, resume, overwrite, as_json, quiet):
    """Train the hourglass on DATASET (clip folders from `mcfx dataset`) with the paper's losses.

    Writes latest_net_G.pth / best_net_G.pth (official key layout: `mcfx depth --weights FILE` loads them),
    train_state.pt (resume) and log.jsonl (one line per epoch) into --out.
    """
    from mcfx.training.trainer import TrainOptions, train

    options = TrainOptions(channels=int(channels), epochs=epochs, batch_size=batch_size, lr=lr,
                           lr_decay_epochs=lr_decay_epochs, crop=_parse_crop(crop), steps_per_epoch=steps_per_epoch,
                           weights=weights, seed=seed, device=device, val_max_frames=val_max_frames)
    summary = train(dataset, run_dir, options, val_dataset, resume=resume, overwrite=overwrite,
                    progress=make_progress(quiet, as_json))
    lines = [f"trained {summary.epochs_done} epochs on {summary.device} -> {summary.run_dir}"]
    if summary.start_val and summary.final_val:
        lines.append(f"validation si-full {summary.start_val['si_full']:.4f} -> {summary.final_val['si_full']:.4f}")
    lines.append(f"weights: {summary.best or summary.latest}")
    emit(summary.as_dict(), as_json, lines)
