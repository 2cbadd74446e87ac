"""Stereo: eye cameras, layouts, background-side fill, and eye views against exact renders.

The analytic scene (textured fronto-parallel rectangles, ray cast) renders any camera exactly, so the
rendered right eye is compared with the true view from the shifted camera; the synthetic clip does the
same with walking people.
"""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from mcfx.effects.clip_view import ArrayClip
from mcfx.effects.stereo import (
    LAYOUTS,
    EyeRenderer,
    StereoParams,
    compose_layout,
    eye_cameras,
    fill_from_background,
    layout_size,
    naive_forward_warp,
    stereo_frames,
    tagged_path,
)
from mcfx.geometry import Camera, pixel_grid, project, relative_pose, transform_points


def psnr(a: np.ndarray, b: np.ndarray) -> float:
    err = np.mean((a.astype(np.float64) - b.astype(np.float64)) ** 2)
    return float(10 * np.log10(255.0**2 / max(err, 1e-12)))


class PlanesScene:
    """Textured fronto-parallel rectangles at known world depths; exact renders from any camera by ray casting.

    A far wall (z = 12) and a near panel (z = 4) that occludes part of it.
    """

    def __init__(self, seed: int = 0):
        rng = np.random.default_rng(seed)
        self.planes = [(12.0, -60.0, 60.0, -60.0, 60.0), (4.0, -0.8, 0.6, -0.9, 2.0)]  # z, x0, x1, y0, y1
        self.tex = [cv2.resize((rng.random((40, 40, 3)) * 220 + 20).astype(np.float32), (400, 400),
                               interpolation=cv2.INTER_CUBIC) for _ in self.planes]
        self.cells_per_unit = [40.0, 25.0]

    def render(self, cam: Camera, size: tuple[int, int]):
        w, h = size
        c2w = cam.cam_to_world
        uv = pixel_grid(h, w)
        d = np.stack([(uv[..., 0] - cam.K[0, 2]) / cam.K[0, 0], (uv[..., 1] - cam.K[1, 2]) / cam.K[1, 1],
                      np.ones((h, w))], -1)
        dw, o = d @ c2w[:3, :3].T, c2w[:3, 3]
        best = np.full((h, w), np.inf)
        rgb = np.zeros((h, w, 3), np.float32)
        ids = np.zeros((h, w), np.uint8)
        for k, (z, x0, x1, y0, y1) in enumerate(self.planes):
            t = (z - o[2]) / dw[..., 2]
            p = o + t[..., None] * dw
            hit = (t > 0) & (t < best) & (p[..., 0] >= x0) & (p[..., 0] <= x1) & (p[..., 1] >= y0) & (p[..., 1] <= y1)
            s = self.cells_per_unit[k]
            col = cv2.remap(self.tex[k], np.mod(p[..., 0] * s, 399).astype(np.float32),
                            np.mod(p[..., 1] * s, 399).astype(np.float32), cv2.INTER_LINEAR)
            rgb[hit], best[hit], ids[hit] = col[hit], t[hit], k
        return np.clip(rgb + 0.5, 0, 255).astype(np.uint8), best.astype(np.float32), ids  # d_z = 1: t is z


