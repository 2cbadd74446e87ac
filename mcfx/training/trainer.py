"""`mcfx train`: train or fine-tune the paper's hourglass (3, 6 or 7 input channels) on mcfx datasets.

Recipe as the authors recorded it (official-spec 3.4, 5): Adam (lr 4e-4, betas 0.9 / 0.999, no weight decay),
batch 8, the learning rate halved every 8 epochs (StepLR), and per training sample

* a random crop (``crop``, multiples of 16; the principal point is not shifted, as in the official loader),
* a horizontal flip with probability 0.5, keypoint labels swapped left <-> right,
* a random threshold on the input depth: t drawn from [0, .25, .5, .75, 1, 1, 1.5, 2, 3, 4] and D_pp kept
  where lr_error < t; mcfx datasets store C (<= C_lr = 1 - lr_error^2), so D_pp is kept where C > 1 - t^2
  (t = 0 drops all input depth, t >= 1 keeps it all),
* the input log depth referenced to a random percentile (40..59) of its valid pixels instead of the median.

Every epoch the run folder gets ``latest_net_G.pth`` and, when validation si-full improved, ``best_net_G.pth``:
plain state dicts in the official key layout (781 keys, no ``module.`` prefix), which `mcfx depth --weights`
and `mcfx eval --weights` load with the strict checkpoint loader; ``train_state.pt`` (optimizer, scheduler,
epoch; tensors and plain values only, read back with weights_only=True) makes the run resumable, and
``log.jsonl`` holds one line per epoch (loss terms, lr, validation metrics, time). Randomness is drawn from
(seed, epoch), so a resumed run continues exactly as an uninterrupted one would.

CUDA, when present and chosen (device "auto"): bf16 autocast and channels_last. Nothing depends on it.
"""

from __future__ import annotations

import io
import json
import math
import time
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Sequence

import numpy as np
import torch

from mcfx.engines.base import FrameInputs
from mcfx.engines.hourglass import SIZE_MULTIPLE, SUPPORTED_INPUT_CHANNELS, HourglassModel
from mcfx.errors import McfxError
from mcfx.progress import Progress
from mcfx.training.dataset import TrainFrame, load_dataset
from mcfx.training.losses import LossWeights, total_loss

LR_THRESHOLDS = (0.0, 0.25, 0.5, 0.75, 1.0, 1.0, 1.5, 2.0, 3.0, 4.0)
PERCENTILE_RANGE = (40, 60)  # randint(40, 60): 40..59
STATE = "train_state.pt"
LATEST = "latest_net_G.pth"
BEST = "best_net_G.pth"
LOG = "log.jsonl"


@dataclass(frozen=True)
class TrainOptions:
    """Options of `mcfx train` (defaults: the official recipe)."""

    channels: int = 7  # 3 (image), 6 (+ mask, depth, confidence), 7 (+ keypoints)
    epochs: int = 20
    batch_size: int = 8
    lr: float = 4e-4
    lr_decay_epochs: int = 8  # StepLR step, in epochs
    lr_gamma: float = 0.5
    crop: tuple[int, int] | None = None  # (H, W) random crop; None: the largest multiple of 16 that fits
    steps_per_epoch: int | None = None  # cap on optimizer steps per epoch (None: one pass over the frames)
    flip: bool = True
    random_depth_threshold: bool = True
    random_percentile: bool = True
    weights: str | None = None  # start from this checkpoint (fine-tuning); None: PyTorch's default init
    seed: int = 0
    device: str = "auto"  # "auto": cuda when available, else cpu
    loss: LossWeights = field(default_factory=LossWeights)
    val_max_frames: int | None = None  # validate on at most this many frames per clip (spread evenly)
    precise_bn_frames: int = 8  # before validating/saving: BN statistics re-measured on this many whole frames
    zero_init_head: bool = True  # from scratch: the depth head starts at 0 (a flat prediction), see initial_model

    def __post_init__(self) -> None:
        if self.channels not in SUPPORTED_INPUT_CHANNELS:
            raise McfxError(f"--channels must be 3, 6 or 7, got {self.channels}", "the network's variants I, IDCM, IDCMK")
        if self.crop is not None and (self.crop[0] % SIZE_MULTIPLE or self.crop[1] % SIZE_MULTIPLE or min(self.crop) <= 0):
            raise McfxError(f"--crop {self.crop[0]}x{self.crop[1]} is not a multiple of {SIZE_MULTIPLE}",
                            "e.g. --crop 64x112 or 288x512")
        if self.epochs < 1 or self.batch_size < 1 or not self.lr > 0:
            raise McfxError("epochs, batch size and learning rate must be positive", "e.g. --epochs 20 --batch-size 8")

    def to_json(self) -> dict:
        d = asdict(self)
        d["crop"] = list(self.crop) if self.crop else None
        return d

    @classmethod
    def from_json(cls, d: dict) -> "TrainOptions":
        d = dict(d)
        d["loss"] = LossWeights(**d.get("loss", {}))
        d["crop"] = tuple(d["crop"]) if d.get("crop") else None
        return cls(**d)


