"""render.py: heightfield and mesh rasterisation must agree exactly with mcfx.geometry's projection."""

from __future__ import annotations

import numpy as np
import pytest

from mcfx.geometry import Camera, invert_rigid, pixel_grid, project, relative_pose, transform_points
from mcfx.render import MeshData, Renderer, create_context, mesh_data_from_trimesh, projection_matrix


@pytest.fixture(scope="module")
def renderer():
    r = Renderer(create_context())
    yield r
    r.release()


H, W = 48, 64
K = np.array([[60.0, 0.0, 31.3], [0.0, 58.0, 23.6], [0.0, 0.0, 1.0]])


def rays(K, h, w):
    uv = pixel_grid(h, w)
    return np.concatenate([(uv - K[:2, 2]) / [K[0, 0], K[1, 1]], np.ones((h, w, 1))], -1)


def plane_depth(K, h, w, n, d):
    """z-depth of the plane n . X = d seen through every pixel."""
    return d / (rays(K, h, w) @ n)


def rigid(rx=0.0, ry=0.0, t=(0.0, 0.0, 0.0)):
    cx, sx, cy, sy = np.cos(rx), np.sin(rx), np.cos(ry), np.sin(ry)
    Rx = np.array([[1, 0, 0], [0, cx, -sx], [0, sx, cx]])
    Ry = np.array([[cy, 0, sy], [0, 1, 0], [-sy, 0, cy]])
    T = np.eye(4)
    T[:3, :3] = Ry @ Rx
    T[:3, 3] = t
    return T


def test_projection_matrix_maps_pixel_centres():
    P = projection_matrix(K, (W, H), 0.5, 10.0)
    X = np.array([[0.3, -0.2, 2.0], [-0.5, 0.4, 7.0]])
    uv, z = project(X, K)
    clip = np.concatenate([X, np.ones((2, 1))], 1) @ P.T
    ndc = clip[:, :3] / clip[:, 3:]
    np.testing.assert_allclose((ndc[:, 0] + 1) / 2 * W - 0.5, uv[:, 0], atol=1e-9)
    np.testing.assert_allclose((ndc[:, 1] + 1) / 2 * H - 0.5, uv[:, 1], atol=1e-9)
    np.testing.assert_allclose(ndc[:, 2], [-1 + 2 * (1 / 0.5 - 1 / z[0]) / (1 / 0.5 - 1 / 10) , -1 + 2 * (1 / 0.5 - 1 / z[1]) / (1 / 0.5 - 1 / 10)], atol=1e-9)


def test_heightfield_into_its_own_camera_is_identity(renderer):
    depth = plane_depth(K, H, W, np.array([0.1, -0.2, 1.0]), 4.0)
    img = (np.random.default_rng(0).random((H, W, 3)) * 255).astype(np.uint8)
    hf = renderer.heightfield(depth, K, img)
    out = renderer.render_heightfield(hf, np.eye(4), K, (W, H))
    hf.release()
    assert out.valid.all() and not out.stretched.any() and not out.person.any()
    np.testing.assert_allclose(out.depth, depth, rtol=1e-5)
    assert np.abs(out.color.astype(int) - img).max() <= 1  # texel centres sampled exactly
    np.testing.assert_allclose(out.source_uv, pixel_grid(H, W), atol=1e-3)


def test_heightfield_into_moved_camera_matches_analytic_warp(renderer):
    n, d = np.array([0.1, -0.2, 1.0]), 4.0
    depth = plane_depth(K, H, W, n, d)
    hf = renderer.heightfield(depth, K, np.zeros((H, W, 3), np.uint8))
    T = rigid(0.03, -0.05, (0.3, 0.1, 0.2))  # source camera -> target camera
    K2 = K.copy()
    K2[0, 0] = 70.0
    h2, w2 = 40, 72
    out = renderer.render_heightfield(hf, T, K2, (w2, h2))
    hf.release()
    # the plane in target coordinates: n_t . X_t = d_t
    R, t = T[:3, :3], T[:3, 3]
    n_t = R @ n
    d_t = d + n_t @ t
    z_true = plane_depth(K2, h2, w2, n_t, d_t)
    src_pts = transform_points(invert_rigid(T), rays(K2, h2, w2) * z_true[..., None])
    uv_true, _ = project(src_pts, K)
    inside = (uv_true[..., 0] > -0.4) & (uv_true[..., 0] < W - 0.6) & (uv_true[..., 1] > -0.4) & (uv_true[..., 1] < H - 0.6)
    outside = (uv_true[..., 0] < -0.6) | (uv_true[..., 0] > W - 0.4) | (uv_true[..., 1] < -0.6) | (uv_true[..., 1] > H - 0.4)
    assert inside.sum() > 0.5 * inside.size and outside.sum() > 0
    assert out.valid[inside].all() and not out.valid[outside].any()
    np.testing.assert_allclose(out.depth[inside], z_true[inside], rtol=1e-5)
    assert np.abs(out.source_uv[inside] - uv_true[inside]).max() < 5e-3


