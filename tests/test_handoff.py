"""`mcfx export`: every hand-off format read back with its own library and checked against the solve.

The round trip: read the exported file with the format's library (pxr Usd, pygltflib, pycolmap, json +
trimesh, plain text for .chan), project the points the file holds with the camera the file holds, using
that format's own conventions (axes, film back, pixel origin), and compare with mcfx's projection of the
solve's sparse points through cameras.json: <= 0.5 px at several frames.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from mcfx.cli import main
from mcfx.geometry import project, transform_points
from mcfx.handoff import HandoffOptions, export_handoffs
from mcfx.handoff.scene import load_scene

pytestmark = pytest.mark.slow

FRAMES = (0, 7, 15, 23)
TOLERANCE_PX = 0.5


@pytest.fixture(scope="module")
def exported(solved_workspace, tmp_path_factory):
    out = tmp_path_factory.mktemp("handoff")
    summary = export_handoffs(solved_workspace, "all", out, HandoffOptions(depth_mesh_frames=(0, 12)))
    return solved_workspace, out, summary


def solve_projection(workspace: Path, i: int) -> tuple[np.ndarray, np.ndarray]:
    """mcfx's own projection of the sparse points into frame i: pixels (M, 2) and z (M,)."""
    doc = json.loads((workspace / "cameras.json").read_text())
    frame = doc["frames"][i]
    points = np.load(workspace / "sparse.npz")["points3d"]
    return project(transform_points(np.asarray(frame["world_to_cam"]), points), np.asarray(frame["K"]))


def assert_round_trip(workspace: Path, i: int, uv: np.ndarray, in_front: np.ndarray) -> float:
    ref, z = solve_projection(workspace, i)
    keep = (z > 0) & in_front
    assert keep.sum() > 0.5 * len(z), f"frame {i}: only {keep.sum()} of {len(z)} points in front"
    err = np.linalg.norm(uv[keep] - ref[keep], axis=1)
    assert err.max() <= TOLERANCE_PX, f"frame {i}: max {err.max():.3f} px"
    return float(err.max())


def test_summary_and_metric_scale_against_ground_truth(exported, small_synth_clip):
    workspace, out, summary = exported
    assert set(summary["outputs"]) == {"usd", "gltf", "chan", "colmap", "nerfstudio"}
    assert summary["kind"] == "parallax" and summary["points"] > 50
    # the default scale comes from an assumed 1.70 m person; the generated people are 1.6-1.88 m tall,
    # so the exported camera path must have the generator's metric length within ~15 %
    assert summary["units"] == "metres" and "person height" in summary["scale_source"]
    scene = load_scene(workspace)
    ours = np.array([scene.cam_to_world(i)[:3, 3] for i in range(scene.n_frames)])
    truth = np.array([c.center for c in small_synth_clip.cameras[:scene.n_frames]])
    ratio = np.linalg.norm(np.diff(ours, axis=0), axis=1).sum() / np.linalg.norm(np.diff(truth, axis=0), axis=1).sum()
    assert 0.85 < ratio < 1.15, ratio
    # y up: the generator's world is y-up, cameras held level, so the export's up axis is the true up
    assert abs(scene.cam_to_world(0)[:3, 1] @ [0, -1, 0]) > 0.9  # camera y (down) points down


def test_usd_round_trip(exported):
    from pxr import Gf, Usd, UsdGeom

    workspace, out, _ = exported
    stage = Usd.Stage.Open(str(out / "clip.usdc"))
    assert UsdGeom.GetStageUpAxis(stage) == UsdGeom.Tokens.y
    assert stage.GetTimeCodesPerSecond() == pytest.approx(30.0)
    camera = UsdGeom.Camera(stage.GetPrimAtPath("/mcfx/camera"))
    points = np.array(UsdGeom.Points(stage.GetPrimAtPath("/mcfx/points")).GetPointsAttr().Get(), float)
    w, h = 256, 144
    for i in FRAMES:
        frustum = camera.GetCamera(Usd.TimeCode(1 + i)).frustum  # first frame = 1
        m = frustum.ComputeViewMatrix() * frustum.ComputeProjectionMatrix()
        ndc = np.array([m.Transform(Gf.Vec3d(*p)) for p in points])
        view = np.array([frustum.ComputeViewMatrix().Transform(Gf.Vec3d(*p)) for p in points])
        uv = np.stack([(ndc[:, 0] + 1) / 2 * w - 0.5, (1 - ndc[:, 1]) / 2 * h - 0.5], axis=1)
        assert_round_trip(workspace, i, uv, view[:, 2] < 0)  # USD cameras look down -z
    mesh = UsdGeom.Mesh(stage.GetPrimAtPath("/mcfx/depth_00012"))
    assert len(mesh.GetFaceVertexIndicesAttr().Get()) > 1000


def _accessor(gltf, blob: bytes, index: int) -> np.ndarray:
    acc = gltf.accessors[index]
    view = gltf.bufferViews[acc.bufferView]
    dtype = {5126: np.float32, 5121: np.uint8}[acc.componentType]
    width = {"SCALAR": 1, "VEC3": 3, "VEC4": 4}[acc.type]
    start = view.byteOffset + (acc.byteOffset or 0)
    return np.frombuffer(blob, dtype, acc.count * width, start).reshape(acc.count, width)


