"""What an effect reads from a clip, behind one small interface: frames at the output size; depth,
cameras and person masks at the working size. In memory (tests, Python users) or over a workspace
(the CLI), where source frames are decoded sequentially into a sliding window so memory stays flat.
"""

from __future__ import annotations

from collections import OrderedDict
from dataclasses import dataclass
from typing import Iterator, Protocol, Sequence

import numpy as np

from mcfx.errors import McfxError
from mcfx.geometry import Camera


class ClipView(Protocol):
    """Random access to one clip. frame(i): (H, W, 3) uint8 at the output size; depth(i): (h, w) float32
    > 0; camera(i): Camera whose K matches the depth maps; person(i): (h, w) bool or None."""

    n_frames: int

    def frame(self, i: int) -> np.ndarray: ...

    def depth(self, i: int) -> np.ndarray: ...

    def camera(self, i: int) -> Camera: ...

    def person(self, i: int) -> np.ndarray | None: ...


@dataclass
class ArrayClip:
    """A ClipView over in-memory arrays: frames (N, H, W, 3), depths (N, h, w), cameras, masks (N, h, w)."""

    frames: np.ndarray
    depths: np.ndarray
    cameras: Sequence[Camera]
    masks: np.ndarray | None = None

    @property
    def n_frames(self) -> int:
        return len(self.frames)

    def frame(self, i: int) -> np.ndarray:
        return np.asarray(self.frames[i])

    def depth(self, i: int) -> np.ndarray:
        return np.asarray(self.depths[i], np.float32)

    def camera(self, i: int) -> Camera:
        return self.cameras[i]

    def person(self, i: int) -> np.ndarray | None:
        return None if self.masks is None else np.asarray(self.masks[i]) > 0


class WorkspaceClip:
    """A ClipView over a finished `mcfx depth` workspace, frames at the source resolution.

    Source frames are decoded in order and kept for `window` frames behind the newest one asked for
    (effects that look at neighbouring frames ask for i - window .. i + window); asking further back
    restarts the decoder there.
    """

    def __init__(self, ws, window: int = 16):
        self.ws = ws
        self.n_frames = ws.n_frames
        missing = [i for i in range(self.n_frames) if not ws.depth_path(i).exists()]
        if missing:
            raise McfxError(f"{ws.path} has no depth for {len(missing)} of {self.n_frames} frames "
                            f"(first: {missing[0]})", "run `mcfx depth CLIP` first")
        self._cameras = ws.load_cameras()
        if len(self._cameras) < self.n_frames:
            raise McfxError(f"{ws.path}/cameras.json has {len(self._cameras)} cameras for {self.n_frames} frames",
                            "rerun `mcfx depth CLIP --force`")
        self.size = ws.source_size
        self.window = int(window)
        self._frames: OrderedDict[int, np.ndarray] = OrderedDict()
        self._reader: Iterator[np.ndarray] | None = None
        self._next = 0

    def _restart(self, start: int) -> None:
        if self._reader is not None:
            self._reader.close()
        self._reader = iter(self.ws.source_frames(start=start))
        self._next = start
        self._frames.clear()

    def frame(self, i: int) -> np.ndarray:
        if not 0 <= i < self.n_frames:
            raise IndexError(i)
        if i in self._frames:
            return self._frames[i]
        if self._reader is None or i < self._next:
            self._restart(max(0, i - self.window) if self._reader is not None else 0)
        while self._next <= i:
            try:
                frame = next(self._reader)
            except StopIteration:
                raise McfxError(f"{self.ws.source_path} ended after {self._next} frames, the workspace expects "
                                f"{self.n_frames}", "the source clip changed: rerun `mcfx depth CLIP --force`") from None
            self._frames[self._next] = frame
            self._next += 1
            for old in [k for k in self._frames if k < self._next - 1 - 2 * self.window]:
                del self._frames[old]
        return self._frames[i]

    def depth(self, i: int) -> np.ndarray:
        return self.ws.load_depth(i).astype(np.float32)

    def camera(self, i: int) -> Camera:
        return self._cameras[i]

    def person(self, i: int) -> np.ndarray | None:
        return self.ws.load_people_mask(i)

    def close(self) -> None:
        if self._reader is not None:
            self._reader.close()
            self._reader = None
        self._frames.clear()


def upsample_depth_to(depth: np.ndarray, frame: np.ndarray) -> np.ndarray:
    """Working-resolution depth (h, w) at the frame's size, edges snapped to the frame (edge-aware)."""
    if depth.shape == frame.shape[:2]:
        return depth.astype(np.float32)
    from mcfx.export import upsample_depth

    return upsample_depth(depth, frame, (frame.shape[1], frame.shape[0]))


def open_workspace_clip(clip: str, workspace: str | None = None, fps: float | None = None,
                        window: int = 16, progress=None) -> WorkspaceClip:
    """The ClipView an effect command works on: CLIP is a workspace folder, or a clip whose workspace
    (default `<clip stem>.mcfx/`, or `workspace`) is reused, running `mcfx depth` first when it has no depth.
    """
    from pathlib import Path

    from mcfx.workspace import MANIFEST, Workspace, default_workspace_path

    path = Path(clip)
    if not path.exists():
        raise McfxError(f"{clip} does not exist", "pass a video file, an image folder or an mcfx workspace")
    if path.is_dir() and (path / MANIFEST).exists():
        return WorkspaceClip(Workspace.existing(path), window)
    ws_path = Path(workspace) if workspace else default_workspace_path(path)
    if (ws_path / MANIFEST).exists():
        ws = Workspace.existing(ws_path)  # keep its working resolution: reopening with another would reset it
        if Path(ws.manifest.get("source", {}).get("path", "")) != path.resolve():
            raise McfxError(f"workspace {ws_path} belongs to another clip", "choose another folder with --workspace")
    else:
        ws = Workspace.open(path, ws_path, fps=fps)
    if not all(ws.depth_path(i).exists() for i in range(ws.n_frames)):
        _run_depth(path, ws_path, fps, progress)
        ws = Workspace.existing(ws_path)
    return WorkspaceClip(ws, window)


def _run_depth(clip, ws_path, fps, progress) -> None:
    try:
        from mcfx.pipeline import DepthOptions, run_depth  # the `mcfx depth` pipeline as a library call
    except ImportError:
        raise McfxError(f"{clip} has no depth yet", f"run `mcfx depth {clip}` first") from None
    run_depth(clip, ws_path, DepthOptions(fps=fps), progress=progress)