@dataclass
class TrainSummary:
    """What a run did: epochs finished, per-epoch log records, the checkpoint files."""

    run_dir: str
    epochs_done: int
    history: list[dict]
    latest: str
    best: str | None
    device: str

    @property
    def start_val(self) -> dict | None:
        return self.history[0].get("val") if self.history else None

    @property
    def final_val(self) -> dict | None:
        return self.history[-1].get("val") if self.history else None

    def as_dict(self) -> dict:
        return asdict(self)


# ------------------------------------------------------------------------------------------ samples


def _crop_box(h: int, w: int, crop: tuple[int, int] | None, rng: np.random.Generator | None) -> tuple[int, int, int, int]:
    ch, cw = crop if crop is not None else (h - h % SIZE_MULTIPLE, w - w % SIZE_MULTIPLE)
    if ch > h or cw > w or ch <= 0 or cw <= 0:
        raise McfxError(f"crop {ch}x{cw} does not fit frames of {h}x{w}", f"choose --crop within {h}x{w}")
    y = int(rng.integers(0, h - ch + 1)) if rng is not None else (h - ch) // 2
    x = int(rng.integers(0, w - cw + 1)) if rng is not None else (w - cw) // 2
    return y, x, ch, cw


def make_sample(frame: TrainFrame, options: TrainOptions, rng: np.random.Generator | None):
    """(network input (C, h, w), target log depth (h, w), target mask (h, w), image (3, h, w) in [0, 1]),
    float32 numpy; ``rng`` None gives the deterministic (test-time) sample: centre crop, no flip, all input
    depth, the median."""
    from mcfx.engines.mannequin import encode_frame
    from mcfx.people.keypoints import flip_label_map

    h, w = frame.target_depth.shape
    y, x, ch, cw = _crop_box(h, w, options.crop, rng)
    sl = (slice(y, y + ch), slice(x, x + cw))
    image, pp, conf = frame.image[sl], frame.parallax_depth[sl], frame.confidence[sl]
    human, kp, target = frame.human_mask[sl], frame.keypoints[sl], frame.target_depth[sl]
    if rng is not None and options.flip and rng.uniform() < 0.5:
        image, pp, conf, human, target = (a[:, ::-1] for a in (image, pp, conf, human, target))
        kp = flip_label_map(kp)
    if rng is not None and options.random_depth_threshold:
        t = float(rng.choice(LR_THRESHOLDS))
        keep = conf > max(0.0, 1.0 - t * t)
        pp, conf = np.where(keep, pp, 0.0), np.where(keep, conf, 0.0)
    percentile = float(rng.integers(*PERCENTILE_RANGE)) if rng is not None and options.random_percentile else 50.0
    inputs = FrameInputs(image=np.ascontiguousarray(image), parallax_depth=np.ascontiguousarray(pp, np.float32),
                         confidence=np.ascontiguousarray(conf, np.float32), human_mask=np.ascontiguousarray(human),
                         keypoints_img=np.ascontiguousarray(kp), camera=frame.camera)
    x_in = encode_frame(inputs, options.channels, percentile)
    valid = target > 1e-8
    log_t = np.log(np.where(valid, target, 1.0)).astype(np.float32)
    rgb = np.moveaxis(np.asarray(image, np.float32) / 255.0, -1, 0)
    return x_in, log_t, valid.astype(np.float32), np.ascontiguousarray(rgb)


