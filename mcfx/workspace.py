"""The clip's workspace folder: manifest, a stage cache keyed by parameters, atomic writes and a lock.

Layout (the public contract that stages, effects, scripts and tests read)::

    <clip>.mcfx/
      manifest.json        source, fps, frame count, sizes, mcfx version, stages with parameters
      frames.npy           decoded frames at working resolution (N, H, W, 3) uint8 (internal cache)
      cameras.json         per-frame K and world_to_cam at working resolution (+ sparse.npz)
      pairs.json           [{"ref", "src", "baseline", "overlap"}, ...]
      parallax/%05d.npz    depth (0 = invalid), confidence, epipolar_confidence, sources
      people/%05d.png      uint8 mask, 255 = person; people/keypoints.json
      depth/%05d.npy       float32 z-depth in scene units, every pixel > 0

A stage is recomputed when its parameters or any stage it depends on changed, or with `force`;
per-frame stages resume by skipping frames whose file already exists.
"""

from __future__ import annotations

import fcntl
import hashlib
import io
import json
import os
import shutil
import tempfile
import time
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from collections.abc import Sequence as SequenceABC
from typing import Any, Iterable, Iterator, Sequence

import cv2
import numpy as np

from mcfx import __version__
from mcfx.errors import McfxError, WorkspaceBusyError
from mcfx.geometry import Camera

MANIFEST = "manifest.json"


class FrameSequence(SequenceABC):
    """Per-frame arrays made on demand by `load(i)`, held by nobody: a clip-long stack of full-frame maps
    (depth, keypoint labels) would make memory grow with the clip's length."""

    def __init__(self, n: int, load):
        self._n, self._load = int(n), load

    def __len__(self) -> int:
        return self._n

    def __getitem__(self, i):
        if isinstance(i, slice):
            return [self[j] for j in range(*i.indices(self._n))]
        if not -self._n <= i < self._n:
            raise IndexError(f"frame {i} of {self._n}")
        return self._load(int(i) % self._n)


class FrameStore(FrameSequence):
    """The working-resolution frames of a clip, an (N, H, W, 3) uint8 .npy read one frame at a time (pread:
    no frame stays resident after use, as a memory map's pages would — 265 MB on a 600-frame clip).
    Indexing gives a read-only (H, W, 3) array; `shape`, `dtype` and `ndim` describe the whole clip;
    np.asarray(store) reads every frame into one array (for small clips and tests only)."""

    def __init__(self, path: str | os.PathLike):
        self.path = Path(path)
        with open(self.path, "rb") as f:
            version = np.lib.format.read_magic(f)
            read_header = np.lib.format.read_array_header_1_0 if version == (1, 0) else \
                np.lib.format.read_array_header_2_0
            shape, fortran, dtype = read_header(f)
            offset = f.tell()
        if fortran or len(shape) != 4:
            raise McfxError(f"{self.path} is not a frame stack", "delete it; the next run decodes the clip again")
        self.shape, self.dtype, self.ndim = tuple(shape), np.dtype(dtype), 4
        self._frame_bytes = int(np.prod(shape[1:])) * self.dtype.itemsize
        self._offset = offset
        self._fd = os.open(self.path, os.O_RDONLY)
        super().__init__(shape[0], self._read)

    def _read(self, i: int) -> np.ndarray:
        data = os.pread(self._fd, self._frame_bytes, self._offset + i * self._frame_bytes)
        if len(data) != self._frame_bytes:
            raise McfxError(f"{self.path} is truncated", "delete it; the next run decodes the clip again")
        return np.frombuffer(data, self.dtype).reshape(self.shape[1:])

    def __array__(self, dtype=None, copy=None):
        out = np.stack([self[i] for i in range(len(self))])
        return out if dtype is None else out.astype(dtype)

    def __del__(self):
        fd = getattr(self, "_fd", None)
        if fd is not None:
            try:
                os.close(fd)
            except OSError:
                pass


