"""A wide, fixed family of generated clips for choosing the camera solver's thresholds.

camera_family() draws rooms of many sizes (5-8 m wide, 5-11 m deep), fields of view of 40-90 degrees, plaster
or mural back walls, adults or children, with and without hand shake and sensor noise, and cameras that only
rotate, stand still, or translate by 0-1.5 m (several in-between travels of 0.05-0.4 m). Members alternate
between a "tune" half (to pick thresholds on) and a "report" half (to report them on), each kind of camera
in both halves. camera_family(pivot_pans=n) appends n "pivot" pans: the phone panned by turning one's body,
so the centre swings round a vertical axis 0.15-0.5 m behind it (a few cm to ~0.35 m of travel), leaving the
other members as they are. pan_and_dolly() gives one room filmed twice: a pure pan and a hand-held dolly.

    from mcfx.synth import camera_family, generate_clip
    for member in camera_family():
        clip = generate_clip(member.config)
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import math

import numpy as np

from mcfx.synth.config import SceneConfig

KINDS = ("rotation", "static", "translating", "pivot")
SPLITS = ("tune", "report")


@dataclass(frozen=True)
class FamilyMember:
    """One clip of the family.

    kind: "rotation" (camera_motion "rotation": the centre never moves, the view pans by rotation_deg),
    "static" (one fixed pose), "translating" (camera_motion "handheld" or "lateral": the centre travels
    travel_m metres, plus a few millimetres of hand shake when jitter > 0; travel_m 0.0 is shake only) or
    "pivot" (camera_motion "rotation" with pivot_m > 0: the view pans by rotation_deg as for "rotation", the
    centre swings on a circle of radius pivot_m round a vertical axis behind it; only with pivot_pans > 0).
    travel_m: the config's camera_travel for translating members; for pivot members the chord the centre
    travels from the first frame to the last, 2 * pivot_m * sin(|rotation_deg| / 2); 0.0 for the others.
    """

    name: str
    config: SceneConfig
    split: str
    kind: str
    travel_m: float


def _kinds(count: int) -> list[str]:
    n_rot = max(2, round(count / 6))
    n_static = max(2, round(count / 12))
    return ["rotation"] * n_rot + ["static"] * n_static + ["translating"] * (count - n_rot - n_static)


def _travels(n: int, rng: np.random.Generator) -> list[float]:
    """n camera travels (metres): one 0.0 (shake only) when n >= 8, about a fifth in-between (0.05-0.4 m,
    spread evenly over that range), the rest 0.5-1.5 m."""
    n_zero = 1 if n >= 8 else 0
    n_mid = max(2, round(n * 5 / 27))
    n_big = n - n_zero - n_mid
    mid = [float(rng.uniform(lo, hi)) for lo, hi in zip(np.linspace(0.05, 0.4, n_mid + 1)[:-1],
                                                         np.linspace(0.05, 0.4, n_mid + 1)[1:])]
    big = [float(rng.uniform(lo, hi)) for lo, hi in zip(np.linspace(0.5, 1.5, n_big + 1)[:-1],
                                                         np.linspace(0.5, 1.5, n_big + 1)[1:])]
    return [0.0] * n_zero + mid + big


def _scene_draws(rng: np.random.Generator) -> dict:
    """A member's room, lens, back wall, people and noise (the same draws, in the same order, for every kind)."""
    return dict(
        room_width=round(float(rng.uniform(5.0, 8.0)), 2), room_depth=round(float(rng.uniform(5.0, 11.0)), 2),
        fov_deg=round(float(rng.uniform(40.0, 90.0)), 1),
        back_wall="mural" if rng.uniform() < 1 / 3 else "plaster",
        n_people=int(rng.integers(1, 4)), static_people=int(rng.integers(0, 2)),
        person_scale=round(float(rng.uniform(0.6, 1.15)), 2),
        noise=round(float(rng.uniform(0.0, 3.0)), 1))


def pivot_travel(pivot_m: float, rotation_deg: float) -> float:
    """Metres the centre of a "rotation" clip with this pivot travels from the first frame to the last (chord)."""
    return 2.0 * pivot_m * math.sin(math.radians(abs(rotation_deg)) / 2)