def _planes_clip(n: int = 21, size=(192, 108), step: float = 0.06):
    w, h = size
    K = np.array([[0.9 * w, 0, (w - 1) / 2], [0, 0.9 * w, (h - 1) / 2], [0, 0, 1.0]])
    cams = []
    for i in range(n):
        T = np.eye(4)
        T[0, 3] = -(i - n // 2) * step  # camera slides right through the clip
        cams.append(Camera(K, T))
    scene = PlanesScene()
    renders = [scene.render(c, size) for c in cams]
    clip = ArrayClip(np.stack([r[0] for r in renders]), np.stack([r[1] for r in renders]), cams)
    return scene, clip


class TestEyeCameras:
    def test_zero_parallax_at_convergence(self):
        K = np.array([[500.0, 0, 320], [0, 500.0, 180], [0, 0, 1]])
        cam = Camera(K, np.eye(4))
        for eyes in ("right", "both"):
            left, right = eye_cameras(cam, baseline=0.3, convergence=5.0, eyes=eyes)
            assert np.linalg.norm(right.center - left.center) == pytest.approx(0.3)
            x_axis = cam.cam_to_world[:3, 0]
            assert (right.center - left.center) @ x_axis == pytest.approx(0.3)
            for z, parallax in ((5.0, 0.0), (1e9, 500 * 0.3 / 5.0), (2.5, -500 * 0.3 / 5.0)):
                p = np.array([0.4, -0.2, 1.0]) * z
                ul = project(transform_points(left.world_to_cam, p), left.K)[0]
                ur = project(transform_points(right.world_to_cam, p), right.K)[0]
                assert ur[0] - ul[0] == pytest.approx(parallax, abs=1e-6)
                assert ur[1] == pytest.approx(ul[1])

    def test_parallel_when_convergence_infinite(self):
        cam = Camera(np.diag([400.0, 400.0, 1.0]), np.eye(4))
        _, right = eye_cameras(cam, 0.1, np.inf)
        assert right.K[0, 2] == cam.K[0, 2]


class TestLayouts:
    def test_shapes_and_tags(self):
        left = np.zeros((10, 16, 3), np.uint8)
        right = np.full((10, 16, 3), 200, np.uint8)
        for layout in LAYOUTS:
            out = compose_layout(left, right, layout)
            assert (out.shape[1], out.shape[0]) == layout_size((16, 10), layout)
        assert compose_layout(left, right, "sbs")[:, 16:].min() == 200
        assert compose_layout(left, right, "tb")[10:].min() == 200
        assert tagged_path("a/out.mp4", "sbs").name == "out_SBS.mp4"
        assert tagged_path("out_SBS.mp4", "sbs").name == "out_SBS.mp4"
        assert tagged_path("x.mp4", "anaglyph").name == "x_anaglyph.mp4"

    def test_anaglyph_channels(self):
        grey = np.full((4, 4, 3), 180, np.uint8)
        black = np.zeros_like(grey)
        left_only = compose_layout(grey, black, "anaglyph")
        right_only = compose_layout(black, grey, "anaglyph")
        assert left_only[..., 0].min() > 100 and left_only[..., 1:].max() < 10
        assert right_only[..., 0].max() < 10 and right_only[..., 1:].min() > 100


def test_fill_from_background_takes_the_far_side():
    rgb = np.zeros((3, 10, 3), np.uint8)
    rgb[:, :4] = 50  # near surface on the left
    rgb[:, 7:] = 200  # far surface on the right
    depth = np.zeros((3, 10), np.float32)
    depth[:, :4], depth[:, 7:] = 2.0, 9.0
    hole = np.zeros((3, 10), bool)
    hole[:, 4:7] = True
    out = fill_from_background(rgb, depth, hole)
    assert (out[:, 4:7] == 200).all()


@pytest.fixture(scope="module")
def planes():
    return _planes_clip()


class TestEyeViewsOnPlanes:
    def test_right_eye_matches_exact_render(self, planes):
        scene, clip = planes
        size = (192, 108)
        i = clip.n_frames // 2
        with EyeRenderer(clip, StereoParams()) as er:
            _, right = eye_cameras(er.output_camera(clip.camera(i), size), baseline=0.4, convergence=8.0)
            view = er.render(i, right, size)
            own_only = er.render(i, right, size, fill=False)
        gt = scene.render(right, size)[0]
        naive, _ = naive_forward_warp(clip.frame(i), clip.depth(i), clip.camera(i).K,
                                      relative_pose(clip.camera(i), right), right.K)
        ours, naive_db, own_db = psnr(view.rgb, gt), psnr(naive, gt), psnr(own_only.rgb, gt)
        assert view.filled.mean() > 0.03  # disocclusions and the border strip came from other frames
        assert view.inpainted.mean() < 0.01
        print(f"planes right eye PSNR: ours {ours:.2f} dB, own frame + inpaint {own_db:.2f}, naive warp {naive_db:.2f}")
        assert ours > 30.0 and ours > naive_db + 10.0 and ours > own_db + 5.0, (ours, naive_db, own_db)
        # Where the frame itself saw the surface, the heightfield render is nearly exact.
        assert psnr(view.rgb[view.own], gt[view.own]) > 32.0

    def test_fills_skip_people_of_other_frames(self, planes):
        """Marking the occluding panel as a person in every frame: fills must come from the wall only."""
        scene, clip = planes
        size = (192, 108)
        masks = np.stack([clip.depth(i) < 6.0 for i in range(clip.n_frames)])
        with_people = ArrayClip(clip.frames, clip.depths, clip.cameras, masks)
        i = clip.n_frames // 2
        with EyeRenderer(with_people) as er:
            _, right = eye_cameras(er.output_camera(clip.camera(i), size), 0.4, 8.0)
            view = er.render(i, right, size)
        _, gt_depth, gt_ids = scene.render(right, size)
        assert view.filled.any()
        assert (gt_ids[view.filled] == 0).mean() > 0.98

    def test_stream_layout(self, planes):
        _, clip = planes
        small = ArrayClip(clip.frames[:4], clip.depths[:4], clip.cameras[:4])
        stats: list = []
        out = list(stereo_frames(small, (192, 108), StereoParams(eyes="both", fill_offsets=(1, -1)),
                                 layout="hsbs", stats=stats))
        assert len(out) == 4 and out[0].shape == (108, 192, 3) and len(stats) == 4
        assert all(s.own > 0.9 for s in stats)


def test_right_eye_on_synthetic_clip_vs_ground_truth(small_synth_clip):
    """Right eye of the rendered room with walking people vs the generator's render from the shifted camera."""
    from mcfx.effects.stereo import BASELINE_FRACTION, clip_depth_stats

    clip = small_synth_clip
    n, h, w = clip.depth.shape
    size = (w, h)
    view_clip = ArrayClip(clip.frames, clip.depth, clip.cameras, clip.person_ids > 0)
    median = clip_depth_stats(list(clip.depth))
    frames = [n // 4, n // 2, 3 * n // 4]
    eyes = {i: eye_cameras(clip.cameras[i], BASELINE_FRACTION * median, median)[1] for i in frames}
    # Ground truth first: the generator and our renderer each hold a GL context; do not interleave them.
    gts = {i: clip.render(eyes[i].K, eyes[i].world_to_cam, i, people=True) for i in frames}
    clip.close()
    ours, own_only, naive, holes_ours, holes_own = [], [], [], [], []
    with EyeRenderer(view_clip) as er:
        for i in frames:
            eye, (gt, _, gt_ids) = eyes[i], gts[i]
            view = er.render(i, eye, size)
            plain = er.render(i, eye, size, fill=False)
            warped, _ = naive_forward_warp(clip.frames[i], clip.depth[i], clip.cameras[i].K,
                                           relative_pose(clip.cameras[i], eye), eye.K)
            ours.append(psnr(view.rgb, gt))
            own_only.append(psnr(plain.rgb, gt))
            naive.append(psnr(warped, gt))
            unseen = ~view.own & (gt_ids == 0)  # background the frame itself did not see
            holes_ours.append(psnr(view.rgb[unseen], gt[unseen]))
            holes_own.append(psnr(plain.rgb[unseen], gt[unseen]))
    print(f"synthetic right eye PSNR: ours {np.mean(ours):.2f} dB, own frame + inpaint {np.mean(own_only):.2f}, "
          f"naive warp {np.mean(naive):.2f}; unseen background: ours {np.mean(holes_ours):.2f}, "
          f"inpaint only {np.mean(holes_own):.2f}")
    assert np.mean(ours) > 28.0
    assert np.mean(ours) > np.mean(naive) + 5.0
    assert np.mean(holes_ours) > np.mean(holes_own) + 2.0  # other frames beat inpainting where the frame saw nothing


@pytest.mark.slow
def test_stereo_command_end_to_end(small_synth_clip, tmp_path):
    from click.testing import CliRunner

    from mcfx.cli import main
    from mcfx.video import probe, read_all
    from tests.test_defocus import make_synth_workspace

    video, ws = make_synth_workspace(small_synth_clip, tmp_path, n_frames=6)
    runner = CliRunner()
    result = runner.invoke(main, ["stereo", str(ws.path), "-o", str(tmp_path / "st.mp4"), "--layout", "sbs",
                                  "--fill-frames", "3", "-q", "--json"])
    assert result.exit_code == 0, result.output
    out = tmp_path / "st_SBS.mp4"
    info = probe(out)
    w, h = small_synth_clip.width, small_synth_clip.height
    assert (info.width, info.height, info.n_frames) == (2 * w, h, ws.n_frames) and info.has_audio
    sbs = read_all(out)
    src = read_all(video)[: ws.n_frames]
    assert np.abs(sbs[:, :, :w].astype(float) - src).mean() < 2.0  # left eye = the source
    assert np.abs(sbs[:, :, w:].astype(float) - src).mean() > 2.0  # right eye differs by parallax
    bad = runner.invoke(main, ["stereo", str(ws.path), "-o", str(tmp_path / "st.mp4"), "-q"])
    assert bad.exit_code == 2 and "already exists" in bad.output
    bad = runner.invoke(main, ["stereo", str(ws.path), "-o", str(tmp_path / "x.mp4"), "--baseline", "-1", "-q"])
    assert bad.exit_code == 2 and "positive" in bad.output


def test_workspace_clip_random_access_matches_decode(small_synth_clip, tmp_path):
    """The sliding source-frame window returns the right frame for forward, backward and repeated access."""
    from mcfx.effects.clip_view import WorkspaceClip, open_workspace_clip
    from mcfx.errors import McfxError
    from mcfx.video import read_all
    from tests.test_defocus import make_synth_workspace

    video, ws = make_synth_workspace(small_synth_clip, tmp_path, n_frames=8)
    decoded = read_all(video)
    view = WorkspaceClip(ws, window=2)
    for i in (0, 3, 7, 5, 1, 6, 6, 2):
        assert np.array_equal(view.frame(i), decoded[i]), i
    assert len(view._frames) <= 2 * 2 + 2
    view.close()
    assert open_workspace_clip(str(video), str(ws.path)).n_frames == 8
    ws.depth_path(3).unlink()
    with pytest.raises(McfxError, match="no depth"):
        WorkspaceClip(ws)


def test_divergence_sets_far_parallax():
    from mcfx.effects.stereo import baseline_for_divergence

    K = np.array([[400.0, 0, 255.5], [0, 400.0, 143.5], [0, 0, 1]])
    b = baseline_for_divergence(2.0, K[0, 0], 512, convergence=5.0)
    left, right = eye_cameras(Camera(K, np.eye(4)), b, 5.0)
    p = np.array([0.1, 0.0, 1.0]) * 1e9
    ul = project(transform_points(left.world_to_cam, p), left.K)[0][0]
    ur = project(transform_points(right.world_to_cam, p), right.K)[0][0]
    assert ur - ul == pytest.approx(0.02 * 512, rel=1e-6)
