"""Bad input and a hostile environment: each case gives one line that names the problem and the fix, a
non-zero exit, and keeps what was finished.

Covered elsewhere: a static camera and a clip the parallax solve refuses (test_pipeline: layered depth, or
exit 3 with --engine geometric), rotation metadata decoding upright (test_video), text and empty-folder
clips (test_video). Here: truncated, audio-only, zero-byte, 853x480, portrait with rotation, variable frame
rate, one frame, read-only output, full disk, SIGINT / SIGTERM mid-stage and resume.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from mcfx.cli import main
from mcfx.video import _ffmpeg_exe, probe, read_all, working_size
from tests.test_batch import finished_stages, mcfx_env, tiny_clip

FAST_DEPTH = ["--engine", "geometric", "--no-learned-people", "--fov", "60"]


def ffmpeg(*args: str) -> None:
    subprocess.run([_ffmpeg_exe(), "-hide_banner", "-loglevel", "error", "-y", *args], check=True)


def make_testsrc(path: Path, size="320x180", rate=25, seconds=0.4, extra=()) -> Path:
    ffmpeg("-f", "lavfi", "-i", f"testsrc=size={size}:rate={rate}", "-t", str(seconds), "-c:v", "libx264",
           *(extra or ("-pix_fmt", "yuv420p")), str(path))
    return path


def one_line_error(args: list[str], code: int = 2) -> str:
    result = CliRunner().invoke(main, args)
    assert result.exit_code == code, result.output
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and "Traceback" not in result.output, result.output
    return lines[0]


@pytest.mark.parametrize("case, message", [
    ("truncated", "truncated or corrupt"),
    ("audio_only", "no video stream"),
    ("zero_bytes", "empty (0 bytes)"),
    ("one_frame", "only 1 frame"),
])
def test_bad_clips_are_refused_in_one_line_and_an_existing_workspace_survives(tmp_path, case, message):
    clip = tmp_path / "clip.mp4"
    if case == "truncated":
        data = make_testsrc(tmp_path / "good.mp4", seconds=1.0).read_bytes()
        clip.write_bytes(data[: len(data) // 2])
    elif case == "audio_only":
        ffmpeg("-f", "lavfi", "-i", "sine=frequency=440", "-t", "0.5", "-c:a", "aac", str(clip))
    elif case == "zero_bytes":
        clip.write_bytes(b"")
    else:
        make_testsrc(clip, seconds=0.04)
    assert message in one_line_error(["cameras", str(clip), "-o", str(tmp_path / "new.mcfx")])
    assert not (tmp_path / "new.mcfx").exists()
    # a workspace made earlier from the same path keeps every file when the clip turns bad
    ws = tmp_path / "old.mcfx"
    ws.mkdir()
    (ws / "manifest.json").write_text('{"source": {"path": "%s"}, "stages": {}}' % clip)
    before = (ws / "manifest.json").read_bytes()
    assert message in one_line_error(["depth", str(clip), "-o", str(ws)])
    assert (ws / "manifest.json").read_bytes() == before


def test_odd_size_853x480_is_read_and_written_at_its_size(tmp_path):
    """853 px is odd: H.264 4:4:4 holds it as it is; mcfx's own 4:2:0 output pads one column (which 4:2:0
    requires) and keeps the picture."""
    from mcfx.video import VideoWriter

    clip = make_testsrc(tmp_path / "odd.mp4", size="853x480", extra=("-pix_fmt", "yuv444p"))
    info = probe(clip)
    assert (info.width, info.height, info.n_frames) == (853, 480, 10)
    assert read_all(clip, working_size(853, 480)).shape == (10, 288, 512, 3)
    source = read_all(clip)
    assert source.shape == (10, 480, 853, 3)
    with VideoWriter(tmp_path / "out.mp4", info.fps, (853, 480)) as writer:
        for f in source:
            writer.write(f)
    back = read_all(tmp_path / "out.mp4")
    assert back.shape == (10, 480, 854, 3) and probe(tmp_path / "out.mp4").n_frames == 10
    assert np.abs(back[:, :, :853].astype(float) - source.astype(float)).mean() < 4


def test_portrait_phone_clip_with_rotation_metadata_gets_a_portrait_workspace(tmp_path):
    from mcfx.workspace import Workspace

    landscape = make_testsrc(tmp_path / "l.mp4", size="640x360")
    portrait = tmp_path / "p.mp4"
    ffmpeg("-display_rotation:v:0", "90", "-i", str(landscape), "-c", "copy", str(portrait))
    ws = Workspace.open(portrait, tmp_path / "p.mcfx")
    assert ws.source_size == (360, 640) and ws.working_size == (288, 512)
    assert ws.manifest["source"]["rotation"] in (90, 270)
    assert ws.frames().shape == (10, 512, 288, 3)


def test_variable_frame_rate_clip_decodes_every_frame_once(tmp_path):
    """A phone's variable frame rate: frames 0-9 two ticks apart, then one; 20 frames in all. Each decoded
    frame comes once, in order, as many as probe counts (no repeats made up to fill a constant rate)."""
    clip = tmp_path / "vfr.mp4"
    ffmpeg("-f", "lavfi", "-i", "testsrc=size=320x180:rate=30", "-t", "1",
           "-vf", "setpts='if(lt(N,10),N*2,20+(N-10))/30/TB'", "-fps_mode", "vfr", "-c:v", "libx264",
           "-pix_fmt", "yuv420p", str(clip))
    info = probe(clip)
    frames = read_all(clip)
    assert info.n_frames == len(frames) == 20
    steps = np.abs(np.diff(frames.astype(np.int16), axis=0)).reshape(19, -1).max(axis=1)
    assert (steps > 0).all()  # no frame repeated
    reference = read_all(make_testsrc(tmp_path / "cfr.mp4", rate=30, seconds=20 / 30))
    assert np.abs(frames.astype(float) - reference.astype(float)).mean() < 4  # the same frames, in order


# ------------------------------------------------------------------------------ the file system


@pytest.fixture
def tmpfs(tmp_path):
    """mount(size, read_only) -> a fresh tmpfs folder (root only; skipped with the reason otherwise)."""
    mounts: list[Path] = []

    def mount(size: str, read_only: bool = False) -> Path:
        if os.geteuid() != 0:
            pytest.skip("mounting a tmpfs needs root")
        point = tmp_path / f"mnt{len(mounts)}"
        point.mkdir()
        result = subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(point)],
                                capture_output=True, text=True)
        if result.returncode != 0:
            pytest.skip(f"cannot mount a tmpfs here: {result.stderr.strip()}")
        mounts.append(point)
        return point

    yield mount
    for point in mounts:
        subprocess.run(["umount", "-l", str(point)], capture_output=True)


def remount(point: Path, options: str) -> None:
    subprocess.run(["mount", "-o", f"remount,{options}", str(point)], check=True)


@pytest.mark.slow
def test_read_only_output_folder(tmp_path, tmpfs, monkeypatch):
    clip = tiny_clip(0)
    ro = tmpfs("8m")
    video = clip.write_video(ro / "walk.mp4")
    remount(ro, "ro")
    line = one_line_error(["cameras", str(video), "-o", str(ro / "walk.mcfx")])
    assert "read-only file system" in line and "-o" in line
    line = one_line_error(["batch", str(video), "-o", str(ro / "renders")])
    assert "not writable" in line or "read-only" in line.lower()
    # without -o the workspace goes to the current folder when the clip's own folder is read-only
    monkeypatch.chdir(tmp_path)
    result = CliRunner().invoke(main, ["cameras", str(video), "--fov", "60", "--json", "--quiet"])
    assert result.exit_code == 0, result.output
    assert Path(json.loads(result.stdout)["workspace"]) == tmp_path / "walk.mcfx"


@pytest.mark.slow
def test_full_disk_stops_with_one_line_and_resumes_once_there_is_room(tmp_path, tmpfs):
    clip = tiny_clip(0)
    video = clip.write_video(tmp_path / "walk.mp4")
    disk = tmpfs("3m")  # room for the decoded frames and the camera solve, not for the parallax maps
    ws = disk / "walk.mcfx"
    line = one_line_error(["depth", str(video), "-o", str(ws), "--quiet", *FAST_DEPTH])
    assert "no space left on the device" in line and "run the same command again" in line
    kept = finished_stages(ws)
    assert {"decode", "cameras", "pairs"} <= set(kept)
    assert not list(ws.rglob("*.tmp")), "a partial file was left behind"
    json.loads((ws / "manifest.json").read_text())  # the manifest is whole
    remount(disk, "size=64m")
    result = CliRunner().invoke(main, ["depth", str(video), "-o", str(ws), "--quiet", "--json", *FAST_DEPTH])
    assert result.exit_code == 0, result.output
    after = finished_stages(ws)
    assert all(after[name] == record for name, record in kept.items())  # nothing finished was redone
    assert json.loads(result.stdout)["frames"] == clip.n_frames


# ------------------------------------------------------------------------------ signals


def _finished(folder: Path) -> list[Path]:
    """The frames' files written in full (not an atomic write's hidden ".NAME.XXXX.tmp", which the glob matches)."""
    return sorted(p for p in folder.glob("*.np*") if not p.name.startswith("."))


def _hashes(folder: Path) -> dict[str, str]:
    return {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in _finished(folder)}


def _as_from_a_terminal() -> None:
    """In the child before exec: SIGINT and SIGTERM at their defaults and unblocked, as a command started
    from a shell gets them (a test worker's process may hold either ignored or blocked, which a child
    inherits: the interrupt test once saw a run ignore SIGINT and finish under the full parallel suite)."""
    signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT, signal.SIGTERM})
    signal.signal(signal.SIGINT, signal.SIG_DFL)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)


@pytest.mark.slow
@pytest.mark.parametrize("sig, stage, folder", [(signal.SIGINT, "parallax", "parallax"),
                                                (signal.SIGTERM, "depth", "depth_engine")])
def test_interrupted_mid_stage_resumes_with_byte_identical_finished_frames(tmp_path, sig, stage, folder):
    clip = tiny_clip(1)
    video = clip.write_video(tmp_path / "walk.mp4")
    ws = tmp_path / "walk.mcfx"
    cmd = [sys.executable, "-m", "mcfx", "depth", str(video), "-o", str(ws), "--quiet", *FAST_DEPTH]
    run = subprocess.Popen(cmd, env=mcfx_env(), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                           preexec_fn=_as_from_a_terminal)
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and run.poll() is None and len(_finished(ws / folder)) < 3:
        time.sleep(0.02)
    assert run.poll() is None, "the run ended before it could be interrupted"
    run.send_signal(sig)
    _, stderr = run.communicate(timeout=60)
    assert run.returncode == (130 if sig == signal.SIGINT else 143), stderr
    assert stderr.strip().splitlines()[-1].startswith("interrupted: finished stages are kept")
    done_at_stop = _hashes(ws / folder)
    assert 3 <= len(done_at_stop) < clip.n_frames and stage not in finished_stages(ws)
    assert not list(ws.rglob("*.tmp"))
    reference = tmp_path / "reference.mcfx"
    shutil.copytree(ws, reference)

    resumed = subprocess.run(cmd, env=mcfx_env(), capture_output=True, text=True, timeout=180)
    assert resumed.returncode == 0, resumed.stderr
    after = _hashes(ws / folder)
    assert len(after) == clip.n_frames
    assert all(after[name] == digest for name, digest in done_at_stop.items())  # kept, byte for byte

    # the same stage computed in one go from the same upstream gives the same bytes for every frame
    manifest = json.loads((reference / "manifest.json").read_text())
    del manifest["stages"][stage]
    (reference / "manifest.json").write_text(json.dumps(manifest))
    shutil.rmtree(reference / folder)
    fresh = subprocess.run([*cmd[:6], str(reference), *cmd[7:]], env=mcfx_env(), capture_output=True, text=True,
                           timeout=180)
    assert fresh.returncode == 0, fresh.stderr
    assert _hashes(reference / folder) == after


def test_json_stdout_stays_clean_when_a_native_library_prints(tmp_path):
    """OpenBLAS once printed "BLAS : Bad memory unallocation!" on stdout ahead of the JSON: with --json,
    whatever native code writes to file descriptor 1 goes to stderr and stdout holds the JSON alone."""
    code = ("import os\n"
            "from mcfx.cli.common import emit, make_progress\n"
            "make_progress(True, True)\n"
            "os.write(1, b'BLAS : Bad memory unallocation!\\n')\n"
            "emit({'frames': 3}, True, [])\n"
            "os.write(1, b'at exit\\n')\n")
    result = subprocess.run([sys.executable, "-c", code], env=mcfx_env(), capture_output=True, text=True)
    assert result.returncode == 0, result.stderr
    assert json.loads(result.stdout) == {"frames": 3}
    assert "Bad memory unallocation" in result.stderr and "at exit" in result.stderr
