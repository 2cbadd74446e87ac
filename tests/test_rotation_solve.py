"""Cameras of a purely rotating camera: focal from pure-rotation self-calibration, rotations per frame."""

from __future__ import annotations

import numpy as np
import pytest

from mcfx.rotation_solve import rotation_pairs, solve_rotation_only
from mcfx.synth import SceneConfig

from .conftest import cached_clip


def _angle_deg(R: np.ndarray) -> float:
    return float(np.degrees(np.arccos(np.clip((np.trace(R) - 1) / 2, -1, 1))))


def test_rotation_pairs_chain_the_clip_and_reach_wide():
    pairs = rotation_pairs(10, gaps=(1, 4))
    assert [(i, i + 1) for i in range(9)] == pairs[:9] and (5, 9) in pairs and (6, 10) not in pairs


def test_a_frame_that_did_not_match_its_neighbour_is_chained_through_a_wider_pair():
    from scipy.spatial.transform import Rotation

    from mcfx.rotation_solve import _chained_rotations, _unreached_frames

    truth = Rotation.from_euler("y", np.linspace(0, 20, 12)[:, None], degrees=True).as_matrix()
    pairs = [p for p in rotation_pairs(12, gaps=(1, 4)) if p != (1, 2)]  # frames 1 and 2 did not match
    relative = {(a, b): truth[b] @ truth[a].T for a, b in pairs}
    assert _unreached_frames(12, relative) == []
    np.testing.assert_allclose(_chained_rotations(12, relative), truth, atol=1e-12)
    # a cut: nothing links frames 6.. to the frames before them
    assert _unreached_frames(12, [p for p in pairs if p[0] >= 6 or p[1] < 6]) == list(range(6, 12))


@pytest.mark.slow
def test_a_generated_pan_gives_its_focal_and_rotations():
    clip = cached_clip(SceneConfig(n_frames=30, width=512, height=288, seed=4, camera_motion="rotation",
                                   rotation_deg=25, fov_deg=70))
    solve = solve_rotation_only(clip.frames, clip.person_ids > 0)
    assert abs(solve.focal / clip.K[0, 0] - 1) < 0.03, (solve.focal, clip.K[0, 0])
    gt = clip.world_to_cam[:, :3, :3]
    errors = [_angle_deg((solve.rotations[i] @ solve.rotations[0].T).T @ (gt[i] @ gt[0].T)) for i in range(len(gt))]
    assert max(errors) < 0.3, max(errors)
    assert solve.residual_px < 0.5
    cams = solve.cameras()
    assert np.allclose([c.center for c in cams], 0.0) and cams[0].K[0, 0] == solve.focal
    # a given focal is used as it is (a static camera cannot determine one)
    held = solve_rotation_only(clip.frames, clip.person_ids > 0, focal=clip.K[0, 0])
    assert held.focal == clip.K[0, 0]


def test_a_tripod_shot_is_static_and_keeps_the_prior_focal():
    from mcfx.pipeline import rotation_solve_from_json
    from mcfx.rotation_solve import prior_focal, solve_still_camera

    clip = cached_clip(SceneConfig(n_frames=16, width=256, height=144, seed=1, camera_motion="static"))
    solve = solve_still_camera(clip.frames, clip.person_ids > 0)
    assert solve.verdict == "static" and solve.focal_source == "prior" and solve.focal == prior_focal(256)
    assert solve.span_deg < 0.2 and solve.warnings and "--focal" in solve.warnings[0]
    given = solve_still_camera(clip.frames, clip.person_ids > 0, focal=clip.K[0, 0])
    assert given.focal_source == "given" and given.focal == clip.K[0, 0] and not given.warnings
    # cameras.json round trip: what every effect reads back
    back = rotation_solve_from_json(solve.to_json(fps=30.0))
    assert back.verdict == "static" and back.focal == solve.focal
    np.testing.assert_allclose(back.rotations, solve.rotations, atol=1e-12)


@pytest.mark.slow
def test_a_pan_is_graded_rotation_only_with_a_self_calibrated_focal():
    from mcfx.rotation_solve import solve_still_camera

    clip = cached_clip(SceneConfig(n_frames=30, width=512, height=288, seed=4, camera_motion="rotation",
                                   rotation_deg=25, fov_deg=70))
    solve = solve_still_camera(clip.frames, clip.person_ids > 0)
    assert solve.verdict == "rotation only" and solve.focal_source == "solved" and not solve.warnings
    assert abs(solve.focal / clip.K[0, 0] - 1) < 0.03 and 20 < solve.span_deg < 30
    doc = solve.to_json(fps=30.0)
    assert doc["solve"]["kind"] == "rotation" and len(doc["frames"]) == 30
