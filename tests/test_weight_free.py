"""GeometricEngine and its parts on analytic ray-cast rooms (exact depth), and on the synthetic clip."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import ndimage

from mcfx.engines.base import FrameInputs
from mcfx.engines.baselines import InpaintEngine, NearestFillEngine, inpaint_log_depth, nearest_valid_fill
from mcfx.engines.weight_free import GeometricEngine, GeometricParams, Plane, fit_floor_plane, wls_complete
from mcfx.geometry import Camera
from mcfx.metrics import clip_metrics

FLOOR_Y = 1.5  # world y is down (like the camera); the floor is y = 1.5, the camera height 1.5


def _camera(h: int, w: int, pitch_deg: float = 12.0, x: float = 0.0) -> Camera:
    f = 0.9 * w
    K = np.array([[f, 0, (w - 1) / 2], [0, f, (h - 1) / 2], [0, 0, 1.0]])
    a = np.deg2rad(pitch_deg)  # look down: rotate about x
    R_c2w = np.array([[1, 0, 0], [0, np.cos(a), np.sin(a)], [0, -np.sin(a), np.cos(a)]])
    c2w = np.eye(4)
    c2w[:3, :3] = R_c2w
    c2w[:3, 3] = [x, 0.0, 0.0]
    return Camera(K, np.linalg.inv(c2w))


def _box_hit(o, d, lo, hi):
    with np.errstate(divide="ignore", invalid="ignore"):
        t1 = (lo - o) / d
        t2 = (hi - o) / d
    tmin = np.nanmax(np.minimum(t1, t2), axis=-1)
    tmax = np.nanmin(np.maximum(t1, t2), axis=-1)
    return np.where((tmax >= tmin) & (tmin > 0), tmin, np.inf)


def _render(cam: Camera, people: list[tuple[float, float, float]], box=True):
    """Ray-cast a room: floor, back/side walls, a box, and upright people (x, z, top_y) 0.4 wide, 0.25 deep.

    Returns rgb (H, W, 3) uint8, depth (H, W), person_ids (H, W) uint8.
    """
    K = cam.K
    h, w = int(round(K[1, 2] * 2 + 1)), int(round(K[0, 2] * 2 + 1))
    v, u = np.mgrid[0:h, 0:w].astype(np.float64)
    r_cam = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(u)], -1)
    c2w = cam.cam_to_world
    d = r_cam @ c2w[:3, :3].T  # world direction; t along it = camera z
    o = c2w[:3, 3]
    hits = []
    with np.errstate(divide="ignore", invalid="ignore"):
        for axis, val in ((1, FLOOR_Y), (2, 8.0), (0, -3.0), (0, 3.0), (1, -1.5)):  # floor, back, walls, ceiling
            t = (val - o[axis]) / d[..., axis]
            hits.append(np.where(t > 0, t, np.inf))
    box_t = _box_hit(o, d, np.array([0.6, 0.9, 3.0]), np.array([1.6, FLOOR_Y, 4.0]))
    hits.append(box_t if box else np.full_like(box_t, np.inf))
    for x, z, top in people:
        hits.append(_box_hit(o, d, np.array([x - 0.2, top, z]), np.array([x + 0.2, FLOOR_Y, z + 0.25])))
    hits = np.stack(hits)
    sid = np.argmin(hits, axis=0)
    t = np.min(hits, axis=0)
    p = o + d * t[..., None]
    palette = np.array(
        [[150, 120, 90], [200, 200, 190], [120, 160, 200], [190, 150, 160], [230, 230, 230], [60, 140, 70]]
        + [[200, 60, 50], [60, 60, 200], [220, 180, 40]],
        float,
    )
    tex = 0.85 + 0.15 * np.sin(7 * p[..., 0]) * np.sin(7 * p[..., 2] + 3 * p[..., 1])
    rgb = np.clip(palette[sid] * tex[..., None], 0, 255).astype(np.uint8)
    ids = np.where(sid >= 6, sid - 5, 0).astype(np.uint8)
    return rgb, t.astype(np.float32), ids


def _frame(cam, people, seed=0, box=True, static_people=(), holes=0.04):
    """FrameInputs with a realistic D_pp: GT x noise, holes near depth edges and at random, people zeroed."""
    rng = np.random.default_rng(seed)
    rgb, depth, ids = _render(cam, people, box)
    human = ids > 0
    log_d = np.log(depth)
    edge = np.zeros(depth.shape, bool)
    jump = np.abs(np.diff(log_d, axis=1)) > 0.05
    edge[:, 1:] |= jump
    edge[:, :-1] |= jump
    jump = np.abs(np.diff(log_d, axis=0)) > 0.05
    edge[1:] |= jump
    edge[:-1] |= jump

    edge = ndimage.binary_dilation(edge, iterations=2)
    blobs = ndimage.gaussian_filter(rng.normal(size=depth.shape), 4) > np.quantile(
        ndimage.gaussian_filter(rng.normal(size=depth.shape), 4), 1 - holes
    )
    noisy = depth * np.exp(rng.normal(0, 0.01, depth.shape))
    valid = ~edge & ~blobs
    env_valid = valid & ~human
    dpp = np.where(env_valid, noisy, 0).astype(np.float32)
    conf = np.where(env_valid, 0.9, 0).astype(np.float32)
    cep = np.where(human, 0.1, 1.0).astype(np.float32)
    hum_dpp = np.zeros_like(dpp)
    for k in static_people:
        on = ids == k
        cep[on] = 1.0
        hum_dpp[on & valid] = noisy[on & valid]
    f = FrameInputs(
        image=rgb, parallax_depth=dpp, confidence=conf, human_mask=human,
        keypoints_img=np.zeros(depth.shape, np.int32), camera=cam, epipolar_confidence=cep,
        human_parallax_depth=hum_dpp,
    )
    return f, depth, ids


def test_fit_floor_plane_recovers_plane_among_walls():
    rng = np.random.default_rng(0)
    floor = np.c_[rng.uniform(-3, 3, 600), np.full(600, FLOOR_Y), rng.uniform(1, 8, 600)]
    wall = np.c_[rng.uniform(-3, 3, 500), rng.uniform(-1.5, 1.5, 500), np.full(500, 8.0)]
    table = np.c_[rng.uniform(0, 1, 150), np.full(150, 0.9), rng.uniform(3, 4, 150)]
    pts = np.concatenate([floor, wall, table]) + rng.normal(0, 0.01, (1250, 3))
    plane = fit_floor_plane(pts, up_world=np.array([0, -1.0, 0]), camera_centers=np.zeros((1, 3)))
    assert plane is not None
    assert np.degrees(np.arccos(abs(plane.normal @ [0, -1, 0]))) < 1.0
    assert plane.distance(np.zeros(3)) == pytest.approx(FLOOR_Y, rel=0.01)  # camera height
    # only a wall: no floor
    assert fit_floor_plane(wall, np.array([0, -1.0, 0]), np.zeros((1, 3))) is None


def test_wls_fills_hole_respecting_colour_edge():
    h, w = 40, 64
    img = np.zeros((h, w, 3), np.uint8)
    img[:, 32:] = 200
    truth = np.where(np.arange(w)[None, :] < 32, np.log(2.0), np.log(5.0)) * np.ones((h, 1))
    wts = np.ones((h, w))
    wts[10:30, 20:44] = 0  # hole straddling the edge
    x = wls_complete(truth, wts, img, np.zeros((h, w), int), coarse=2)
    err = np.abs(x - truth)[10:30, 20:44]
    assert err.max() < 0.05
    # nearest fill of the same hole is wrong near the edge for some pixels? it is exact here; inpaint blurs it
    inp = np.log(inpaint_log_depth(np.exp(truth), wts > 0))
    assert np.abs(inp - truth)[10:30, 20:44].max() > 0.2


def test_baselines_fill_every_pixel_positive():
    d = np.array([[0, 2.0, 0, 0], [0, 0, 0, 3.0]], np.float32)
    nf = nearest_valid_fill(d, d > 0)
    assert nf[0, 0] == 2.0 and nf[1, 0] == 2.0 and nf[0, 3] == 3.0 and nf[1, 2] == 3.0
    f, _, _ = _frame(_camera(72, 128), [(-1.0, 4.5, -0.2)])
    for eng in (NearestFillEngine(), InpaintEngine()):
        out = eng.predict([f])[0]
        assert out.shape == (72, 128) and np.all(out > 0) and np.all(np.isfinite(out))


def test_standing_person_beats_baselines_on_hum_and_inter():
    cam = _camera(144, 256)
    frames, gts, masks = [], [], []
    for s, (x, z) in enumerate([(-1.0, 4.5), (-0.5, 3.5), (0.3, 5.5)]):
        f, gt, ids = _frame(cam, [(x, z, -0.2)], seed=s)
        frames.append(f)
        gts.append(gt)
        masks.append(ids > 0)
    eng = GeometricEngine()
    ours = eng.predict(frames)
    assert all(o.dtype == np.float32 and np.all(o > 0) for o in ours)
    assert eng.last_floor is not None and abs(eng.last_floor.distance(np.zeros(3)) - FLOOR_Y) < 0.05
    assert [p.kind for rep in eng.last_priors for p in rep] == ["contact"] * 3
    m = clip_metrics(ours, gts, masks)
    near = clip_metrics(NearestFillEngine().predict(frames), gts, masks)
    inp = clip_metrics(InpaintEngine().predict(frames), gts, masks)
    # measured: ours si-hum ~0.05, baselines ~0.25-0.3
    assert m.si_hum < 0.5 * min(near.si_hum, inp.si_hum)
    assert m.si_inter < 0.5 * min(near.si_inter, inp.si_inter)
    assert m.si_env <= 1.1 * min(near.si_env, inp.si_env)
    # the person's depth itself is close to the truth (the person prior is metric, not only relative)
    for o, g, hm in zip(ours, gts, masks):
        assert np.median(np.abs(np.log(o[hm] / g[hm]))) < 0.05


def test_hidden_contacts_fall_back():
    cam = _camera(144, 256)
    # behind the box (box spans x 0.6..1.6, z 3..4, top y 0.9): the feet are hidden by furniture
    f, gt, ids = _frame(cam, [(1.1, 5.0, -0.2)])
    eng = GeometricEngine()
    out = eng.predict([f])[0]
    (prior,) = eng.last_priors[0]
    assert prior.kind == "occluded_object"
    hm = ids > 0
    # the box top seen beyond the dropped ring below the person is a lower bound (3.5 m: the box spans 3-4 m)
    # and the floor seen on the mask's bottom row an upper one (6.8 m); the person stands at 5 m. Between the
    # two (log middle, 4.9 m) the depth is within 10 % (measured 0.95); at the lower bound it was 0.68.
    ratio = np.median(out[hm] / gt[hm])
    assert 0.9 < ratio < 1.1
    at_bound = GeometricEngine(GeometricParams(occluded_blend=0.0))
    assert 0.6 < np.median(at_bound.predict([f])[0][hm] / gt[hm]) < 0.75
    # a person so close that the feet are below the image: "border", upper-bounded by the floor at the bottom row
    f2, gt2, ids2 = _frame(cam, [(0.0, 2.2, -0.2)], box=False)
    eng.predict([f2])
    assert eng.last_priors[0][0].kind == "border"


def test_a_body_part_masked_apart_from_its_feet_is_not_put_behind_the_room():
    """A person whose mask holds only their upper body (the rest missed, as a detector can for a frame):
    the fragment's bottom row lies just below the horizon, so a contact there puts it far beyond the room.
    Nobody is that tall (the person seen standing in the clip sets the height), so the top is put at the
    clip's people height instead ("too_tall"); where the top is too near the camera's height for that, it
    goes no farther than the room around it."""
    import dataclasses

    cam = _camera(144, 256, pitch_deg=0.0)  # camera 1.5 m above the floor
    # 2.1 m people, the top 45 % masked (head 0.6 m above the camera); 1.7 m people, the top 30 % (0.2 m)
    for top, share, tol in ((-0.6, 0.45, 0.1), (-0.2, 0.3, 0.75)):
        people = [(-1.0, 6.0, top), (0.5, 4.0, top)]
        f, gt, ids = _frame(cam, people, seed=4, box=False)
        v, _ = np.nonzero(ids == 2)
        cut = (ids == 2) & (np.arange(ids.shape[0])[:, None] <= v.min() + share * (v.max() - v.min()))
        f = dataclasses.replace(f, human_mask=(ids == 1) | cut)
        errors = {}
        for ratio in (0.0, GeometricParams().max_height_ratio):
            eng = GeometricEngine(GeometricParams(max_height_ratio=ratio))
            eng.prepare([_frame(cam, people[:1], seed=5, box=False)[0]])  # the clip's height: a person seen whole
            out = eng.predict([f])[0]
            kinds = [p.kind for p in eng.last_priors[0]]
            errors[ratio] = float(np.median(np.log(out[cut] / gt[cut])))
        assert sorted(kinds) == ["contact", "too_tall"]
        # measured: the fragment's own contact 1.82 / 1.80 too far (log); re-anchored -0.04 / 0.69 (the back wall)
        assert errors[0.0] > 1.0
        assert abs(errors[GeometricParams().max_height_ratio]) < tol


def test_without_a_floor_a_person_takes_the_scene_around_their_bottom():
    """No floor plane (none fitted): the last resort is the confident environment depth around the person's
    bottom third, beyond the ring of D_pp dropped round people (`nearest_env`), not no prior at all."""
    cam = _camera(144, 256)
    f, gt, ids = _frame(cam, [(-1.0, 4.5, -0.2)], seed=6)
    eng = GeometricEngine()
    _, _, _, env_valid, ring_px = eng._environment(f)
    _, weight, labels, (prior,) = eng._person_priors(f, None, env_valid, ring_px)
    assert prior.kind == "nearest_env" and (weight[labels == prior.label] > 0).all()
    # the floor just beside the feet (measured: 4.58 against the person's 4.54; before, a 9x9 ring inside the
    # dropped one found no data and the person had no prior)
    assert abs(np.log(prior.depth / np.median(gt[ids == 1]))) < 0.1


def test_static_person_keeps_parallax_depth():
    cam = _camera(144, 256)
    f, gt, ids = _frame(cam, [(-1.0, 4.5, -0.2), (0.2, 5.5, -0.2)], static_people=(2,))
    eng = GeometricEngine()
    out = eng.predict([f])[0]
    kinds = {p.label: p.kind for p in eng.last_priors[0]}
    assert sorted(kinds.values()) == ["contact", "static"]
    on = ids == 2
    assert np.median(np.abs(np.log(out[on] / gt[on]))) < 0.02


def test_no_floor_no_parallax_still_positive():
    cam = _camera(72, 128)
    f, gt, ids = _frame(cam, [(-1.0, 4.5, -0.2)])
    empty = FrameInputs(
        image=f.image, parallax_depth=np.zeros_like(f.parallax_depth), confidence=np.zeros_like(f.confidence),
        human_mask=f.human_mask, keypoints_img=f.keypoints_img, camera=cam,
    )
    out = GeometricEngine().predict([empty])[0]
    assert np.all(out > 0) and np.all(np.isfinite(out))
    # a frame with a known floor plane passed in (no fit): person still gets the contact depth
    floor = Plane(np.array([0, -1.0, 0]), FLOOR_Y)
    eng = GeometricEngine(floor_plane=floor)
    out = eng.predict([f])[0]
    assert eng.last_priors[0][0].kind == "contact"
    hm = ids > 0
    assert np.median(np.abs(np.log(out[hm] / gt[hm]))) < 0.05


def test_epipolar_consistent_walker_with_wrong_parallax_is_not_static():
    import dataclasses

    cam = _camera(144, 256)
    f, gt, ids = _frame(cam, [(-1.0, 4.5, -0.2)], static_people=(1,))
    # a walker moving along the epipolar lines: C_ep high, but D_pp on them 50% too far
    f = dataclasses.replace(f, human_parallax_depth=f.human_parallax_depth * 1.5)
    eng = GeometricEngine()
    out = eng.predict([f])[0]
    assert eng.last_priors[0][0].kind == "contact"
    hm = ids > 0
    assert np.median(np.abs(np.log(out[hm] / gt[hm]))) < 0.05


def _synth_inputs(clip, indices, offset=3):
    """FrameInputs from the real parallax stage (DIS flow, GT cameras and masks) on a synthetic clip."""
    from mcfx.parallax import SourceView, frame_parallax

    out = []
    for i in indices:
        hm = clip.person_ids[i] > 0
        srcs = [SourceView(j, clip.frames[j], clip.cameras[j]) for j in (i - offset, i + offset)]
        pd = frame_parallax(clip.frames[i], clip.cameras[i], srcs, hm)
        out.append(
            FrameInputs(
                image=clip.frames[i], parallax_depth=pd.depth, confidence=pd.confidence, human_mask=hm,
                keypoints_img=np.zeros(hm.shape, np.int32), camera=clip.cameras[i],
                epipolar_confidence=pd.epipolar_confidence,
                human_parallax_depth=np.where(hm, pd.depth_unmasked, 0).astype(np.float32), index=i,
            )
        )
    return out


@pytest.mark.slow
def test_synthetic_clip_with_walkers_beats_baselines(small_synth_clip):
    """Real D_pp (mcfx.parallax) on the small synthetic clip (two walkers, hand-held camera), 6 frames."""
    clip = small_synth_clip
    assert clip.person_moving.any()
    idx = list(range(3, 21, 3))
    frames = _synth_inputs(clip, idx)
    gts = [clip.depth[i] for i in idx]
    hms = [f.human_mask for f in frames]
    ours = GeometricEngine().predict(frames)
    assert all(o.shape == g.shape and o.dtype == np.float32 and np.all(o > 0) for o, g in zip(ours, gts))
    m = clip_metrics(ours, gts, hms)
    near = clip_metrics(NearestFillEngine().predict(frames), gts, hms)
    inp = clip_metrics(InpaintEngine().predict(frames), gts, hms)
    # measured (seed 0): ours si-hum 0.155 / si-inter 0.150 / si-env 0.058 / RMSE 0.24; baselines 0.58-0.59 /
    # 0.60-0.61 / 0.070-0.075 / 0.84-0.86. Margins: 2.5x better on people, not worse on the environment.
    assert m.si_hum < min(near.si_hum, inp.si_hum) / 2.5
    assert m.si_inter < min(near.si_inter, inp.si_inter) / 2.5
    assert m.si_env <= min(near.si_env, inp.si_env)
    assert m.rmse < 0.5 * min(near.rmse, inp.rmse)


def test_floor_from_points_for_a_whole_clip():
    from mcfx.engines.weight_free import floor_from_points

    rng = np.random.default_rng(1)
    pts = np.c_[rng.uniform(-3, 3, 400), np.full(400, FLOOR_Y), rng.uniform(1, 8, 400)]
    pts = np.concatenate([pts, np.c_[rng.uniform(-3, 3, 300), rng.uniform(-1.5, 1.5, 300), np.full(300, 8.0)]])
    cams = [_camera(72, 128, x=0.1 * i) for i in range(5)] + [None]
    plane = floor_from_points(pts, cams)
    assert plane is not None and plane.distance(np.zeros(3)) == pytest.approx(FLOOR_Y, rel=5e-3)
    assert floor_from_points(pts, [None]) is None


def test_uint8_people_mask_is_accepted():
    import dataclasses

    cam = _camera(72, 128)
    f, gt, ids = _frame(cam, [(-1.0, 4.5, -0.2)])
    f8 = dataclasses.replace(f, human_mask=(f.human_mask * 255).astype(np.uint8))
    a, b = GeometricEngine().predict([f])[0], GeometricEngine().predict([f8])[0]
    np.testing.assert_allclose(a, b, rtol=1e-5)


def _border_error(params: GeometricParams, f_seen: FrameInputs, f_cut: FrameInputs, gt_cut: np.ndarray,
                  person: np.ndarray) -> tuple[GeometricEngine, float]:
    """The engine after predicting [f_seen, f_cut] (f_cut's one person must be a "border" prior) and the
    median log error (signed, + = too far) of f_cut's `person` pixels."""
    eng = GeometricEngine(params)
    out = eng.predict([f_seen, f_cut])
    assert eng.last_priors[1][0].kind == "border"
    return eng, float(np.median(np.log(out[1][person] / gt_cut[person])))


def test_height_of_standing_people_places_people_with_feet_cut_off():
    cam = _camera(144, 256, pitch_deg=0.0)  # level camera: the floor is in view from 4.8 m on
    tall = -0.5  # 2.0 tall: the head is well above the camera (height 1.5), so the head ray is informative
    f_seen, gt_seen, ids_seen = _frame(cam, [(-1.0, 6.0, tall)], seed=1)  # feet visible: gives the height
    f_cut, gt_cut, ids_cut = _frame(cam, [(0.3, 4.0, tall)], seed=2, box=False)  # feet below, head in view
    hm = ids_cut > 0
    errors = {}
    for use in (False, True):
        eng, errors[use] = _border_error(GeometricParams(height_prior=use), f_seen, f_cut, gt_cut, hm)
        errors[use] = abs(errors[use])
        if use:
            assert eng.last_person_height == pytest.approx(2.0, rel=0.05)
    # measured: bottom-row floor bound alone 0.18 too far (log), blended with the height estimate 0.07
    assert errors[True] < 0.6 * errors[False]


def _with_torso_labels(f: FrameInputs, cam: Camera, people) -> FrameInputs:
    """f with shoulder (6/7) and hip (12/13) keypoint labels drawn where those joints of the box people
    (x, z, top_y) project: shoulders 0.18 and hips 0.48 of the way down from the top, on the front face."""
    import dataclasses

    import cv2

    labels = np.zeros(f.human_mask.shape, np.int32)
    for x, z, top in people:
        for share, pair in ((0.18, (6, 7)), (0.48, (12, 13))):
            y = top + share * (FLOOR_Y - top)
            for dx, label in zip((-0.1, 0.1), pair):
                pc = cam.world_to_cam[:3, :3] @ np.array([x + dx, y, z]) + cam.world_to_cam[:3, 3]
                u, v = (cam.K @ pc)[:2] / pc[2]
                cv2.circle(labels, (int(round(u)), int(round(v))), 2, label, -1)
    return dataclasses.replace(f, keypoints_img=np.where(f.human_mask, labels, 0).astype(np.int32))


def test_torso_in_view_places_people_with_feet_cut_off():
    """A person so near that the feet are below the image, the camera at about head height (so the head
    gives no depth), nobody else in the clip: the floor at the bottom row alone puts them too far; the floor
    where their soles are, `leg_ratio` torso lengths (shoulder to hip keypoint rows) below the hips, puts them
    right. The box people's hips are 0.52 of their height above the floor and their shoulders 0.82, a ratio of
    1.73 against the default 2.0 (chosen on generated people, docs/depth_engines.md)."""
    cam = _camera(144, 256, pitch_deg=0.0)
    cut_people = [(0.3, 2.5, -0.2)]
    f_cut, gt_cut, ids_cut = _frame(cam, cut_people, seed=2, box=False)
    f_cut = _with_torso_labels(f_cut, cam, cut_people)
    hm = ids_cut > 0
    errors = {}
    for ratio in (0.0, GeometricParams().leg_ratio):
        eng = GeometricEngine(GeometricParams(leg_ratio=ratio))
        out = eng.predict([f_cut])[0]
        assert eng.last_priors[0][0].kind == "border"
        errors[ratio] = float(np.median(np.log(out[hm] / gt_cut[hm])))
    # measured: the bottom-row floor bound 0.65 too far (log), the soles' floor -0.07
    assert errors[0.0] > 0.3
    assert abs(errors[GeometricParams().leg_ratio]) < 0.1


def test_prepare_fixes_one_floor_and_height_for_every_batch():
    cams = [_camera(72, 128, x=0.15 * i) for i in range(4)]
    frames = [_frame(c, [(-1.0 + 0.3 * i, 4.5, -0.2)], seed=i)[0] for i, c in enumerate(cams)]
    engine = GeometricEngine()
    engine.prepare(frames)
    assert engine.floor_plane is not None
    assert engine.floor_plane.distance(np.zeros(3)) == pytest.approx(FLOOR_Y, rel=0.05)
    floors = []
    for f in frames[:2]:  # two batches of one frame each: both use the clip's floor, not their own fit
        engine.predict([f])
        floors.append(engine.last_floor)
        assert engine.last_person_height == engine.clip_person_height
    assert floors[0] is floors[1] is engine.floor_plane


def _band_p90(out: np.ndarray, gt: np.ndarray, person: np.ndarray, px: float = 7.0) -> float:
    """p90 |log error| on static pixels within px of a true person (the band of bench_people_edges)."""
    import cv2

    near = cv2.distanceTransform((~person).astype(np.uint8), cv2.DIST_L2, cv2.DIST_MASK_PRECISE) <= px
    band = near & ~person
    return float(np.percentile(np.abs(np.log(out[band] / gt[band])), 90))


def test_spilled_people_mask_leaves_no_halo_on_the_background():
    """A people mask that spills 4 px onto the wall and floor (as the detector's do): without moving the
    outline onto the colour edge the spill carries the person's depth (a halo); with it, the band around
    the person has the background's depth."""
    import dataclasses

    import cv2

    from mcfx.people.refine import snap_to_edges

    cam = _camera(144, 256)
    f, gt, ids = _frame(cam, [(-1.0, 4.5, -0.2), (0.4, 5.5, -0.3)], seed=3)
    person = ids > 0
    spill = cv2.dilate(person.astype(np.uint8), cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (9, 9))) > 0
    f = dataclasses.replace(f, human_mask=spill, parallax_depth=np.where(spill, 0, f.parallax_depth),
                            confidence=np.where(spill, 0, f.confidence))
    snapped = snap_to_edges(f.image, spill)
    assert np.count_nonzero(snapped & ~person) < 0.1 * np.count_nonzero(spill & ~person)
    assert np.count_nonzero(person & ~snapped) < 0.02 * np.count_nonzero(person)
    off = GeometricEngine(GeometricParams(snap_inner=0, snap_outer=0)).predict([f])[0]
    on = GeometricEngine().predict([f])[0]
    band_off, band_on = _band_p90(off, gt, person), _band_p90(on, gt, person)
    # measured: 0.63 without (the spill has the person's depth), 0.010 with
    assert band_on < 0.5 * band_off
    assert band_on < 0.05
    # the people keep their own depth
    assert np.median(np.abs(np.log(on[person] / gt[person]))) < 0.05


