"""insert: mesh loading, ground plane, anchoring, and occlusion by people with ground-truth depth."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from mcfx.effects.insert import (
    InsertParams, MeshData, Plane, anchor_from_depth, anchor_on_plane, camera_up, composite_frame,
    contact_shadow, default_light, fit_ground_plane, ground_points_from_depth, insert_object, load_mesh,
    place_object, transform_mesh,
)
from mcfx.errors import McfxError
from mcfx.geometry import project, transform_points
from mcfx.render import Renderer, create_context

MESHES = Path(__file__).resolve().parents[1] / "examples" / "meshes"


@pytest.fixture(scope="module")
def renderer():
    r = Renderer(create_context())
    yield r
    r.release()


def sphere(radius=0.5, color=(1.0, 0.0, 0.0, 1.0)) -> MeshData:
    import trimesh

    from mcfx.render import mesh_data_from_trimesh

    return mesh_data_from_trimesh(trimesh.creation.icosphere(subdivisions=3, radius=radius), default_color=color)


# -- loading ------------------------------------------------------------------------------------------

@pytest.mark.parametrize("name", ["cone_hat.glb", "gift_box.glb", "snowman.glb", "torus.ply"])
def test_example_meshes_load_y_up(name):
    mesh = load_mesh(MESHES / name)
    assert len(mesh.faces) > 100
    lo, hi = mesh.vertices.min(0), mesh.vertices.max(0)
    assert abs(lo[1]) < 0.02  # standing on y = 0
    assert (mesh.colors[:, :3].std(0) > 0).any() or mesh.colors[0, :3].max() > 0.5  # coloured, not default grey


def test_bad_meshes(tmp_path):
    with pytest.raises(McfxError, match="does not exist"):
        load_mesh(tmp_path / "missing.glb")
    garbage = tmp_path / "garbage.glb"
    garbage.write_bytes(b"this is not a mesh at all" * 10)
    with pytest.raises(McfxError, match="cannot read mesh|no triangles"):
        load_mesh(garbage)
    empty = tmp_path / "empty.ply"
    empty.write_text("ply\nformat ascii 1.0\nelement vertex 0\nproperty float x\nproperty float y\n"
                     "property float z\nelement face 0\nproperty list uchar int vertex_indices\nend_header\n")
    with pytest.raises(McfxError, match="no triangles|cannot read"):
        load_mesh(empty)
    other = tmp_path / "mesh.txt"
    other.write_text("hello")
    with pytest.raises(McfxError, match="unsupported"):
        load_mesh(other)


# -- geometry -----------------------------------------------------------------------------------------

def test_ground_plane_matches_the_synthetic_floor(small_synth_clip):
    clip = small_synth_clip
    masks = clip.person_ids > 0
    pts = ground_points_from_depth(clip.depth, clip.cameras, masks)
    up = np.mean([camera_up(c) for c in clip.cameras], axis=0)
    plane = fit_ground_plane(pts, up)
    assert plane is not None
    n_true, d_true = clip.floor_plane[:3], clip.floor_plane[3]  # n.X + d = 0
    sign = np.sign(plane.normal @ n_true)
    assert abs(plane.normal @ n_true) > 0.999
    assert abs(plane.offset - sign * -d_true) < 0.02


def test_anchor_errors():
    from mcfx.geometry import Camera

    K = np.array([[100.0, 0, 31.5], [0, 100.0, 23.5], [0, 0, 1]])
    cam = Camera(K, np.eye(4))
    depth = np.full((48, 64), 3.0, np.float32)
    depth[10:20, 10:20] = 0.0
    p = anchor_from_depth(depth, cam, 40.0, 30.0)
    np.testing.assert_allclose(project(p[None], K)[0][0], [40.0, 30.0], atol=1e-9)
    assert abs(p[2] - 3.0) < 1e-9
    with pytest.raises(McfxError, match="outside"):
        anchor_from_depth(depth, cam, 64.5, 3.0)
    with pytest.raises(McfxError, match="invalid"):
        anchor_from_depth(depth, cam, 15.0, 15.0)
    floor = Plane(np.array([0.0, -1.0, 0.0]), -1.0)  # y = 1 (OpenCV y down: one unit below the camera)
    q = anchor_on_plane(cam, 31.5, 40.0, floor)
    assert abs(q[1] - 1.0) < 1e-9
    with pytest.raises(McfxError, match="ground plane"):
        anchor_on_plane(cam, 31.5, 5.0, floor)  # above the horizon


def test_place_object_puts_base_at_anchor_with_size():
    mesh = load_mesh(MESHES / "cone_hat.glb")
    anchor = np.array([1.0, 2.0, 3.0])
    up = np.array([0.0, 0.0, 1.0])
    pl = place_object(mesh, anchor, up, facing=np.array([1.0, 0, 0]), size=2.0, yaw_deg=30)
    v = transform_mesh(mesh, pl.object_to_world).vertices
    assert abs((v @ up).min() - anchor @ up) < 1e-9
    assert abs(np.ptp(v @ up) - 2.0 * np.ptp(mesh.vertices[:, 1]) / np.ptp(mesh.vertices, axis=0).max()) < 1e-9
    centre = (v.min(0) + v.max(0)) / 2
    assert np.linalg.norm((centre - anchor)[:2]) < 0.05


# -- rendering with occlusion -------------------------------------------------------------------------

def _person_pixel(clip, t):
    ids = clip.person_ids[t]
    v, u = np.nonzero(ids == np.bincount(ids[ids > 0]).argmax())
    return float(np.median(u)), float(np.median(v))


def test_object_behind_a_person_is_hidden_by_the_person(small_synth_clip, renderer):
    clip = small_synth_clip
    t = 12
    cam = clip.cameras[t]
    u, v = _person_pixel(clip, t)
    z_person = clip.depth[t][int(v), int(u)]
    z_bg = clip.background_depth[t][int(v), int(u)]
    assert z_bg > z_person + 0.8
    # a sphere between the person and the wall, centred on the person's pixel ray
    radius = 0.25
    z_mid = 0.5 * (z_person + z_bg)
    centre_cam = np.linalg.solve(cam.K, [u, v, 1.0]) * z_mid
    centre = transform_points(cam.cam_to_world, centre_cam)
    up = camera_up(cam)
    obj_mesh = sphere(radius)
    pl = place_object(obj_mesh, centre - up * radius, up, cam.center - centre, size=2 * radius)
    obj = transform_mesh(obj_mesh, pl.object_to_world)
    frame = clip.frames[t]
    light = default_light(up, cam)
    out, cov = composite_frame(renderer, frame, clip.depth[t], cam, obj, None, light, InsertParams(supersample=1))
    alone = renderer.render_mesh(obj, cam.world_to_cam, cam.K, (clip.width, clip.height))
    person = clip.person_ids[t] > 0
    behind = alone.mask & person
    visible = alone.mask & ~person & (alone.depth < clip.depth[t])
    assert behind.sum() > 50 and visible.sum() > 50
    np.testing.assert_array_equal(out[behind], frame[behind])  # the person stays in front
    diff = np.abs(out.astype(int) - frame.astype(int)).sum(-1)
    assert (diff[visible] > 0).mean() > 0.98
    assert (out[visible][:, 0].astype(int) - out[visible][:, 1] > 30).mean() > 0.95  # the red sphere shows
    assert (cov[behind] == 0).all() and (cov[visible] == 1).all()


def test_object_stays_fixed_in_the_world(small_synth_clip, renderer):
    """Anchored at a floor pixel of frame 0 with GT depth: in every frame, the rendered object sits where the
    GT camera projects it, and the anchor lies on the surface the GT depth shows there."""
    clip = small_synth_clip
    cam0 = clip.cameras[0]
    x, y = 0.3 * clip.width, 0.85 * clip.height
    anchor = anchor_from_depth(clip.depth[0], cam0, x, y)
    up = clip.floor_plane[:3] * np.sign(clip.floor_plane[:3] @ camera_up(cam0))
    radius = 0.1
    obj_mesh = sphere(radius)
    pl = place_object(obj_mesh, anchor, up, cam0.center - anchor, size=2 * radius)
    obj = transform_mesh(obj_mesh, pl.object_to_world)
    centre = anchor + up * radius
    far = np.full(clip.depth.shape[1:], 1e6, np.float32)  # no occlusion: measure placement only
    errors, surface = [], []
    for i, image in enumerate(insert_object(renderer, np.zeros_like(clip.frames), [far] * clip.n_frames,
                                            clip.cameras, obj_mesh, pl, None, InsertParams(supersample=1))):
        mask = image.sum(-1) > 0
        assert mask.sum() > 10
        vv, uu = np.nonzero(mask)
        cam = clip.cameras[i]
        (pu, pv), _ = project(transform_points(cam.world_to_cam, centre), cam.K)
        errors.append(np.hypot(uu.mean() - pu, vv.mean() - pv))
        anchor_cam = transform_points(cam.world_to_cam, anchor)
        (au, av), az = project(anchor_cam, cam.K)
        iu, iv = int(round(au)), int(round(av))
        if 0 <= iu < clip.width and 0 <= iv < clip.height and clip.person_ids[i][iv, iu] == 0:
            surface.append(abs(clip.depth[i][iv, iu] / az - 1))
    del obj
    print(f"\ninsert: projected object centre vs rendered centroid, max {max(errors):.2f} px")
    assert max(errors) < 1.5
    assert len(surface) > clip.n_frames // 2 and np.median(surface) < 0.01


def test_contact_shadow_darkens_the_ground_under_the_object(small_synth_clip, renderer):
    clip = small_synth_clip
    t = 0
    cam = clip.cameras[t]
    x, y = 0.3 * clip.width, 0.85 * clip.height
    anchor = anchor_from_depth(clip.depth[t], cam, x, y)
    up = clip.floor_plane[:3] * np.sign(clip.floor_plane[:3] @ camera_up(cam))
    plane = Plane(up, float(up @ anchor))
    mesh = load_mesh(MESHES / "gift_box.glb")
    pl = place_object(mesh, anchor, up, cam.center - anchor, size=0.4)
    obj = transform_mesh(mesh, pl.object_to_world)
    shadow = contact_shadow(obj, plane)
    light = default_light(up, cam)
    with_shadow, cov = composite_frame(renderer, clip.frames[t], clip.depth[t], cam, obj, shadow, light, InsertParams())
    without, _ = composite_frame(renderer, clip.frames[t], clip.depth[t], cam, obj, None, light, InsertParams())
    ground = cov == 0
    darker = without.astype(int).sum(-1) - with_shadow.astype(int).sum(-1)
    assert (darker[ground] >= 0).all()
    assert (darker[ground] > 10).sum() > 20  # a visible shadow around the base
    # the shadow stays local: far from the object nothing changes
    vv, uu = np.nonzero(cov > 0)
    far = np.ones_like(ground)
    far[max(0, vv.min() - 25) : vv.max() + 25, max(0, uu.min() - 40) : uu.max() + 40] = False
    assert (darker[far] == 0).all()


# -- the command ----------------------------------------------------------------------------------------

@pytest.mark.slow
def test_command_end_to_end_and_bad_input(small_synth_clip, tmp_path):
    import json

    from click.testing import CliRunner

    from mcfx.cli import main
    from mcfx.video import probe, read_frames
    from tests.test_remove_people import make_gt_workspace

    clip = small_synth_clip
    video, ws = make_gt_workspace(clip, tmp_path)
    out = tmp_path / "out.mp4"
    runner = CliRunner()
    x, y = int(0.3 * clip.width), int(0.85 * clip.height)
    args = ["insert", str(ws.path), "--mesh", str(MESHES / "gift_box.glb"), "-o", str(out), "--quiet"]
    res = runner.invoke(main, args + ["--at", f"0:{x},{y}", "--scale", "0.1", "--json"])
    assert res.exit_code == 0, res.output
    summary = json.loads(res.stdout)
    anchor = np.array(summary["anchor_world"])
    expected = anchor_from_depth(clip.depth[0], clip.cameras[0], x, y)
    assert np.linalg.norm(anchor - expected) < 1e-6
    info = probe(out)
    assert (info.width, info.height, info.n_frames) == (clip.width, clip.height, clip.n_frames)
    assert info.has_audio
    frames = np.stack(list(read_frames(out)))
    changed = np.abs(frames.astype(int) - clip.frames.astype(int)).sum(-1) > 60
    for i in (0, clip.n_frames - 1):  # the object shows near the anchor's projection in every frame
        (u, v), _ = project(transform_points(clip.cameras[i].world_to_cam, anchor), clip.K)
        vv, uu = np.nonzero(changed[i])
        assert len(vv) > 20 and abs(np.median(uu) - u) < 8 and np.median(vv) < v + 2
    # default: on the fitted ground plane below the centre of frame 0
    res = runner.invoke(main, args + ["--overwrite", "--json", "--rotate", "30"])
    assert res.exit_code == 0, res.output
    summary = json.loads(res.stdout)
    assert summary["anchor"] == "ground"
    floor_n, floor_d = clip.floor_plane[:3], clip.floor_plane[3]
    assert abs(np.array(summary["anchor_world"]) @ floor_n + floor_d) < 0.03
    assert abs(abs(np.array(summary["ground_plane"]["normal"]) @ floor_n) - 1) < 1e-3
    # bad input: each one clear line, no output written
    bad = tmp_path / "bad.mp4"
    cases = [
        (["--at", f"0:{clip.width + 5},10"], "outside"),
        (["--at", "0:abc"], "FRAME:X,Y"),
        (["--at", f"{clip.n_frames}:10,10"], "outside the clip"),
    ]
    for extra, message in cases:
        res = runner.invoke(main, ["insert", str(ws.path), "--mesh", str(MESHES / "torus.ply"), "-o", str(bad),
                                   "--quiet"] + extra)
        assert res.exit_code != 0 and message in res.output, (extra, res.output)
    garbage = tmp_path / "bad.glb"
    garbage.write_bytes(b"\x00garbage" * 20)
    res = runner.invoke(main, ["insert", str(ws.path), "--mesh", str(garbage), "-o", str(bad), "--quiet"])
    assert res.exit_code != 0 and "mesh" in res.output
    assert not bad.exists()
    res = runner.invoke(main, args)  # exists
    assert res.exit_code != 0 and "already exists" in res.output


def test_object_behind_the_camera_leaves_the_frame_unchanged(small_synth_clip, renderer):
    from mcfx.effects.insert import screen_box

    clip = small_synth_clip
    cam = clip.cameras[0]
    behind = cam.center - 2.0 * cam.world_to_cam[2, :3]  # two units behind the camera
    obj_mesh = sphere(0.2)
    pl = place_object(obj_mesh, behind, camera_up(cam), -cam.world_to_cam[2, :3], size=0.4)
    obj = transform_mesh(obj_mesh, pl.object_to_world)
    assert screen_box([obj], cam, (clip.width, clip.height)) is None
    out, cov = composite_frame(renderer, clip.frames[0], clip.depth[0], cam, obj, None,
                               default_light(camera_up(cam), cam), InsertParams())
    np.testing.assert_array_equal(out, clip.frames[0])
    assert cov.sum() == 0


def test_ground_support_separates_a_floor_from_clutter():
    rng = np.random.default_rng(0)
    floor = np.c_[rng.uniform(-5, 5, 3000), np.full(3000, 1.0), rng.uniform(2, 12, 3000)]  # y = 1, OpenCV y down
    clutter = rng.uniform([-5, -3, 2], [5, 1, 12], (3000, 3))
    up = np.array([0.0, -1.0, 0.0])
    good = fit_ground_plane(np.concatenate([floor, clutter[:500]]), up)
    assert good is not None and good.support > 0.5
    assert abs(good.normal @ up) > 0.999 and abs(good.offset + 1.0) < 1e-3
    bad = fit_ground_plane(np.concatenate([floor[:150], clutter]), up)
    assert bad is None or bad.support < 0.2


def test_contact_shadow_footprint_is_solid():
    import trimesh

    from mcfx.render import mesh_data_from_trimesh

    box = trimesh.creation.box(extents=(1.0, 1.0, 1.0))  # many overlapping triangles project onto one footprint
    box.apply_translation([0, 0.5, 0])  # standing on y = 0
    mesh = mesh_data_from_trimesh(box)
    shadow = contact_shadow(mesh, Plane(np.array([0.0, 1.0, 0.0]), 0.0), strength=0.6, resolution=64)
    alpha = shadow.colors[:, 3].reshape(64, 64)
    centre = alpha[28:36, 28:36]
    assert centre.min() > 0.5  # under the box: dark everywhere (no even-odd holes)
    assert alpha[0].max() < 0.05 and alpha[:, 0].max() < 0.05  # fades out at the quad's border