def _batch(frames: Sequence[TrainFrame], options: TrainOptions, rng, device) -> list[torch.Tensor]:
    samples = [make_sample(f, options, rng) for f in frames]
    return [torch.from_numpy(np.stack([s[k] for s in samples])).to(device) for k in range(4)]


# ------------------------------------------------------------------------------------------ model and files


def choose_device(name: str) -> torch.device:
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if name.startswith("cuda") and not torch.cuda.is_available():
        raise McfxError("--device cuda was asked for, but PyTorch sees no CUDA GPU", "use --device cpu or auto")
    return torch.device(name)


def initial_model(options: TrainOptions) -> HourglassModel:
    """HourglassModel(channels) with PyTorch's default init (seeded; with ``zero_init_head`` the depth head's
    weights and bias start at 0, so training starts from a flat prediction instead of the random net's noisy
    log depth, which is far worse than flat: on the synthetic clips si-full 0.35 flat vs up to 0.95 noisy after
    the first steps), or loaded from ``options.weights``. A
    checkpoint with another channel count gives everything but the input conv, which is re-initialised
    N(0, 0.02) with zero bias (as the official HourglassVariant does for a new input layer)."""
    from mcfx.engines.checkpoints import load_checkpoint

    torch.manual_seed(options.seed)
    model = HourglassModel(options.channels)
    if options.weights is None:
        if options.zero_init_head:
            torch.nn.init.zeros_(model.pred_layer.weight)
            torch.nn.init.zeros_(model.pred_layer.bias)
        return model
    ckpt = load_checkpoint(options.weights)
    state = dict(ckpt.state_dict)
    if ckpt.num_input != options.channels:
        ref = model.state_dict()
        w = torch.empty_like(ref["seq.0.weight"]).normal_(0.0, 0.02)
        state["seq.0.weight"], state["seq.0.bias"] = w, torch.zeros_like(ref["seq.0.bias"])
    model.load_state_dict(state, strict=True)
    return model


def official_state_dict(model: HourglassModel) -> dict[str, torch.Tensor]:
    """The model's weights as the authors' files hold them: plain dict, official key names, CPU, contiguous fp32."""
    return {k: v.detach().to("cpu").contiguous() for k, v in model.state_dict().items()}


def _save_torch(path: Path, obj) -> None:
    from mcfx.workspace import atomic_write_bytes

    buf = io.BytesIO()
    torch.save(obj, buf)
    atomic_write_bytes(path, buf.getvalue())


def _spread(frames: list[TrainFrame], n: int | None) -> list[TrainFrame]:
    if n is None or len(frames) <= n:
        return frames
    return [frames[int(i)] for i in np.linspace(0, len(frames) - 1, n).round().astype(int)]


def recalibrate_batch_norm(model: HourglassModel, batches: Sequence[torch.Tensor]) -> None:
    """Replace every batch norm's running mean/variance by the exact average over ``batches`` (network inputs)
    for the current weights ("precise BN"). With the official momentum of 0.1 the running statistics trail the
    weights by ~10 steps, which makes a short run's eval-mode output collapse towards a constant; after a long
    run the two agree and this changes little. Weights are not touched."""
    bns = [m for m in model.modules() if isinstance(m, torch.nn.BatchNorm2d)]
    if not bns or not batches:
        return
    saved = [m.momentum for m in bns]
    was_training = model.training
    for m in bns:
        m.reset_running_stats()
        m.momentum = None  # cumulative average
    model.train()
    with torch.no_grad():
        for x in batches:
            model(x)
    for m, mom in zip(bns, saved):
        m.momentum = mom
    model.train(was_training)


