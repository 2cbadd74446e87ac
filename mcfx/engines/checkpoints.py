"""The authors' released checkpoints: safe loading, verification, and a per-user weights cache.

A checkpoint is a plain dict of tensors (the state_dict of ``HourglassModel``). Files are untrusted:
they are read with ``torch.load(..., map_location="cpu", weights_only=True)``, so a pickle that would
run code is refused, and every key and shape is checked against the official network before use.
Tolerated variants: a ``module.`` prefix (files saved from DataParallel), missing
``num_batches_tracked`` buffers, and a ``{"state_dict": {...}}`` wrapper.

Cache: see `weights_dir` (``$MCFX_HOME/weights`` or ``~/.cache/mcfx/weights``). Installed files keep their official names (``best_depth_Ours_Bilinear_inc_7_net_G.pth``)
and ``installed.json`` beside them records source, size and sha256.
"""

from __future__ import annotations

import hashlib
import json
import os
import pickle
import tempfile
import urllib.error
import urllib.parse
import urllib.request
from dataclasses import asdict, dataclass
from datetime import datetime, timezone
from functools import lru_cache
from pathlib import Path

import torch

from mcfx.engines.hourglass import SUPPORTED_INPUT_CHANNELS, HourglassModel
from mcfx.engines.weights_dir import (  # noqa: F401 (re-exported for existing callers)
    default_weights_dir, find_installed, official_name, resolve_weights_dir)
from mcfx.errors import McfxError
from mcfx.progress import Progress

MANIFEST_PATH = Path(__file__).resolve().parents[2] / "models" / "checkpoints.json"
RECORD_NAME = "installed.json"
MAX_DOWNLOAD_BYTES = 512 * 2**20  # the real files are ~21.5 MB; refuse to fill a disk from a bad URL
_CHUNK = 1 << 20


def load_manifest(path: Path = MANIFEST_PATH) -> dict:
    """The repo's ``models/checkpoints.json`` (names, channels, public URLs; no sha256 is known)."""
    return json.loads(Path(path).read_text())


@dataclass(frozen=True)
class Checkpoint:
    """A verified checkpoint: ``state_dict`` has exactly the 781 official keys (missing
    num_batches_tracked filled with 0, ``module.`` stripped) and loads strictly into HourglassModel(num_input)."""

    num_input: int
    state_dict: dict[str, torch.Tensor]
    source: str


