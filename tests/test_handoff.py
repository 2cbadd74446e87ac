"""`mcfx export`: every hand-off format read back with its own library and checked against the solve.

The round trip (`mcfx.handoff.verify`): read the exported file with the format's library (pxr Usd's
frustum, pygltflib, pycolmap's project_point, json + trimesh, plain text for .chan), project the points
the file holds with the camera the file holds, in that format's own conventions (axes, film back, pixel
origin), and compare with mcfx's projection of the solve's sparse points through cameras.json: <= 0.5 px
at several frames.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from mcfx.cli import main
from mcfx.geometry import project, transform_points
from mcfx.handoff import HandoffOptions, export_handoffs
from mcfx.handoff.scene import load_scene
from mcfx.handoff.verify import (chan_projection, colmap_projection, gltf_projection, nerfstudio_projection,
                                 solve_projection, usd_projection)

pytestmark = pytest.mark.slow

FRAMES = (0, 7, 15, 23)
TOLERANCE_PX = 0.5


@pytest.fixture(scope="module")
def exported(solved_workspace, tmp_path_factory):
    out = tmp_path_factory.mktemp("handoff")
    summary = export_handoffs(solved_workspace, "all", out, HandoffOptions(depth_mesh_frames=(0, 12)))
    return solved_workspace, out, summary


def assert_round_trip(workspace: Path, got: dict, frames=FRAMES) -> float:
    """got: frame -> (pixels, in front) read back from a file; compared with mcfx's own projection."""
    assert sorted(got) == sorted(frames)
    worst = 0.0
    for i, (uv, front) in got.items():
        ref, ref_front = solve_projection(workspace, i)
        keep = front & ref_front
        assert keep.sum() > 0.5 * len(ref), f"frame {i}: only {keep.sum()} of {len(ref)} points in front"
        err = np.linalg.norm(uv[keep] - ref[keep], axis=1)
        assert err.max() <= TOLERANCE_PX, f"frame {i}: max {err.max():.3f} px"
        worst = max(worst, float(err.max()))
    return worst


def test_summary_and_metric_scale_against_ground_truth(exported, small_synth_clip):
    workspace, out, summary = exported
    assert set(summary["outputs"]) == {"usd", "gltf", "chan", "colmap", "nerfstudio"}
    assert summary["kind"] == "parallax" and summary["points"] > 50
    # the default scale comes from an assumed 1.70 m person (these generated people are 1.75-1.85 m), so the
    # exported camera path must have the generator's metric length to within the assumption and the
    # measurement (outline heights at 256x144): measured 1.12 here, 1.015 on the README demo clip
    assert summary["units"] == "metres" and "person height" in summary["scale_source"]
    scene = load_scene(workspace)
    ours = np.array([scene.cam_to_world(i)[:3, 3] for i in range(scene.n_frames)])
    truth = np.array([c.center for c in small_synth_clip.cameras[:scene.n_frames]])
    ratio = np.linalg.norm(np.diff(ours, axis=0), axis=1).sum() / np.linalg.norm(np.diff(truth, axis=0), axis=1).sum()
    assert 0.8 < ratio < 1.25, ratio
    # y up: the generator's world is y-up, cameras held level, so the export's up axis is the true up
    assert abs(scene.cam_to_world(0)[:3, 1] @ [0, -1, 0]) > 0.9  # camera y (down) points down


def test_usd_round_trip(exported):
    from pxr import Usd, UsdGeom

    workspace, out, summary = exported
    stage = Usd.Stage.Open(str(out / "clip.usdc"))
    assert UsdGeom.GetStageUpAxis(stage) == UsdGeom.Tokens.y
    assert stage.GetTimeCodesPerSecond() == pytest.approx(30.0) and stage.GetStartTimeCode() == 1
    assert_round_trip(workspace, usd_projection(out / "clip.usdc", FRAMES, 256, 144, first_frame=1))
    mesh = UsdGeom.Mesh(stage.GetPrimAtPath("/mcfx/depth_00012"))
    assert len(mesh.GetFaceVertexIndicesAttr().Get()) > 1000
    # the depth mesh lies where the depth says: its vertices project back onto their pixel grid at that depth
    verts = np.array(mesh.GetPointsAttr().Get(), float)
    uv, front = usd_projection(out / "clip.usdc", [12], 256, 144, points=verts)[12]
    grid = np.stack(np.meshgrid(np.arange(0, 256, 4), np.arange(0, 144, 4)), -1).reshape(-1, 2)
    assert front.all() and np.abs(uv - grid).max() < 0.01