def camera_family(count: int = 36, base_seed: int = 1000, *, pivot_pans: int = 0) -> list[FamilyMember]:
    """``count`` (>= 8) clip configs of 60 frames, 512x288 at 30 fps, then ``pivot_pans`` "pivot" members;
    the same list for the same arguments.

    About 1/6 pure rotations (rotation_deg 10-40), 1/12 static cameras and the rest hand-held or lateral
    travel (camera_travel 0.0-1.5 m: one 0.0, about a fifth 0.05-0.4 m, the rest 0.5-1.5 m). Per member:
    room 5-8 m x 5-11 m, fov 40-90 degrees, back wall plaster or (about 1/3) mural, 1-3 walking and 0-1
    frozen people, person_scale 0.6-1.15, hand shake on (jitter 1) or (about 1/3) off, noise 0-3 levels.
    Splits alternate within each kind (translating members in order of travel), so "tune" and "report"
    each hold about half of every kind and of the travel range. Member seeds are base_seed + index.

    pivot_pans > 0 appends that many members of kind "pivot" (indices count..count + pivot_pans - 1): pans
    of rotation_deg 15-40 about a vertical axis pivot_m behind the camera, pivot_m spread evenly over
    0.15-0.5 m (one draw in each of pivot_pans equal bins), listed in order of pivot_m with splits
    alternating (the first in the split after the last kind above), rooms, lenses, walls, people, shake and
    noise drawn as for the other members. They come from random streams of their own, so the first
    ``count`` members are the same whatever pivot_pans is.
    """
    if count < 8:
        raise ValueError("camera_family needs count >= 8 (two of each kind in each split)")
    if int(pivot_pans) != pivot_pans or pivot_pans < 0:
        raise ValueError(f"pivot_pans must be a whole number >= 0, got {pivot_pans!r}")
    rng = np.random.default_rng([base_seed, 77])
    kinds = _kinds(count)
    kinds = [kinds[i] for i in rng.permutation(count)]
    travel_list = _travels(kinds.count("translating"), rng)
    travel_list = [travel_list[i] for i in rng.permutation(len(travel_list))]
    travel_iter = iter(travel_list)
    draws = []
    for i, kind in enumerate(kinds):
        travel = next(travel_iter) if kind == "translating" else 0.0
        jitter = 0.0 if rng.uniform() < 1 / 3 else 1.0
        d = dict(n_frames=60, width=512, height=288, fps=30.0, seed=base_seed + i, **_scene_draws(rng))
        motion_draw = rng.uniform()
        rotation_deg = round(float(rng.uniform(10.0, 40.0)), 1)
        if kind == "rotation":
            d.update(camera_motion="rotation", camera_travel=0.0, rotation_deg=rotation_deg, jitter=jitter)
        elif kind == "static":
            d.update(camera_motion="static", camera_travel=0.0, jitter=0.0)
        else:
            d.update(camera_motion="handheld" if motion_draw < 0.5 else "lateral", camera_travel=round(travel, 2),
                     jitter=1.0 if travel == 0.0 else jitter)  # travel 0 without shake would be a static camera
        draws.append((kind, SceneConfig(**d)))
    # splits: alternate within each kind; the kinds start on alternating halves so the halves come out even
    split = [""] * count
    start = 0
    for kind in KINDS:
        idx = [i for i, (k, _) in enumerate(draws) if k == kind]
        idx.sort(key=lambda i: (draws[i][1].camera_travel, i))
        for j, i in enumerate(idx):
            split[i] = SPLITS[(j + start) % 2]
        start += len(idx)
    members = []
    for i, (kind, cfg) in enumerate(draws):
        travel_m = float(cfg.camera_travel) if kind == "translating" else 0.0
        if kind == "translating":
            motion = f"{cfg.camera_motion}-{travel_m:.2f}m"
        elif kind == "rotation":
            motion = f"rotation-{cfg.rotation_deg:g}deg"
        else:
            motion = "static"
        name = f"fam{i:02d}-{motion}-{cfg.back_wall}-{cfg.room_width:g}x{cfg.room_depth:g}m"
        members.append(FamilyMember(name=name, config=cfg, split=split[i], kind=kind, travel_m=travel_m))
    members.extend(_pivot_members(pivot_pans, count, base_seed, start))
    return members