def frame_stack(frames) -> np.ndarray | FrameStore:
    """Frames as given where they are already an indexable stack with a shape (ndarray, FrameStore), so a
    workspace's frames are never read whole; anything else (a list of frames) stacked into an array."""
    if isinstance(frames, (np.ndarray, FrameStore)):
        return frames
    return np.asarray(frames)


# ---------------------------------------------------------------- atomic writes

@contextmanager
def atomic_file(path: str | os.PathLike):
    """A binary file to write `path` through: readers see the old file or the whole new one, never a partial
    file (a temporary file beside it, renamed over it when the block ends without an error)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            yield f
        os.chmod(tmp, default_file_mode())  # mkstemp makes 0600; outputs should get the usual permissions
        os.replace(tmp, path)
    except OSError as err:
        Path(tmp).unlink(missing_ok=True)
        if err.filename is None:  # e.g. ENOSPC from write(): name the file it was for
            raise OSError(err.errno, err.strerror, str(path)) from err
        raise
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> None:
    """Write `data` to `path` so readers see the old file or the whole new one, never a partial file."""
    with atomic_file(path) as f:
        f.write(data)


def atomic_stream_npy(path: str | os.PathLike, rows: Iterable[np.ndarray], n_rows: int) -> int:
    """Write an (n_rows, ...) .npy from `rows` (equal shape and dtype) as they come, atomically: a long clip's
    frames never sit in memory together. Returns the number of rows written; fewer or more than `n_rows`
    is an error (the header already gave the length)."""
    count = 0
    with atomic_file(path) as f:
        for row in rows:
            row = np.ascontiguousarray(row)
            if count == 0:
                header = {"descr": np.lib.format.dtype_to_descr(row.dtype), "fortran_order": False,
                          "shape": (n_rows, *row.shape)}
                np.lib.format.write_array_header_1_0(f, header)
                shape, dtype = row.shape, row.dtype
            elif row.shape != shape or row.dtype != dtype:
                raise ValueError(f"row {count} of {path} is {row.shape} {row.dtype}, not {shape} {dtype}")
            if count == n_rows:
                raise ValueError(f"{path}: more than the {n_rows} rows announced")
            f.write(row.tobytes())
            count += 1
        if count != n_rows:
            raise ValueError(f"{path}: {count} rows written, {n_rows} announced")
    return count


def default_file_mode() -> int:
    """0666 minus the process umask: the mode a plain open() would give a new file."""
    umask = os.umask(0)
    os.umask(umask)
    return 0o666 & ~umask


def atomic_write_json(path: str | os.PathLike, obj: Any) -> None:
    atomic_write_bytes(path, (json.dumps(obj, indent=1, default=_json_default) + "\n").encode())


def atomic_save_npy(path: str | os.PathLike, array: np.ndarray) -> None:
    buf = io.BytesIO()
    np.save(buf, array, allow_pickle=False)
    atomic_write_bytes(path, buf.getvalue())


def atomic_save_npz(path: str | os.PathLike, compress: bool = True, **arrays: np.ndarray) -> None:
    """compress=False for per-frame float maps: zlib shrinks noisy float32 by only ~25 % and cost 0.15 s a
    frame (a quarter of the parallax stage)."""
    buf = io.BytesIO()
    (np.savez_compressed if compress else np.savez)(buf, **arrays)
    atomic_write_bytes(path, buf.getvalue())


def atomic_write_image(path: str | os.PathLike, image: np.ndarray) -> None:
    """PNG (8 or 16 bit, grey or RGB) or JPEG, chosen by suffix; RGB input."""
    path = Path(path)
    if image.ndim == 3:
        image = cv2.cvtColor(image, cv2.COLOR_RGB2BGR)
    ok, buf = cv2.imencode(path.suffix, image)
    if not ok:
        raise RuntimeError(f"could not encode {path}")
    atomic_write_bytes(path, buf.tobytes())


def _json_default(obj: Any) -> Any:
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, (np.integer,)):
        return int(obj)
    if isinstance(obj, (np.floating,)):
        return float(obj)
    if isinstance(obj, (np.bool_,)):
        return bool(obj)
    if isinstance(obj, Path):
        return str(obj)
    raise TypeError(f"not JSON serialisable: {type(obj)}")


def params_key(params: dict, upstream: list[str]) -> str:
    blob = json.dumps({"params": params, "upstream": upstream}, sort_keys=True, default=_json_default)
    return hashlib.sha256(blob.encode()).hexdigest()[:16]


# ---------------------------------------------------------------- workspace

@contextmanager
def folder_lock(folder: str | os.PathLike, what: str = "workspace") -> Iterator[None]:
    """Exclusive lock on `folder` (its `.lock` file) for the duration; another process gets
    WorkspaceBusyError at once. The kernel releases it when the holder dies, however it dies."""
    folder = Path(folder)
    f = open(folder / ".lock", "a+")
    try:
        fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        f.close()
        raise WorkspaceBusyError(f"{what} {folder} is in use by another mcfx process",
                                 "wait for it to finish or use another -o folder") from None
    try:
        yield
    finally:
        fcntl.flock(f, fcntl.LOCK_UN)
        f.close()


def default_workspace_path(clip: Path) -> Path:
    """`<clip stem>.mcfx/` beside the clip; in the current folder when the clip's folder is read-only."""
    clip = Path(clip).resolve()
    beside = clip.parent / f"{clip.stem if clip.is_file() else clip.name}.mcfx"
    if os.access(clip.parent, os.W_OK):
        return beside
    return Path.cwd() / beside.name


