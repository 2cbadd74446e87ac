"""Readers of the authors' formats (mcfx.training.readers): trajectories, COLMAP depth maps, TUM hdf5."""

from __future__ import annotations

import numpy as np
import pytest

from mcfx.errors import McfxError
from mcfx.geometry import project, transform_points
from mcfx.training.readers import (h5py_available, read_colmap_depth, read_trajectory, read_tum_frame,
                                   write_colmap_depth)


def test_trajectory_file_gives_cameras_that_project_as_the_format_says(tmp_path):
    # camera 2 m in front of the world origin looking down +z, normalised fx 0.8 of a 200 px wide image
    line = "1000 0.8 1.2 0.5 0.5 0.0 0.0 1 0 0 0 0 1 0 0 0 0 1 2"
    path = tmp_path / "clip.txt"
    path.write_text("https://example.org/v\n" + line + "\n" + line.replace("1000", "2000", 1) + "\n")
    traj = read_trajectory(path)
    assert traj.url == "https://example.org/v" and len(traj) == 2
    assert traj.timestamps_us.tolist() == [1000, 2000]
    cam = traj.cameras(200, 100)[0]
    np.testing.assert_allclose(cam.K, [[160, 0, 100], [0, 120, 50], [0, 0, 1]])
    uv, z = project(transform_points(cam.world_to_cam, np.array([[0.5, 0.25, 0.0]])), cam.K)
    np.testing.assert_allclose(uv[0], [100 + 160 * 0.5 / 2, 50 + 120 * 0.25 / 2])
    assert z[0] == pytest.approx(2.0)


@pytest.mark.parametrize("text, problem", [
    ("", "empty"), ("url\n1 2 3\n", "columns"), ("url\n" + " ".join(["x"] * 19) + "\n", "numbers"),
    ("url\n1000 0.8 1.2 0.5 0.5 0 0 2 0 0 0 0 1 0 0 0 0 1 2\n", "rotation"), ("url\n", "no frames")])
def test_bad_trajectory_files_are_one_clear_error(tmp_path, text, problem):
    path = tmp_path / "bad.txt"
    path.write_text(text)
    with pytest.raises(McfxError, match=problem):
        read_trajectory(path)


def test_the_realestate10k_examples_parse(shared_dir):
    files = sorted((shared_dir / "data" / "mannequinchallenge_format" / "realestate10k_examples").glob("*.txt"))
    assert len(files) == 3
    for f in files:
        traj = read_trajectory(f)
        assert traj.url.startswith("https://") and len(traj) > 10
        assert np.all(np.diff(traj.timestamps_us) > 0)
        R = traj.world_to_cam[:, :3, :3]
        np.testing.assert_allclose(R @ R.transpose(0, 2, 1), np.broadcast_to(np.eye(3), R.shape), atol=1e-5)
        # 16:9 frames: fy / fx = W / H
        np.testing.assert_allclose(traj.intrinsics[:, 1] / traj.intrinsics[:, 0], 16 / 9, rtol=2e-3)
        # a smooth real-estate walk-through: the centres (-R^T t) advance by steady steps
        centres = -np.einsum("nji,nj->ni", R, traj.world_to_cam[:, :3, 3])
        steps = np.linalg.norm(np.diff(centres, axis=0), axis=1)
        assert steps.max() < 2.0 * np.median(steps)


def test_colmap_depth_maps_have_a_text_header_and_a_width_by_height_fortran_array(tmp_path):
    path = tmp_path / "0.png.geometric.bin"
    # 3 wide, 2 high: a (W, H) array in Fortran order, so x runs fastest (one image row after another)
    path.write_bytes(b"3&2&1&" + np.array([1, 2, 3, 4, 5, 6], "<f4").tobytes())
    np.testing.assert_array_equal(read_colmap_depth(path), [[1, 2, 3], [4, 5, 6]])
    depth = np.random.default_rng(0).uniform(0.5, 9, (7, 11)).astype(np.float32)
    write_colmap_depth(tmp_path / "x.bin", depth)
    np.testing.assert_array_equal(read_colmap_depth(tmp_path / "x.bin"), depth)
    (tmp_path / "short.bin").write_bytes(b"3&2&1&" + b"\0" * 8)
    with pytest.raises(McfxError, match="bytes"):
        read_colmap_depth(tmp_path / "short.bin")
    (tmp_path / "junk.bin").write_bytes(b"\x89PNG not a depth map")
    with pytest.raises(McfxError, match="not a COLMAP depth map"):
        read_colmap_depth(tmp_path / "junk.bin")


