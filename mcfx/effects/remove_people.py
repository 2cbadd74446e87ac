"""Remove people from a video by filling their masks with the background seen in other frames (paper Sec. 5.4).

For a target frame, each candidate source frame's depth map becomes a triangle heightfield textured with
that frame; rendered into the target camera with the relative pose it shows what the source saw behind
the person. A rendered pixel fills the hole where it is valid: covered by a triangle that does not span a
depth discontinuity, not a person in the source, and at a depth consistent with the target's background
(behind the removed person, not in front of the background estimated around the hole). Sources are
chosen by projecting sampled 3-D points of the hole into candidates (a cheap visibility test), nearest in
time first, until the hole is filled; only what no frame saw is inpainted (cv2.inpaint).

Inputs are sequences indexed by frame (numpy arrays or `mcfx.effects.LazySequence`): frames at the
output resolution, depth and cameras at the working resolution, person masks at any resolution.
"""

from __future__ import annotations

from collections import OrderedDict
from dataclasses import dataclass
from typing import Iterator, Sequence

import cv2
import numpy as np

from mcfx.geometry import Camera, backproject, project, relative_pose, scale_intrinsics, transform_points
from mcfx.people.views import median_of_valid, unexplained_by_views
from mcfx.progress import Progress
from mcfx.render import Heightfield, Renderer

NOT_HOLE = -1
INPAINTED = -2
KEPT = -3  # left as it was: a person whose background no frame saw (see `keep_unseen_people`)


@dataclass(frozen=True)
class RemovePeopleParams:
    """Options of people removal."""

    window: int = 200  # source frames at most this many frames away from the target
    max_sources: int = 12  # render at most this many sources per target
    dilate: int = 3  # grow person masks by this many output pixels (masks miss hair and edges)
    source_dilate: int = 3  # ... and in source frames, where a missed edge would paste a ghost of the person
    max_stretch: float = 0.06  # relative depth jump that marks a heightfield triangle as a discontinuity
    front_tolerance: float = 0.03  # a fill must lie behind the removed person's depth by at least -3 %
    background_tolerance: float = 0.25  # ... and not more than 25 % in front of the background estimate
    min_gain: float = 0.01  # a candidate must see at least this fraction of the hole's samples still unfilled
    relative_gain: float = 0.5  # take the nearest source whose predicted gain is >= this x the best one's
    patience: int = 3  # stop after this many renders in a row that filled under min_gain / 2 of the hole
    done_fraction: float = 0.002  # stop looking for sources when this little of the hole is left
    samples: int = 600  # hole points used to predict what a candidate sees
    inpaint_radius: int = 5
    color_match: bool = True  # per-source gain so exposure changes between frames do not show as patches
    # Renders wanted per hole pixel: a pixel seen by several sources takes the one nearest their median
    # colour, so a person part that a source's mask missed (a ghost seen by one source) is outvoted.
    consensus: int = 3
    # Within this many output pixels of the hole, a pixel that three or more agreeing renders see as
    # background but that differs from them by more than grow_threshold (mean 8-bit level over the channels)
    # joins the hole: a part of the person the mask missed (0 = off).
    grow: int = 24
    grow_threshold: float = 20.0
    # People the masks missed altogether: up to `missed_sources` frames this many frames before and after
    # (nearest first; the farther ones stand in at the clip's ends) are rendered into a frame, and where
    # three of them agree on a background the frame does not show (as for `grow`), a person moved there.
    # Such parts join that frame's mask as a source, and its hole when everyone or everyone moving is
    # removed. A part touching no mask is kept out of the sources when it covers `missed_min_area` of the
    # frame, and removed only when it covers `missed_hole_area`, about a person 40 px tall at 512x288
    # (smaller ones were swaying grass on real footage; empty offsets = off).
    missed_offsets: tuple[int, ...] = (10, 20, 30)
    missed_sources: int = 4
    missed_min_area: float = 0.0005
    missed_hole_area: float = 0.0025