@dataclass
class Stage:
    """One stage's cache record. Use through `Workspace.stage(...)`."""

    workspace: "Workspace"
    name: str
    params: dict
    depends_on: list[str]
    outputs: list[str]
    key: str = ""
    done: bool = False

    def begin(self, force: bool = False) -> None:
        """Start (or resume) the stage: clears its outputs when parameters/upstream changed or `force`."""
        record = self.workspace.manifest["stages"].get(self.name)
        stale = record is None or record.get("key") != self.key or force
        if stale:
            for rel in self.outputs:
                target = self.workspace.path / rel
                if target.is_dir():
                    shutil.rmtree(target)
                elif target.exists():
                    target.unlink()
        self.workspace.manifest["stages"][self.name] = {
            "key": self.key, "params": self.params, "depends_on": self.depends_on, "complete": False,
            "started": time.strftime("%Y-%m-%dT%H:%M:%S"),
            **({} if stale or record is None else {"resumed": True}),
        }
        self.workspace.save_manifest()
        self.done = False

    def finish(self, summary: dict | None = None) -> None:
        record = self.workspace.manifest["stages"][self.name]
        record["complete"] = True
        record["finished"] = time.strftime("%Y-%m-%dT%H:%M:%S")
        if summary:
            record["summary"] = summary
        self.workspace.save_manifest()
        self.done = True

    @property
    def summary(self) -> dict:
        return self.workspace.manifest["stages"].get(self.name, {}).get("summary", {})


