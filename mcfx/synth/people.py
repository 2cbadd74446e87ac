"""Articulated people: an 18-joint COCO/OpenPose skeleton with a walking gait, and its body-part meshes.

World frame: metres, y up, floor at y = 0. A person's local frame has x to their left, y up, z forward
(their heading). Body parts are capsules/ellipsoids/boxes hung between joints; each part's texture
coordinates live in the part's own frame, so clothing patterns move with the limb.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mcfx.people.keypoints import JOINT_NAMES as KEYPOINT_JOINT_NAMES
from mcfx.synth import mesh

# the same 18 COCO/OpenPose joint names, in the same order, as the people stage (one convention)
JOINT_NAMES = list(KEYPOINT_JOINT_NAMES)
J = {name: i for i, name in enumerate(JOINT_NAMES)}


@dataclass(frozen=True)
class PersonSpec:
    """One person's body, clothes and motion. A walker starts at start_xz (floor x, z) and walks along
    dir_xz at ``speed``, bouncing off the sides of ``bounds`` (xmin, xmax, zmin, zmax) like a billiard
    ball, so they never leave their lane; a frozen person stands at start_xz facing heading0."""

    height: float
    shirt: tuple[float, float, float]
    trousers: tuple[float, float, float]
    skin: tuple[float, float, float]
    hair: tuple[float, float, float]
    shoes: tuple[float, float, float]
    seed: int
    moving: bool
    speed: float          # m/s (0 for frozen)
    start_xz: np.ndarray  # (2,)
    dir_xz: np.ndarray    # (2,) unit
    bounds: tuple[float, float, float, float]
    heading0: float       # yaw (radians, 0 = facing +z) of a frozen person
    phase0: float         # gait phase offset (radians); a frozen person keeps this pose
    pid: int              # 1-based person id


def _fold(x: float, lo: float, hi: float) -> float:
    """Reflect x into [lo, hi] (triangle wave)."""
    w = hi - lo
    if w <= 0:
        return lo
    r = (x - lo) % (2 * w)
    return lo + (r if r <= w else 2 * w - r)


def _floor_point(spec: PersonSpec, dist: float) -> np.ndarray:
    p = spec.start_xz + spec.dir_xz * dist
    x0, x1, z0, z1 = spec.bounds
    return np.array([_fold(p[0], x0, x1), _fold(p[1], z0, z1)])


def _path_point(spec: PersonSpec, dist: float) -> tuple[np.ndarray, np.ndarray]:
    """Floor point (2,) and unit facing direction (2,) after walking ``dist`` metres. The facing is the
    chord over +-0.3 m of path, so turns at a lane boundary take about half a metre instead of one frame."""
    if not spec.moving:
        return spec.start_xz.copy(), np.array([np.sin(spec.heading0), np.cos(spec.heading0)])
    pt = _floor_point(spec, dist)
    d = _floor_point(spec, dist + 0.3) - _floor_point(spec, dist - 0.3)
    if np.linalg.norm(d) < 1e-3:  # exact reversal: keep the direction we came from
        d = pt - _floor_point(spec, dist - 0.6)
    return pt, d / np.linalg.norm(d)


def _leg(hip: np.ndarray, flex: float, knee_flex: float, thigh: float, shin: float):
    """Knee and ankle in the person frame for a hip flexion (forward positive) and knee flexion (radians)."""
    knee = hip + thigh * np.array([0.0, -np.cos(flex), np.sin(flex)])
    a = flex - knee_flex
    ankle = knee + shin * np.array([0.0, -np.cos(a), np.sin(a)])
    return knee, ankle


def _arm(shoulder: np.ndarray, flex: float, elbow_flex: float, upper: float, fore: float, side: float):
    """Elbow and wrist; ``side`` = +1 for the left arm, -1 for the right (slight abduction outward)."""
    abd = 0.08
    d1 = np.array([side * np.sin(abd), -np.cos(flex) * np.cos(abd), np.sin(flex) * np.cos(abd)])
    elbow = shoulder + upper * d1
    a = flex + elbow_flex
    d2 = np.array([side * np.sin(abd) * 0.5, -np.cos(a), np.sin(a)])
    wrist = elbow + fore * d2 / np.linalg.norm(d2)
    return elbow, wrist


def pose(spec: PersonSpec, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Skeleton at time t (seconds). Returns joints (18, 3) world, the person frame rotation R (3, 3)
    (columns: left, up, forward) and extra points used for meshes: (head centre, pelvis centre,
    left toe, right toe) as (4, 3) world."""
    s = spec.height / 1.75
    dist = spec.speed * t if spec.moving else 0.0
    xz, d = _path_point(spec, dist)
    fwd = np.array([d[0], 0.0, d[1]])
    up = np.array([0.0, 1.0, 0.0])
    left = np.cross(up, fwd)
    R = np.stack([left, up, fwd], axis=1)

    cycle = 0.82 * spec.height  # metres walked per gait cycle (two steps)
    phi = spec.phase0 + 2 * np.pi * dist / cycle
    amp = 1.0 if spec.moving else 0.55  # frozen people hold a milder mid-stride pose
    hip_amp, knee_amp, arm_amp = np.radians(24) * amp, np.radians(55) * amp, np.radians(22) * amp
    thigh, shin = 0.44 * s, 0.43 * s
    hip_h, hip_w = 0.935 * s, 0.09 * s

    fr, fl = hip_amp * np.sin(phi), hip_amp * np.sin(phi + np.pi)
    kr = np.radians(4) + knee_amp * max(0.0, np.cos(phi)) ** 1.5
    kl = np.radians(4) + knee_amp * max(0.0, np.cos(phi + np.pi)) ** 1.5
    # Pelvis height from the leg geometry: the lower ankle sits at ankle height above the floor.
    rhip0, lhip0 = np.array([-hip_w, 0.0, 0.0]), np.array([hip_w, 0.0, 0.0])
    rk, ra = _leg(rhip0, fr, kr, thigh, shin)
    lk, la = _leg(lhip0, fl, kl, thigh, shin)
    ankle_h = 0.075 * s
    pelvis_y = ankle_h - min(ra[1], la[1])
    pelvis_y = min(pelvis_y, hip_h)
    off = np.array([0.0, pelvis_y, 0.0])
    rhip, lhip, rk, ra, lk, la = (p + off for p in (rhip0, lhip0, rk, ra, lk, la))

    lean = np.radians(4) * (1.0 if spec.moving else 0.3)
    spine = np.array([0.0, np.cos(lean), np.sin(lean)])
    neck = off + 0.53 * s * spine
    sh_w = 0.19 * s
    rsh, lsh = neck + np.array([-sh_w, -0.035 * s, 0.0]), neck + np.array([sh_w, -0.035 * s, 0.0])
    ar, al = -arm_amp * np.sin(phi), arm_amp * np.sin(phi)
    er = np.radians(12) + np.radians(25) * amp * max(0.0, np.sin(-phi))
    el = np.radians(12) + np.radians(25) * amp * max(0.0, np.sin(phi))
    re, rw = _arm(rsh, ar, er, 0.30 * s, 0.27 * s, -1.0)
    le, lw = _arm(lsh, al, el, 0.30 * s, 0.27 * s, 1.0)
    head = neck + spine * 0.16 * s + np.array([0.0, 0.0, 0.015 * s])
    # face points sit just under the head's surface (ellipsoid radii 0.085, 0.11, 0.1; the nose has its own
    # small blob), so a visible face joint is drawn on its own person
    nose = head + np.array([0.0, -0.015 * s, 0.1 * s])
    reye, leye = head + np.array([-0.032 * s, 0.025 * s, 0.08 * s]), head + np.array([0.032 * s, 0.025 * s, 0.08 * s])
    rear, lear = head + np.array([-0.078 * s, 0.0, 0.0]), head + np.array([0.078 * s, 0.0, 0.0])

    local = np.zeros((18, 3))
    for name, p in [("nose", nose), ("neck", neck), ("right_shoulder", rsh), ("right_elbow", re), ("right_wrist", rw),
                    ("left_shoulder", lsh), ("left_elbow", le), ("left_wrist", lw), ("right_hip", rhip),
                    ("right_knee", rk), ("right_ankle", ra), ("left_hip", lhip), ("left_knee", lk),
                    ("left_ankle", la), ("right_eye", reye), ("left_eye", leye), ("right_ear", rear),
                    ("left_ear", lear)]:
        local[J[name]] = p
    pelvis = off + np.array([0.0, 0.03 * s, 0.0])
    toe_r, toe_l = ra + np.array([0.0, 0.0, 0.16 * s]), la + np.array([0.0, 0.0, 0.16 * s])
    extra = np.stack([head, pelvis, toe_l, toe_r])
    origin = np.array([xz[0], 0.0, xz[1]])
    return local @ R.T + origin, R, extra @ R.T + origin