def test_stretched_triangles_dropped_or_flagged(renderer):
    depth = np.full((H, W), 5.0)
    depth[:, W // 2 :] = 2.0  # a step: the column of triangles between them is stretched
    img = np.zeros((H, W, 3), np.uint8)
    T = rigid(t=(0.4, 0.0, 0.0))  # move right: the step opens a gap (disocclusion)
    drop = renderer.heightfield(depth, K, img)
    keep = renderer.heightfield(depth, K, img, keep_stretched=True)
    a = renderer.render_heightfield(drop, T, K, (W, H))
    b = renderer.render_heightfield(keep, T, K, (W, H))
    drop.release(), keep.release()
    gap = ~a.valid
    assert gap[:, 2 : W - 12].any(axis=1).all()  # each row has a disocclusion hole
    assert not a.stretched.any()
    near_step = np.abs(np.arange(W) - W // 2) < 8
    assert gap[:, near_step].any() and b.stretched[gap & near_step].all()  # the rubber sheet fills it, flagged
    np.testing.assert_array_equal(a.valid, b.valid)


def test_invalid_depth_and_person_flags(renderer):
    depth = np.full((H, W), 3.0)
    depth[10:20, 10:20] = 0.0
    person = np.zeros((H, W), bool)
    person[30:40, 40:50] = True
    img = np.full((H, W, 3), 200, np.uint8)
    hf = renderer.heightfield(depth, K, img, person=person)
    out = renderer.render_heightfield(hf, np.eye(4), K, (W, H))
    assert not out.valid[11:19, 11:19].any() and out.valid[25:, :].all()
    assert out.person[30:40, 40:50].all()
    assert not out.person[:28].any() and not out.person[:, :38].any()
    assert out.person.sum() <= (14 * 14)  # at most a one-pixel dilation
    # the mask replaced in place (same size, then another size): renders report the new one
    moved = np.zeros((H, W), bool)
    moved[2:8, 60:70] = True
    hf.set_person(moved)
    again = renderer.render_heightfield(hf, np.eye(4), K, (W, H))
    assert again.person[2:8, 60:70].all() and not again.person[30:40, 40:50].any()
    hf.set_person(np.ones((H // 2, W // 2), bool))
    assert renderer.render_heightfield(hf, np.eye(4), K, (W, H)).person[out.valid].all()
    hf.release()


def test_texture_at_higher_resolution_than_depth(renderer):
    depth = np.full((H, W), 3.0)
    big = np.zeros((2 * H, 2 * W, 3), np.uint8)
    big[:, W:] = 255  # right half white, in the texture's own pixels
    hf = renderer.heightfield(depth, K, big)
    K2 = K.copy()
    K2[:2] *= 2
    K2[0, 2] = (K[0, 2] + 0.5) * 2 - 0.5
    K2[1, 2] = (K[1, 2] + 0.5) * 2 - 0.5
    out = renderer.render_heightfield(hf, np.eye(4), K2, (2 * W, 2 * H))
    hf.release()
    assert out.valid.all()
    assert (out.color[:, : W - 1] < 20).all() and (out.color[:, W + 1 :] > 235).all()


def test_mesh_box_depth_and_silhouette(renderer):
    trimesh = pytest.importorskip("trimesh")
    box = trimesh.creation.box(extents=(1.0, 1.0, 1.0))
    box.visual.face_colors = [255, 0, 0, 255]
    mesh = mesh_data_from_trimesh(box)
    cam = Camera(K, np.eye(4))
    T = np.eye(4)
    T[:3, 3] = [0.2, 0.1, 4.0]  # box centre in front of the camera
    mesh = MeshData(transform_points(T, mesh.vertices), mesh.faces, mesh.colors, mesh.normals)
    out = renderer.render_mesh(mesh, cam.world_to_cam, K, (W, H))
    # front face z = 3.5: its corners project to a rectangle
    corners = np.array([[-0.3, -0.4, 3.5], [0.7, 0.6, 3.5]])
    (u0, v0), (u1, v1) = project(corners, K)[0]
    inner = np.zeros((H, W), bool)
    inner[int(np.ceil(v0)) + 1 : int(np.floor(v1)), int(np.ceil(u0)) + 1 : int(np.floor(u1))] = True
    assert out.mask[inner].all()
    np.testing.assert_allclose(out.depth[inner], 3.5, rtol=1e-5)
    assert out.mask.sum() < inner.sum() * 1.6  # little more than the front face (perspective shows sides)
    assert (out.color[inner][:, 0] > 0.3).all() and (out.color[inner][:, 1] < 0.05).all()
    assert not out.mask[:, : int(u0) - 2].any()


def test_mesh_lighting_depends_on_normal(renderer):
    trimesh = pytest.importorskip("trimesh")
    sphere = mesh_data_from_trimesh(trimesh.creation.icosphere(subdivisions=3, radius=1.0))
    T = np.eye(4)
    T[:3, 3] = [0, 0, 5.0]
    mesh = MeshData(transform_points(T, sphere.vertices), sphere.faces, sphere.colors, sphere.normals)
    out = renderer.render_mesh(mesh, np.eye(4), K, (W, H), light_dir=(1.0, 0.0, 0.0))  # light travels +x
    lum = out.color[..., 0]
    row = int(round(K[1, 2]))
    left = lum[row, int(K[0, 2]) - 8]
    right = lum[row, int(K[0, 2]) + 8]
    assert left > right + 0.2  # lit from the left
    flat = renderer.render_mesh(mesh, np.eye(4), K, (W, H), lit=False)
    assert np.ptp(flat.color[..., 0][flat.mask]) < 1e-6


def test_two_renderers_in_one_process(renderer):
    other = Renderer(create_context())  # now the current context is the other one
    depth = np.full((H, W), 2.0)
    img = np.full((H, W, 3), 77, np.uint8)
    hf = renderer.heightfield(depth, K, img)
    hf2 = other.heightfield(depth * 2, K, img // 2)
    a = renderer.render_heightfield(hf, np.eye(4), K, (W, H))
    b = other.render_heightfield(hf2, np.eye(4), K, (W, H))
    hf.release(), hf2.release()
    other.release()
    assert a.valid.all() and b.valid.all()
    np.testing.assert_allclose(a.depth, 2.0, rtol=1e-6)
    np.testing.assert_allclose(b.depth, 4.0, rtol=1e-6)
    assert (a.color == 77).all() and (b.color == 38).all()
