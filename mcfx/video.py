"""Reading and writing clips: video files (any container/codec ffmpeg reads) and image-sequence folders.

One reader and one writer for all of mcfx. Frames are uint8 RGB arrays (H, W, 3). ffmpeg applies the
container's rotation when decoding, so frames and `VideoInfo.width/height` are upright.
"""

from __future__ import annotations

import os
import re
import subprocess
import tempfile
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Iterator

import cv2
import numpy as np

from mcfx.errors import McfxError

IMAGE_SUFFIXES = (".jpg", ".jpeg", ".png")
DEFAULT_FOLDER_FPS = 24.0


@dataclass(frozen=True)
class VideoInfo:
    """What mcfx needs to know about a clip. width/height are upright (after rotation)."""

    path: Path
    fps: float
    width: int
    height: int
    n_frames: int
    rotation: int = 0
    has_audio: bool = False
    is_image_folder: bool = False

    @property
    def size(self) -> tuple[int, int]:
        return self.width, self.height


def working_size(width: int, height: int, long_side: int = 512, multiple: int = 16) -> tuple[int, int]:
    """(W, H) with the long side near `long_side`, both multiples of `multiple`, aspect kept: 16:9 -> 512x288."""
    long_side = min(long_side, max(width, height))  # never upscale a small clip
    scale = long_side / max(width, height)
    w = max(multiple, int(round(width * scale / multiple)) * multiple)
    h = max(multiple, int(round(height * scale / multiple)) * multiple)
    return w, h


def _ffmpeg_exe() -> str:
    import imageio_ffmpeg

    return imageio_ffmpeg.get_ffmpeg_exe()


def _image_files(folder: Path) -> list[Path]:
    return sorted(p for p in folder.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES and p.is_file())


def probe(path: str | os.PathLike, fps: float | None = None) -> VideoInfo:
    """Inspect a clip without decoding it all. `fps` applies to image folders (default 24), not videos.

    Raises McfxError for a missing path, a file that is not a video, or a clip with no frames.
    """
    path = Path(path)
    if not path.exists():
        raise McfxError(f"{path} does not exist", "check the path of the clip")
    if path.is_dir():
        files = _image_files(path)
        if not files:
            raise McfxError(f"{path} holds no .jpg or .png frames", "pass a video file or a folder of images")
        first = cv2.imread(str(files[0]), cv2.IMREAD_COLOR)
        if first is None:
            raise McfxError(f"{files[0]} is not a readable image", "remove or replace that file")
        return VideoInfo(path, float(fps or DEFAULT_FOLDER_FPS), first.shape[1], first.shape[0], len(files),
                         is_image_folder=True)
    if path.stat().st_size == 0:
        raise McfxError(f"{path} is empty (0 bytes)", "the copy or export did not finish: copy or export it again")
    result = subprocess.run([_ffmpeg_exe(), "-hide_banner", "-i", str(path)], capture_output=True, text=True)
    text = result.stderr
    video = re.search(r"Stream #\S+.*?: Video: .*?, (\d{2,5})x(\d{2,5})", text)
    if video is None:
        if "moov atom not found" in text:
            raise McfxError(f"{path} is truncated or corrupt: its index (moov atom) is missing",
                            "copy or export the clip again; a recording that was cut off cannot be read")
        if re.search(r"Stream #\S+.*?: Audio: ", text):
            raise McfxError(f"{path} has no video stream (audio only)", "pass the video file, not its sound track")
        raise McfxError(f"{path} is not a video ffmpeg can read", "pass an mp4/mov/mkv/avi file or an image folder")
    width, height = int(video.group(1)), int(video.group(2))
    rot = re.search(r"rotation of (-?[\d.]+) degrees", text) or re.search(r"rotate\s*:\s*(-?\d+)", text)
    rotation = int(round(float(rot.group(1)))) % 360 if rot else 0
    if rotation in (90, 270):
        width, height = height, width
    rate = re.search(r"([\d.]+) fps", text) or re.search(r"([\d.]+) tbr", text)
    # a video's own frame rate wins: `fps` is for image folders (and streams that carry none)
    src_fps = float(rate.group(1)) if rate else float(fps or 0.0)
    if src_fps <= 0:
        raise McfxError(f"{path} has no frame rate", "pass --fps")
    n_frames, partial = decode_check(path)
    if n_frames == 0:
        raise McfxError(f"{path} has no decodable frames (empty or corrupt stream)", "re-export the clip")
    if partial:
        duration = re.search(r"Duration: (\d+):(\d+):([\d.]+)", text)
        listed = ""
        if duration:
            seconds = int(duration.group(1)) * 3600 + int(duration.group(2)) * 60 + float(duration.group(3))
            listed = f" of the {round(seconds * src_fps)} it lists"
        raise McfxError(f"{path} is truncated or corrupt: only {n_frames} frames{listed} decode (partial file)",
                        "copy or export the clip again")
    return VideoInfo(path, src_fps, width, height, n_frames, rotation, " Audio: " in text, False)


def count_frames(path: Path) -> int:
    """Exact number of decodable frames (decodes the stream; metadata counts are unreliable)."""
    return decode_check(path)[0]