def _read_untrusted(path: Path, name: str | None = None) -> object:
    """torch.load with weights_only=True; every failure becomes a McfxError naming ``name`` (default: file name)."""
    name = name or path.name
    if not path.is_file():
        raise McfxError(f"checkpoint {path} does not exist", "pass the path of a .pth file")
    try:
        return torch.load(path, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as err:
        text = str(err)
        if "Unsupported global" not in text:  # "invalid load key", "Unsupported operand": not a checkpoint
            detail = next((line.strip() for line in text.splitlines() if line.strip().startswith("Unsupported")),
                          text.strip().splitlines()[0] if text.strip() else "unreadable")
            raise McfxError(
                f"{name} is not a PyTorch checkpoint ({detail[:100]})",
                "pass a .pth file written by torch.save(model.state_dict())",
            ) from None
        # weights_only refuses any global outside torch's allow-list: exactly the code-running pickles
        detail = next((line.strip() for line in text.splitlines() if "Unsupported global" in line), "")
        detail = detail.split(". Please")[0].replace("WeightsUnpickler error: ", "")
        raise McfxError(
            f"{name} contains Python objects, not just tensors, and was refused for safety"
            + (f" ({detail[:120]})" if detail else ""),
            "use the official best_depth_Ours_Bilinear_inc_{3,6,7}_net_G.pth files; never unpickle untrusted files",
        ) from None
    except Exception as err:  # noqa: BLE001 - torch.load raises anything on garbage; the file is untrusted input
        raise McfxError(
            f"{name} is not a PyTorch checkpoint ("
            + (f"{type(err).__name__}: {str(err).strip()[:100]}" if str(err).strip() else "empty or truncated")
            + ")",
            "pass a .pth file written by torch.save(model.state_dict())",
        ) from None


@lru_cache(maxsize=None)
def _reference_layout(num_input: int) -> dict[str, tuple[tuple[int, ...], torch.dtype]]:
    """Official key -> (shape, dtype), in registration order (from the network definition itself)."""
    with torch.device("meta"):  # shapes only: no memory, no random init
        model = HourglassModel(num_input)
    return {k: (tuple(v.shape), v.dtype) for k, v in model.state_dict().items()}


def normalise_state_dict(raw: object, source: str = "checkpoint") -> Checkpoint:
    """Check a loaded object against the official network and return it as a strict-loadable Checkpoint.

    Raises McfxError naming the first problem (not a dict, non-tensor values, wrong channel count,
    missing/unexpected keys, wrong shapes, non-finite values).
    """
    hint = "expected the state_dict of the MannequinChallenge HourglassModel (781 keys, seq.0.weight [128, C, 7, 7])"
    if isinstance(raw, dict) and set(raw) == {"state_dict"} and isinstance(raw["state_dict"], dict):
        raw = raw["state_dict"]
    if not isinstance(raw, dict) or not raw:
        raise McfxError(f"{source} does not hold a state dict (found {type(raw).__name__})", hint)
    bad = [k for k, v in raw.items() if not isinstance(k, str) or not isinstance(v, torch.Tensor)]
    if bad:
        raise McfxError(f"{source} has non-tensor entries (e.g. {bad[0]!r})", hint)
    if all(k.startswith("module.") for k in raw):  # saved from the DataParallel wrapper
        raw = {k[len("module.") :]: v for k, v in raw.items()}
    first = raw.get("seq.0.weight")
    if first is None or first.ndim != 4 or tuple(first.shape[::2]) != (128, 7) or first.shape[3] != 7:
        raise McfxError(f"{source} has no input conv seq.0.weight of shape [128, C, 7, 7]", hint)
    num_input = int(first.shape[1])
    if num_input not in SUPPORTED_INPUT_CHANNELS:
        raise McfxError(f"{source} is for {num_input} input channels; only 3, 6 and 7 exist", hint)

    reference = _reference_layout(num_input)
    missing = [k for k in reference if k not in raw and not k.endswith("num_batches_tracked")]
    unexpected = [k for k in raw if k not in reference]
    if missing or unexpected:
        parts = []
        if missing:
            parts.append(f"{len(missing)} missing keys (e.g. {missing[0]})")
        if unexpected:
            parts.append(f"{len(unexpected)} unexpected keys (e.g. {unexpected[0]})")
        raise McfxError(f"{source} does not match the official network: " + ", ".join(parts), hint)
    state: dict[str, torch.Tensor] = {}
    for key, ref in reference.items():
        value = raw.get(key)
        shape, dtype = ref
        if value is None:  # only num_batches_tracked can be absent; it does not affect inference
            state[key] = torch.zeros(shape, dtype=dtype)
            continue
        if tuple(value.shape) != shape:
            raise McfxError(f"{source}: {key} has shape {list(value.shape)}, expected {list(shape)}", hint)
        if value.is_floating_point():
            if not torch.isfinite(value).all():
                raise McfxError(f"{source}: {key} contains NaN or infinite values", "the file is corrupt")
            value = value.to(torch.float32)
        state[key] = value.to(dtype)
    return Checkpoint(num_input=num_input, state_dict=state, source=source)


def load_checkpoint(path: str | os.PathLike) -> Checkpoint:
    """Read and verify a checkpoint file (safe: weights_only=True, CPU)."""
    path = Path(path).expanduser()
    return normalise_state_dict(_read_untrusted(path), source=path.name)


def build_model(checkpoint: Checkpoint | str | os.PathLike) -> HourglassModel:
    """HourglassModel with the checkpoint loaded strictly, in eval mode (BN uses running statistics)."""
    if not isinstance(checkpoint, Checkpoint):
        checkpoint = load_checkpoint(checkpoint)
    model = HourglassModel(checkpoint.num_input)
    model.load_state_dict(checkpoint.state_dict, strict=True)
    return model.eval()


@dataclass(frozen=True)
class InstalledCheckpoint:
    """One checkpoint in the weights cache."""

    name: str
    path: str
    num_input: int
    size_bytes: int
    sha256: str
    source: str
    installed_at: str


def _read_records(weights_dir: Path) -> dict[str, dict]:
    try:
        records = json.loads((weights_dir / RECORD_NAME).read_text())
    except (OSError, ValueError):
        return {}
    return records if isinstance(records, dict) else {}


def _write_records(weights_dir: Path, records: dict[str, dict]) -> None:
    from mcfx.workspace import atomic_write_json

    atomic_write_json(weights_dir / RECORD_NAME, records)


def _is_url(source: str) -> bool:
    return urllib.parse.urlparse(source).scheme in ("http", "https", "file")


def _copy_hashing(reader, out, total: int | None, progress: Progress, label: str) -> tuple[str, int]:
    digest, size = hashlib.sha256(), 0
    # one tick per MiB; the stage's unit label says "frame", so the stage name carries the unit
    with progress.stage(f"{label} (MiB)", total=-(-total // _CHUNK) if total else 0) as tick:
        while chunk := reader.read(_CHUNK):
            size += len(chunk)
            if size > MAX_DOWNLOAD_BYTES:
                raise McfxError(
                    f"{label}: more than {MAX_DOWNLOAD_BYTES >> 20} MiB, not a MannequinChallenge checkpoint",
                    "check the URL",
                )
            digest.update(chunk)
            out.write(chunk)
            tick.advance(1)
    return digest.hexdigest(), size


def _fetch_to(source: str, out, progress: Progress, timeout: float) -> tuple[str, int]:
    if _is_url(source):
        try:
            with urllib.request.urlopen(source, timeout=timeout) as response:
                length = response.headers.get("Content-Length")
                return _copy_hashing(response, out, int(length) if length else None, progress, "download")
        except urllib.error.HTTPError as err:
            raise McfxError(f"download of {source} failed: HTTP {err.code} {err.reason}", "check the URL") from None
        except (urllib.error.URLError, TimeoutError, ConnectionError) as err:
            reason = getattr(err, "reason", err)
            raise McfxError(
                f"download of {source} failed: {reason}",
                "check the network, or download the file yourself and run `mcfx weights install FILE`",
            ) from None
    path = Path(source).expanduser()
    if not path.is_file():
        raise McfxError(f"checkpoint {source} does not exist", "pass a .pth file or an http(s) URL")
    with path.open("rb") as reader:
        return _copy_hashing(reader, out, path.stat().st_size, progress, "copy")


def install(
    source: str | os.PathLike,
    weights_dir: str | os.PathLike | None = None,
    *,
    force: bool = False,
    progress: Progress | None = None,
    timeout: float = 60.0,
) -> InstalledCheckpoint:
    """Copy (path) or download (http/https/file URL) a checkpoint, verify it, store it under its official name.

    The file is streamed to a temporary file in the cache (sha256 computed on the way), loaded and
    checked strictly, then renamed into place atomically. An existing different file of the same name
    is kept unless ``force``; re-installing identical bytes is a no-op.
    """
    progress = progress or Progress(quiet=True)
    target_dir = resolve_weights_dir(weights_dir)
    target_dir.mkdir(parents=True, exist_ok=True)
    source = str(source)
    fd, tmp_name = tempfile.mkstemp(prefix=".incoming.", suffix=".pth", dir=target_dir)
    tmp = Path(tmp_name)
    try:
        with os.fdopen(fd, "wb") as out:
            sha, size = _fetch_to(source, out, progress, timeout)
        label = Path(urllib.parse.urlparse(source).path).name if _is_url(source) else Path(source).name
        label = label or source
        checkpoint = normalise_state_dict(_read_untrusted(tmp, label), source=label)
        name = official_name(checkpoint.num_input)
        target = target_dir / name
        records = _read_records(target_dir)
        if target.exists():
            existing = records.get(name, {}).get("sha256") or _sha256_file(target)
            if existing == sha:
                tmp.unlink()
                progress.message(f"{name} is already installed (sha256 {sha[:12]})")
                return _record_to_installed(target, records.get(name) or _fresh_record(sha, size, source, checkpoint))
            if not force:
                raise McfxError(
                    f"a different {name} is already installed in {target_dir}",
                    "pass --force to replace it",
                )
        os.replace(tmp, target)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    record = _fresh_record(sha, size, source, checkpoint)
    records[name] = record
    _write_records(target_dir, records)
    progress.message(f"installed {name} ({checkpoint.num_input} input channels, sha256 {sha[:12]})")
    return _record_to_installed(target, record)


def _fresh_record(sha: str, size: int, source: str, checkpoint: Checkpoint) -> dict:
    if not _is_url(source):
        source = str(Path(source).expanduser().resolve())
    return {
        "num_input": checkpoint.num_input,
        "size_bytes": size,
        "sha256": sha,
        "source": source,
        "installed_at": datetime.now(timezone.utc).isoformat(timespec="seconds"),
    }


def _record_to_installed(path: Path, record: dict) -> InstalledCheckpoint:
    return InstalledCheckpoint(
        name=path.name,
        path=str(path),
        num_input=int(record["num_input"]),
        size_bytes=int(record["size_bytes"]),
        sha256=str(record["sha256"]),
        source=str(record.get("source", "unknown")),
        installed_at=str(record.get("installed_at", "unknown")),
    )


def _sha256_file(path: Path) -> str:
    digest = hashlib.sha256()
    with path.open("rb") as f:
        while chunk := f.read(_CHUNK):
            digest.update(chunk)
    return digest.hexdigest()


def list_installed(weights_dir: str | os.PathLike | None = None) -> list[InstalledCheckpoint]:
    """Official checkpoints present in the cache, by channel count. Files placed there by hand are
    listed too (hashed on the fly, source 'unknown') but not verified until loaded."""
    target_dir = resolve_weights_dir(weights_dir)
    records = _read_records(target_dir)
    found = []
    for num_input in SUPPORTED_INPUT_CHANNELS:
        path = target_dir / official_name(num_input)
        if not path.is_file():
            continue
        record = records.get(path.name)
        if record is None or int(record.get("size_bytes", -1)) != path.stat().st_size:
            record = {"num_input": num_input, "size_bytes": path.stat().st_size, "sha256": _sha256_file(path),
                      "source": "unknown (not installed by mcfx)", "installed_at": "unknown"}
        found.append(_record_to_installed(path, record))
    return found


def installed_as_dicts(items: list[InstalledCheckpoint]) -> list[dict]:
    """JSON-ready rows (for ``mcfx weights list --json``)."""
    return [asdict(item) for item in items]
