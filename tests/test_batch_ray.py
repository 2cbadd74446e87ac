"""`mcfx batch --ray`: a real local Ray cluster, three clips (one corrupt), a worker killed mid-clip."""

from __future__ import annotations

import json
import os
import signal
import shutil
import tempfile
import threading
import time

import pytest

from tests.test_batch import DEPTH, env_error, finished_stages, tiny_clip

ray = pytest.importorskip("ray", reason="Ray is not installed (pip install 'mcfx[ray]')")
pytestmark = [pytest.mark.slow, pytest.mark.ray]


@pytest.fixture(scope="module")
def local_cluster():
    """A one-node Ray cluster on 127.0.0.1 with 2 CPUs, in a short temporary folder (Ray's socket paths
    must stay short), shut down afterwards."""
    temp = tempfile.mkdtemp(prefix="ray", dir="/tmp")
    ray.init(address="local", num_cpus=2, include_dashboard=False, _temp_dir=temp, log_to_driver=False,
             logging_level="ERROR", _node_ip_address="127.0.0.1")
    yield
    ray.shutdown()
    shutil.rmtree(temp, ignore_errors=True)


def test_ray_batch_survives_a_killed_worker_and_reports_the_corrupt_clip(local_cluster, tmp_path):
    from mcfx.batch import BatchOptions, run_batch

    footage = tmp_path / "footage"
    footage.mkdir()
    clips = {f"walk{s}": tiny_clip(s) for s in range(2)}
    for name, clip in clips.items():
        clip.write_video(footage / f"{name}.mp4")
    (footage / "corrupt.mp4").write_bytes(os.urandom(4096))
    out = tmp_path / "renders"
    kill = {}

    def kill_walk1_after_its_camera_stage():
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline:
            stages = finished_stages(out / "walk1" / "walk1.mcfx")
            if "cameras" in stages:
                pid = json.loads((out / "walk1" / "status.json").read_text())["pid"]
                kill["stages"] = stages
                os.kill(pid, signal.SIGKILL)
                kill["pid"] = pid
                return
            time.sleep(0.05)

    watcher = threading.Thread(target=kill_walk1_after_its_camera_stage, daemon=True)
    watcher.start()
    report = run_batch([str(footage)], out, [DEPTH], BatchOptions(ray="auto", threads=1, retries=2))
    watcher.join(timeout=5)
    assert "pid" in kill, "the worker was not killed"
    status = {c.name: c for c in report.clips}
    assert status["corrupt"].status == "refused" and "corrupt.mp4" in status["corrupt"].reason
    assert status["walk0"].status == "done" and status["walk0"].attempts == 1
    assert status["walk1"].status == "done" and status["walk1"].attempts == 2
    assert report.exit_code == 5 and report.runner == "ray auto"
    result = json.loads((out / "walk1" / "result.json").read_text())
    assert result["attempt"] == 2 and result["pid"] != kill["pid"]
    after = finished_stages(out / "walk1" / "walk1.mcfx")
    for stage, record in kill["stages"].items():  # the retried task resumed from the finished stages
        assert after[stage] == record, stage
    for name, clip in clips.items():
        assert env_error(clip, out / name / f"{name}.mcfx") < 0.10
    log = (out / "walk1" / "log.txt").read_text()
    assert "attempt 2" in log and "cameras: cached" in log