def person_mesh(spec: PersonSpec, t: float) -> tuple[np.ndarray, np.ndarray]:
    """Vertices (V, 15) float32 of the person at time t, and the joints (18, 3) world."""
    joints, R, extra = pose(spec, t)
    s = spec.height / 1.75
    left = R[:, 0]
    parts: list[np.ndarray] = []
    k = [0]

    def limb(a, b, radius, color, style, sx=1.0, sz=1.0):
        v = b - a
        L = float(np.linalg.norm(v))
        pos, nrm = mesh.capsule_local(radius, L, sx, sz, segments=14, cap_rings=4)
        Rl = mesh.frame_from_axis(v, left)
        wp, wn = mesh.place(pos, nrm, Rl, a)
        k[0] += 1
        parts.append(mesh.pack(wp, wn, pos, color, spec.seed * 31 + k[0], style, spec.pid))

    def blob(c, radii, color, style, Rb=R):
        pos, nrm = mesh.capsule_local(1.0, 0.0, radii[0], radii[2], segments=16, cap_rings=6)
        pos = pos * [1.0, radii[1], 1.0]
        nrm = nrm / [1.0, radii[1], 1.0]
        nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
        wp, wn = mesh.place(pos, nrm, Rb, c)
        k[0] += 1
        parts.append(mesh.pack(wp, wn, pos, color, spec.seed * 31 + k[0], style, spec.pid))

    def foot(ankle, color):
        size = np.array([0.095, 0.07, 0.25]) * s
        pos, nrm = mesh.box_local(size)
        c = ankle + R @ np.array([0.0, -0.035 * s, 0.06 * s])
        c[1] = max(c[1], size[1] / 2 + 0.004)  # soles never sink into the floor
        wp, wn = mesh.place(pos, nrm, R, c)
        k[0] += 1
        parts.append(mesh.pack(wp, wn, pos, color, spec.seed * 31 + k[0], mesh.STYLE_GENERIC, spec.pid))

    g = lambda name: joints[J[name]]  # noqa: E731
    head, pelvis = extra[0], extra[1]
    neck = g("neck")
    cloth, skin = mesh.STYLE_CLOTH, mesh.STYLE_SKIN
    # torso: elliptic capsule from the pelvis to just under the neck, hips in trouser colour
    spine = (neck - pelvis) / np.linalg.norm(neck - pelvis)
    limb(pelvis + spine * 0.12 * s, neck - spine * 0.15 * s, 0.17 * s, spec.shirt, cloth, sx=1.0, sz=0.62)
    limb(pelvis - R @ [0.06 * s, 0, 0], pelvis + R @ [0.06 * s, 0, 0], 0.125 * s, spec.trousers, cloth, sx=1.0, sz=0.85)
    limb(neck, head - R @ [0, 0.06 * s, 0], 0.05 * s, spec.skin, skin)
    blob(head, (0.085 * s, 0.11 * s, 0.1 * s), spec.skin, skin)
    blob(g("nose"), (0.016 * s, 0.024 * s, 0.018 * s), spec.skin, skin)
    blob(head + R @ [0, 0.035 * s, -0.018 * s], (0.088 * s, 0.09 * s, 0.1 * s), spec.hair, mesh.STYLE_HAIR)
    for side in ("right", "left"):
        sh, el, wr = g(f"{side}_shoulder"), g(f"{side}_elbow"), g(f"{side}_wrist")
        limb(sh, el, 0.05 * s, spec.shirt, cloth)
        limb(el, wr, 0.042 * s, spec.skin, skin)
        blob(wr + (wr - el) / np.linalg.norm(wr - el) * 0.05 * s, (0.04 * s, 0.055 * s, 0.03 * s), spec.skin, skin)
        hp, kn, an = g(f"{side}_hip"), g(f"{side}_knee"), g(f"{side}_ankle")
        limb(hp, kn, 0.075 * s, spec.trousers, cloth)
        limb(kn, an, 0.056 * s, spec.trousers, cloth)
        foot(an, spec.shoes)
    return np.concatenate(parts), joints
