"""`mcfx report`: a self-contained HTML page, opened in a real (headless) browser; the batch index."""

from __future__ import annotations

import base64
import json
import re
import shutil
import subprocess
from html.parser import HTMLParser
from pathlib import Path

import cv2
import numpy as np
import pytest
from click.testing import CliRunner

from mcfx.cli import main
from mcfx.report import BatchEntry, build_report, frame_measures, write_batch_index

pytestmark = pytest.mark.slow


class _Links(HTMLParser):
    def __init__(self):
        super().__init__()
        self.images, self.links, self.text = [], [], []

    def handle_starttag(self, tag, attrs):
        attrs = dict(attrs)
        if tag == "img":
            self.images.append(attrs.get("src", ""))
        if tag == "a":
            self.links.append(attrs.get("href", ""))
        if tag in ("script", "link") and (attrs.get("src") or attrs.get("href")):
            self.links.append(attrs.get("src") or attrs.get("href"))

    def handle_data(self, data):
        self.text.append(data)


def parse(path: Path) -> _Links:
    p = _Links()
    p.feed(path.read_text())
    return p


def browser() -> str | None:
    return next((b for b in ("chromium", "chromium-browser", "google-chrome") if shutil.which(b)), None)


@pytest.fixture(scope="module")
def report(solved_workspace, tmp_path_factory):
    out = tmp_path_factory.mktemp("report") / "clip_report.html"
    summary = build_report(solved_workspace, out)
    return solved_workspace, out, summary


def test_report_is_self_contained_and_says_the_verdict(report):
    workspace, out, summary = report
    page = parse(out)
    text = " ".join(page.text)
    verdict = json.loads((workspace / "cameras.json").read_text())["solve"]["verdict"]
    assert summary["verdict"] == verdict and f"camera: {verdict}" in text
    assert len(page.images) == summary["images"] >= 8 * 4 + 2  # 8 strip rows x 4 views, path, plots
    for src in page.images:  # every image is embedded and decodes
        assert src.startswith("data:image/"), src[:40]
        image = cv2.imdecode(np.frombuffer(base64.b64decode(src.split(",", 1)[1]), np.uint8), cv2.IMREAD_COLOR)
        assert image is not None and image.shape[0] > 50
    # only relative links into the workspace, all of which exist; nothing fetched from elsewhere
    assert page.links and all(not re.match(r"[a-z]+:", h) for h in page.links)
    assert all((out.parent / h).exists() for h in page.links)
    for stage in ("cameras", "parallax", "people", "depth"):
        assert stage in text
    assert summary["frames_shown"] == list(range(0, 24, 3))


def test_report_in_headless_chromium(report, tmp_path):
    exe = browser()
    if exe is None:
        pytest.skip("no chromium to open the report (scripts/setup.sh installs Debian's chromium with apt)")
    workspace, out, summary = report
    flags = [exe, "--headless", "--no-sandbox", "--disable-gpu", "--hide-scrollbars", "--virtual-time-budget=10000"]
    dom = subprocess.run([*flags, "--dump-dom", out.resolve().as_uri()], capture_output=True, text=True, timeout=120)
    assert dom.returncode == 0, dom.stderr[-2000:]
    decoded = re.search(r'data-decoded="(\d+)/(\d+)"', dom.stdout)
    assert decoded, "the page's load handler did not run"
    assert decoded.group(1) == decoded.group(2) == str(summary["images"])  # the browser decoded every image
    shot = tmp_path / "report.png"
    run = subprocess.run([*flags, "--window-size=1400,2000", f"--screenshot={shot}", out.resolve().as_uri()],
                         capture_output=True, text=True, timeout=120)
    assert run.returncode == 0 and shot.exists(), run.stderr[-2000:]
    image = cv2.imread(str(shot))
    assert image.shape[:2] == (2000, 1400)
    hsv = cv2.cvtColor(image, cv2.COLOR_BGR2HSV)
    # rendered, not blank: the strip's depth (turbo) and overlays make a good share of strongly coloured pixels
    assert (image.min(axis=2) < 200).mean() > 0.2
    assert ((hsv[..., 1] > 150) & (hsv[..., 2] > 100)).mean() > 0.03


