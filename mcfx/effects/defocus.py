"""Synthetic depth of field: thin-lens circle of confusion from depth, layered depth-ordered blur.

The blur is computed in linear light so bright highlights bloom into bright bokeh. Occlusion at depth
edges is handled by splitting the frame into depth layers (in circle-of-confusion space), blurring each
layer's premultiplied colour *together with its alpha* with that layer's bokeh kernel, and compositing
the layers back to front with the "over" operator. A blurred foreground therefore spreads over a sharp
subject, and a sharp subject never bleeds into the blurred background behind it (the background layer
only averages background pixels; the result is renormalised by the accumulated alpha where the
background is hidden behind the subject). A per-pixel blur-by-depth would leak colour across edges.

Thin lens: an object at depth z, with the lens focused at z_f, images to a blur disk of diameter
c = A f |z - z_f| / (z (z_f - f)) on the sensor. With f << z_f this is c ~ (A f / z_f) |1 - z_f / z|,
so in pixels the blur *radius* is r(z) = R_inf |1 - z_f / z|, where R_inf is the radius of a point at
infinity. R_inf scales with the aperture diameter A = f / N, i.e. inversely with the f-number N.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Iterable, Iterator, Sequence

import cv2
import numpy as np

from mcfx.geometry import Camera, project, transform_points

# Default aperture: at f/2.8 a point at infinity blurs to a radius of 1.2 % of the image width
# (23 px at 1920 wide, 6 px at 512): a strong but not grotesque portrait look.
DEFAULT_F_STOP = 2.8
DEFAULT_BLUR_FRACTION = 0.012


@dataclass(frozen=True)
class DefocusParams:
    """Lens and bokeh settings.

    f_stop: f-number relative to DEFAULT_F_STOP (f/2.8 gives DEFAULT_BLUR_FRACTION * width at infinity).
    max_blur: if set, the blur radius (px) of a point at infinity, and the cap for all radii; overrides f_stop.
    blades: 0 for a round disk bokeh, else the number of aperture blades (>= 3) of a polygon bokeh.
    blade_rotation: polygon rotation in degrees.
    highlight_boost: extra gain for near-white pixels in out-of-focus regions (0 = off), so highlights
        that were clipped in the 8-bit source bloom like the bright sources they were.
    highlight_threshold: sRGB luma above which highlight_boost starts (ramps up to 1.0).
    layer_step: relative spacing of the depth layers in blur-radius space (smaller = more layers).
    """

    f_stop: float = DEFAULT_F_STOP
    max_blur: float | None = None
    blades: int = 0
    blade_rotation: float = 0.0
    highlight_boost: float = 0.0
    highlight_threshold: float = 0.85
    layer_step: float = 0.3

    def radius_at_infinity(self, width: int) -> float:
        """Blur radius in pixels of a point at infinity for an image `width` pixels wide."""
        if self.max_blur is not None:
            return float(self.max_blur)
        return DEFAULT_BLUR_FRACTION * width * DEFAULT_F_STOP / float(self.f_stop)

    def radius_cap(self, width: int) -> float:
        """Largest radius used: objects far in front of focus would otherwise blur without bound."""
        r_inf = self.radius_at_infinity(width)
        return r_inf if self.max_blur is not None else 2.0 * r_inf


def signed_coc(depth: np.ndarray, focus_depth: float, r_inf: float, r_cap: float) -> np.ndarray:
    """Signed thin-lens blur radius in pixels, (H, W) float32: > 0 behind focus, < 0 in front.

    depth: (H, W) z-depth (> 0); focus_depth: z_f (> 0); r_inf: radius at infinity; r_cap: clamp.
    """
    z = np.maximum(depth.astype(np.float32), 1e-6)
    s = r_inf * (1.0 - np.float32(focus_depth) / z)
    return np.clip(s, -r_cap, r_cap).astype(np.float32)


def bokeh_kernel(radius: float, blades: int = 0, rotation_deg: float = 0.0) -> np.ndarray:
    """Normalised (k, k) float32 bokeh kernel of the given radius: an anti-aliased disk or n-gon.

    For a polygon the radius is the circumradius. radius < 0.5 gives the identity kernel.
    """
    if radius < 0.5:
        return np.ones((1, 1), np.float32)
    half = int(np.ceil(radius + 0.5))
    y, x = np.mgrid[-half : half + 1, -half : half + 1].astype(np.float32)
    rho = np.hypot(x, y)
    if blades and blades >= 3:
        phi = np.arctan2(y, x) - np.deg2rad(rotation_deg)
        sector = 2.0 * np.pi / blades
        local = np.mod(phi, sector) - sector / 2.0
        edge = radius * np.cos(np.pi / blades) / np.cos(local)
    else:
        edge = np.float32(radius)
    k = np.clip(edge + 0.5 - rho, 0.0, 1.0).astype(np.float32)
    return k / k.sum()


def layer_radii(r_cap: float, step: float = 0.3) -> np.ndarray:
    """Signed layer centres in blur-radius space, ascending (front ... 0 ... back), (L,) float32.

    Spacing is 1 px near focus and grows with the radius (a 30 % change of a large kernel is hard to
    see), so the number of layers grows only logarithmically with the blur size.
    """
    pos = [0.0]
    while pos[-1] + 0.5 * max(1.0, step * pos[-1]) < r_cap:
        pos.append(min(r_cap, pos[-1] + max(1.0, step * pos[-1])))
    if pos[-1] < r_cap:
        pos[-1] = r_cap
    pos_arr = np.asarray(pos, np.float32)
    return np.concatenate([-pos_arr[:0:-1], pos_arr])


_SRGB_TO_LINEAR = np.where(
    (np.arange(256) / 255.0) <= 0.04045,
    (np.arange(256) / 255.0) / 12.92,
    (((np.arange(256) / 255.0) + 0.055) / 1.055) ** 2.4,
).astype(np.float32)


def srgb_to_linear(rgb: np.ndarray) -> np.ndarray:
    """uint8 sRGB (H, W, 3) -> float32 linear light in [0, 1]."""
    return _SRGB_TO_LINEAR[rgb]


_LUT_SIZE = 16384  # fine enough that the steepest part of the curve (near black) stays below 0.2 levels
_LINEAR_TO_SRGB = (
    np.clip(
        np.where(
            (x := np.arange(_LUT_SIZE) / (_LUT_SIZE - 1)) <= 0.0031308,
            12.92 * x,
            1.055 * np.power(x, 1.0 / 2.4) - 0.055,
        )
        * 255.0
        + 0.5,
        0,
        255,
    )
).astype(np.uint8)


def linear_to_srgb(lin: np.ndarray) -> np.ndarray:
    """float32 linear light (H, W, 3) -> uint8 sRGB (values above 1 clip)."""
    idx = np.clip(lin * np.float32(_LUT_SIZE - 1) + np.float32(0.5), 0, _LUT_SIZE - 1).astype(np.int32)
    return _LINEAR_TO_SRGB[idx]


def _blur_layer(rgba: np.ndarray, radius: float, params: DefocusParams) -> np.ndarray:
    """Convolve a premultiplied (h, w, 4) layer with the bokeh kernel; large kernels at reduced size."""
    if radius < 0.5:
        return rgba
    # Large blurs are smooth: convolve at 1/f size with a radius/f kernel (f keeps the kernel >= 4 px).
    f = int(max(1, radius // 4))
    h, w = rgba.shape[:2]
    if f > 1 and min(h, w) // f >= 8:
        small = cv2.resize(rgba, (max(1, w // f), max(1, h // f)), interpolation=cv2.INTER_AREA)
        k = bokeh_kernel(radius * small.shape[1] / w, params.blades, params.blade_rotation)
        out = cv2.filter2D(small, -1, k, borderType=cv2.BORDER_CONSTANT)
        return cv2.resize(out, (w, h), interpolation=cv2.INTER_LINEAR)
    k = bokeh_kernel(radius, params.blades, params.blade_rotation)
    return cv2.filter2D(rgba, -1, k, borderType=cv2.BORDER_CONSTANT)


def defocus_frame(
    rgb: np.ndarray, depth: np.ndarray, focus_depth: float, params: DefocusParams = DefocusParams()
) -> np.ndarray:
    """Render one frame with synthetic depth of field.

    rgb: (H, W, 3) uint8 sRGB; depth: (H, W) float z-depth at the same size (> 0);
    focus_depth: depth in the same units that stays sharp. Returns (H, W, 3) uint8.
    """
    h, w = depth.shape
    if rgb.shape[:2] != (h, w):
        raise ValueError(f"frame {rgb.shape[:2]} and depth {(h, w)} differ in size")
    r_inf, r_cap = params.radius_at_infinity(w), params.radius_cap(w)
    coc = signed_coc(depth, focus_depth, r_inf, r_cap)
    lin = srgb_to_linear(rgb)
    if params.highlight_boost > 0:
        luma = rgb.astype(np.float32) @ np.float32([0.2126, 0.7152, 0.0722]) / 255.0
        t = np.clip((luma - params.highlight_threshold) / max(1e-3, 1.0 - params.highlight_threshold), 0, 1)
        ramp = t * t * (3 - 2 * t) * np.clip(np.abs(coc) / 2.0, 0, 1)  # in-focus pixels stay as they are
        lin = lin * (1.0 + params.highlight_boost * ramp)[..., None]

    radii = layer_radii(r_cap, params.layer_step)
    # Soft assignment of each pixel to its two neighbouring layers avoids banding on slanted surfaces.
    idx = np.clip(np.searchsorted(radii, coc, side="right") - 1, 0, len(radii) - 2)
    lo, hi = radii[idx], radii[idx + 1]
    t = np.clip((coc - lo) / np.maximum(hi - lo, 1e-6), 0.0, 1.0).astype(np.float32)

    acc = np.zeros((h, w, 4), np.float32)
    rgba = np.empty((h, w, 4), np.float32)
    count = np.bincount(idx.ravel(), minlength=len(radii))
    # Back to front: the largest positive radius is the farthest layer.
    for k in range(len(radii) - 1, -1, -1):
        if count[k] == 0 and (k == 0 or count[k - 1] == 0):
            continue
        support = (idx == k) | ((idx == k - 1) & (t > 0))
        rows, cols = np.nonzero(support.any(axis=1))[0], np.nonzero(support.any(axis=0))[0]
        if len(rows) == 0:
            continue
        # Work on the layer's bounding box grown by the kernel radius: most layers are small.
        pad = int(np.ceil(abs(radii[k]))) + 2
        y0, y1 = max(0, rows[0] - pad), min(h, rows[-1] + pad + 1)
        x0, x1 = max(0, cols[0] - pad), min(w, cols[-1] + pad + 1)
        ib, tb = idx[y0:y1, x0:x1], t[y0:y1, x0:x1]
        wbox = np.where(ib == k, 1.0 - tb, np.where(ib == k - 1, tb, 0.0)).astype(np.float32)
        box = rgba[y0:y1, x0:x1]
        box[..., :3] = lin[y0:y1, x0:x1] * wbox[..., None]
        box[..., 3] = wbox
        blurred = _blur_layer(box, abs(float(radii[k])), params)
        a = np.clip(blurred[..., 3:4], 0.0, 1.0)
        acc[y0:y1, x0:x1] = blurred + (1.0 - a) * acc[y0:y1, x0:x1]
    # Where nearer layers hid the background, the background layer's alpha is < 1: renormalise so the
    # visible background averages only background pixels (no dark or foreground-coloured halo).
    out = acc[..., :3] / np.maximum(acc[..., 3:4], 1e-6)
    return linear_to_srgb(out)


def defocus_frames(
    frames: Iterable[np.ndarray],
    depths: Iterable[np.ndarray],
    focus_depths: Sequence[float],
    params: DefocusParams = DefocusParams(),
) -> Iterator[np.ndarray]:
    """Stream defocused frames. frames: (H, W, 3) uint8; depths: (H, W) at frame size; one focus per frame."""
    for i, (rgb, depth) in enumerate(zip(frames, depths)):
        yield defocus_frame(rgb, depth, float(focus_depths[i]), params)


def focus_map_image(
    rgb: np.ndarray, depth: np.ndarray, focus_depth: float, params: DefocusParams = DefocusParams()
) -> np.ndarray:
    """A picture of the circle of confusion for checking focus, (H, W, 3) uint8.

    Green = in focus, red = behind the focus plane, blue = in front; brightness grows with the blur
    radius; the frame's luma is mixed in faintly so the scene stays recognisable.
    """
    w = depth.shape[1]
    r_inf, r_cap = params.radius_at_infinity(w), params.radius_cap(w)
    s = signed_coc(depth, focus_depth, r_inf, r_cap) / max(r_cap, 1e-6)
    sharp = np.clip(1.0 - np.abs(s) * r_cap / 2.0, 0.0, 1.0)  # fades to 0 at a 2 px blur radius
    luma = cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY).astype(np.float32) / 255.0
    out = np.stack([np.clip(s, 0, 1), sharp, np.clip(-s, 0, 1)], axis=-1) * 0.75
    out += 0.25 * luma[..., None]
    return np.clip(out * 255.0 + 0.5, 0, 255).astype(np.uint8)


# ---------------------------------------------------------------------------------------------------
# Focus tracks: one focus depth per frame.


def smooth_track(values: np.ndarray, sigma_frames: float) -> np.ndarray:
    """Temporally smooth a per-frame focus depth (N,) in log depth (racks feel even at any distance).

    NaN entries (no measurement) are filled by linear interpolation / hold from valid neighbours first.
    """
    v = np.asarray(values, np.float64).copy()
    ok = np.isfinite(v) & (v > 0)
    if not ok.any():
        raise ValueError("no valid focus measurement in any frame")
    n = len(v)
    logv = np.interp(np.arange(n), np.nonzero(ok)[0], np.log(v[ok]))
    if sigma_frames > 0 and n > 1:
        radius = int(np.ceil(3 * sigma_frames))
        k = np.exp(-0.5 * (np.arange(-radius, radius + 1) / sigma_frames) ** 2)
        padded = np.pad(logv, radius, mode="edge")
        logv = np.convolve(padded, k / k.sum(), mode="valid")
    return np.exp(logv)


def _window_median(depth: np.ndarray, u: float, v: float, half: int = 2) -> float:
    h, w = depth.shape
    x, y = int(round(u)), int(round(v))
    patch = depth[max(0, y - half) : min(h, y + half + 1), max(0, x - half) : min(w, x + half + 1)]
    return float(np.median(patch))


def focus_track_point(
    depths: Sequence[np.ndarray], cameras: Sequence[Camera], point: tuple[float, float], frame: int
) -> np.ndarray:
    """Follow a focus point through the clip in 3-D. Returns the focus depth per frame, (N,).

    The pixel `point` = (x, y) (in the depth maps' pixel coordinates) of frame `frame` is unprojected
    with that frame's depth and camera, then projected into every frame. Where it lands inside the image
    and the depth map there agrees with the point's own camera depth (within 10 %), the depth map is used
    (so the focused pixel matches the depth the blur is computed from); where the point is occluded, off
    screen or behind the camera, the point's own camera z is used.
    depths: N maps (H, W); cameras: N cameras at the depth maps' resolution.
    """
    n = len(cameras)
    if not 0 <= frame < n:
        raise ValueError(f"focus frame {frame} outside 0..{n - 1}")
    d0 = depths[frame]
    h, w = d0.shape
    u, v = point
    if not (0 <= u <= w - 1 and 0 <= v <= h - 1):
        raise ValueError(f"focus point {point} outside the {w}x{h} frame")
    z0 = _window_median(d0, u, v, half=1)
    K0 = cameras[frame].K
    p_cam = np.array([(u - K0[0, 2]) / K0[0, 0] * z0, (v - K0[1, 2]) / K0[1, 1] * z0, z0])
    p_world = transform_points(cameras[frame].cam_to_world, p_cam)
    out = np.empty(n, np.float64)
    for i in range(n):
        pc = transform_points(cameras[i].world_to_cam, p_world)
        uv, z = project(pc, cameras[i].K)
        out[i] = z if z > 0 else np.nan
        if z > 0 and 0 <= uv[0] <= w - 1 and 0 <= uv[1] <= h - 1:
            read = _window_median(depths[i], uv[0], uv[1])
            if abs(read - z) <= 0.1 * z:
                out[i] = read
    return out


def focus_track_person(
    masks: Iterable[np.ndarray | None], depths: Iterable[np.ndarray], pick: str = "largest"
) -> np.ndarray:
    """Depth of one tracked person per frame, (N,) with NaN where the person is not visible: the median
    over the upper half of the person's mask (head and torso), around its dominant depth mode (see
    `dominant_depth`).

    masks: per frame (H, W) bool/uint8 person masks (None = no mask); depths: matching (H, W) maps.
    pick: how the person is chosen in the first frame it appears: "largest" (area) or "nearest"
    (smallest median depth). Later frames take the connected component that overlaps the previous
    choice most (else the one whose centroid is closest), so focus stays on the same walker.
    """
    if pick not in ("largest", "nearest"):
        raise ValueError(f"pick must be 'largest' or 'nearest', not {pick!r}")
    out: list[float] = []
    prev: np.ndarray | None = None
    prev_c: np.ndarray | None = None
    for mask, depth in zip(masks, depths):
        if mask is None or not np.any(mask):
            out.append(np.nan)
            continue
        m = (np.asarray(mask) > 0).astype(np.uint8)
        if m.shape != depth.shape:
            m = cv2.resize(m, depth.shape[::-1], interpolation=cv2.INTER_NEAREST)
        n_lab, labels, stats, cents = cv2.connectedComponentsWithStats(m, connectivity=8)
        min_area = max(16, int(0.1 * stats[1:, cv2.CC_STAT_AREA].max()))
        comps = [j for j in range(1, n_lab) if stats[j, cv2.CC_STAT_AREA] >= min_area]
        if prev is None:
            if pick == "largest":
                best = max(comps, key=lambda j: stats[j, cv2.CC_STAT_AREA])
            else:
                best = min(comps, key=lambda j: float(np.median(depth[labels == j])))
        else:
            overlaps = [np.count_nonzero(prev[labels == j]) for j in comps]
            if max(overlaps) > 0:
                best = comps[int(np.argmax(overlaps))]
            else:
                best = min(comps, key=lambda j: float(np.sum((cents[j] - prev_c) ** 2)))
        sel = labels == best
        prev, prev_c = sel, cents[best]
        # Focus where a camera operator would: head and torso (upper half of the person's box), not feet.
        top, height = stats[best, cv2.CC_STAT_TOP], stats[best, cv2.CC_STAT_HEIGHT]
        upper = sel.copy()
        upper[top + max(1, height // 2):] = False
        out.append(dominant_depth(depth[upper] if upper.sum() >= 16 else depth[sel]))
    return np.asarray(out, np.float64)


def dominant_depth(values: np.ndarray, rel_width: float = 0.08) -> float:
    """Median of the depths around the strongest mode of `values` (1-D, > 0).

    A binary person mask can hold two overlapping people, or background the mask caught: a plain median
    would focus between them. The mode (histogram of log depth, 2 % bins, lightly smoothed) picks the
    dominant surface; the median within +-rel_width of it is the focus.
    """
    v = np.asarray(values, np.float64)
    v = v[np.isfinite(v) & (v > 0)]
    if v.size == 0:
        return float("nan")
    logv = np.log(v)
    lo, hi = logv.min(), logv.max()
    if hi - lo < 2 * rel_width:
        return float(np.median(v))
    bins = max(1, int(np.ceil((hi - lo) / 0.02)))
    hist, edges = np.histogram(logv, bins=bins, range=(lo, hi))
    hist = np.convolve(hist, np.ones(5) / 5, mode="same")
    peak = 0.5 * (edges[np.argmax(hist)] + edges[np.argmax(hist) + 1])
    near = np.abs(logv - peak) <= rel_width
    return float(np.exp(np.median(logv[near])))


# ---------------------------------------------------------------------------------------------------
# Whole clips.


@dataclass(frozen=True)
class FocusSpec:
    """How the focus distance is chosen, per frame. Set at most one of depth / point / person; with none,
    focus follows a person when the clip has one, else the centre of the first frame.

    depth: a fixed focus distance in scene units.
    point: pixel (x, y) in output-frame coordinates at frame `frame`, followed through the clip in 3-D.
    person: focus on a person (pick "largest" or "nearest" where it first appears), tracked over frames.
    smooth_seconds: temporal smoothing (Gaussian sigma) of the focus track, so a rack is a smooth pull.
    """

    depth: float | None = None
    point: tuple[float, float] | None = None
    frame: int = 0
    person: bool = False
    pick: str = "largest"
    smooth_seconds: float = 0.2


class _Depths:
    """Lazy depth maps of a ClipView (index -> clip.depth(i)), so tracks do not hold the whole clip."""

    def __init__(self, clip):
        self.clip = clip

    def __len__(self) -> int:
        return self.clip.n_frames

    def __getitem__(self, i: int) -> np.ndarray:
        return self.clip.depth(i)


def focus_track(clip, spec: FocusSpec, fps: float) -> np.ndarray:
    """Focus depth per frame (N,) for a ClipView (see mcfx.effects.clip_view) and a FocusSpec."""
    from mcfx.errors import McfxError

    n = clip.n_frames
    sigma = spec.smooth_seconds * fps
    if spec.depth is not None:
        if spec.depth <= 0:
            raise McfxError(f"focus depth must be positive, got {spec.depth}", "pass --focus-depth > 0")
        return np.full(n, float(spec.depth))
    if spec.point is not None:
        frame_h, frame_w = clip.frame(spec.frame).shape[:2] if 0 <= spec.frame < n else (0, 0)
        if not 0 <= spec.frame < n:
            raise McfxError(f"focus frame {spec.frame} is outside the clip (0..{n - 1})", "pass a valid --focus-frame")
        d_h, d_w = clip.depth(spec.frame).shape
        x, y = spec.point
        if not (0 <= x < frame_w and 0 <= y < frame_h):
            raise McfxError(f"focus point {x:g},{y:g} is outside the {frame_w}x{frame_h} frame",
                            "pass --focus-point X,Y in source pixels")
        # Output pixel -> depth-map pixel (pixel centres at integer coordinates in both).
        u = (x + 0.5) * d_w / frame_w - 0.5
        v = (y + 0.5) * d_h / frame_h - 0.5
        cams = [clip.camera(i) for i in range(n)]
        track = focus_track_point(_Depths(clip), cams, (min(max(u, 0), d_w - 1), min(max(v, 0), d_h - 1)), spec.frame)
        return smooth_track(track, sigma)
    if spec.person:
        track = focus_track_person((clip.person(i) for i in range(n)), (clip.depth(i) for i in range(n)), spec.pick)
        if not np.isfinite(track).any():
            raise McfxError("no person was found in any frame to focus on",
                            "pass --focus-depth or --focus-point instead, or supply mattes to `mcfx depth`")
        return smooth_track(track, sigma)
    # Nothing asked for: a person if there is one, else the centre of the first frame, followed in 3-D.
    if any(m is not None and np.any(m) for m in (clip.person(i) for i in range(n))):
        return focus_track(clip, FocusSpec(person=True, pick=spec.pick, smooth_seconds=spec.smooth_seconds), fps)
    h, w = clip.frame(0).shape[:2]
    return focus_track(clip, FocusSpec(point=((w - 1) / 2, (h - 1) / 2), frame=0,
                                       smooth_seconds=spec.smooth_seconds), fps)


def defocus_clip(
    clip,
    focus_depths: Sequence[float],
    params: DefocusParams = DefocusParams(),
    focus_map: bool = False,
    progress=None,
) -> Iterator[tuple[np.ndarray, np.ndarray | None]]:
    """Stream (defocused frame, focus-map image or None) for every frame of a ClipView, in order.

    Depth is upsampled edge-aware to each frame's size, so the blur is computed at the output size.
    """
    from mcfx.effects.clip_view import upsample_depth_to
    from mcfx.progress import Progress

    progress = progress or Progress(quiet=True)
    with progress.stage("defocus", total=clip.n_frames) as tick:
        for i in range(clip.n_frames):
            frame = clip.frame(i)
            depth = upsample_depth_to(clip.depth(i), frame)
            out = defocus_frame(frame, depth, float(focus_depths[i]), params)
            fmap = focus_map_image(frame, depth, float(focus_depths[i]), params) if focus_map else None
            tick.note(f"focus {focus_depths[i]:.3g}")
            tick.advance()
            yield out, fmap
