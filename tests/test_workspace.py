"""Workspace: manifest, stage cache keyed by parameters and upstream, atomic writes, lock."""

import json
import subprocess
import sys

import numpy as np
import pytest

from mcfx.errors import McfxError, WorkspaceBusyError
from mcfx.workspace import Workspace, atomic_save_npy, atomic_write_json
from tests.test_video import _make_clip


@pytest.fixture()
def clip(tmp_path):
    return _make_clip(tmp_path / "clip.mp4", size=(256, 144), fps=10, seconds=1.0, audio=False)


def test_default_location_and_manifest(clip):
    ws = Workspace.open(clip)
    assert ws.path == clip.parent / "clip.mcfx"
    manifest = json.loads((ws.path / "manifest.json").read_text())
    assert manifest["n_frames"] == 10 and manifest["fps"] == 10
    assert manifest["source_size"] == [256, 144] and manifest["working_size"] == [256, 144]
    assert ws.frames().shape == (10, 144, 256, 3)


def test_stage_cache_params_and_upstream(clip):
    ws = Workspace.open(clip)
    a = ws.stage("a", {"x": 1}, outputs=["a"])
    assert not a.done
    a.begin()
    (ws.path / "a").mkdir()
    (ws.path / "a" / "f.npy").write_bytes(b"1")
    a.finish()
    b = ws.stage("b", {"y": 1}, depends_on=["a"])
    b.begin()
    b.finish()
    ws = Workspace.open(clip)  # a re-run reads the manifest back
    assert ws.stage("a", {"x": 1}).done and ws.stage("b", {"y": 1}, depends_on=["a"]).done
    assert not ws.stage("a", {"x": 2}).done
    a2 = ws.stage("a", {"x": 2}, outputs=["a"])
    a2.begin()  # changed parameters clear the old outputs
    assert not (ws.path / "a").exists()
    a2.finish()
    assert not ws.stage("b", {"y": 1}, depends_on=["a"]).done  # upstream changed


def test_interrupted_stage_resumes_and_keeps_frames(clip):
    ws = Workspace.open(clip)
    st = ws.stage("per_frame", {"k": 1}, outputs=["per_frame"])
    st.begin()
    atomic_save_npy(ws.path / "per_frame" / "00000.npy", np.ones(3))
    # interrupted here: no finish()
    ws = Workspace.open(clip)
    st = ws.stage("per_frame", {"k": 1}, outputs=["per_frame"])
    assert not st.done
    st.begin()
    assert (ws.path / "per_frame" / "00000.npy").exists()  # same parameters: finished frames kept
    st.begin(force=True)
    assert not (ws.path / "per_frame").exists()


def test_lock_refuses_second_writer(clip):
    ws = Workspace.open(clip)
    with ws.lock():
        code = ("from mcfx.workspace import Workspace\n"
                f"ws = Workspace.existing({str(ws.path)!r})\n"
                "from mcfx.errors import WorkspaceBusyError\n"
                "try:\n    ws.lock().__enter__()\nexcept WorkspaceBusyError:\n    print('busy')\n")
        out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
        assert out.stdout.strip() == "busy"
        with pytest.raises(WorkspaceBusyError):
            with ws.lock():
                pass


def test_workspace_of_another_clip_is_refused(clip, tmp_path):
    other = _make_clip(tmp_path / "other.mp4", size=(128, 72), fps=10, seconds=0.5, audio=False)
    ws = Workspace.open(clip)
    with pytest.raises(McfxError, match="another clip"):
        Workspace.open(other, out=ws.path)
    stray = tmp_path / "stray"
    stray.mkdir()
    (stray / "keep.txt").write_text("mine")
    with pytest.raises(McfxError, match="not an mcfx workspace"):
        Workspace.open(clip, out=stray)
    assert (stray / "keep.txt").read_text() == "mine"


def test_atomic_write_replaces_whole_file(tmp_path):
    target = tmp_path / "x.json"
    atomic_write_json(target, {"a": np.arange(3)})
    assert json.loads(target.read_text()) == {"a": [0, 1, 2]}
    assert [p.name for p in tmp_path.iterdir()] == ["x.json"]


def test_one_frame_clip_is_refused(tmp_path):
    clip = _make_clip(tmp_path / "one.mp4", fps=10, seconds=0.1, audio=False)
    with pytest.raises(McfxError, match="only 1 frame"):
        Workspace.open(clip)


def test_frames_are_streamed_to_disk_and_read_per_frame(clip):
    """The decode writes frames.npy as it decodes and reads it back one frame at a time: the same pixels as
    decoding the clip directly, nothing held by the store."""
    from mcfx.video import read_frames
    from mcfx.workspace import FrameStore

    ws = Workspace.open(clip)
    frames = ws.frames()
    assert isinstance(frames, FrameStore) and frames.shape == (10, 144, 256, 3) and frames.dtype == np.uint8
    direct = np.stack(list(read_frames(clip, ws.working_size)))
    assert all(np.array_equal(frames[i], direct[i]) for i in range(10))
    assert np.array_equal(frames[-1], direct[-1]) and not frames[0].flags.writeable
    assert np.array_equal(np.asarray(frames), direct)
    assert np.array_equal(np.load(ws.path / "frames.npy"), direct)  # a plain .npy for other tools
    assert isinstance(Workspace.open(clip).frames(), FrameStore)  # cached: read back, not decoded again
    with pytest.raises(IndexError):
        frames[10]


def test_streamed_npy_refuses_a_wrong_row_count_and_leaves_no_file(tmp_path):
    from mcfx.workspace import atomic_stream_npy

    rows = [np.full((2, 3), k, np.uint8) for k in range(4)]
    assert atomic_stream_npy(tmp_path / "a.npy", iter(rows), 4) == 4
    assert np.array_equal(np.load(tmp_path / "a.npy"), np.stack(rows))
    for n in (3, 5):
        with pytest.raises(ValueError, match="announced"):
            atomic_stream_npy(tmp_path / "b.npy", iter(rows), n)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.npy"]
