"""Mono-to-stereo: render a second eye (or both) from depth and cameras, filling disocclusions over time.

Each eye is the frame's own camera moved along its x axis by the interaxial baseline, with a horizontal
image shift (off-axis frustum: the principal point moves) so that points at the convergence depth have
zero parallax and sit on the screen plane. The frame's depth map becomes a textured triangle heightfield
(`mcfx.render`) rendered from the eye camera at the source resolution. Regions the frame itself never
saw (disocclusions beside foreground edges, the strip the eye shift reveals at the border) are filled
from *other frames* of the clip rendered into the same eye camera, using only their static parts
(people move, so their pixels in other frames are not the background behind them now), and only with
surfaces at least as far as the gap (a gap opens behind a foreground edge). Whatever no frame saw is
filled from the background side of each gap, the standard depth-image-based-rendering rule: the
disoccluded region continues the surface behind, not the occluder.

Defaults (justified in docs/defocus_stereo.md): baseline = median scene depth / 30, the stereographers'
"1/30 rule"; convergence = median scene depth, so the subject sits near the screen and the nearest
objects pop out by about 3 % of the image width at most.
"""

from __future__ import annotations

from collections import OrderedDict
from dataclasses import dataclass
from pathlib import Path
from typing import Iterator, Sequence

import cv2
import numpy as np

from mcfx.effects.clip_view import ClipView
from mcfx.geometry import Camera, project, relative_pose, scale_intrinsics, transform_points
from mcfx.progress import Progress

LAYOUTS = {
    # layout: (filename tag, description)
    "sbs": ("_SBS", "full side-by-side, left eye on the left (twice the width)"),
    "hsbs": ("_HSBS", "half side-by-side, each eye squeezed to half width (same size as the source)"),
    "tb": ("_TB", "full top-bottom, left eye on top (twice the height)"),
    "htb": ("_HTB", "half top-bottom, each eye squeezed to half height"),
    "anaglyph": ("_anaglyph", "red-cyan anaglyph, Dubois least-squares matrices (linear light)"),
    "anaglyph-color": ("_anaglyph", "red-cyan anaglyph, simple: red from the left eye, green+blue from the right"),
    "right": ("_R", "the rendered right-eye view only"),
}

BASELINE_FRACTION = 1.0 / 30.0


@dataclass(frozen=True)
class StereoParams:
    """Stereo rendering settings.

    baseline: interaxial distance in scene units (None: BASELINE_FRACTION * the clip's median depth).
    convergence: depth of zero parallax in scene units (None: the clip's median depth; inf: parallel
        cameras, everything in front of the screen).
    eyes: "right" keeps the source frame as the left eye and renders the right eye a full baseline to
        the right; "both" renders both eyes half a baseline either side (each eye half as much to fill).
    fill_offsets: frame offsets tried, in order, to fill what the frame itself did not see; filling
        stops in a direction (earlier / later frames) after two sources in a row there add less
        than 2 % of the remaining gap.
    fill_stride: fill sources are snapped to every fill_stride-th frame, so consecutive frames reuse
        the same cached source meshes.
    fill_mesh_scale: resolution of the fill sources' meshes relative to the depth maps.
    fill_max_scale: fill sources are rendered at most this many times the depth resolution, then upsampled
        (at 2x, 1080p from 512 depth lost 0.4 dB for 13 % speed; 4x keeps 1080p exact, caps 4K).
    max_stretch: relative depth step between neighbouring depth pixels treated as an occlusion edge.
    """

    baseline: float | None = None
    convergence: float | None = None
    eyes: str = "right"
    fill_offsets: tuple[int, ...] = (3, -3, 6, -6, 10, -10, 15, -15)
    fill_stride: int = 3
    fill_mesh_scale: float = 0.5
    fill_max_scale: float = 4.0
    max_stretch: float = 0.05