def test_gltf_round_trip(exported):
    import pygltflib

    workspace, out, _ = exported
    gltf = pygltflib.GLTF2().load(str(out / "clip.glb"))
    assert gltf.meshes[0].primitives[0].mode == pygltflib.POINTS and gltf.asset.version == "2.0"
    assert_round_trip(workspace, gltf_projection(out / "clip.glb", FRAMES, 256, 144, fps=30.0))


def test_chan_round_trip(exported):
    workspace, out, summary = exported
    rows = np.loadtxt(out / "clip.chan")
    assert rows.shape == (24, 8) and rows[0, 0] == 1 and rows[-1, 0] == 24
    points = load_scene(workspace).points  # a .chan file holds the camera only: the export world's points
    assert_round_trip(workspace, chan_projection(out / "clip.chan", FRAMES, 256, 144, points))


def test_colmap_round_trip(exported):
    import pycolmap

    workspace, out, _ = exported
    rec = pycolmap.Reconstruction(str(out / "colmap" / "sparse" / "0"))
    assert rec.num_reg_images() == 24 and (out / "colmap" / "images" / "00023.jpg").exists()
    assert_round_trip(workspace, colmap_projection(out / "colmap", FRAMES))
    # the tracks came along: COLMAP's own reprojection error of the model is the solve's (pinhole, same obs)
    solve = json.loads((workspace / "cameras.json").read_text())["solve"]
    rec.update_point_3d_errors()
    assert rec.compute_mean_reprojection_error() == pytest.approx(solve["mean_reprojection_error_px"], rel=0.25)


def test_nerfstudio_round_trip(exported):
    import cv2

    workspace, out, _ = exported
    folder = out / "nerfstudio"
    assert_round_trip(workspace, nerfstudio_projection(folder, FRAMES))
    doc = json.loads((folder / "transforms.json").read_text())
    assert len(doc["frames"]) == 24 and doc["w"] == 256 and doc["h"] == 144
    for frame in doc["frames"][::7]:  # the masks leave out exactly the people of the workspace
        i = int(Path(frame["file_path"]).stem)
        mask = cv2.imread(str(folder / frame["mask_path"]), cv2.IMREAD_GRAYSCALE)
        people = cv2.imread(str(workspace / "people" / f"{i:05d}.png"), cv2.IMREAD_GRAYSCALE) > 127
        assert ((mask == 0) == people).all() and (folder / frame["file_path"]).exists()


def test_export_reads_its_files_back(exported):
    _, _, summary = exported
    assert set(summary["round_trip"]) == set(summary["outputs"])
    assert summary["round_trip_max_px"] <= TOLERANCE_PX