def decode_check(path: Path) -> tuple[int, bool]:
    """(decodable frames, whether the file ends early: ffmpeg's "partial file" of a cut-off copy).

    Decodes the first video stream once (metadata counts are unreliable)."""
    cmd = [_ffmpeg_exe(), "-hide_banner", "-nostdin", "-i", str(path), "-map", "0:v:0", "-vf", "null", "-f", "null", "-"]
    result = subprocess.run(cmd, capture_output=True, text=True, errors="replace")
    counts = re.findall(r"frame=\s*(\d+)", result.stderr)
    if result.returncode != 0 or not counts:
        return 0, False
    return int(counts[-1]), "partial file" in result.stderr


def read_frames(
    path: str | os.PathLike,
    size: tuple[int, int] | None = None,
    start: int = 0,
    stop: int | None = None,
) -> Iterator[np.ndarray]:
    """Yield uint8 RGB frames [start, stop) of a clip, resized (area filter) to `size` = (W, H) if given."""
    path = Path(path)
    if path.is_dir():
        files = _image_files(path)[start:stop]
        for file in files:
            bgr = cv2.imread(str(file), cv2.IMREAD_COLOR)
            if bgr is None:
                raise McfxError(f"{file} is not a readable image", "remove or replace that file")
            yield _resize(cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB), size)
        return
    import imageio_ffmpeg

    try:
        with warnings.catch_warnings():  # imageio warns when rotation changes the frame size: expected
            warnings.simplefilter("ignore")
            # every decoded frame once, as count_frames counts them: without passthrough ffmpeg repeats and
            # drops frames of a variable-frame-rate clip to make a constant rate
            gen = imageio_ffmpeg.read_frames(str(path), pix_fmt="rgb24", output_params=["-fps_mode", "passthrough"])
            meta = next(gen)
    except (RuntimeError, OSError, StopIteration) as err:
        raise McfxError(f"cannot decode {path}: {str(err).splitlines()[0] if str(err) else 'no stream'}",
                        "re-export the clip as H.264 mp4") from None
    w, h = meta["size"]
    try:
        for i, buf in enumerate(gen):
            if stop is not None and i >= stop:
                break
            if i < start:
                continue
            frame = np.frombuffer(buf, np.uint8).reshape(h, w, 3)
            yield _resize(frame, size)
    finally:
        gen.close()


def read_all(path: str | os.PathLike, size: tuple[int, int] | None = None) -> np.ndarray:
    """All frames as one (N, H, W, 3) array (working-resolution clips are small enough)."""
    frames = list(read_frames(path, size))
    if not frames:
        raise McfxError(f"{path} has no decodable frames", "re-export the clip")
    return np.stack(frames)


def _resize(frame: np.ndarray, size: tuple[int, int] | None) -> np.ndarray:
    if size is None or (frame.shape[1], frame.shape[0]) == tuple(size):
        return frame
    shrinking = size[0] < frame.shape[1]
    return cv2.resize(frame, tuple(size), interpolation=cv2.INTER_AREA if shrinking else cv2.INTER_LINEAR)


class VideoWriter:
    """H.264 yuv420p mp4 writer; the file appears (atomically renamed) only when closed without error.

    `audio_from`: a clip whose audio track is carried over (ignored when it has none).
    Sizes are kept exactly (no macro-block resize); odd sizes are padded by one pixel, which H.264
    yuv420p requires.
    """

    def __init__(self, path: str | os.PathLike, fps: float, size: tuple[int, int],
                 audio_from: str | os.PathLike | None = None, quality: int = 8):
        import imageio_ffmpeg

        self.path = Path(path)
        self.size = (int(size[0]), int(size[1]))
        self._even = (self.size[0] + self.size[0] % 2, self.size[1] + self.size[1] % 2)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{self.path.stem}.", suffix=".mp4", dir=self.path.parent)
        os.close(fd)
        self._tmp = Path(tmp)
        audio = None
        if audio_from is not None and not Path(audio_from).is_dir() and _has_audio(Path(audio_from)):
            audio = str(audio_from)
        self._gen = imageio_ffmpeg.write_frames(
            str(self._tmp), self._even, fps=float(fps), codec="libx264", pix_fmt_out="yuv420p", quality=quality,
            macro_block_size=1, audio_path=audio, ffmpeg_log_level="error", audio_codec="aac" if audio else None,
            output_params=["-shortest", "-movflags", "+faststart"] if audio else ["-movflags", "+faststart"],
        )
        self._gen.send(None)
        self.n_written = 0

    def write(self, frame: np.ndarray) -> None:
        if frame.dtype != np.uint8 or frame.shape[:2] != (self.size[1], self.size[0]):
            raise ValueError(f"expected uint8 frame of {self.size[1]}x{self.size[0]}, got {frame.dtype} {frame.shape}")
        if self._even != self.size:
            frame = cv2.copyMakeBorder(frame, 0, self._even[1] - self.size[1], 0, self._even[0] - self.size[0],
                                       cv2.BORDER_REPLICATE)
        self._gen.send(np.ascontiguousarray(frame))
        self.n_written += 1

    def close(self, keep: bool = True) -> None:
        if self._gen is None:
            return
        try:
            self._gen.close()
        finally:
            self._gen = None
        if keep and self.n_written > 0:
            from mcfx.workspace import default_file_mode

            os.chmod(self._tmp, default_file_mode())
            os.replace(self._tmp, self.path)
        else:
            self._tmp.unlink(missing_ok=True)

    def __enter__(self) -> "VideoWriter":
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        self.close(keep=exc_type is None)


def _has_audio(path: Path) -> bool:
    result = subprocess.run([_ffmpeg_exe(), "-hide_banner", "-i", str(path)], capture_output=True, text=True)
    return " Audio: " in result.stderr
