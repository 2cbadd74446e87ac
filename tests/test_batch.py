"""`mcfx batch`: many clips, worker processes, a resumable state, one bad clip never stops the others."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import cv2
import numpy as np
import pytest
from click.testing import CliRunner

from mcfx.cli import main
from mcfx.synth import SceneConfig
from tests.conftest import cached_clip

pytestmark = pytest.mark.slow

ROOT = Path(__file__).resolve().parents[1]
DEPTH = "depth --engine geometric --no-learned-people --fov 60"  # the real pipeline (the lens known: quicker)


def tiny_clip(seed: int):
    return cached_clip(SceneConfig(n_frames=16, width=224, height=128, seed=seed, n_people=1, static_people=0))


def mcfx_env() -> dict:
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT)] + ([env["PYTHONPATH"]] if env.get("PYTHONPATH") else []))
    return env


def env_error(clip, ws: Path) -> float:
    """Median relative depth error of the static scene, one scale for the clip, against ground truth."""
    pred = np.stack([np.load(ws / "depth" / f"{i:05d}.npy") for i in range(clip.n_frames)])
    gt, people = clip.depth, clip.person_ids > 0
    scale = np.exp(np.median(np.log(gt[~people]) - np.log(pred[~people])))
    return float(np.median(np.abs(pred * scale - gt)[~people] / gt[~people]))


def finished_stages(ws: Path) -> dict:
    try:
        stages = json.loads((ws / "manifest.json").read_text())["stages"]
    except (OSError, ValueError):
        return {}
    return {n: (s["key"], s["finished"]) for n, s in stages.items() if s.get("complete")}


def alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    try:  # a zombie is dead for our purposes
        return Path(f"/proc/{pid}/stat").read_text().split()[2] != "Z"
    except OSError:
        return False


def test_batch_finishes_good_clips_reports_the_corrupt_one_and_resumes_after_sigkill(tmp_path):
    footage = tmp_path / "footage"
    footage.mkdir()
    clips = {f"walk{s}": tiny_clip(s) for s in range(3)}
    for name, clip in clips.items():
        clip.write_video(footage / f"{name}.mp4")
    good = (footage / "walk0.mp4").read_bytes()
    (footage / "broken.mp4").write_bytes(good[: len(good) // 3])  # a truncated copy
    frames = tmp_path / "stills" / "walk3"  # an image-sequence clip, named by a list file
    frames.mkdir(parents=True)
    clips["walk3"] = tiny_clip(3)
    for i, f in enumerate(clips["walk3"].frames):
        cv2.imwrite(str(frames / f"{i:04d}.png"), cv2.cvtColor(f, cv2.COLOR_RGB2BGR))
    (tmp_path / "more.txt").write_text("# image folders\nstills/walk3\n")
    out = tmp_path / "renders"
    cmd = [sys.executable, "-m", "mcfx", "batch", str(footage), str(tmp_path / "more.txt"), "-o", str(out),
           "--do", DEPTH, "--jobs", "2", "--json"]

    batch = subprocess.Popen(cmd, env=mcfx_env(), stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    deadline = time.monotonic() + 240
    while time.monotonic() < deadline and batch.poll() is None:
        results = [json.loads(p.read_text()) for p in out.glob("*/result.json")]
        done = [r["name"] for r in results if r.get("finished") and r["status"] == "done"]
        midway = [n for n in clips if n not in done and "cameras" in finished_stages(out / n / f"{n}.mcfx")]
        if done and midway:
            break
        time.sleep(0.1)
    assert batch.poll() is None, "the batch ended before it could be killed half-way"
    workers = [json.loads((out / n / "status.json").read_text())["pid"] for n in midway]
    batch.send_signal(signal.SIGKILL)
    batch.communicate()
    before = {n: finished_stages(out / n / f"{n}.mcfx") for n in clips}
    cameras_mtime = {n: (out / n / f"{n}.mcfx" / "cameras.json").stat().st_mtime_ns for n in midway}
    time.sleep(0.5)
    assert not any(alive(pid) for pid in workers), "workers outlived the killed batch"

    resumed = subprocess.run(cmd, env=mcfx_env(), capture_output=True, text=True, timeout=240)
    assert resumed.returncode == 5, resumed.stderr[-2000:]  # 5: some clips refused, the others done
    report = json.loads(resumed.stdout)  # stdout is the JSON and nothing else
    status = {c["name"]: c for c in report["clips"]}
    assert set(status) == {"walk0", "walk1", "walk2", "walk3", "broken"}
    assert status["broken"]["status"] == "refused" and "broken.mp4" in status["broken"]["reason"]
    assert "corrupt" in status["broken"]["reason"] or "not a video" in status["broken"]["reason"]
    for name in done:
        assert status[name]["status"] == "skipped"
    for name in clips:
        if name not in done:
            assert status[name]["status"] == "done", status[name]
        ws = out / name / f"{name}.mcfx"
        assert env_error(clips[name], ws) < 0.10, name
        after = finished_stages(ws)
        for stage, record in before[name].items():  # a stage finished before the kill was not redone
            assert after[stage] == record, (name, stage)
    for name in midway:
        assert (out / name / f"{name}.mcfx" / "cameras.json").stat().st_mtime_ns == cameras_mtime[name]
        assert "depth" in finished_stages(out / name / f"{name}.mcfx")
    assert report["counts"]["done"] + report["counts"]["skipped"] == 4 and report["exit_code"] == 5
    table = (out / "batch.csv").read_text().splitlines()
    assert len(table) == 6 and table[0].startswith("name,source,status,reason")

    # a third run has nothing left to do but to report the broken clip again
    again = subprocess.run(cmd, env=mcfx_env(), capture_output=True, text=True, timeout=120)
    assert again.returncode == 5
    counts = json.loads(again.stdout)["counts"]
    assert counts["skipped"] == 4 and counts["refused"] == 1
    # the same folder with other steps is refused, not mixed
    other = CliRunner().invoke(main, ["batch", str(footage), "-o", str(out), "--do", "cameras"])
    assert other.exit_code == 2 and "other steps" in other.stderr and "--overwrite" in other.stderr


def test_a_chain_with_an_effect_and_a_worker_killed_mid_clip(tmp_path):
    """depth then stereo on one clip; the worker is SIGKILLed during stereo: the batch starts it again and
    the clip continues with stereo (depth, recorded as done, is not run again)."""
    clip = tiny_clip(0)
    video = clip.write_video(tmp_path / "walk.mp4")
    out = tmp_path / "renders"
    cmd = [sys.executable, "-m", "mcfx", "batch", str(video), "-o", str(out), "--do", DEPTH,
           "--do", "stereo --layout hsbs", "--json", "--quiet"]
    batch = subprocess.Popen(cmd, env=mcfx_env(), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    killed = None
    deadline = time.monotonic() + 180
    while time.monotonic() < deadline and batch.poll() is None and killed is None:
        try:
            st = json.loads((out / "walk" / "status.json").read_text())
        except (OSError, ValueError):
            st = {}
        if st.get("step", "").startswith("stereo"):
            os.kill(st["pid"], signal.SIGKILL)
            killed = st["pid"]
        time.sleep(0.05)
    stdout, stderr = batch.communicate(timeout=180)
    assert killed is not None, stderr[-2000:]
    assert batch.returncode == 0, stderr[-2000:]
    row = json.loads(stdout)["clips"][0]
    assert row["status"] == "done" and row["attempts"] == 2
    result = json.loads((out / "walk" / "result.json").read_text())
    assert result["attempt"] == 2 and [s["status"] for s in result["steps"]] == ["done", "done"]
    log = (out / "walk" / "log.txt").read_text()
    assert f"worker {killed} died (SIGKILL)" in log and log.count("$ mcfx depth") == 1
    assert "done in an earlier run" in log
    from mcfx.video import probe, read_all

    stereo = Path(result["steps"][1]["summary"]["output"])  # the command's own --json summary
    assert stereo.parent == out / "walk"
    info = probe(stereo)
    assert (info.width, info.height, info.n_frames) == (clip.width, clip.height, clip.n_frames)
    # half side by side: each eye is the clip squeezed to half the width; the left eye is close to the source
    half = clip.width // 2
    left = read_all(stereo)[:, :, :half].astype(float)
    squeezed = np.stack([cv2.resize(f, (half, clip.height), interpolation=cv2.INTER_AREA)
                         for f in clip.frames]).astype(float)
    assert np.abs(left - squeezed).mean() < 20


@pytest.mark.parametrize("step, message", [
    ("depth --bogus", "No such option"),
    ("depth -o elsewhere", "leave it out"),
    ("weights list", "not a per-clip command"),
    ("depth --engine nope", "nope"),
    ("depth 'unclosed", "quote"),
])
def test_a_wrong_step_is_refused_before_any_clip_runs(tmp_path, step, message):
    video = tmp_path / "a.mp4"
    video.write_bytes(b"")  # never read: the steps are checked first
    result = CliRunner().invoke(main, ["batch", str(video), "-o", str(tmp_path / "out"), "--do", step])
    assert result.exit_code == 2
    assert message in result.stderr and len(result.stderr.strip().splitlines()) == 1
    assert not (tmp_path / "out" / "batch.json").exists()


def test_inputs_folders_globs_and_list_files(tmp_path):
    from mcfx.batch.inputs import collect_clips

    (tmp_path / "a").mkdir()
    for name in ("x.mp4", "y.MOV", "notes.md"):
        (tmp_path / "a" / name).write_bytes(b"0")
    (tmp_path / "a" / "seq").mkdir()
    (tmp_path / "a" / "seq" / "0001.png").write_bytes(b"0")
    (tmp_path / "a" / "x.mcfx").mkdir()  # a workspace is not a clip
    (tmp_path / "b").mkdir()
    (tmp_path / "b" / "x.mp4").write_bytes(b"0")
    (tmp_path / "list.txt").write_text("b/*.mp4  # same stem, other folder\na/x.mp4\n")
    clips = collect_clips([str(tmp_path / "a"), str(tmp_path / "list.txt")])
    assert [(c.name, c.source.relative_to(tmp_path).as_posix()) for c in clips] == [
        ("seq", "a/seq"), ("x", "a/x.mp4"), ("y", "a/y.MOV"), ("x-2", "b/x.mp4")]
    again = collect_clips([str(tmp_path / "b" / "x.mp4")], known={str(tmp_path / "b" / "x.mp4"): "x-2"})
    assert again[0].name == "x-2"  # names never shift between runs of one batch
    from mcfx.errors import McfxError

    with pytest.raises(McfxError, match="matches no files"):
        collect_clips([str(tmp_path / "*.mkv")])


def test_threads_per_worker_keep_workers_times_threads_within_the_cores():
    from mcfx.parallel import thread_env, threads_per_worker

    assert threads_per_worker(2, cores=16) == 8 and threads_per_worker(3, cores=16) == 5
    assert threads_per_worker(4, cores=2) == 1
    env = thread_env(3, {"PATH": "/bin"})
    assert env["MCFX_THREADS"] == env["OMP_NUM_THREADS"] == env["OPENBLAS_NUM_THREADS"] == "3"
    assert env["PATH"] == "/bin"


def test_batch_index_lists_every_clip_and_links_existing_reports(tmp_path):
    from mcfx.batch.core import INDEX, ClipRow, write_index
    from mcfx.progress import Progress

    page = tmp_path / "a" / "a.mcfx" / "report.html"
    page.parent.mkdir(parents=True)
    page.write_text("<html>report of a</html>")
    (tmp_path / "b" / "b.mcfx").mkdir(parents=True)  # finished, but not a readable workspace: no report
    rows = [ClipRow("a", "a.mp4", status="done"), ClipRow("b", "b.mp4", status="done"),
            ClipRow("c", "c.mp4", status="refused", reason="c.mp4 is truncated")]
    messages = []
    progress = Progress(quiet=True)
    progress.message = messages.append
    index = write_index(tmp_path, rows, build_reports=True, progress=progress)
    text = index.read_text()
    assert index == tmp_path / INDEX
    assert "href='a/a.mcfx/report.html'" in text and text.count("href=") == 1
    assert "c.mp4 is truncated" in text and "refused" in text and ">b<" in text
    assert any("no report for b" in m for m in messages)