@dataclass
class Workspace:
    """A clip's workspace folder. Create with `Workspace.open(clip)`."""

    path: Path
    manifest: dict = field(default_factory=dict)
    _lock_file: Any = None

    # --- creation

    @classmethod
    def open(cls, clip: str | os.PathLike, out: str | os.PathLike | None = None, fps: float | None = None,
             long_side: int = 512, max_frames: int | None = None) -> "Workspace":
        """Open (or create) the workspace of `clip` at `out` (default `<clip stem>.mcfx/` beside it)."""
        from mcfx.video import probe, working_size

        clip = Path(clip)
        info = probe(clip, fps=fps)
        path = Path(out) if out is not None else default_workspace_path(clip)
        n_frames = info.n_frames if max_frames is None else min(info.n_frames, max_frames)
        if n_frames < 2:
            raise McfxError(f"{clip} has only {n_frames} frame; depth needs a moving camera over several frames",
                            "pass a longer clip")
        w, h = working_size(info.width, info.height, long_side)
        source = {
            "path": str(clip.resolve()), "fps": info.fps, "n_frames": n_frames, "size": [info.width, info.height],
            "rotation": info.rotation, "has_audio": info.has_audio, "is_image_folder": info.is_image_folder,
            "bytes": _source_bytes(clip),
        }
        ws = cls(path)
        if (path / MANIFEST).exists():
            ws.manifest = json.loads((path / MANIFEST).read_text())
            old = ws.manifest.get("source", {})
            if old.get("path") != source["path"] or old.get("bytes") != source["bytes"]:
                raise McfxError(f"workspace {path} belongs to another clip ({old.get('path')})",
                                "choose another folder with -o")
            if ws.manifest.get("working_size") != [w, h] or old.get("n_frames") != n_frames:
                ws.manifest["stages"] = {}  # a different working resolution invalidates everything
        elif path.exists() and any(path.iterdir()):
            raise McfxError(f"{path} exists and is not an mcfx workspace", "choose another folder with -o")
        path.mkdir(parents=True, exist_ok=True)
        ws.manifest.update({
            "mcfx_version": __version__, "source": source, "fps": info.fps, "n_frames": n_frames,
            "source_size": [info.width, info.height], "working_size": [w, h],
        })
        ws.manifest.setdefault("stages", {})
        ws.save_manifest()
        return ws

    @classmethod
    def existing(cls, path: str | os.PathLike) -> "Workspace":
        """Open a workspace folder that already exists (for effects given a workspace instead of a clip)."""
        path = Path(path)
        if not (path / MANIFEST).exists():
            raise McfxError(f"{path} is not an mcfx workspace (no manifest.json)", "run `mcfx depth CLIP` first")
        return cls(path, json.loads((path / MANIFEST).read_text()))

    def save_manifest(self) -> None:
        atomic_write_json(self.path / MANIFEST, self.manifest)

    # --- locking

    def lock(self):
        """Exclusive writer lock; a second process gets WorkspaceBusyError at once."""
        return folder_lock(self.path, "workspace")

    # --- stage cache

    def stage(self, name: str, params: dict, depends_on: tuple[str, ...] | list[str] = (),
              outputs: tuple[str, ...] | list[str] = ()) -> Stage:
        """The cache record of stage `name`; `.done` tells whether its finished result can be reused."""
        upstream = [self.manifest["stages"].get(dep, {}).get("key", "missing") for dep in depends_on]
        key = params_key(params, upstream)
        record = self.manifest["stages"].get(name, {})
        done = bool(record.get("complete")) and record.get("key") == key and all(
            self.manifest["stages"].get(dep, {}).get("complete") for dep in depends_on)
        return Stage(self, name, params, list(depends_on), list(outputs), key, done)

    # --- basic facts

    @property
    def n_frames(self) -> int:
        return int(self.manifest["n_frames"])

    @property
    def fps(self) -> float:
        return float(self.manifest["fps"])

    @property
    def working_size(self) -> tuple[int, int]:
        w, h = self.manifest["working_size"]
        return int(w), int(h)

    @property
    def source_size(self) -> tuple[int, int]:
        w, h = self.manifest["source_size"]
        return int(w), int(h)

    @property
    def source_path(self) -> Path:
        return Path(self.manifest["source"]["path"])

    # --- readers of the public layout

    def frames(self) -> FrameStore:
        """Working-resolution frames (N, H, W, 3) uint8, decoded once into frames.npy and read from there one
        frame at a time (`FrameStore`)."""
        cache = self.path / "frames.npy"
        stage = self.stage("decode", {"working_size": list(self.working_size), "n_frames": self.n_frames})
        if stage.done and cache.exists():
            return FrameStore(cache)
        from mcfx.video import read_frames

        stage.begin()
        try:  # streamed to disk: a 600-frame clip held whole would be 265 MB, and twice that while stacked
            n = atomic_stream_npy(cache, read_frames(self.source_path, self.working_size, stop=self.n_frames),
                                  self.n_frames)
        except ValueError as err:  # the probe counted the frames by decoding them all, so only a changed file
            raise McfxError(f"{self.source_path} decodes differently than when it was opened ({err})",
                            "check that the file is not being written to, then run again") from None
        stage.finish({"frames": n})
        return FrameStore(cache)

    def source_frames(self, start: int = 0, stop: int | None = None) -> Iterator[np.ndarray]:
        """Frames at the source resolution, streamed (effects render at this size)."""
        from mcfx.video import read_frames

        stop = self.n_frames if stop is None else min(stop, self.n_frames)
        return read_frames(self.source_path, None, start, stop)

    def load_camera_json(self) -> dict:
        path = self.path / "cameras.json"
        if not path.exists():
            raise McfxError(f"{self.path} has no cameras.json", "run `mcfx cameras CLIP` or `mcfx depth CLIP` first")
        return json.loads(path.read_text())

    def load_cameras(self) -> list[Camera]:
        """Per-frame cameras at working resolution (unregistered frames keep an interpolated pose)."""
        data = self.load_camera_json()
        return [Camera(np.asarray(f["K"], float), np.asarray(f["world_to_cam"], float)) for f in data["frames"]]

    def load_pairs(self) -> list[dict]:
        return json.loads((self.path / "pairs.json").read_text())

    def depth_path(self, index: int) -> Path:
        return self.path / "depth" / f"{index:05d}.npy"

    def engine_depth_path(self, index: int) -> Path:
        """The depth engine's own output, before temporal fusion (`depth/` is the final depth)."""
        return self.path / "depth_engine" / f"{index:05d}.npy"

    def load_depth(self, index: int) -> np.ndarray:
        path = self.depth_path(index)
        if not path.exists():
            raise McfxError(f"{self.path} has no depth for frame {index}", "run `mcfx depth CLIP` first")
        return np.load(path, allow_pickle=False)

    def people_path(self, index: int) -> Path:
        return self.path / "people" / f"{index:05d}.png"

    def load_people_mask(self, index: int) -> np.ndarray:
        """(H, W) bool person mask; all False when the people stage found nobody or has not run."""
        path = self.people_path(index)
        if not path.exists():
            w, h = self.working_size
            return np.zeros((h, w), bool)
        return cv2.imread(str(path), cv2.IMREAD_GRAYSCALE) > 127

    def people_tracks_path(self, index: int) -> Path:
        return self.path / "people" / "tracks" / f"{index:05d}.png"

    def load_people_tracks(self, index: int) -> np.ndarray | None:
        """(H, W) int32 track map (0 = nobody, k = track k - 1), or None when the people stage wrote none."""
        path = self.people_tracks_path(index)
        if not path.exists():
            return None
        return cv2.imread(str(path), cv2.IMREAD_UNCHANGED).astype(np.int32)

    def parallax_path(self, index: int) -> Path:
        return self.path / "parallax" / f"{index:05d}.npz"

    def load_parallax(self, index: int, keys: Sequence[str] | None = None) -> dict[str, np.ndarray]:
        """parallax/%05d.npz as a dict: every array, or only those of `keys` that the file has."""
        with np.load(self.parallax_path(index), allow_pickle=False) as data:
            return {k: data[k] for k in data.files if keys is None or k in keys}


def _source_bytes(clip: Path) -> int:
    if clip.is_dir():
        return sum(p.stat().st_size for p in clip.iterdir() if p.is_file())
    return clip.stat().st_size