def _pivot_members(n: int, first: int, base_seed: int, start: int) -> list[FamilyMember]:
    """The n "pivot" members, indices first..first + n - 1; ``start`` picks the first one's split."""
    if n == 0:
        return []
    pivot_rng = np.random.default_rng([base_seed, 78])  # pivots and pan angles
    room_rng = np.random.default_rng([base_seed, 79])  # rooms, people, shake, noise
    edges = np.linspace(0.15, 0.5, n + 1)
    pivots = [round(float(pivot_rng.uniform(lo, hi)), 2) for lo, hi in zip(edges[:-1], edges[1:])]
    members = []
    for j, pivot in enumerate(pivots):
        i = first + j
        rotation_deg = round(float(pivot_rng.uniform(15.0, 40.0)), 1)
        jitter = 0.0 if room_rng.uniform() < 1 / 3 else 1.0
        cfg = SceneConfig(n_frames=60, width=512, height=288, fps=30.0, seed=base_seed + i, **_scene_draws(room_rng),
                          camera_motion="rotation", camera_travel=0.0, rotation_deg=rotation_deg, jitter=jitter,
                          pivot_m=pivot)
        name = (f"fam{i:02d}-pivot-{pivot:.2f}m-{rotation_deg:g}deg-{cfg.back_wall}-"
                f"{cfg.room_width:g}x{cfg.room_depth:g}m")
        members.append(FamilyMember(name=name, config=cfg, split=SPLITS[(j + start) % 2], kind="pivot",
                                    travel_m=pivot_travel(pivot, rotation_deg)))
    return members


def pan_and_dolly(seed: int = 0, **overrides) -> tuple[SceneConfig, SceneConfig]:
    """One room, people and hand shake filmed twice: a pure pan ("rotation", the centre fixed) and a
    hand-held dolly ("handheld", 1.2 m of sideways travel looking at the room centre). Small enough for
    tests: 40 frames of 256x144. The pan turns the camera by the dolly's change of viewing direction
    (yaw from the first to the last frame), the same way round, so both sweep about the same views.
    ``overrides`` (any SceneConfig field, e.g. back_wall="mural") apply to both. Returns (pan, dolly)."""
    from mcfx.synth.scene import build_scene

    def yaw_change(cfg: SceneConfig) -> float:
        f = build_scene(replace(cfg, n_people=0, static_people=0)).world_to_cam[[0, -1], 2, :3]  # optical axes
        yaw = np.degrees(np.arctan2(f[:, 0], f[:, 2]))
        return float(yaw[1] - yaw[0])

    base = dict(n_frames=40, width=256, height=144, seed=seed, n_people=2, static_people=0, jitter=1.0)
    base.update(overrides)
    dolly = SceneConfig(**{**base, "camera_motion": "handheld", "camera_travel": 1.2})
    sweep = round(yaw_change(dolly), 1)
    pan = SceneConfig(**{**base, "camera_motion": "rotation", "camera_travel": 0.0, "rotation_deg": abs(sweep)})
    if np.sign(yaw_change(pan)) != np.sign(sweep):  # the pan's direction is drawn at random: turn it round
        pan = replace(pan, rotation_deg=-abs(sweep))
    return pan, dolly