def test_borrowed_depth_fills_the_ring_around_people_with_what_other_frames_measured():
    """No D_pp within 10 px of the people (as next to walkers): the ring is filled from farther away and
    misses the depth changes there; with other frames' D_pp of the ring (`FrameInputs.borrowed_depth`, 70 %
    of its pixels, 1 % noise) the band has the background's depth, and the people keep theirs."""
    import dataclasses

    from mcfx.parallax import grow_person_mask

    cam = _camera(144, 256)
    f, gt, ids = _frame(cam, [(-1.0, 4.5, -0.2), (0.4, 5.5, -0.3)], seed=3)
    person = ids > 0
    ring = grow_person_mask(person, 10)
    f = dataclasses.replace(f, parallax_depth=np.where(ring, 0, f.parallax_depth),
                            confidence=np.where(ring, 0, f.confidence))
    rng = np.random.default_rng(1)
    lent = ring & ~person & (rng.random(gt.shape) < 0.7)
    borrowed = np.where(lent, gt * np.exp(rng.normal(0, 0.01, gt.shape)), 0).astype(np.float32)
    off = GeometricEngine(GeometricParams(borrow_weight=0.5)).predict([f])[0]  # nothing to borrow
    on = GeometricEngine(GeometricParams(borrow_weight=0.5)).predict([dataclasses.replace(f, borrowed_depth=borrowed)])[0]
    ignored = GeometricEngine(GeometricParams(borrow_weight=0.0)).predict([dataclasses.replace(f, borrowed_depth=borrowed)])[0]
    np.testing.assert_array_equal(ignored, off)
    band_off, band_on = _band_p90(off, gt, person), _band_p90(on, gt, person)
    # measured: 0.058 without, 0.006 with
    assert band_on < 0.3 * band_off
    assert band_on < 0.02
    np.testing.assert_allclose(np.median(np.abs(np.log(on[person] / gt[person]))),
                               np.median(np.abs(np.log(off[person] / gt[person]))), atol=0.002)