def fill_offsets(max_offset: int) -> tuple[int, ...]:
    """Frame offsets to try for fills, nearest first, alternating sides: (3, -3, 6, -6, ...) up to max_offset."""
    if max_offset <= 0:
        return ()
    steps = sorted({min(max_offset, s) for s in (1, 3, 6, 10, 15, 22, 30) if s <= max_offset} | {max_offset})
    steps = [s for s in steps if s > 1 or max_offset < 3]
    return tuple(o for s in steps for o in (s, -s))


def baseline_for_divergence(divergence_percent: float, fx: float, width: int, convergence: float) -> float:
    """Baseline giving points at infinity a parallax of `divergence_percent` % of the image width.

    iw3-style control: behind-the-screen parallax tends to fx * b / convergence as depth grows, so
    b = divergence / 100 * width * convergence / fx. fx and width in the same pixels (any resolution).
    """
    if not np.isfinite(convergence):
        raise ValueError("divergence needs a finite convergence depth")
    return divergence_percent / 100.0 * width * convergence / fx


def clip_depth_stats(depths: Sequence[np.ndarray] | Iterator[np.ndarray]) -> float:
    """Median scene depth of a clip: the median of per-frame medians (robust to a few odd frames)."""
    meds = [float(np.median(d[::2, ::2][d[::2, ::2] > 0])) for d in depths]
    return float(np.median(meds))


def eye_cameras(
    cam: Camera, baseline: float, convergence: float, eyes: str = "right"
) -> tuple[Camera, Camera]:
    """(left, right) eye cameras for one frame's camera (same K resolution as `cam`).

    Each eye moves along the camera's own x axis; its principal point shifts by fx * offset / convergence
    so that a point at depth `convergence` projects to the same pixel in both eyes (zero parallax).
    eyes: "right" (left eye = cam unchanged) or "both" (eyes at -baseline/2 and +baseline/2).
    """
    if eyes not in ("right", "both"):
        raise ValueError(f"eyes must be 'right' or 'both', not {eyes!r}")
    offsets = (0.0, baseline) if eyes == "right" else (-baseline / 2.0, baseline / 2.0)
    out = []
    for off in offsets:
        if off == 0.0:
            out.append(cam)
            continue
        shift = np.eye(4)
        shift[0, 3] = -off  # camera centre moves +off along its x axis: points move -off in its frame
        K = cam.K.astype(np.float64).copy()
        if np.isfinite(convergence) and convergence > 0:
            K[0, 2] += K[0, 0] * off / convergence
        out.append(Camera(K, shift @ cam.world_to_cam))
    return out[0], out[1]


