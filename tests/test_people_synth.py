"""People stage against the synthetic clip's exact ground truth (person ids, cameras, 2-D joints)."""

import numpy as np
import pytest

from mcfx.flow import DISFlow
from mcfx.geometry import fundamental_matrix
from mcfx.people.base import PeopleContext
from mcfx.people.combine import CombineParams, combine, dilate
from mcfx.people.keypoints import JOINT_LABELS, from_named, render_label_map
from mcfx.people.motion import MotionSource, epipolar_confidence_from_flow


def test_motion_source_finds_moving_people_with_true_cameras(small_synth_clip):
    clip = small_synth_clip
    frames, cams = list(clip.frames), clip.cameras
    backend = DISFlow("medium")
    maps = []
    for t in range(clip.n_frames):
        s = t + 3 if t + 3 < clip.n_frames else t - 3
        maps.append(epipolar_confidence_from_flow(backend.flow(frames[t], frames[s]),
                                                  fundamental_matrix(cams[t], cams[s])))
    result = MotionSource(min_area=0.002).detect(frames, PeopleContext(epipolar_confidence=maps))
    people = clip.person_ids > 0
    found = result.masks()
    assert found.any(axis=(1, 2)).mean() > 0.7  # something found in most frames
    # What the motion source marks is on (or at the border of) a person: precision against ground truth.
    near = np.stack([dilate(p, 4) for p in people])
    assert np.count_nonzero(found & near) / np.count_nonzero(found) > 0.8
    # Tracking keeps it and does not add background.
    out = combine([result], frames, CombineParams(dilate_px=0))
    masks = np.asarray(out.masks)
    assert np.count_nonzero(masks & near) / np.count_nonzero(masks) > 0.8


def test_ground_truth_joints_render_on_people(small_synth_clip):
    clip = small_synth_clip
    t = clip.n_frames // 2
    h, w = clip.height, clip.width
    joints, confs = [], []
    for p in range(clip.joints2d.shape[1]):
        j, c = from_named(clip.joint_names, clip.joints2d[t, p], clip.joint_visible[t, p])
        joints.append(j)
        confs.append(c)
    labels = render_label_map(joints, confs, h, w, radius=2.0)
    assert set(np.unique(labels)) <= set(range(18)) and labels.max() >= 2
    on_person = dilate(clip.person_ids[t] > 0, 3)
    assert np.mean(on_person[labels > 0]) > 0.95
    # A visible joint's own pixel carries its label (unless a nearer joint centre owns it: face joints crowd).
    hits, total = 0, 0
    for j, c in zip(joints, confs):
        for k in np.flatnonzero(c > 0.5):
            u, v = np.round(j[k]).astype(int)
            if 0 <= u < w and 0 <= v < h:
                total += 1
                hits += labels[v, u] == JOINT_LABELS[k]
    assert total >= 10 and hits / total > 0.8


@pytest.mark.slow
def test_motion_source_on_the_parallax_stage_output(small_synth_clip, tmp_path):
    """End to end with the real parallax stage (true cameras): the fused C_ep it writes drives the motion source."""
    from mcfx import parallax
    from mcfx.people.stage import run_workspace_stage
    from mcfx.workspace import Workspace, atomic_write_json

    clip = small_synth_clip
    video = clip.write_video(tmp_path / "clip.mp4")
    ws = Workspace.open(video, tmp_path / "clip.mcfx")
    h, w = clip.frames.shape[1:3]
    atomic_write_json(ws.path / "cameras.json", {"width": w, "height": h, "fps": clip.fps, "frames": [
        {"index": i, "K": clip.K.tolist(), "world_to_cam": T.tolist(), "registered": True}
        for i, T in enumerate(clip.world_to_cam)]})
    n = clip.n_frames
    centres = [c.center for c in clip.cameras]
    atomic_write_json(ws.path / "pairs.json", [
        {"ref": r, "src": r + o, "baseline": float(np.linalg.norm(centres[r] - centres[r + o])), "overlap": 0.9}
        for r in range(n) for o in (4, -4, 8) if 0 <= r + o < n])
    stage = ws.stage("pairs", {})
    stage.begin()
    stage.finish()
    parallax.run_workspace_stage(ws)
    summary = run_workspace_stage(ws, sources=("motion",), params=CombineParams(dilate_px=0))
    assert summary["sources"] == ["motion", "views"]  # views: what other frames' static scene does not explain
    masks = np.stack([ws.load_people_mask(i) for i in range(n)])
    people = clip.person_ids > 0
    ious = [(m & g).sum() / max(1, (m | g).sum()) for m, g in zip(masks, people)]
    assert np.mean(ious) > 0.25
    near = np.stack([dilate(p, 4) for p in people])
    assert np.count_nonzero(masks & near) / max(1, np.count_nonzero(masks)) > 0.7