def validate(model: HourglassModel, clips: dict[str, list[TrainFrame]], device: torch.device,
             max_frames: int | None = None) -> dict:
    """Overall metrics of the model on validation clips (official averaging), as a plain dict."""
    from mcfx.evaluation import evaluate, network_predictor

    was_training = model.training
    subset = {k: _spread(v, max_frames) for k, v in clips.items()}
    report = evaluate(subset, network_predictor(model, device=str(device)), name="validation")
    model.train(was_training)
    return report.overall.as_dict()


# ------------------------------------------------------------------------------------------ the loop


def train(train_data: str | Path, run_dir: str | Path, options: TrainOptions = TrainOptions(),
          val_data: str | Path | None = None, *, resume: bool = False, overwrite: bool = False,
          progress: Progress | None = None) -> TrainSummary:
    """Train on the dataset folder ``train_data`` into ``run_dir`` (see module doc); validate on ``val_data``.

    resume: continue a run in ``run_dir`` from its last finished epoch, with the options it was started with
    (``options.epochs`` may extend it). An existing run is never replaced unless ``overwrite``.
    """
    progress = progress or Progress(quiet=True)
    run_dir = Path(run_dir)
    state_path = run_dir / STATE
    if run_dir.exists() and any(run_dir.iterdir()) and not resume:
        if not overwrite:
            raise McfxError(f"{run_dir} already holds a training run",
                            "pass --resume to continue it, --overwrite to start again, or choose another -o")
        for name in (STATE, LATEST, BEST, LOG, "run.json"):
            (run_dir / name).unlink(missing_ok=True)
    if resume and not state_path.exists():
        raise McfxError(f"{run_dir} has no {STATE} to resume from", "start the run without --resume")
    start_epoch, best, history, state = 0, math.inf, [], None
    if resume:
        try:
            state = torch.load(state_path, map_location="cpu", weights_only=True)
        except Exception as err:  # noqa: BLE001 - an unreadable/unsafe file is the user's problem to fix
            raise McfxError(f"{state_path} is unreadable ({type(err).__name__})", "start again with --overwrite") from None
        stored = TrainOptions.from_json(json.loads((run_dir / "run.json").read_text())["options"])
        options = replace(stored, epochs=options.epochs)
        start_epoch, best = int(state["epoch"]), float(state["best"])
        history = [json.loads(line) for line in (run_dir / LOG).read_text().splitlines() if line.strip()]
        history = [r for r in history if r["epoch"] <= start_epoch]  # a line written after the state was saved

    device = choose_device(options.device)
    cuda = device.type == "cuda"
    train_clips = load_dataset(train_data)
    frames = [f for clip in train_clips.values() for f in clip]
    val_clips = load_dataset(val_data) if val_data is not None else None
    model = initial_model(options) if state is None else HourglassModel(options.channels)
    if state is not None:
        from mcfx.engines.checkpoints import load_checkpoint

        model.load_state_dict(load_checkpoint(run_dir / LATEST).state_dict, strict=True)
    model = model.to(device)
    if cuda:
        model = model.to(memory_format=torch.channels_last)
    optimizer = torch.optim.Adam(model.parameters(), lr=options.lr, betas=(0.9, 0.999))
    scheduler = torch.optim.lr_scheduler.StepLR(optimizer, step_size=options.lr_decay_epochs, gamma=options.lr_gamma)
    if state is not None:
        optimizer.load_state_dict(state["optimizer"])
        scheduler.load_state_dict(state["scheduler"])
    run_dir.mkdir(parents=True, exist_ok=True)
    from mcfx.workspace import atomic_write_json

    atomic_write_json(run_dir / "run.json", {"options": options.to_json(), "train_data": str(train_data),
                                             "val_data": str(val_data) if val_data else None,
                                             "train_frames": len(frames), "device": str(device)})
    if not history:  # epoch 0: the starting point
        record = {"epoch": 0, "lr": options.lr, "time_s": 0.0}
        if val_clips:
            record["val"] = validate(model, val_clips, device, options.val_max_frames)
        history.append(record)
        _append_log(run_dir, record)

    full = replace(options, crop=None)
    steps = math.ceil(len(frames) / options.batch_size)
    if options.steps_per_epoch:
        steps = min(steps, options.steps_per_epoch) if len(frames) >= options.batch_size else options.steps_per_epoch
    done = start_epoch
    for epoch in range(start_epoch + 1, options.epochs + 1):
        started = time.perf_counter()
        rng = np.random.default_rng([options.seed, epoch])
        order = rng.permutation(len(frames))
        while len(order) < steps * options.batch_size:
            order = np.concatenate([order, rng.permutation(len(frames))])
        model.train()
        sums: dict[str, float] = {}
        lr = optimizer.param_groups[0]["lr"]
        with progress.stage(f"train epoch {epoch}/{options.epochs}", total=steps) as tick:
            for s in range(steps):
                chunk = [frames[int(i)] for i in order[s * options.batch_size:(s + 1) * options.batch_size]]
                x, log_t, mask, rgb = _batch(chunk, options, rng, device)
                if cuda:
                    x = x.contiguous(memory_format=torch.channels_last)
                with torch.autocast("cuda", dtype=torch.bfloat16, enabled=cuda):
                    pred, _ = model(x)
                loss, terms = total_loss(pred.float(), log_t, mask, rgb, options.loss)
                if not torch.isfinite(loss):
                    raise McfxError(f"the loss became {float(loss)} in epoch {epoch}", "lower --lr or check the data")
                optimizer.zero_grad(set_to_none=True)
                loss.backward()
                optimizer.step()
                for k, v in terms.items():
                    sums[k] = sums.get(k, 0.0) + v
                tick.note(f"loss {terms['loss']:.4f}")
                tick.advance()
        scheduler.step()
        if options.precise_bn_frames:
            # whole frames (the size the network is validated and used at), not crops: the statistics of the
            # coarse levels depend on the input size
            pick = [frames[int(i)] for i in rng.permutation(len(frames))[:options.precise_bn_frames]]
            calib = [_batch(pick[k:k + 4], full, None, device)[0] for k in range(0, len(pick), 4)]
            with torch.autocast("cuda", dtype=torch.bfloat16, enabled=cuda):
                recalibrate_batch_norm(model, calib)
        record = {"epoch": epoch, "lr": lr, "train": {k: v / steps for k, v in sums.items()}}
        if val_clips:
            record["val"] = validate(model, val_clips, device, options.val_max_frames)
        record["time_s"] = round(time.perf_counter() - started, 2)
        score = record["val"]["si_full"] if val_clips else record["train"]["loss"]
        weights = official_state_dict(model)
        _save_torch(run_dir / LATEST, weights)
        if score < best:
            best = score
            _save_torch(run_dir / BEST, weights)
        _save_torch(state_path, {"epoch": epoch, "best": best, "optimizer": optimizer.state_dict(),
                                 "scheduler": scheduler.state_dict()})
        history.append(record)
        _append_log(run_dir, record)
        done = epoch
        if val_clips:
            progress.message(f"epoch {epoch}: loss {record['train']['loss']:.4f}, "
                             f"val si-full {record['val']['si_full']:.4f}")
    return TrainSummary(run_dir=str(run_dir), epochs_done=done,
                        history=history, latest=str(run_dir / LATEST),
                        best=str(run_dir / BEST) if (run_dir / BEST).exists() else None, device=str(device))


def _append_log(run_dir: Path, record: dict) -> None:
    with open(run_dir / LOG, "a") as f:
        f.write(json.dumps(record) + "\n")