@dataclass(frozen=True)
class RemovedFrame:
    """One output frame. image: (H, W, 3) uint8; hole: (H, W) bool (the dilated person mask); fill_source:
    (H, W) int32, NOT_HOLE (-1) outside the hole, INPAINTED (-2) where no frame saw it, KEPT (-3) where a
    person was left in place (`keep_unseen_people`), else the source frame index; sources: frames rendered
    for this target, in order."""

    index: int
    image: np.ndarray
    hole: np.ndarray
    fill_source: np.ndarray
    sources: tuple[int, ...]

    @property
    def hole_pixels(self) -> int:
        return int(self.hole.sum())

    @property
    def filled_from_frames(self) -> int:
        return int((self.fill_source >= 0).sum())

    @property
    def inpainted(self) -> int:
        return int((self.fill_source == INPAINTED).sum())

    @property
    def kept(self) -> int:
        return int((self.fill_source == KEPT).sum())

    @property
    def filled_fraction(self) -> float:
        """Fraction of hole pixels filled from other frames (the rest is inpainted); 1 when there is no hole."""
        return self.filled_from_frames / self.hole_pixels if self.hole_pixels else 1.0


def _as_mask(mask: np.ndarray) -> np.ndarray:
    mask = np.asarray(mask)
    return mask > (127 if mask.dtype == np.uint8 and mask.max() > 1 else 0)


def _resize_mask(mask: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    if (mask.shape[1], mask.shape[0]) == tuple(size):
        return mask
    return cv2.resize(mask.astype(np.uint8) * 255, size, interpolation=cv2.INTER_LINEAR) > 0


def _dilate(mask: np.ndarray, radius: int) -> np.ndarray:
    if radius <= 0:
        return mask
    k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * radius + 1, 2 * radius + 1))
    return cv2.dilate(mask.astype(np.uint8), k) > 0