def test_gltf_round_trip(exported):
    import pygltflib
    from scipy.spatial.transform import Rotation

    workspace, out, _ = exported
    gltf = pygltflib.GLTF2().load(str(out / "clip.glb"))
    blob = gltf.binary_blob()
    camera = gltf.cameras[0].perspective
    points = _accessor(gltf, blob, gltf.meshes[0].primitives[0].attributes.POSITION).astype(float)
    assert gltf.meshes[0].primitives[0].mode == pygltflib.POINTS
    channels = {c.target.path: gltf.animations[0].samplers[c.sampler] for c in gltf.animations[0].channels}
    times = _accessor(gltf, blob, channels["translation"].input)[:, 0]
    translation = _accessor(gltf, blob, channels["translation"].output).astype(float)
    rotation = _accessor(gltf, blob, channels["rotation"].output).astype(float)
    w, h = 256, 144
    sy = 1 / math.tan(camera.yfov / 2)
    for i in FRAMES:
        k = int(np.argmin(np.abs(times - i / 30.0)))
        assert times[k] == pytest.approx(i / 30.0, abs=1e-6)
        c2w = np.eye(4)
        c2w[:3, :3] = Rotation.from_quat(rotation[k]).as_matrix()
        c2w[:3, 3] = translation[k]
        cam = transform_points(np.linalg.inv(c2w), points)
        ndc = np.stack([sy / camera.aspectRatio * cam[:, 0] / -cam[:, 2], sy * cam[:, 1] / -cam[:, 2]], axis=1)
        uv = np.stack([(ndc[:, 0] + 1) / 2 * w - 0.5, (1 - ndc[:, 1]) / 2 * h - 0.5], axis=1)
        assert_round_trip(workspace, i, uv, cam[:, 2] < 0)


def test_chan_round_trip(exported):
    from scipy.spatial.transform import Rotation

    workspace, out, _ = exported
    rows = np.loadtxt(out / "clip.chan")
    assert rows.shape == (24, 8) and rows[0, 0] == 1
    points = load_scene(workspace).points  # a .chan file holds the camera only: the export world's points
    w, h = 256, 144
    for i in FRAMES:
        frame, tx, ty, tz, rx, ry, rz, vfov = rows[i]
        c2w = np.eye(4)
        c2w[:3, :3] = Rotation.from_euler("zxy", [rz, rx, ry], degrees=True).as_matrix()  # Nuke's ZXY
        c2w[:3, 3] = tx, ty, tz
        cam = transform_points(np.linalg.inv(c2w), points)
        f = (h / 2) / math.tan(math.radians(vfov) / 2)
        uv = np.stack([f * cam[:, 0] / -cam[:, 2] + (w - 1) / 2, -f * cam[:, 1] / -cam[:, 2] + (h - 1) / 2], axis=1)
        assert_round_trip(workspace, int(frame) - 1, uv, cam[:, 2] < 0)


def test_colmap_round_trip(exported):
    import pycolmap

    workspace, out, _ = exported
    rec = pycolmap.Reconstruction(str(out / "colmap" / "sparse" / "0"))
    assert rec.num_reg_images() == 24 and (out / "colmap" / "images" / "00023.jpg").exists()
    ids = sorted(rec.points3D)
    for i in FRAMES:
        image = rec.images[i + 1]
        assert image.name == f"{i:05d}.jpg"
        uv = np.array([image.project_point(rec.points3D[p].xyz) for p in ids]) - 0.5  # COLMAP: centres at +0.5
        cam = np.array([image.cam_from_world() * rec.points3D[p].xyz for p in ids])
        assert_round_trip(workspace, i, uv, cam[:, 2] > 0)
    # the tracks came along: COLMAP's own reprojection error of the model is the solve's (pinhole, same obs)
    solve = json.loads((workspace / "cameras.json").read_text())["solve"]
    rec.update_point_3d_errors()
    assert rec.compute_mean_reprojection_error() == pytest.approx(solve["mean_reprojection_error_px"], rel=0.25)


def test_nerfstudio_round_trip(exported):
    import cv2
    import trimesh

    workspace, out, _ = exported
    folder = out / "nerfstudio"
    doc = json.loads((folder / "transforms.json").read_text())
    points = np.asarray(trimesh.load(folder / doc["ply_file_path"]).vertices, float)
    by_name = {f["file_path"]: f for f in doc["frames"]}
    for i in FRAMES:
        frame = by_name[f"images/{i:05d}.jpg"]
        c2w = np.asarray(frame["transform_matrix"])
        cam = transform_points(np.linalg.inv(c2w), points) * [1, -1, -1]  # OpenGL -> OpenCV camera axes
        uv = np.stack([doc["fl_x"] * cam[:, 0] / cam[:, 2] + doc["cx"], doc["fl_y"] * cam[:, 1] / cam[:, 2] + doc["cy"]],
                      axis=1) - 0.5
        assert_round_trip(workspace, i, uv, cam[:, 2] > 0)
        # the mask leaves out exactly the people of the workspace
        mask = cv2.imread(str(folder / frame["mask_path"]), cv2.IMREAD_GRAYSCALE)
        people = cv2.imread(str(workspace / "people" / f"{i:05d}.png"), cv2.IMREAD_GRAYSCALE) > 127
        assert ((mask == 0) == people).all()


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