def test_rotation_only_workspace_exports_cameras(small_synth_clip, tmp_path):
    """A pan has cameras.json with every centre at the origin and no sparse points: every format exports
    the camera alone, and still projects like the solve."""
    from scipy.spatial.transform import Rotation

    from mcfx.rotation_solve import RotationSolve
    from mcfx.workspace import Workspace, atomic_write_json

    video = small_synth_clip.write_video(tmp_path / "pan.mp4")
    ws = Workspace.open(video, tmp_path / "pan.mcfx", max_frames=6)
    rotations = Rotation.from_euler("y", np.linspace(0, 12, 6)[:, None], degrees=True).as_matrix()
    solve = RotationSolve(200.0, rotations, 0.3, 256, 144)
    atomic_write_json(ws.path / "cameras.json", solve.to_json(ws.fps))
    summary = export_handoffs(ws.path, "all", tmp_path / "out")
    assert summary["kind"] == "rotation" and summary["points"] == 0 and summary["units"] == "solve units"
    assert any("only rotates" in w for w in summary["warnings"])
    rows = np.loadtxt(tmp_path / "out" / "pan.chan")
    assert np.abs(rows[:, 1:4]).max() < 1e-9  # every centre at the origin
    # a test point 5 units in front of frame 0, seen by every frame, through the exported nerfstudio camera
    doc = json.loads((tmp_path / "out" / "nerfstudio" / "transforms.json").read_text())
    scene = load_scene(ws.path)
    world = np.array([[0.5, -0.2, -5.0]])  # export world: frame 0 looks down -Z
    solve_world = transform_points(np.linalg.inv(scene.world_from_solve), world)
    for i, frame in enumerate(doc["frames"]):
        cam = transform_points(np.linalg.inv(np.asarray(frame["transform_matrix"])), world) * [1, -1, -1]
        uv = np.array([doc["fl_x"] * cam[0, 0] / cam[0, 2] + doc["cx"], doc["fl_y"] * cam[0, 1] / cam[0, 2] + doc["cy"]]) - 0.5
        ref, _ = project(transform_points(solve.cameras()[i].world_to_cam, solve_world), solve.cameras()[i].K)
        assert np.abs(uv - ref[0]).max() < 1e-6


def test_command_and_bad_input(solved_workspace, tmp_path):
    runner = CliRunner()
    out = tmp_path / "out"
    result = runner.invoke(main, ["export", str(solved_workspace), "--to", "chan,usd", "-o", str(out),
                                  "--scale", "2", "--json", "-q"])
    assert result.exit_code == 0, result.output
    doc = json.loads(result.stdout)
    assert doc["units"] == "metres" and doc["scale"] == 2.0 and set(doc["outputs"]) == {"chan", "usd"}
    before = (out / "clip.chan").read_bytes()
    # an existing output: one line, nothing replaced, no other format written
    bad = runner.invoke(main, ["export", str(solved_workspace), "--to", "gltf,chan", "-o", str(out), "-q"])
    assert bad.exit_code == 2 and "already exists" in bad.stderr and len(bad.stderr.strip().splitlines()) == 1
    assert (out / "clip.chan").read_bytes() == before and not (out / "clip.glb").exists()
    assert not [p for p in out.iterdir() if p.name.startswith(".mcfx-handoff")]
    ok = runner.invoke(main, ["export", str(solved_workspace), "--to", "chan", "-o", str(out), "--overwrite", "-q"])
    assert ok.exit_code == 0, ok.output
    bad = runner.invoke(main, ["export", str(solved_workspace), "--to", "fbx", "-o", str(tmp_path / "x"), "-q"])
    assert bad.exit_code == 2 and "unknown export format fbx" in bad.stderr and not (tmp_path / "x").exists()
    bad = runner.invoke(main, ["export", str(tmp_path), "--to", "usd", "-q"])
    assert bad.exit_code == 2 and "not an mcfx workspace" in bad.stderr
    bad = runner.invoke(main, ["export", str(solved_workspace), "--to", "usd", "--scale", "1", "--person-height",
                               "1.8", "-o", str(tmp_path / "y"), "-q"])
    assert bad.exit_code == 2 and "only one" in bad.stderr
    # a workspace without a solve
    from mcfx.workspace import Workspace

    empty = tmp_path / "empty.mcfx"
    empty.mkdir()
    (empty / "manifest.json").write_text(json.dumps({"n_frames": 2, "fps": 24, "stages": {}}))
    bad = runner.invoke(main, ["export", str(empty), "--to", "usd", "-q"])
    assert bad.exit_code == 2 and "no cameras.json" in bad.stderr
    assert Workspace.existing(empty).manifest["stages"] == {}
