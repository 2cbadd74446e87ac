"""Defocus: thin-lens CoC, bokeh kernels, occlusion-correct layered blur, focus tracks.

Analytic scenes (fronto-parallel planes at known depths) give exact expectations; the synthetic clip
checks leakage around a real (rendered) person with its ground-truth mask.
"""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from mcfx.effects.defocus import (
    DefocusParams,
    bokeh_kernel,
    defocus_frame,
    focus_map_image,
    focus_track_person,
    focus_track_point,
    layer_radii,
    linear_to_srgb,
    signed_coc,
    smooth_track,
    srgb_to_linear,
)
from mcfx.geometry import Camera

H, W = 96, 160


def _texture(h: int, w: int, seed: int = 0, cell: int = 3) -> np.ndarray:
    rng = np.random.default_rng(seed)
    small = (rng.random((h // cell + 1, w // cell + 1, 3)) * 200 + 30).astype(np.uint8)
    return cv2.resize(small, (small.shape[1] * cell, small.shape[0] * cell), interpolation=cv2.INTER_NEAREST)[:h, :w]


def _grad_energy(img: np.ndarray) -> float:
    g = img.astype(np.float64).mean(axis=-1)
    return float((np.diff(g, axis=1) ** 2).mean() + (np.diff(g, axis=0) ** 2).mean())


def _naive_gather_blur(rgb: np.ndarray, coc: np.ndarray, params: DefocusParams) -> np.ndarray:
    """The wrong way: each output pixel averages its neighbourhood with its own CoC (leaks across edges)."""
    lin = srgb_to_linear(rgb)
    radii = np.unique(np.round(np.abs(coc)))
    out = np.zeros_like(lin)
    for r in radii:
        sel = np.round(np.abs(coc)) == r
        out[sel] = cv2.filter2D(lin, -1, bokeh_kernel(float(r)), borderType=cv2.BORDER_REFLECT)[sel]
    return linear_to_srgb(out)


class TestCoc:
    def test_thin_lens(self):
        depth = np.array([[1.0, 2.0, 4.0, 1e9]], np.float32)
        s = signed_coc(depth, 2.0, r_inf=8.0, r_cap=100.0)
        np.testing.assert_allclose(s[0], [-8.0, 0.0, 4.0, 8.0], atol=1e-4)
        assert signed_coc(depth, 2.0, 8.0, 5.0).min() == -5.0

    def test_f_stop_scales_inversely(self):
        a = DefocusParams(f_stop=2.8).radius_at_infinity(1000)
        b = DefocusParams(f_stop=5.6).radius_at_infinity(1000)
        assert a == pytest.approx(2 * b)
        assert DefocusParams(max_blur=7).radius_cap(1000) == 7

    def test_layers_include_focus_and_cap(self):
        r = layer_radii(20.0)
        assert 0.0 in r and r[-1] == pytest.approx(20.0) and r[0] == pytest.approx(-20.0)
        assert np.all(np.diff(r) > 0)


class TestKernel:
    @pytest.mark.parametrize("radius", [2.0, 5.5, 12.0])
    def test_disk_area(self, radius):
        k = bokeh_kernel(radius)
        assert k.sum() == pytest.approx(1.0, abs=1e-5)
        area = 1.0 / k.max()  # flat kernel: 1 / height = area in px
        assert area == pytest.approx(np.pi * radius**2, rel=0.05)

    def test_polygon_area_and_rotation(self):
        r = 10.0
        k = bokeh_kernel(r, blades=6)
        expected = 6 / 2 * r**2 * np.sin(2 * np.pi / 6)
        assert 1.0 / k.max() == pytest.approx(expected, rel=0.05)
        # A hexagon rotated by a full sector is the same hexagon; by half a sector it is not.
        np.testing.assert_allclose(bokeh_kernel(r, 6, 60.0), k, atol=1e-5)
        assert np.abs(bokeh_kernel(r, 6, 30.0) - k).max() > 1e-3

    def test_tiny_radius_is_identity(self):
        assert bokeh_kernel(0.3).shape == (1, 1)


class TestDefocusFrame:
    def test_focus_plane_sharp_far_plane_blurred_per_coc(self):
        img = _texture(H, W)
        depth = np.full((H, W), 8.0, np.float32)
        depth[:, : W // 2] = 2.0  # left half in focus
        params = DefocusParams(max_blur=4.0)
        out = defocus_frame(img, depth, 2.0, params)
        # In-focus region away from the edge keeps its gradient energy within 3 %.
        assert _grad_energy(out[:, : W // 2 - 8]) == pytest.approx(_grad_energy(img[:, : W // 2 - 8]), rel=0.03)
        # Far plane: CoC = 4 * (1 - 2/8) = 3 px. The output matches a 3-px disk blur of the input
        # (in linear light) and not a blur 40 % smaller or larger.
        far = (slice(8, H - 8), slice(W // 2 + 8, W - 8))
        assert _grad_energy(out[far]) < 0.35 * _grad_energy(img[far])
        lin = srgb_to_linear(img)
        errs = {}
        for r in (1.8, 3.0, 4.2):
            ref = linear_to_srgb(cv2.filter2D(lin, -1, bokeh_kernel(r), borderType=cv2.BORDER_REFLECT))
            errs[r] = np.abs(ref[far].astype(float) - out[far]).mean()
        assert errs[3.0] < 2.0
        assert errs[3.0] < 0.5 * min(errs[1.8], errs[4.2])

    def _person_scene(self):
        bg = np.zeros((H, W, 3), np.uint8)
        bg[..., 1] = _texture(H, W, seed=1)[..., 1]  # green-only background texture
        img = bg.copy()
        depth = np.full((H, W), 20.0, np.float32)
        person = np.zeros((H, W), bool)
        cv2.ellipse(person.view(np.uint8), (W // 2, H // 2), (18, 34), 0, 0, 360, 1, -1)
        img[person] = (230, 40, 40)  # a red person, in focus at depth 2
        depth[person] = 2.0
        return img, depth, person

    def test_sharp_person_does_not_leak_into_blurred_background(self):
        img, depth, person = self._person_scene()
        params = DefocusParams(max_blur=6.0)
        out = defocus_frame(img, depth, 2.0, params)
        ring = cv2.dilate(person.view(np.uint8), np.ones((3, 3), np.uint8), iterations=2).astype(bool) & ~person
        outside = ~cv2.dilate(person.view(np.uint8), np.ones((3, 3), np.uint8), iterations=2).astype(bool)
        # Where a leak would show: the background within one blur radius of the person, beyond the band.
        near_bg = outside & cv2.dilate(person.view(np.uint8), np.ones((3, 3), np.uint8), iterations=6).astype(bool)
        red_leak = out[near_bg][:, 0].astype(float).mean()
        assert red_leak < 3.0, red_leak
        # No dark halo either: the background next to the person is as bright as elsewhere.
        assert out[ring][:, 1].mean() == pytest.approx(out[outside][:, 1].mean(), rel=0.2)
        # The person itself stays sharp.
        assert np.abs(out[person].astype(float) - img[person]).mean() < 2.0
        # The metric can fail: a per-pixel blur-by-depth leaks red into the background.
        naive = _naive_gather_blur(img, signed_coc(depth, 2.0, 6.0, 6.0), params)
        assert naive[near_bg][:, 0].astype(float).mean() > 3 * red_leak + 5.0

    def test_blurred_foreground_spreads_over_sharp_subject(self):
        img, depth, person = self._person_scene()
        depth_bg = np.full((H, W), 20.0, np.float32)
        depth_bg[person] = 2.0
        out = defocus_frame(img, depth_bg, 20.0, DefocusParams(max_blur=6.0))  # focus on the background
        ring = cv2.dilate(person.view(np.uint8), np.ones((3, 3), np.uint8), iterations=3).astype(bool) & ~person
        far = ~cv2.dilate(person.view(np.uint8), np.ones((3, 3), np.uint8), iterations=10).astype(bool)
        assert out[ring][:, 0].mean() > 40  # red spreads over the background around the person
        # The background far from the person stays sharp.
        assert _grad_energy(np.where(far[..., None], out, 0)) == pytest.approx(
            _grad_energy(np.where(far[..., None], img, 0)), rel=0.03
        )

    def test_highlights_bloom_in_linear_light(self):
        img = np.full((H, W, 3), 20, np.uint8)
        img[H // 2, W // 2] = 255
        depth = np.full((H, W), 10.0, np.float32)
        plain = defocus_frame(img, depth, 1.0, DefocusParams(max_blur=5.0))
        boosted = defocus_frame(img, depth, 1.0, DefocusParams(max_blur=5.0, highlight_boost=4.0))
        assert boosted[H // 2, W // 2, 0] > plain[H // 2, W // 2, 0] > 20
        # Linear-light blur: a 1-px highlight of 255 over 20 raises the disk well above a gamma-space blur.
        gamma_space = 20 + (255 - 20) / (np.pi * 25)
        assert plain[H // 2, W // 2, 0] > gamma_space + 5

    def test_focus_map(self):
        img, depth, person = self._person_scene()
        fm = focus_map_image(img, depth, 2.0, DefocusParams(max_blur=6.0))
        assert fm[person][:, 1].mean() > 150 and fm[~person][:, 0].mean() > 150


def _cams_translating(n: int, K: np.ndarray) -> list[Camera]:
    cams = []
    for i in range(n):
        T = np.eye(4)
        T[:3, 3] = [-0.1 * i, 0.0, -0.2 * i]  # camera moves right and forward
        cams.append(Camera(K, T))
    return cams


class TestFocusTracks:
    def test_point_follows_through_3d(self):
        K = np.array([[100.0, 0, W / 2], [0, 100.0, H / 2], [0, 0, 1]])
        cams = _cams_translating(5, K)
        depths = [np.full((H, W), 10.0 - 0.2 * i, np.float32) for i in range(5)]  # wall at world z = 10
        track = focus_track_point(depths, cams, (W / 2, H / 2), frame=2)
        np.testing.assert_allclose(track, [10.0 - 0.2 * i for i in range(5)], rtol=1e-3)
        # Occluded in frame 4 (something near in front): falls back to the point's own camera depth.
        depths[4] = depths[4].copy()
        depths[4][:, :] = 1.0
        assert focus_track_point(depths, cams, (W / 2, H / 2), frame=2)[4] == pytest.approx(9.2, rel=1e-3)

    def test_person_track_follows_the_same_walker(self):
        n = 6
        masks, depths = [], []
        for i in range(n):
            m = np.zeros((H, W), np.uint8)
            m[20:80, 10 + 5 * i : 40 + 5 * i] = 255  # big walker moving right, getting nearer
            m[30:50, 120:130] = 255  # a small bystander
            d = np.full((H, W), 9.0, np.float32)
            d[20:80, 10 + 5 * i : 40 + 5 * i] = 5.0 - 0.5 * i
            d[30:50, 120:130] = 3.0
            masks.append(m)
            depths.append(d)
        np.testing.assert_allclose(focus_track_person(masks, depths), [5.0 - 0.5 * i for i in range(n)])
        assert focus_track_person(masks, depths, pick="nearest")[0] == pytest.approx(3.0)
        masks[2] = np.zeros_like(masks[2])
        track = focus_track_person(masks, depths)
        assert np.isnan(track[2])
        sm = smooth_track(track, sigma_frames=0.0)
        assert sm[2] == pytest.approx(np.sqrt(4.5 * 3.5), rel=1e-6)  # interpolated in log depth

    def test_smoothing_reduces_jitter(self):
        rng = np.random.default_rng(0)
        track = 4.0 * np.exp(0.05 * rng.standard_normal(500))
        sm = smooth_track(track, sigma_frames=3.0)
        assert np.std(np.log(sm)) < 0.45 * np.std(np.log(track))  # theory: 0.31


def test_no_leak_around_synthetic_person(small_synth_clip):
    """Focus on the person of a rendered clip: no person colour leaks into the blurred background."""
    clip = small_synth_clip
    i = len(clip.frames) // 2
    person = clip.person_ids[i] > 0
    if person.sum() < 50:
        pytest.skip("no visible person in the middle frame of the synthetic clip")
    rgb, depth = clip.frames[i], clip.depth[i]
    focus = float(np.median(depth[person]))
    params = DefocusParams(max_blur=6.0)
    out = defocus_frame(rgb, depth, focus, params)
    # Reference: the same defocus applied to the scene without people, which cannot contain person colour.
    ref = defocus_frame(clip.background[i], clip.background_depth[i], focus, params)
    band = cv2.dilate(person.astype(np.uint8), np.ones((3, 3), np.uint8), iterations=2).astype(bool)
    far_bg = ~band & (depth > 1.5 * focus)
    leak = np.abs(out[far_bg].astype(float) - ref[far_bg]).mean()
    naive = _naive_gather_blur(rgb, signed_coc(depth, focus, 6.0, 6.0), params)
    naive_leak = np.abs(naive[far_bg].astype(float) - ref[far_bg]).mean()
    assert leak < 3.0 and leak < 0.5 * naive_leak, (leak, naive_leak)
    assert _grad_energy(np.where(person[..., None], out, 0)) == pytest.approx(
        _grad_energy(np.where(person[..., None], rgb, 0)), rel=0.1
    )


def make_synth_workspace(clip, folder, n_frames: int = 8):
    """A clip video + workspace holding the synthetic clip's exact cameras, depth and person masks."""
    import json

    from mcfx.workspace import Workspace, atomic_save_npy, atomic_write_image

    video = clip.write_video(folder / "synth.mp4", audio=True)
    ws = Workspace.open(video, folder / "synth.mcfx", max_frames=n_frames)
    w, h = ws.working_size
    frames = []
    for i in range(ws.n_frames):
        K = clip.cameras[i].K.copy()
        K[0] *= w / clip.width  # working size equals the clip's here; scale anyway to stay honest
        K[1] *= h / clip.height
        frames.append({"index": i, "K": K.tolist(), "world_to_cam": clip.cameras[i].world_to_cam.tolist(),
                       "registered": True})
        atomic_save_npy(ws.depth_path(i), cv2.resize(clip.depth[i], (w, h), interpolation=cv2.INTER_NEAREST))
        mask = cv2.resize((clip.person_ids[i] > 0).astype(np.uint8) * 255, (w, h), interpolation=cv2.INTER_NEAREST)
        atomic_write_image(ws.people_path(i), mask)
    (ws.path / "cameras.json").write_text(json.dumps({"width": w, "height": h, "fps": ws.fps, "frames": frames}))
    return video, ws


@pytest.mark.slow
def test_defocus_command_end_to_end(small_synth_clip, tmp_path):
    from click.testing import CliRunner

    from mcfx.cli import main
    from mcfx.video import probe, read_all

    video, ws = make_synth_workspace(small_synth_clip, tmp_path)
    out = tmp_path / "dof.mp4"
    args = ["defocus", str(video), "-o", str(out), "--focus-person", "--max-blur", "5", "--blades", "6",
            "--preview-focus", "-q", "--json"]
    result = CliRunner().invoke(main, args)
    assert result.exit_code == 0, result.output
    info = probe(out)
    assert (info.width, info.height) == (small_synth_clip.width, small_synth_clip.height)
    assert info.n_frames == ws.n_frames and info.has_audio and info.fps == pytest.approx(small_synth_clip.fps)
    assert (tmp_path / "dof_focus.mp4").exists()
    # The followed (largest) person stays as sharp as in the decoded source; the far background blurs.
    frames = read_all(out).astype(np.float64)
    src = read_all(video)[: ws.n_frames].astype(np.float64)
    n = ws.n_frames
    ids = small_synth_clip.person_ids[:n]
    target = np.bincount(ids[0].ravel(), minlength=3)[1:].argmax() + 1
    person = np.stack([cv2.erode((m == target).astype(np.uint8), np.ones((5, 5), np.uint8)) > 0 for m in ids])
    far = small_synth_clip.depth[:n] > 1.6 * np.median(small_synth_clip.depth[:n][person])

    def grad(x):
        g = x.mean(axis=-1)
        return np.abs(np.diff(g, axis=2))[..., :-1, :] + np.abs(np.diff(g, axis=1))[..., :, :-1]

    m_person, m_far = person[:, :-1, :-1], far[:, :-1, :-1]
    keep_person = grad(frames)[m_person].mean() / grad(src)[m_person].mean()
    keep_far = grad(frames)[m_far].mean() / grad(src)[m_far].mean()
    assert keep_person > 0.85 and keep_far < 0.6, (keep_person, keep_far)
    # Never overwrite silently.
    again = CliRunner().invoke(main, args)
    assert again.exit_code == 2 and "already exists" in again.output


def test_focus_tracks_on_synthetic_clip(small_synth_clip):
    """A background point followed in 3-D through a moving camera, and a rack focus on a walking person."""
    from mcfx.effects.clip_view import ArrayClip
    from mcfx.effects.defocus import FocusSpec, focus_track
    from mcfx.geometry import project, transform_points

    clip = small_synth_clip
    n, h, w = clip.depth.shape
    view = ArrayClip(clip.frames, clip.depth, clip.cameras, clip.person_ids > 0)
    # A background pixel away from people at frame 0.
    bg = (clip.person_ids[0] == 0) & (cv2.erode((clip.person_ids[0] == 0).astype(np.uint8), np.ones((15, 15))) > 0)
    ys, xs = np.nonzero(bg)
    k = len(ys) // 2
    x, y = float(xs[k]), float(ys[k])
    track = focus_track(view, FocusSpec(point=(x, y), frame=0, smooth_seconds=0.0), clip.fps)
    # Ground truth: the same world point's camera depth in every frame.
    z0 = clip.depth[0][int(y), int(x)]
    K0 = clip.cameras[0].K
    p = transform_points(clip.cameras[0].cam_to_world,
                         np.array([(x - K0[0, 2]) / K0[0, 0] * z0, (y - K0[1, 2]) / K0[1, 1] * z0, z0]))
    true_z = np.array([project(transform_points(c.world_to_cam, p), c.K)[1] for c in clip.cameras])
    np.testing.assert_allclose(track, true_z, rtol=0.03)
    assert np.ptp(true_z) > 0.02 * np.mean(true_z)  # the camera really moves relative to the point

    # Rack focus: the largest walker's median depth over head and torso (upper half of its box), per frame.
    person_track = focus_track(view, FocusSpec(person=True, smooth_seconds=0.0), clip.fps)
    target = np.bincount(clip.person_ids[0].ravel(), minlength=3)[1:].argmax() + 1

    def upper_median(i):
        m = clip.person_ids[i] == target
        if not m.any():
            return np.nan
        rows = np.nonzero(m.any(axis=1))[0]
        m[rows[0] + (rows[-1] - rows[0] + 1) // 2:] = False
        return float(np.median(clip.depth[i][m]))

    truth = np.array([upper_median(i) for i in range(n)])
    ok = np.isfinite(truth)
    print("rack focus max rel error", np.max(np.abs(person_track[ok] / truth[ok] - 1)), "point", np.max(np.abs(track / true_z - 1)))
    np.testing.assert_allclose(person_track[ok], truth[ok], rtol=0.03)
