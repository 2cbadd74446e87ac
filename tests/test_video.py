"""Video I/O: probing, decoding at working resolution, writing with audio, bad input."""

import subprocess
from pathlib import Path

import cv2
import numpy as np
import pytest

from mcfx.errors import McfxError
from mcfx.video import VideoWriter, probe, read_all, working_size, _ffmpeg_exe


def _make_clip(path: Path, size=(320, 180), fps=25, seconds=1.0, audio=True, extra=()):
    cmd = [_ffmpeg_exe(), "-hide_banner", "-loglevel", "error", "-y",
           "-f", "lavfi", "-i", f"testsrc=size={size[0]}x{size[1]}:rate={fps}"]
    if audio:
        cmd += ["-f", "lavfi", "-i", "sine=frequency=440"]
    cmd += ["-t", str(seconds), "-c:v", "libx264", "-pix_fmt", "yuv420p", *extra]
    if audio:
        cmd += ["-c:a", "aac", "-shortest"]
    subprocess.run(cmd + [str(path)], check=True)
    return path


def test_working_size_keeps_aspect_and_multiples_of_16():
    assert working_size(1920, 1080) == (512, 288)
    assert working_size(854, 480) == (512, 288)
    assert working_size(1080, 1920) == (288, 512)
    assert working_size(640, 480) == (512, 384)
    w, h = working_size(300, 200)  # small clips are not upscaled
    assert w <= 304 and w % 16 == 0 and h % 16 == 0


def test_probe_reads_fps_size_count_audio(tmp_path):
    clip = _make_clip(tmp_path / "a.mp4", fps=30, seconds=1.0)
    info = probe(clip)
    assert (info.width, info.height, info.n_frames) == (320, 180, 30)
    assert info.fps == pytest.approx(30.0)
    assert info.has_audio


def test_rotated_clip_is_upright(tmp_path):
    clip = _make_clip(tmp_path / "a.mp4", audio=False)
    rotated = tmp_path / "r.mp4"
    subprocess.run([_ffmpeg_exe(), "-hide_banner", "-loglevel", "error", "-y", "-display_rotation:v:0", "90",
                    "-i", str(clip), "-c", "copy", str(rotated)], check=True)
    info = probe(rotated)
    assert info.rotation in (90, 270) and (info.width, info.height) == (180, 320)
    frames = read_all(rotated)
    assert frames.shape[1:3] == (320, 180)


def test_round_trip_keeps_count_fps_size_and_audio(tmp_path):
    src = _make_clip(tmp_path / "src.mp4", size=(1920, 1080), fps=24, seconds=0.5)
    frames = read_all(src, (512, 288))
    assert frames.shape == (12, 288, 512, 3)
    out = tmp_path / "out.mp4"
    with VideoWriter(out, 24, (1920, 1080), audio_from=src) as writer:
        for frame in read_all(src):
            writer.write(frame)
    info = probe(out)
    assert (info.width, info.height) == (1920, 1080)  # no silent resize to 1088
    assert info.n_frames == 12 and info.fps == pytest.approx(24) and info.has_audio
    a, b = read_all(src).astype(float), read_all(out).astype(float)
    assert np.abs(a - b).mean() < 4.0  # lossy but faithful


def test_writer_leaves_no_file_on_error(tmp_path):
    out = tmp_path / "x.mp4"
    with pytest.raises(RuntimeError):
        with VideoWriter(out, 24, (64, 48)) as writer:
            writer.write(np.zeros((48, 64, 3), np.uint8))
            raise RuntimeError("boom")
    assert not out.exists() and not list(tmp_path.iterdir())


def test_odd_size_is_written(tmp_path):
    out = tmp_path / "odd.mp4"
    with VideoWriter(out, 24, (65, 47)) as writer:
        for _ in range(3):
            writer.write(np.full((47, 65, 3), 128, np.uint8))
    assert probe(out).n_frames == 3


def test_image_folder_is_a_clip(tmp_path):
    for i in range(5):
        cv2.imwrite(str(tmp_path / f"{i:05d}.png"), np.full((40, 60, 3), i * 40, np.uint8))
    info = probe(tmp_path, fps=12)
    assert info.is_image_folder and info.n_frames == 5 and info.fps == 12 and (info.width, info.height) == (60, 40)
    assert read_all(tmp_path).shape == (5, 40, 60, 3)


@pytest.mark.parametrize("make", ["missing", "text", "empty_dir", "truncated"])
def test_bad_input_gives_clear_error(tmp_path, make):
    if make == "missing":
        path = tmp_path / "nope.mp4"
    elif make == "text":
        path = tmp_path / "notes.mp4"
        path.write_text("this is not a video")
    elif make == "empty_dir":
        path = tmp_path / "frames"
        path.mkdir()
    else:
        good = _make_clip(tmp_path / "good.mp4", audio=False)
        path = tmp_path / "cut.mp4"
        path.write_bytes(good.read_bytes()[:600])
    with pytest.raises(McfxError) as err:
        probe(path)
    assert "\n" not in err.value.one_line()


def test_fps_option_does_not_override_a_videos_own_rate(tmp_path):
    clip = _make_clip(tmp_path / "a.mp4", fps=30, seconds=0.4, audio=False)
    assert probe(clip, fps=24).fps == pytest.approx(30)