def fill_from_known(values: np.ndarray, known: np.ndarray) -> np.ndarray:
    """(h, w) float32 `values` with the unknown pixels filled smoothly from the known ones (push-pull:
    a weighted image pyramid down until everything is covered, then back up)."""
    values = values.astype(np.float32)
    k = known.astype(np.float32)
    if known.all() or not known.any():
        return values if known.all() else np.full_like(values, 0.0)
    h, w = values.shape
    if min(h, w) <= 2:
        return np.where(known, values, np.float32(values[known].mean()))
    size = (max(1, w // 2), max(1, h // 2))
    vs = cv2.resize(values * k, size, interpolation=cv2.INTER_AREA)
    ks = cv2.resize(k, size, interpolation=cv2.INTER_AREA)
    coarse = fill_from_known(vs / np.maximum(ks, 1e-6), ks > 1e-6)
    up = cv2.resize(coarse, (w, h), interpolation=cv2.INTER_LINEAR)
    return np.where(known, values, up)


def background_depth_estimate(depth: np.ndarray, hole: np.ndarray) -> np.ndarray:
    """(h, w) depth with the hole (the people) replaced by a smooth fill from the depth around it, in log depth.

    The fill is the expected background behind a person: rough (a person in front of a far opening gets a
    near estimate), so callers only use it with a generous tolerance.
    """
    if not hole.any() or hole.all():
        return depth.astype(np.float32)
    log_d = np.log(np.maximum(depth, 1e-6)).astype(np.float32)
    filled = fill_from_known(log_d, ~hole)
    # the background is at least as far as the person standing in front of it
    return np.exp(np.maximum(filled, log_d)).astype(np.float32)


@dataclass
class _Proxy:
    """A frame's coarse depth and person mask for the visibility test (small enough to keep for every frame)."""

    depth: np.ndarray  # (h/s, w/s)
    person: np.ndarray  # (h/s, w/s) bool, dilated
    K: np.ndarray  # intrinsics of the coarse grid


class PeopleRemover:
    """Fills person masks from other frames. Keeps small caches (coarse proxies, a few GPU heightfields).

    frames: sequence of (H, W, 3) uint8 at the output resolution; depths: sequence of (h, w) float32 z-depth
    (> 0) at the cameras' resolution; cameras: sequence of Camera for (h, w); masks: sequence of person
    masks (bool or uint8 255 = person) at any resolution: everyone, so no person is copied from a source;
    holes: the masks of the people to remove (default: masks, everyone); remove_missed: whether people the
    masks missed (`missed_people`) are removed too (default: when holes is None, everyone is removed).
    """

    def __init__(self, renderer: Renderer, frames: Sequence[np.ndarray], depths: Sequence[np.ndarray],
                 cameras: Sequence[Camera], masks: Sequence[np.ndarray], params: RemovePeopleParams | None = None,
                 heightfield_cache: int = 32, usable_sources: Sequence[bool] | None = None,
                 holes: Sequence[np.ndarray] | None = None, remove_missed: bool | None = None):
        if not (len(frames) == len(depths) == len(cameras) == len(masks)):
            raise ValueError(f"frames/depths/cameras/masks differ in length: "
                             f"{len(frames)}/{len(depths)}/{len(cameras)}/{len(masks)}")
        self.renderer = renderer
        self.frames, self.depths, self.cameras, self.masks = frames, depths, cameras, masks
        self.holes = masks if holes is None else holes
        self.remove_missed = holes is None if remove_missed is None else bool(remove_missed)
        self.params = params or RemovePeopleParams()
        self._proxies: dict[int, _Proxy] = {}
        self._hf: OrderedDict[int, Heightfield] = OrderedDict()
        self._hf_with_missed: dict[int, bool] = {}  # whether a cached heightfield's mask has the missed people
        self._hf_cache = heightfield_cache
        self._missed: OrderedDict[int, tuple[np.ndarray, np.ndarray]] = OrderedDict()
        self._missed_cache = 64
        # frames whose camera the solve did not register (interpolated poses) are never used as sources
        self.usable_sources = None if usable_sources is None else [bool(u) for u in usable_sources]
        self.n_renders = 0

    def close(self) -> None:
        for hf in self._hf.values():
            hf.release()
        self._hf.clear()

    # -- caches -------------------------------------------------------------------------------------
    def _proxy(self, i: int) -> _Proxy:
        if i not in self._proxies:
            depth = np.asarray(self.depths[i], dtype=np.float32)
            h, w = depth.shape
            step = max(1, min(h, w) // 72)
            size = (max(1, w // step), max(1, h // step))
            coarse = cv2.resize(depth, size, interpolation=cv2.INTER_NEAREST)
            person = _resize_mask(_as_mask(self.masks[i]), size)
            person = _dilate(person, 1)
            K = scale_intrinsics(self.cameras[i].K, size[0] / w, size[1] / h)
            self._proxies[i] = _Proxy(coarse, person, K)
        return self._proxies[i]

    def _source_mask(self, i: int, with_missed: bool) -> np.ndarray:
        """Frame i's person mask at its own resolution, dilated by the source margin (scaled to it), and
        with_missed: with the people its mask missed."""
        mask = _as_mask(self.masks[i])
        if with_missed:
            mask = mask | _resize_mask(self.missed_people(i), (mask.shape[1], mask.shape[0]))
        out_w = np.asarray(self.frames[i]).shape[1]
        return _dilate(mask, int(np.ceil(self.params.source_dilate * mask.shape[1] / out_w)))

    def _heightfield(self, i: int, with_missed: bool = True) -> Heightfield:
        """Frame i as a heightfield whose person pixels are never copied: its mask, and with_missed (when the
        search is on) the people its mask missed. One heightfield per frame: its person mask is upgraded
        in place once the missed people are known."""
        with_missed = with_missed and bool(self.params.missed_offsets)
        if with_missed:
            self.missed_people(i)  # first: it renders other frames, which may evict frame i from the cache
        if i in self._hf:
            self._hf.move_to_end(i)
        else:
            depth = np.asarray(self.depths[i], dtype=np.float32)
            self._hf[i] = self.renderer.heightfield(depth, self.cameras[i].K, np.asarray(self.frames[i]),
                                                    person=self._source_mask(i, with_missed),
                                                    max_stretch=self.params.max_stretch)
            self._hf_with_missed[i] = with_missed
            while len(self._hf) > self._hf_cache:
                old, hf = self._hf.popitem(last=False)
                hf.release()
                self._hf_with_missed.pop(old, None)
        hf = self._hf[i]
        if with_missed and not self._hf_with_missed[i]:
            hf.set_person(self._source_mask(i, True))
            self._hf_with_missed[i] = True
        return hf

    def missed_people(self, t: int, removable: bool = False) -> np.ndarray:
        """(H, W) bool at the output resolution: moving people frame t's mask missed (see
        `RemovePeopleParams.missed_offsets`), to keep out of the sources, or removable: those big enough
        or close enough to a person to remove; all False where fewer than three of those frames are usable."""
        if t in self._missed:
            self._missed.move_to_end(t)
            return self._missed[t][int(removable)]
        p = self.params
        H, W = np.asarray(self.frames[t]).shape[:2]
        # at the depth maps' resolution: a person is found as well there, and it costs far less at 4K
        h, w = np.asarray(self.depths[t]).shape
        frame = cv2.resize(np.asarray(self.frames[t]), (w, h), interpolation=cv2.INTER_AREA)
        mask = _resize_mask(_as_mask(self.masks[t]), (w, h))
        found = np.zeros((h, w), bool)
        others = [s for d in p.missed_offsets for s in (t - d, t + d) if 0 <= s < len(self.frames)
                  and (self.usable_sources is None or self.usable_sources[s])][:p.missed_sources]
        if len(others) >= 3:
            cam_t = self.cameras[t]
            colors, valid = [], []
            for s in others:
                # whatever masks the others have now: the people missed in them are outvoted
                r = self.renderer.render_heightfield(self._heightfield(s, with_missed=False),
                                                     relative_pose(self.cameras[s], cam_t), cam_t.K, (w, h))
                self.n_renders += 1
                usable = r.valid & ~r.person
                colors.append(_match_gain(r.color, frame, usable & ~mask) if p.color_match else r.color)
                valid.append(usable)
            found = unexplained_by_views(frame, colors, valid, ~_dilate(mask, 1), p.grow_threshold)
            found = cv2.morphologyEx(found.astype(np.uint8), cv2.MORPH_OPEN, np.ones((3, 3), np.uint8)) > 0
            # a missed limb touches a mask; a missed person on their own must be big enough to be one
            n, parts, stats, _ = cv2.connectedComponentsWithStats(found.astype(np.uint8), connectivity=8)
            touching = np.zeros(n, bool)
            touching[np.unique(parts[_dilate(mask, 2) & found])] = True
            area = stats[:, cv2.CC_STAT_AREA]
            keep = touching | (area >= p.missed_min_area * h * w)
            remove = touching | (area >= p.missed_hole_area * h * w)
            keep[0] = remove[0] = False
            found, to_remove = keep[parts], remove[parts]
        else:
            to_remove = found
        self._missed[t] = (_resize_mask(found, (W, H)), _resize_mask(to_remove, (W, H)))
        while len(self._missed) > self._missed_cache:
            self._missed.popitem(last=False)
        return self._missed[t][int(removable)]

    # -- one frame ----------------------------------------------------------------------------------
    def candidates(self, t: int) -> list[int]:
        """Frames within the window, nearest first (ties: later frame first)."""
        n, win = len(self.frames), self.params.window
        out = []
        for d in range(1, win + 1):
            for s in (t + d, t - d):
                if 0 <= s < n and (self.usable_sources is None or self.usable_sources[s]):
                    out.append(s)
        return out

    def _predict_seen(self, points_world: np.ndarray, s: int) -> np.ndarray:
        """(M,) bool: which world points source frame s sees (in view, not behind its depth, not a person)."""
        prox = self._proxy(s)
        cam = self.cameras[s]
        uv, z = project(transform_points(cam.world_to_cam, points_world), prox.K)
        h, w = prox.depth.shape
        ui, vi = np.round(uv[:, 0]).astype(int), np.round(uv[:, 1]).astype(int)
        inside = (z > 0) & (ui >= 0) & (ui < w) & (vi >= 0) & (vi < h)
        seen = np.zeros(len(points_world), bool)
        ui, vi = ui[inside], vi[inside]
        # not occluded: the source's surface there is not clearly in front of the point
        free = (prox.depth[vi, ui] > z[inside] * 0.85) & ~prox.person[vi, ui]
        seen[np.flatnonzero(inside)[free]] = True
        return seen

    def remove(self, t: int) -> RemovedFrame:
        """Remove the people of frame t."""
        p = self.params
        frame = np.asarray(self.frames[t])
        H, W = frame.shape[:2]
        hole = _resize_mask(_as_mask(self.holes[t]), (W, H))
        if self.remove_missed and p.missed_offsets:
            hole = hole | self.missed_people(t, removable=True)
        hole = _dilate(hole, p.dilate)
        fill_source = np.full((H, W), NOT_HOLE, np.int32)
        if not hole.any():
            return RemovedFrame(t, frame.copy(), hole, fill_source, ())
        cam_t = self.cameras[t]
        depth_t = np.asarray(self.depths[t], dtype=np.float32)
        h, w = depth_t.shape
        hole_w = _dilate(_resize_mask(hole, (w, h)), 1)
        if not hole_w.any():  # a sliver lost in the resize: keep the pixels it maps to
            hy, hx = np.nonzero(hole)
            hole_w[np.clip(hy * h // H, 0, h - 1), np.clip(hx * w // W, 0, w - 1)] = True
        bg_w = background_depth_estimate(depth_t, hole_w)
        K_out = scale_intrinsics(cam_t.K, W / w, H / h)
        # the depth checks are tolerance tests, so a plain bilinear upsampling is enough here
        person_z = cv2.resize(depth_t, (W, H), interpolation=cv2.INTER_LINEAR)
        bg_z = cv2.resize(bg_w, (W, H), interpolation=cv2.INTER_LINEAR)

        # sampled 3-D points of the hole (at the background estimate) for the visibility prediction
        rng = np.random.default_rng(t)
        hv, hu = np.nonzero(hole_w)
        pick = rng.choice(len(hv), size=min(p.samples, len(hv)), replace=False)
        hv, hu = hv[pick], hu[pick]
        pts_cam = backproject(bg_w, cam_t.K)[hv, hu]
        pts_world = transform_points(cam_t.cam_to_world, pts_cam)
        # the same samples at output resolution, to read back what was actually filled
        sv = np.clip(np.round((hv + 0.5) * H / h - 0.5).astype(int), 0, H - 1)
        su = np.clip(np.round((hu + 0.5) * W / w - 0.5).astype(int), 0, W - 1)

        # everything below works on the hole's bounding box (plus the colour-matching ring): renders
        # are cropped by shifting the principal point, so their cost follows the hole, not the frame
        ring_full = _dilate(hole, max(8, p.grow))
        ys, xs = np.nonzero(ring_full)
        y0, y1, x0, x1 = ys.min(), ys.max() + 1, xs.min(), xs.max() + 1
        K_crop = K_out.copy()
        K_crop[0, 2] -= x0
        K_crop[1, 2] -= y0
        crop = (slice(y0, y1), slice(x0, x1))
        size = (int(x1 - x0), int(y1 - y0))
        hole_c, frame_c = hole[crop], frame[crop]
        ring = ring_full[crop] & ~hole_c
        person_zc, bg_zc = person_z[crop], bg_z[crop]
        out_c = frame_c.copy()
        fill_c = fill_source[crop]
        count = np.zeros(hole_c.shape, np.int32)  # valid renders per pixel
        renders: list[tuple[int, np.ndarray, np.ndarray]] = []  # (source, colour, valid) per kept render
        n_hole = int(hole_c.sum())
        need = max(1, p.consensus)
        unfilled = np.ones(len(pts_world), bool)
        sv, su = sv - y0, su - x0
        idle = 0  # renders in a row that added (almost) nothing: the predicted rest is not really visible
        cands = self.candidates(t)
        seen = np.stack([self._predict_seen(pts_world, s) for s in cands]) if cands else np.zeros((0, len(pts_world)), bool)
        tried = np.zeros(len(cands), bool)
        while (len(renders) < p.max_sources and idle < p.patience
               and (hole_c & (count < need)).sum() > p.done_fraction * n_hole):
            # the nearest untried candidate that sees a good share of what is still missing: at least
            # `relative_gain` of the best candidate's share, so one far frame that sees it all beats many
            # near frames that each see a sliver
            gains = np.where(tried, 0.0, (seen & unfilled).mean(1)) if len(cands) else np.zeros(0)
            if not len(gains) or gains.max() < p.min_gain:
                break
            k = int(np.argmax(gains >= max(p.min_gain, p.relative_gain * gains.max())))
            tried[k] = True
            s = cands[k]
            r = self.renderer.render_heightfield(self._heightfield(s), relative_pose(self.cameras[s], cam_t),
                                                 K_crop, size)
            self.n_renders += 1
            usable = r.valid & ~r.person
            behind = (usable & (r.depth >= person_zc * (1.0 - p.front_tolerance))
                      & (r.depth >= bg_zc * (1.0 - p.background_tolerance)))
            ok = behind & hole_c
            wanted = ok & (count < need)
            idle = idle + 1 if wanted.sum() < 0.5 * p.min_gain * n_hole else 0
            if wanted.any():
                color = r.color
                if p.color_match:
                    same = usable & ring & (np.abs(np.log(np.maximum(r.depth, 1e-6) / person_zc)) < 0.05)
                    color = _match_gain(color, frame_c, same)
                renders.append((s, color, behind))
                count += ok
            unfilled = (hole_c & (count < need))[sv, su]
        if p.grow > 0 and len(renders) >= 3:
            near = _dilate(hole, p.grow)[crop] & ~hole_c
            grown = unexplained_by_views(frame_c, [c for _, c, _ in renders], [v for _, _, v in renders], near,
                                   p.grow_threshold)
            # only what touches the hole: a missed part of the person, not a difference elsewhere
            n_parts, parts = cv2.connectedComponents((grown | hole_c).astype(np.uint8), connectivity=8)
            touching = np.zeros(n_parts, bool)
            touching[np.unique(parts[hole_c])] = True
            grown &= touching[parts]
            hole_c |= grown  # a view of `hole`: the result's hole includes them
            count += grown
        filled = hole_c & (count > 0)
        if renders:
            pick = _consensus_pick([c for _, c, _ in renders], [v & hole_c for _, _, v in renders], filled)
            for j, (s, color, _) in enumerate(renders):
                take = filled & (pick == j)
                out_c[take] = color[take]
                fill_c[take] = s
        sources = [s for s, _, _ in renders]
        rest = hole_c & ~filled
        if rest.any():
            # Telea fills from the known pixels around it: the original surroundings and the filled part
            out_c = cv2.inpaint(out_c, rest.astype(np.uint8), p.inpaint_radius, cv2.INPAINT_TELEA)
            fill_c[rest] = INPAINTED
        out = frame.copy()
        out[crop] = out_c
        return RemovedFrame(t, out, hole, fill_source, tuple(sources))


def _consensus_pick(colors: list[np.ndarray], valid: list[np.ndarray], where: np.ndarray) -> np.ndarray:
    """(h, w) int: per pixel of `where`, the index of the render whose colour is nearest the per-channel
    median of the valid renders there (a real observed colour, not a blend); the first valid render where
    there are fewer than three (two cannot outvote each other)."""
    stack = np.stack(colors).astype(np.float32)  # (S, h, w, 3)
    ok = np.stack(valid) & where[None]
    first = np.argmax(ok, axis=0)
    if len(colors) < 3:
        return first
    counted = ok.sum(0) >= 3
    if not counted.any():
        return first
    sel = stack[:, counted]  # (S, M, 3)
    v = ok[:, counted]
    med = median_of_valid(sel, v)  # (M, 3)
    dist = np.where(v, np.abs(sel - med[None]).sum(-1), np.inf)
    pick = first.copy()
    pick[counted] = np.argmin(dist, axis=0)
    return pick


def _match_gain(color: np.ndarray, target: np.ndarray, pairs: np.ndarray, min_pixels: int = 50) -> np.ndarray:
    """Scale `color` per channel so it matches `target` on the pixels `pairs` (same surface in both)."""
    if pairs.sum() < min_pixels:
        return color
    a = color[pairs].astype(np.float64)
    b = target[pairs].astype(np.float64)
    gain = np.clip((b.mean(0) + 1.0) / (a.mean(0) + 1.0), 0.8, 1.25)
    return np.clip(color * gain, 0, 255).astype(np.uint8)


def remove_people(
    renderer: Renderer,
    frames: Sequence[np.ndarray],
    depths: Sequence[np.ndarray],
    cameras: Sequence[Camera],
    masks: Sequence[np.ndarray],
    params: RemovePeopleParams | None = None,
    indices: Sequence[int] | None = None,
    progress: Progress | None = None,
    usable_sources: Sequence[bool] | None = None,
    holes: Sequence[np.ndarray] | None = None,
    remove_missed: bool | None = None,
) -> Iterator[RemovedFrame]:
    """Yield a `RemovedFrame` for every index (default: all frames), in order. Shapes: see `PeopleRemover`;
    usable_sources: (N,) bool, frames allowed as sources (e.g. the solve's registered frames); holes: the
    people to remove (default: everyone in masks; see `select_people`); remove_missed: see `PeopleRemover`."""
    progress = progress or Progress(quiet=True)
    indices = list(range(len(frames))) if indices is None else list(indices)
    remover = PeopleRemover(renderer, frames, depths, cameras, masks, params, usable_sources=usable_sources,
                            holes=holes, remove_missed=remove_missed)
    try:
        with progress.stage("remove-people", total=len(indices)) as tick:
            for t in indices:
                result = remover.remove(t)
                tick.note(f"{len(result.sources)} sources, {100 * result.filled_fraction:.0f}% from frames")
                tick.advance()
                yield result
    finally:
        remover.close()


# A person (connected part of the hole) of whom less than this fraction was seen free in other frames is
# left in place by default: inpainting a whole person smears them (a blurred silhouette reads worse than
# the person), while a walker whose background other frames saw is filled almost completely.
MIN_SEEN_FRACTION = 0.5


def keep_unseen_people(result: RemovedFrame, original: np.ndarray, min_seen: float = MIN_SEEN_FRACTION
                       ) -> RemovedFrame:
    """The same frame with the inpainted pixels of every connected part of the hole that other frames saw
    less than `min_seen` of restored to `original` (the input frame, same size) and marked KEPT."""
    if not result.hole.any():
        return result
    n, parts = cv2.connectedComponents(result.hole.astype(np.uint8), connectivity=8)
    seen = np.bincount(parts.ravel(), weights=(result.fill_source >= 0).ravel(), minlength=n)
    size = np.bincount(parts.ravel(), minlength=n)
    keep = (seen < min_seen * np.maximum(size, 1))
    keep[0] = False
    if not keep.any():
        return result
    # only what would have been inpainted goes back: the seen parts (the ring around a standing person, a
    # walker passing in front of them) stay filled
    restore = keep[parts] & (result.fill_source == INPAINTED)
    image = result.image.copy()
    image[restore] = original[restore]
    fill = result.fill_source.copy()
    fill[restore] = KEPT
    return RemovedFrame(result.index, image, result.hole, fill, result.sources)


def inpaint_only(frame: np.ndarray, mask: np.ndarray, dilate: int = 3, radius: int = 5) -> np.ndarray:
    """The baseline: cv2.inpaint (Telea) of the dilated person mask of one frame (H, W, 3) uint8."""
    H, W = frame.shape[:2]
    hole = _dilate(_resize_mask(_as_mask(mask), (W, H)), dilate)
    return cv2.inpaint(frame, hole.astype(np.uint8), radius, cv2.INPAINT_TELEA)


def select_people(tracks: np.ndarray, ids: Sequence[int]) -> np.ndarray:
    """(H, W) bool mask of the tracked people `ids` in one frame's track map (0 = nobody, k = track k - 1;
    `people/tracks/%05d.png`)."""
    return np.isin(tracks, np.asarray(list(ids), np.int64) + 1)


def any_people(masks: Sequence[np.ndarray]) -> bool:
    """Whether any frame's mask has a person pixel."""
    return any(_as_mask(masks[i]).any() for i in range(len(masks)))