def test_temporal_consistency_per_frame_finds_a_flickering_frame(small_synth_clip, tmp_path):
    """Exact depth and cameras agree from frame to frame; one frame's depth 10 % off shows as ~10 %."""
    from mcfx.workspace import atomic_save_npy
    from tests.test_defocus import make_synth_workspace

    _, ws = make_synth_workspace(small_synth_clip, tmp_path, n_frames=8)
    exact = frame_measures(ws, ws.load_cameras())
    assert np.nanmax(exact.temporal_consistency[:7]) < 0.005
    atomic_save_npy(ws.depth_path(4), ws.load_depth(4) * 1.1)
    flicker = frame_measures(ws, ws.load_cameras())
    assert 0.07 < flicker.temporal_consistency[3] < 0.13 and 0.07 < flicker.temporal_consistency[4] < 0.13
    assert np.nanmax(np.delete(flicker.temporal_consistency[:7], [3, 4])) < 0.005


def test_report_of_a_rotation_only_workspace_without_depth(small_synth_clip, tmp_path):
    from scipy.spatial.transform import Rotation

    from mcfx.rotation_solve import RotationSolve
    from mcfx.workspace import Workspace, atomic_write_json

    video = small_synth_clip.write_video(tmp_path / "pan.mp4")
    ws = Workspace.open(video, tmp_path / "pan.mcfx", max_frames=6)
    rotations = Rotation.from_euler("y", np.linspace(0, 12, 6)[:, None], degrees=True).as_matrix()
    atomic_write_json(ws.path / "cameras.json", RotationSolve(200.0, rotations, 0.3, 256, 144).to_json(ws.fps))
    summary = build_report(ws.path)
    assert summary["verdict"] == "rotation only"
    assert any("no depth" in w for w in summary["warnings"])
    # every frame in the strip (frame only: no depth, people or parallax yet), the camera path and the plots
    assert summary["frames_shown"] == list(range(6)) and summary["images"] == 6 + 2
    assert "camera: rotation only" in " ".join(parse(ws.path / "report.html").text)


def test_command_json_and_existing_report(report, tmp_path):
    workspace, _, _ = report
    out = tmp_path / "r.html"
    runner = CliRunner()
    result = runner.invoke(main, ["report", str(workspace), "-o", str(out), "--every", "6", "--json", "-q"])
    assert result.exit_code == 0, result.output
    doc = json.loads(result.stdout)
    assert doc["frames_shown"] == [0, 6, 12, 18] and Path(doc["report"]) == out
    bad = runner.invoke(main, ["report", str(workspace), "-o", str(out), "-q"])
    assert bad.exit_code == 2 and "already exists" in bad.stderr and len(bad.stderr.strip().splitlines()) == 1
    bad = runner.invoke(main, ["report", str(tmp_path), "-q"])
    assert bad.exit_code == 2 and "not an mcfx workspace" in bad.stderr


def test_batch_index_links_reports_with_their_status(report, tmp_path):
    _, report_path, _ = report
    index = write_batch_index([
        BatchEntry("clip", "done", report_path, "trusted"),
        {"clip": "tripod.mp4", "status": "refused", "report": None, "detail": "static camera"},
        BatchEntry("a<b>.mp4", "failed", None, "error: <no frames> & more"),
    ], tmp_path / "batch" / "index.html")
    page = parse(index)
    text = " ".join(page.text)
    assert len(page.links) == 1 and (index.parent / page.links[0]).resolve() == report_path.resolve()
    for word in ("done", "refused", "failed", "a<b>.mp4", "error: <no frames> & more", "static camera"):
        assert word in text  # shown as text, escaped in the HTML
    assert "<no frames>" not in index.read_text()