def still_family(count: int = 12, base_seed: int = 3000) -> list[FamilyMember]:
    """Clips whose camera never moves its centre, for the cameras and depth of pans and tripod shots
    (`mcfx.rotation_solve`, `mcfx.engines.layered`): 60 frames of 512x288, two thirds pans ("rotation",
    pan angles spread evenly over 2-45 degrees, either way round, hand shake on or off) and one third static
    cameras; rooms, lenses, walls, people (1-3 walkers, 0-1 frozen, 0.6-1.15 x adult height) and noise
    drawn as for `camera_family`. Splits alternate within each kind, so "tune" and "report" each hold
    about half of the pans (and of the angle range) and of the static cameras."""
    if count < 4:
        raise ValueError("still_family needs count >= 4 (two of each kind in each split)")
    rng = np.random.default_rng([base_seed, 91])
    n_static = max(2, count // 3)
    n_pan = count - n_static
    edges = np.linspace(2.0, 45.0, n_pan + 1)
    angles = [round(float(rng.uniform(lo, hi)) * (1 if rng.uniform() < 0.5 else -1), 1)
              for lo, hi in zip(edges[:-1], edges[1:])]
    kinds = ["rotation"] * n_pan + ["static"] * n_static
    members = []
    for i, kind in enumerate(kinds):
        d = dict(n_frames=60, width=512, height=288, fps=30.0, seed=base_seed + i, **_scene_draws(rng))
        if kind == "rotation":
            jitter = 0.0 if rng.uniform() < 1 / 3 else 1.0
            d.update(camera_motion="rotation", camera_travel=0.0, rotation_deg=angles[i], jitter=jitter)
            motion = f"rotation-{angles[i]:g}deg"
            split = SPLITS[i % 2]
        else:
            d.update(camera_motion="static", camera_travel=0.0, jitter=0.0)
            motion = "static"
            split = SPLITS[(i - n_pan + n_pan % 2) % 2]
        cfg = SceneConfig(**d)
        name = f"still{i:02d}-{motion}-{cfg.back_wall}-{cfg.room_width:g}x{cfg.room_depth:g}m-fov{cfg.fov_deg:g}"
        members.append(FamilyMember(name=name, config=cfg, split=split, kind=kind, travel_m=0.0))
    return members


def people_family(count: int = 10, base_seed: int = 5000) -> list[FamilyMember]:
    """Hand-held clips with 2-4 people for measuring people masks and the depth at their edges (issue 12,
    `benchmarks/bench_people_edges.py`): 60 frames of 512x288 at 30 fps, camera_motion "handheld" with hand
    shake and camera_travel spread evenly over 0.6-1.5 m (enough parallax for the camera solve).

    People: 2, 3 and 4 in all, in turn (member i has 2 + i % 3), of whom one is frozen (static_people 1) in
    members with i % 4 in (1, 2) and the rest walk (n_people 1-4; at most 4 people in all); person_scale
    spread evenly over 0.6-1.15 (one draw in each of ``count`` equal bins), the even bins to the "tune" half,
    the odd ones to "report", each shuffled within its half. Per member: room 5-8 m wide x 5.5-11 m deep,
    fov 45-80 degrees, back wall plaster or (about 1/3) mural, contact shadows on about half, one low
    foreground object (hiding feet and legs) on about 1/3, sensor noise 0-3 levels. Splits alternate
    ("tune", "report", "tune", ...), so with count >= 6 each half holds 2, 3 and 4 people and with count >= 7
    frozen people. Member seeds are base_seed + index; the same list for the same arguments.
    """
    if count < 6:
        raise ValueError("people_family needs count >= 6 (2, 3 and 4 people in each split)")
    rng = np.random.default_rng([base_seed, 12])
    edges = np.linspace(0.6, 1.15, count + 1)
    scale_bins = [round(float(rng.uniform(lo, hi)), 2) for lo, hi in zip(edges[:-1], edges[1:])]
    halves = {s: [scale_bins[b] for b in range(h, count, 2)] for h, s in enumerate(SPLITS)}
    for s in SPLITS:
        halves[s] = [halves[s][j] for j in rng.permutation(len(halves[s]))]
    edges = np.linspace(0.6, 1.5, count + 1)
    travels = [round(float(rng.uniform(lo, hi)), 2) for lo, hi in zip(edges[:-1], edges[1:])]
    travels = [travels[j] for j in rng.permutation(count)]
    members = []
    for i in range(count):
        split = SPLITS[i % 2]
        total = 2 + i % 3
        frozen = 1 if i % 4 in (1, 2) else 0
        scale = halves[split][i // 2]
        cfg = SceneConfig(
            n_frames=60, width=512, height=288, fps=30.0, seed=base_seed + i,
            room_width=round(float(rng.uniform(5.0, 8.0)), 2), room_depth=round(float(rng.uniform(5.5, 11.0)), 2),
            fov_deg=round(float(rng.uniform(45.0, 80.0)), 1),
            back_wall="mural" if rng.uniform() < 1 / 3 else "plaster",
            n_people=total - frozen, static_people=frozen, person_scale=scale,
            shadows=bool(rng.uniform() < 0.5), foreground_objects=int(rng.uniform() < 1 / 3),
            noise=round(float(rng.uniform(0.0, 3.0)), 1),
            camera_motion="handheld", camera_travel=travels[i], jitter=1.0)
        extras = ("-shadows" if cfg.shadows else "") + ("-fg" if cfg.foreground_objects else "")
        name = (f"ppl{i:02d}-{total}people-{cfg.n_people}walk{frozen}frozen-x{scale:.2f}-"
                f"handheld-{cfg.camera_travel:.2f}m-fov{cfg.fov_deg:g}{extras}")
        members.append(FamilyMember(name=name, config=cfg, split=split, kind="translating",
                                    travel_m=float(cfg.camera_travel)))
    return members