def fill_from_background(rgb: np.ndarray, depth: np.ndarray, hole: np.ndarray) -> np.ndarray:
    """Fill holes row by row from the farther of the two nearest valid pixels (left or right).

    rgb: (H, W, 3) uint8; depth: (H, W) float (valid where ~hole); hole: (H, W) bool. Rows with no
    valid pixel are left to cv2.inpaint. The filled area is smoothed vertically to hide streaks.
    """
    if not hole.any():
        return rgb
    h, w = hole.shape
    cols = np.broadcast_to(np.arange(w), (h, w))
    left = np.maximum.accumulate(np.where(~hole, cols, -1), axis=1)
    right = np.minimum.accumulate(np.where(~hole, cols, w)[:, ::-1], axis=1)[:, ::-1]
    rows = np.arange(h)[:, None]
    d_left = np.where(left >= 0, depth[rows, np.clip(left, 0, w - 1)], -np.inf)
    d_right = np.where(right < w, depth[rows, np.clip(right, 0, w - 1)], -np.inf)
    src = np.where(d_left >= d_right, left, right)
    found = hole & (src >= 0) & (src < w)
    out = rgb.copy()
    out[found] = rgb[rows, np.clip(src, 0, w - 1)][found]
    k = max(3, (h // 200) * 2 + 1)
    smooth = cv2.blur(out, (1, k))
    out[found] = smooth[found]
    rest = hole & ~found
    if rest.any():
        out = cv2.inpaint(out, rest.astype(np.uint8), 3, cv2.INPAINT_TELEA)
    return out


def naive_forward_warp(
    rgb: np.ndarray, depth: np.ndarray, K_src: np.ndarray, src_to_dst: np.ndarray, K_dst: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Baseline: z-buffered per-pixel splat of one frame into a target camera, no fill.

    rgb (H, W, 3) and depth (H, W) at the same size; K_src/K_dst: (3, 3) at that size;
    src_to_dst: (4, 4). Returns (warped rgb (H, W, 3) uint8 with holes black, valid (H, W) bool).
    """
    from mcfx.geometry import backproject

    h, w = depth.shape
    pts = transform_points(src_to_dst, backproject(depth.astype(np.float64), K_src)).reshape(-1, 3)
    uv, z = project(pts, K_dst)
    u, v = np.round(uv[:, 0]).astype(np.int64), np.round(uv[:, 1]).astype(np.int64)
    ok = (z > 0) & (u >= 0) & (u < w) & (v >= 0) & (v < h)
    order = np.nonzero(ok)[0]
    order = order[np.argsort(-z[order], kind="stable")]  # far first, near written last wins
    out = np.zeros_like(rgb)
    valid = np.zeros((h, w), bool)
    out[v[order], u[order]] = rgb.reshape(-1, 3)[order]
    valid[v[order], u[order]] = True
    return out, valid


@dataclass(frozen=True)
class EyeView:
    """One rendered eye: rgb (H, W, 3) uint8; own (H, W) bool seen by the frame itself; filled (H, W)
    bool filled from other frames; inpainted (H, W) bool seen by no frame."""

    rgb: np.ndarray
    own: np.ndarray
    filled: np.ndarray
    inpainted: np.ndarray


class EyeRenderer:
    """Renders eye views of a clip with temporal fill. Holds one GL renderer and a small heightfield cache."""

    def __init__(self, clip: ClipView, params: StereoParams = StereoParams(), cache_size: int = 14, ctx=None):
        from mcfx.render import Renderer, create_context

        self.clip = clip
        self.params = params
        self._ctx = ctx if ctx is not None else create_context()
        self._own_ctx = ctx is None
        self.renderer = Renderer(self._ctx)
        self._cache: OrderedDict[tuple[int, bool], object] = OrderedDict()
        self._cache_size = cache_size

    def close(self) -> None:
        with self._ctx:
            for hf in self._cache.values():
                hf.release()
            self._cache.clear()
            self.renderer.release()
        if self._own_ctx:
            self._ctx.release()

    def __enter__(self) -> "EyeRenderer":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def fill_sources(self, i: int) -> list[int]:
        """Frames that fill frame i's gaps, in the order of `fill_offsets`, snapped to a grid of every
        `fill_stride`-th frame so neighbouring output frames share (cached) source heightfields."""
        stride, n = max(1, self.params.fill_stride), self.clip.n_frames
        out: list[int] = []
        for off in self.params.fill_offsets:
            if not 0 <= i + off < n:
                continue
            j = min(max(int(round((i + off) / stride)) * stride, 0), n - 1)
            if j == i:
                j = i + int(np.sign(off)) * stride
            if 0 <= j < n and j != i and j not in out:
                out.append(j)
        return out

    def _heightfield(self, i: int, own: bool):
        key = (i, own)
        if key in self._cache:
            self._cache.move_to_end(key)
            return self._cache[key]
        clip = self.clip
        depth, K = clip.depth(i), clip.camera(i).K
        scale = self.params.fill_mesh_scale
        if not own and scale < 1.0 and min(depth.shape) * scale >= 64:
            # Fill sources only patch small gaps: a coarser mesh renders twice as fast at the same PSNR
            # (measured on the synthetic clip); the texture and person mask keep their full resolution.
            small = (max(1, round(depth.shape[1] * scale)), max(1, round(depth.shape[0] * scale)))
            K = scale_intrinsics(K, small[0] / depth.shape[1], small[1] / depth.shape[0])
            depth = cv2.resize(depth, small, interpolation=cv2.INTER_NEAREST)
        hf = self.renderer.heightfield(
            depth, K, clip.frame(i), person=clip.person(i),
            max_stretch=self.params.max_stretch, keep_stretched=own,
        )
        self._cache[key] = hf
        while len(self._cache) > self._cache_size:
            _, old = self._cache.popitem(last=False)
            old.release()
        return hf

    def _foreground_side(self, i: int, base, eye: Camera) -> np.ndarray:
        """Pixels of edge-spanning ("stretched") triangles that are really the foreground surface, (H, W) bool.

        A surface extends half a pixel beyond its last pixel centre, but a stretched triangle has dropped
        that half pixel along with the gap. A sheet pixel belongs to the foreground when, placed on the
        foreground surface (the nearest corner of its source cell, at that corner's depth), it maps back
        within half a source pixel of that corner.
        """
        out = np.zeros(base.stretched.shape, bool)
        if not base.stretched.any():
            return out
        d = self.clip.depth(i)
        src = self.clip.camera(i)
        h, w = d.shape
        ys, xs = np.nonzero(base.stretched)
        uv = base.source_uv[ys, xs].astype(np.float64)
        u0 = np.clip(np.floor(uv[:, 0]).astype(np.int64), 0, w - 1)
        v0 = np.clip(np.floor(uv[:, 1]).astype(np.int64), 0, h - 1)
        corners = [(np.minimum(u0 + a, w - 1), np.minimum(v0 + b, h - 1)) for a in (0, 1) for b in (0, 1)]
        zc = np.stack([d[cv, cu] for cu, cv in corners], 1)
        k = np.argmin(zc, axis=1)
        pu = np.choose(k, [c[0] for c in corners]).astype(np.float64)
        pv = np.choose(k, [c[1] for c in corners]).astype(np.float64)
        zp = zc[np.arange(len(k)), k].astype(np.float64)
        Ks = src.K
        p_src = np.stack([(pu - Ks[0, 2]) / Ks[0, 0] * zp, (pv - Ks[1, 2]) / Ks[1, 1] * zp, zp], 1)
        to_eye = relative_pose(src, eye)
        z_eye = transform_points(to_eye, p_src)[:, 2]
        Ke = eye.K
        q_eye = np.stack([(xs - Ke[0, 2]) / Ke[0, 0] * z_eye, (ys - Ke[1, 2]) / Ke[1, 1] * z_eye, z_eye], 1)
        back, _ = project(transform_points(np.linalg.inv(to_eye), q_eye), Ks)
        fg = (np.abs(back[:, 0] - pu) <= 0.5) & (np.abs(back[:, 1] - pv) <= 0.5)
        out[ys[fg], xs[fg]] = True
        return out

    def output_camera(self, cam: Camera, size: tuple[int, int]) -> Camera:
        """A working-resolution camera re-expressed at the output size (W, H)."""
        depth_h, depth_w = self.clip.depth(0).shape
        K = scale_intrinsics(cam.K, size[0] / depth_w, size[1] / depth_h)
        return Camera(K, cam.world_to_cam)

    def render(self, i: int, eye: Camera, size: tuple[int, int], fill: bool = True) -> EyeView:
        """Frame i seen from `eye` (a camera with K at the output size (W, H))."""
        # Make our GL context current: another context in the process (e.g. the synthetic-scene
        # renderer) may have been used since.
        with self._ctx:
            return self._render(i, eye, size, fill)

    def _fill_render(self, j: int, eye: Camera, size: tuple[int, int]):
        """Fill source j seen from `eye`: colour (H, W, 3), depth (H, W), usable (H, W) bool (valid and
        not a person). Rendered at most `fill_max_scale` x the depth resolution and upsampled: fills
        cover small gaps, and reading back full-size float buffers dominates the time at large sizes."""
        d_h, d_w = self.clip.depth(j).shape
        scale = min(1.0, self.params.fill_max_scale * max(d_w / size[0], d_h / size[1]))
        small = (max(1, round(size[0] * scale)), max(1, round(size[1] * scale)))
        K = eye.K if small == size else scale_intrinsics(eye.K, small[0] / size[0], small[1] / size[1])
        r = self.renderer.render_heightfield(
            self._heightfield(j, False), relative_pose(self.clip.camera(j), eye), K, small)
        usable = r.valid & ~r.person
        if small == size:
            return r.color, r.depth, usable
        # Nearest for validity and depth (no blending across edges), linear for colour.
        usable = cv2.resize(usable.astype(np.uint8), size, interpolation=cv2.INTER_NEAREST) > 0
        depth = cv2.resize(r.depth, size, interpolation=cv2.INTER_NEAREST)
        color = cv2.resize(r.color, size, interpolation=cv2.INTER_LINEAR)
        return color, depth, usable

    def _render(self, i: int, eye: Camera, size: tuple[int, int], fill: bool) -> EyeView:
        src_cam = self.clip.camera(i)
        base = self.renderer.render_heightfield(self._heightfield(i, True), relative_pose(src_cam, eye), eye.K, size)
        rgb = base.color.copy()
        own = base.valid | self._foreground_side(i, base, eye)
        depth = np.where(own, base.depth, 0.0).astype(np.float32)
        hole = ~own
        # A gap opens *behind* a foreground edge: a fill must be at least as far as the rubber sheet
        # spanning the gap in this frame's own render.
        sheet = np.where(base.stretched, base.depth, 0.0)
        filled = np.zeros_like(own)
        if fill:
            useless = {1: 0, -1: 0}  # per direction in time: consecutive sources that added little
            for j in self.fill_sources(i):
                side = 1 if j > i else -1
                if not hole.any():
                    break
                if useless[side] >= 2:
                    continue  # that direction has stopped revealing anything: stop paying for renders
                color_j, depth_j, usable_j = self._fill_render(j, eye, size)
                take = hole & usable_j & ((sheet <= 0) | (depth_j >= 0.97 * sheet))
                n_hole, n_take = int(hole.sum()), int(take.sum())
                useless[side] = useless[side] + 1 if n_take < 0.02 * n_hole else 0
                if n_take == 0:
                    continue
                rgb[take] = color_j[take]
                depth[take] = depth_j[take]
                filled |= take
                hole &= ~take
        inpainted = hole.copy()
        if hole.any():
            rgb = fill_from_background(rgb, depth, hole)  # sides compared by the depth of what was drawn
        return EyeView(rgb, own, filled, inpainted)


def compose_layout(left: np.ndarray, right: np.ndarray, layout: str) -> np.ndarray:
    """Pack two eye views (H, W, 3) uint8 into one frame for `layout` (see LAYOUTS)."""
    h, w = left.shape[:2]
    if layout == "sbs":
        return np.concatenate([left, right], axis=1)
    if layout == "tb":
        return np.concatenate([left, right], axis=0)
    if layout == "hsbs":
        half = (max(1, w // 2), h)
        l2, r2 = (cv2.resize(x, half, interpolation=cv2.INTER_AREA) for x in (left, right))
        return np.concatenate([l2, r2], axis=1)
    if layout == "htb":
        half = (w, max(1, h // 2))
        l2, r2 = (cv2.resize(x, half, interpolation=cv2.INTER_AREA) for x in (left, right))
        return np.concatenate([l2, r2], axis=0)
    if layout == "anaglyph":
        return anaglyph_dubois(left, right)
    if layout == "anaglyph-color":
        out = right.copy()
        out[..., 0] = left[..., 0]
        return out
    if layout == "right":
        return right
    raise ValueError(f"unknown layout {layout!r}; choose from {', '.join(LAYOUTS)}")


def layout_size(size: tuple[int, int], layout: str) -> tuple[int, int]:
    """Output frame size (W, H) of `layout` for eye views of `size` = (W, H)."""
    w, h = size
    return {"sbs": (2 * w, h), "tb": (w, 2 * h), "hsbs": (2 * max(1, w // 2), h),
            "htb": (w, 2 * max(1, h // 2))}.get(layout, (w, h))


# Dubois (2001) least-squares red-cyan matrices, acting on linear RGB.
_DUBOIS_LEFT = np.array([[0.456, 0.500, 0.176], [-0.040, -0.038, -0.016], [-0.015, -0.021, -0.005]], np.float32)
_DUBOIS_RIGHT = np.array([[-0.043, -0.088, -0.002], [0.378, 0.734, -0.018], [-0.072, -0.113, 1.226]], np.float32)


def anaglyph_dubois(left: np.ndarray, right: np.ndarray) -> np.ndarray:
    """Red-cyan anaglyph (H, W, 3) uint8 from two sRGB views, Dubois matrices applied in linear light."""
    from mcfx.effects.defocus import linear_to_srgb, srgb_to_linear

    lin = srgb_to_linear(left) @ _DUBOIS_LEFT.T + srgb_to_linear(right) @ _DUBOIS_RIGHT.T
    return linear_to_srgb(lin)


def tagged_path(path: str | Path, layout: str) -> Path:
    """`out.mp4` -> `out_SBS.mp4` for layout "sbs" (players detect the packing from the tag)."""
    path = Path(path)
    tag = LAYOUTS[layout][0]
    if path.stem.endswith(tag):
        return path
    return path.with_name(f"{path.stem}{tag}{path.suffix}")


@dataclass(frozen=True)
class StereoStats:
    """Per-clip fractions of eye pixels seen by the frame itself, filled from other frames, inpainted."""

    own: float
    filled: float
    inpainted: float


def stereo_frames(
    clip: ClipView,
    size: tuple[int, int],
    params: StereoParams = StereoParams(),
    layout: str = "sbs",
    progress: Progress | None = None,
    stats: list | None = None,
    ctx=None,
) -> Iterator[np.ndarray]:
    """Stream stereo frames packed in `layout`, one per clip frame, at `size` = (W, H) per eye.

    Baseline and convergence default from the clip's median depth (see StereoParams). If `stats` is a
    list, one StereoStats per frame is appended to it.
    """
    if layout not in LAYOUTS:
        raise ValueError(f"unknown layout {layout!r}")
    progress = progress or Progress(quiet=True)
    median = None
    if params.baseline is None or params.convergence is None:
        step = max(1, clip.n_frames // 30)
        median = clip_depth_stats(clip.depth(i) for i in range(0, clip.n_frames, step))
    baseline = params.baseline if params.baseline is not None else BASELINE_FRACTION * median
    convergence = params.convergence if params.convergence is not None else median
    with EyeRenderer(clip, params, ctx=ctx) as er, progress.stage("stereo", total=clip.n_frames) as tick:
        for i in range(clip.n_frames):
            cam = er.output_camera(clip.camera(i), size)
            left_cam, right_cam = eye_cameras(cam, baseline, convergence, params.eyes)
            right = er.render(i, right_cam, size)
            if params.eyes == "both":
                left = er.render(i, left_cam, size)
                views = (left, right)
            else:
                frame = clip.frame(i)
                left = EyeView(frame, np.ones(frame.shape[:2], bool), *(np.zeros(frame.shape[:2], bool),) * 2)
                views = (right,)
            if stats is not None:
                npx = sum(v.own.size for v in views)
                stats.append(StereoStats(sum(v.own.sum() for v in views) / npx,
                                         sum(v.filled.sum() for v in views) / npx,
                                         sum(v.inpainted.sum() for v in views) / npx))
            tick.advance()
            yield compose_layout(left.rgb, right.rgb, layout)