def test_tum_hdf5_frame_inputs_follow_the_official_loader(tmp_path):
    if not h5py_available():
        pytest.skip("h5py is not installed (optional extra: pip install 'mcfx[tum]')")
    import h5py

    h, w = 8, 12
    K = np.array([[10.0, 0, 6], [0, 10.0, 4], [0, 0, 1]])
    T1, T2 = np.eye(4), np.eye(4)
    T2[0, 3] = -0.5  # camera 2 moved +0.5 along x: static points flow horizontally (epipolar lines are rows)
    flow = np.zeros((h, w, 2))
    flow[..., 0] = -2.0
    flow[0, 0, 1] = 1.0  # 1 px off its epipolar line: C_ep = 1 - (1/2)^2
    flow[0, 1, 1] = 3.0  # 3 px off: C_ep = 0
    lr = np.zeros((h, w))
    lr[1, 0] = 0.5  # C_lr 0.75
    lr[1, 1] = 1.0  # not < 1: no input depth
    angle = np.full((h, w), 2.0)
    angle[2, 0] = 0.5  # C_pa = 1 - 0.25 = 0.75
    angle[2, 1] = 0.1  # C_pa = 0.19 <= 0.25: no input depth
    human = np.zeros((h, w))
    human[5:, 8:] = 1
    gt = np.full((h, w), 3.0)
    gt[7, 0] = 0.0
    img = np.random.default_rng(1).uniform(0, 1, (h, w, 3))
    keypoints = np.zeros((h, w), np.int32)
    keypoints[6, 9] = 7
    path = tmp_path / "AjJV5tXVHJU_1305031453.359684.jpg.h5"
    with h5py.File(path, "w") as f:
        g = f.create_group("gt")
        for k, v in dict(img_1=img, gt_depth=gt, human_mask=human, pp_depth=np.full((h, w), 2.5), lr_error=lr,
                         angle_prior=angle, flow=flow, T_1_G=T1, T_2_G=T2, intrinsic=K, keypoints_img=keypoints).items():
            g.create_dataset(k, data=v)
    frame = read_tum_frame(path)
    assert frame.clip == "AjJV5tXVHJU"
    np.testing.assert_array_equal(frame.human_mask, human > 0)
    np.testing.assert_array_equal(frame.target_valid, gt > 0)
    assert frame.keypoints[6, 9] == 7
    np.testing.assert_allclose(frame.image, np.rint(img * 255))
    c = frame.confidence
    assert c[3, 3] == pytest.approx(1.0)
    assert c[0, 0] == pytest.approx(0.75, abs=1e-6) and c[0, 1] == 0.0
    assert c[1, 0] == pytest.approx(0.75, abs=1e-6) and frame.parallax_depth[1, 1] == 0.0
    assert c[2, 0] == pytest.approx(0.75, abs=1e-6) and frame.parallax_depth[2, 1] == 0.0
    assert np.all(frame.parallax_depth[human > 0] == 0) and frame.parallax_depth[3, 3] == pytest.approx(2.5)
    # C_ep only down-weights in the TUM loader: the 3 px pixel keeps its input depth
    assert frame.parallax_depth[0, 1] == pytest.approx(2.5)
    with h5py.File(tmp_path / "bad.h5", "w") as f:
        f.create_group("gt").create_dataset("img_1", data=img)
    with pytest.raises(McfxError, match="lacks"):
        read_tum_frame(tmp_path / "bad.h5")
