"""Scene layout from a SceneConfig: the room, its furniture, the people and the camera path.

World frame: metres, y up, floor at y = 0. The room spans x in [-W/2, W/2], z in [0, D]; the camera
stands near z = 0.5 looking into the room (+z); people walk in a free corridor across the middle of the
room (z about 3.0-4.9 m; scaled with the depth when SceneConfig.room_depth is given), furniture stands
along the back and side walls, so nobody walks through it. Three independent random streams (room, people,
camera) make e.g. adding a person leave the room as it was; later options (foreground objects, the mural)
draw from streams of their own, so a config that does not use them gives the clip it always gave.
"""

from __future__ import annotations

import colorsys
from dataclasses import dataclass, field

import numpy as np

from mcfx.synth import mesh
from mcfx.synth.config import SceneConfig
from mcfx.synth.people import PersonSpec, person_mesh

CORRIDOR_Z = (3.0, 4.9)  # of the randomly sized rooms; a given room_depth scales it (see depth_scale)
MEAN_ROOM_DEPTH = 6.35  # mean of the random depth draw (6.1-6.6 m)


def depth_scale(cfg: SceneConfig) -> float:
    """Factor applied to the layout's z positions (corridor, rug, look-at point, foreground objects): 1.0
    for the randomly sized rooms, room_depth / MEAN_ROOM_DEPTH when the depth is given."""
    return 1.0 if cfg.room_depth is None else float(cfg.room_depth) / MEAN_ROOM_DEPTH


def corridor_z(cfg: SceneConfig) -> tuple[float, float]:
    """(z_min, z_max) of the free corridor the people walk in, for this config's room."""
    k = depth_scale(cfg)
    return CORRIDOR_Z if k == 1.0 else (CORRIDOR_Z[0] * k, CORRIDOR_Z[1] * k)


@dataclass(frozen=True)
class Box:
    """An axis-aligned furniture box (world): centre (3,), size (3,)."""

    center: np.ndarray
    size: np.ndarray

    def corners(self) -> np.ndarray:
        """(8, 3) world corners."""
        s = np.array([[x, y, z] for x in (-0.5, 0.5) for y in (-0.5, 0.5) for z in (-0.5, 0.5)])
        return self.center + s * self.size


@dataclass
class Scene:
    """Everything needed to render any frame. static_vertices: (V, 15) float32; K: (3, 3);
    world_to_cam: (N, 4, 4); people: list of PersonSpec; boxes: furniture boxes (for tests)."""

    config: SceneConfig
    static_vertices: np.ndarray
    K: np.ndarray
    world_to_cam: np.ndarray
    people: list[PersonSpec]
    boxes: list[Box] = field(default_factory=list)
    room: tuple[float, float, float] = (0.0, 0.0, 0.0)  # width, depth, height
    corridor: tuple[float, float] = CORRIDOR_Z  # z range the people walk in

    def people_vertices(self, frame_index: int) -> tuple[np.ndarray, np.ndarray]:
        """People mesh (V, 15) at a frame and joints (P, 18, 3) world."""
        t = frame_index / self.config.fps
        verts, joints = [], []
        for spec in self.people:
            v, j = person_mesh(spec, t)
            verts.append(v)
            joints.append(j)
        if not verts:
            return np.zeros((0, mesh.VERTEX_FLOATS), np.float32), np.zeros((0, 18, 3))
        return np.concatenate(verts), np.stack(joints)


def intrinsics(width: int, height: int, fov_deg: float) -> np.ndarray:
    """(3, 3) pinhole K with square pixels, horizontal field of view fov_deg, principal point at the centre."""
    f = (width / 2) / np.tan(np.radians(fov_deg) / 2)
    return np.array([[f, 0.0, (width - 1) / 2], [0.0, f, (height - 1) / 2], [0.0, 0.0, 1.0]])


class _Builder:
    def __init__(self, rng: np.random.Generator):
        self.rng = rng
        self.parts: list[np.ndarray] = []
        self.boxes: list[Box] = []
        self.n = 0

    def box(self, center, size, color, style, record=True):
        center, size = np.asarray(center, float), np.asarray(size, float)
        pos, nrm = mesh.box_local(size)
        self.n += 1
        # texcoords: local metres plus a random offset, so two equal boxes do not look alike
        tex = pos + self.rng.uniform(-50, 50, 3)
        self.parts.append(mesh.pack(pos + center, nrm, tex, color, 1000 + self.n, style))
        if record:
            self.boxes.append(Box(center, size))

    def capsule(self, base, radius, length, color, style):
        pos, nrm = mesh.capsule_local(radius, length, segments=20, cap_rings=6)
        self.n += 1
        self.parts.append(mesh.pack(pos + np.asarray(base, float), nrm, pos, color, 1000 + self.n, style))


def _colour(rng, sat=(0.3, 0.8), val=(0.45, 0.9), hue=None):
    h = rng.uniform() if hue is None else hue
    return colorsys.hsv_to_rgb(h, rng.uniform(*sat), rng.uniform(*val))


def _furniture_item(b: _Builder, kind: str, x0: float, x1: float, depth: float, along_x: bool, wall: float,
                    inward: float):
    """Place one furniture item against a wall. Along the wall it spans [x0, x1]; it reaches ``depth``
    into the room from the wall coordinate ``wall`` in direction ``inward`` (+1/-1)."""
    rng = b.rng

    def put(a0, a1, d0, d1, y0, y1, color, style, record=True):
        # a: along the wall, d: distance from the wall
        wa = (a0 + a1) / 2
        wd = wall + inward * (d0 + d1) / 2
        size_a, size_d = a1 - a0, d1 - d0
        if along_x:
            b.box([wa, (y0 + y1) / 2, wd], [size_a, y1 - y0, size_d], color, style, record)
        else:
            b.box([wd, (y0 + y1) / 2, wa], [size_d, y1 - y0, size_a], color, style, record)

    if kind == "sofa":
        c = _colour(rng, (0.3, 0.7), (0.35, 0.75))
        put(x0, x1, 0.02, depth, 0.0, 0.42, c, mesh.STYLE_CLOTH)
        put(x0, x1, 0.02, 0.24, 0.42, 0.88, c, mesh.STYLE_CLOTH)
        put(x0, x0 + 0.2, 0.24, depth, 0.42, 0.62, c, mesh.STYLE_CLOTH)
        put(x1 - 0.2, x1, 0.24, depth, 0.42, 0.62, c, mesh.STYLE_CLOTH)
        for k in range(int(rng.integers(1, 4))):  # cushions
            a = rng.uniform(x0 + 0.3, x1 - 0.7)
            put(a, a + 0.4, 0.25, 0.4, 0.42, 0.8, _colour(rng), mesh.STYLE_CLOTH, record=False)
    elif kind == "shelf":
        h = rng.uniform(1.6, 2.1)
        c = _colour(rng, (0.2, 0.6), (0.3, 0.7), hue=rng.uniform(0.05, 0.12))
        put(x0, x0 + 0.03, 0.02, depth, 0.0, h, c, mesh.STYLE_WOOD)
        put(x1 - 0.03, x1, 0.02, depth, 0.0, h, c, mesh.STYLE_WOOD)
        put(x0, x1, 0.0, 0.02, 0.0, h, c, mesh.STYLE_WOOD)
        n_boards = int(rng.integers(3, 6))
        for k in range(n_boards + 1):
            y = k * (h - 0.03) / n_boards
            put(x0 + 0.03, x1 - 0.03, 0.02, depth, y, y + 0.03, c, mesh.STYLE_WOOD)
            if k < n_boards:  # books / boxes on the board
                a = x0 + 0.05
                while a < x1 - 0.15:
                    w = rng.uniform(0.04, 0.25)
                    if rng.uniform() < 0.75 and a + w < x1 - 0.05:
                        top = y + 0.03 + rng.uniform(0.12, min(0.32, (h - 0.03) / n_boards - 0.03))
                        put(a, a + w, 0.04, depth - rng.uniform(0.02, 0.1), y + 0.03, top, _colour(rng),
                            mesh.STYLE_GENERIC, record=False)
                    a += w + rng.uniform(0.0, 0.06)
    elif kind == "table":
        c = _colour(rng, (0.2, 0.6), (0.3, 0.7), hue=rng.uniform(0.04, 0.14))
        h = rng.uniform(0.7, 0.78)
        put(x0, x1, 0.05, depth, h - 0.04, h, c, mesh.STYLE_WOOD)
        for a, d in ((x0 + 0.05, 0.1), (x1 - 0.1, 0.1), (x0 + 0.05, depth - 0.05), (x1 - 0.1, depth - 0.05)):
            put(a, a + 0.05, d - 0.05, d, 0.0, h - 0.04, c, mesh.STYLE_WOOD)
        for k in range(int(rng.integers(1, 4))):  # things on the table
            w, dd, hh = rng.uniform(0.1, 0.35), rng.uniform(0.1, 0.3), rng.uniform(0.05, 0.3)
            a = rng.uniform(x0 + 0.05, max(x0 + 0.06, x1 - w - 0.05))
            d = rng.uniform(0.1, max(0.11, depth - dd - 0.05))
            put(a, a + w, d, d + dd, h, h + hh, _colour(rng), mesh.STYLE_GENERIC, record=False)
    elif kind == "cabinet":
        c = _colour(rng, (0.1, 0.6), (0.4, 0.85))
        h = rng.uniform(0.7, 1.1)
        put(x0, x1, 0.02, depth, 0.0, h, c, mesh.STYLE_GENERIC)
        put(x0 - 0.02, x1 + 0.02, 0.0, depth + 0.02, h, h + 0.03, _colour(rng, val=(0.2, 0.5)), mesh.STYLE_WOOD)
    else:  # a stack of boxes
        y = 0.0
        for k in range(int(rng.integers(1, 4))):
            sh = rng.uniform(0.25, 0.5)
            shrink = rng.uniform(0.0, 0.08) * k
            put(x0 + shrink, x1 - shrink, 0.02 + shrink, depth - shrink, y, y + sh,
                _colour(rng, (0.3, 0.6), (0.45, 0.8), hue=rng.uniform(0.06, 0.12) if rng.uniform() < 0.6 else None),
                mesh.STYLE_GENERIC)
            y += sh


def _fill_wall(b: _Builder, a_lo: float, a_hi: float, max_depth: float, along_x: bool, wall: float, inward: float,
               kinds: list[str]):
    rng = b.rng
    widths = {"sofa": (1.6, 2.2), "shelf": (0.8, 1.3), "table": (0.9, 1.4), "cabinet": (0.7, 1.3), "boxes": (0.35, 0.7)}
    depths = {"sofa": (0.75, 0.9), "shelf": (0.3, 0.4), "table": (0.6, 0.8), "cabinet": (0.4, 0.6), "boxes": (0.3, 0.6)}
    a = a_lo + rng.uniform(0.05, 0.4)
    while True:
        kind = kinds[int(rng.integers(len(kinds)))]
        w = rng.uniform(*widths[kind])
        if a + w > a_hi:
            if a + 0.4 < a_hi:
                kind, w = "boxes", min(0.6, a_hi - a)
            else:
                break
        d = min(rng.uniform(*depths[kind]), max_depth)
        _furniture_item(b, kind, a, a + w, d, along_x, wall, inward)
        a += w + rng.uniform(0.08, 0.6)


def _camera_path(cfg: SceneConfig, rng: np.random.Generator) -> np.ndarray:
    """(N, 4, 4) world_to_cam of the clip's camera. "rotation" and "static" keep one centre in every frame
    (jitter then only shakes the angles), except "rotation" with pivot_m > 0, whose centre swings round a
    vertical axis pivot_m behind it as it pans (no extra random draws: the same stream as pivot_m 0);
    "handheld" with camera_travel 0 stands still apart from the hand shake (a few mm of the centre, a
    fraction of a degree of the angles) and keeps looking at one point."""
    n = cfg.n_frames
    s = np.linspace(0.0, 1.0, n) if n > 1 else np.zeros(1)
    t = np.arange(n) / cfg.fps
    height = rng.uniform(1.3, 1.55)
    travel = cfg.camera_travel if cfg.camera_motion in ("handheld", "lateral", "forward") else 0.0
    target = np.array([rng.uniform(-0.4, 0.4), rng.uniform(0.85, 1.15), rng.uniform(4.2, 5.0)])
    if cfg.room_depth is not None:  # look into the (scaled) corridor
        target[2] *= depth_scale(cfg)
    sign = 1.0 if rng.uniform() < 0.5 else -1.0
    if cfg.camera_motion == "forward":
        c0 = np.array([rng.uniform(-0.3, 0.3), height, 0.3 + travel / 2])
        fwd = target - c0
        direction = np.array([fwd[0], 0.0, fwd[2]]) / np.linalg.norm([fwd[0], fwd[2]])
    else:
        c0 = np.array([rng.uniform(-0.3, 0.3), height, rng.uniform(0.5, 0.8)])
        direction = np.array([sign, rng.uniform(-0.04, 0.04), rng.uniform(0.1, 0.35)])
        direction /= np.linalg.norm(direction)
    # slightly uneven walking speed, and a gentle curve
    prog = s + 0.03 * np.sin(2 * np.pi * s * rng.uniform(0.5, 1.5) + rng.uniform(0, 6.3))
    prog = (prog - prog[0]) / max(prog[-1] - prog[0], 1e-9) if n > 1 else prog
    centres = c0 + travel * (prog[:, None] - 0.5) * direction
    centres[:, 2] += 0.06 * travel * (prog - 0.5) ** 2 * rng.uniform(-1, 1)

    def wobble(amp: float, k: int) -> np.ndarray:
        """Smooth hand shake: (N, k) sums of three random sinusoids of 0.3-2.5 Hz."""
        out = np.zeros((n, k))
        for j in range(k):
            for _ in range(3):
                out[:, j] += amp * np.sin(2 * np.pi * rng.uniform(0.3, 2.5) * t + rng.uniform(0, 2 * np.pi))
        return out / np.sqrt(3)

    jit = cfg.jitter if cfg.camera_motion != "static" else 0.0
    centres = centres + wobble(0.008 * jit * (cfg.camera_motion != "rotation"), 3)  # pure rotation: no shake of the centre
    angles = np.radians(wobble(0.35 * jit, 3))  # pitch, yaw, roll jitter in the camera frame
    poses = np.zeros((n, 4, 4))
    look_fixed = target - c0
    pivoting = cfg.camera_motion == "rotation" and cfg.pivot_m > 0
    if pivoting:  # the vertical pan axis stands pivot_m behind the mid-clip centre c0 (horizontally)
        arm = cfg.pivot_m * np.array([look_fixed[0], 0.0, look_fixed[2]]) / np.linalg.norm(look_fixed[[0, 2]])
        axis_point = c0 - arm
    for i in range(n):
        c = centres[i]
        f = target - c if cfg.camera_motion in ("handheld", "forward", "static") else look_fixed.copy()
        if cfg.camera_motion == "rotation":
            pan = np.radians(cfg.rotation_deg) * (prog[i] - 0.5) * sign
            f = mesh.yaw_matrix(pan) @ look_fixed
            if pivoting:  # the arm turns with the view, so the axis stays pivot_m behind the centre
                c = axis_point + mesh.yaw_matrix(pan) @ arm
        R = _look_rotation(f)
        R = _small_rotation(angles[i]) @ R
        poses[i, :3, :3] = R
        poses[i, :3, 3] = -R @ c
        poses[i, 3, 3] = 1.0
    return poses


def _look_rotation(forward: np.ndarray) -> np.ndarray:
    """(3, 3) world-to-camera rotation of an upright OpenCV camera (y down) looking along ``forward``."""
    z = forward / np.linalg.norm(forward)
    down = np.array([0.0, -1.0, 0.0])
    y = down - np.dot(down, z) * z
    y /= np.linalg.norm(y)
    x = np.cross(y, z)
    return np.stack([x, y, z])


def _small_rotation(angles: np.ndarray) -> np.ndarray:
    """Rotation by a rotation vector (3,) (Rodrigues)."""
    th = np.linalg.norm(angles)
    if th < 1e-12:
        return np.eye(3)
    k = angles / th
    Kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + np.sin(th) * Kx + (1 - np.cos(th)) * Kx @ Kx


def _people(cfg: SceneConfig, rng: np.random.Generator, room_w: float,
            corridor: tuple[float, float] = CORRIDOR_Z) -> list[PersonSpec]:
    n_total = cfg.n_people + cfg.static_people
    if n_total == 0:
        return []
    z_lo, z_hi = corridor
    band = (z_hi - z_lo) / n_total
    order = rng.permutation(n_total)
    hue0 = rng.uniform()
    x_lim = room_w / 2 - 1.05
    x_static = min(1.6, x_lim)  # 1.6 in every randomly sized room (x_lim >= 2.15 there)
    duration = (cfg.n_frames - 1) / cfg.fps
    skins = [(0.96, 0.80, 0.69), (0.88, 0.67, 0.52), (0.72, 0.52, 0.38), (0.55, 0.38, 0.26), (0.40, 0.27, 0.18)]
    hairs = [(0.08, 0.06, 0.05), (0.25, 0.16, 0.09), (0.55, 0.42, 0.25), (0.15, 0.12, 0.12), (0.6, 0.58, 0.55)]
    specs = []
    for i in range(n_total):
        moving = i < cfg.n_people
        b_lo = z_lo + order[i] * band
        margin = min(0.22, band / 2 - 0.01)
        bounds = (-x_lim, x_lim, b_lo + margin, b_lo + band - margin)
        height = rng.uniform(1.6, 1.88) * cfg.person_scale
        shirt = colorsys.hsv_to_rgb((hue0 + i * 0.618034) % 1.0, rng.uniform(0.55, 0.85), rng.uniform(0.55, 0.9))
        trousers = colorsys.hsv_to_rgb(rng.choice([0.6, 0.08, 0.0, 0.3, 0.95]), rng.uniform(0.1, 0.6),
                                       rng.uniform(0.2, 0.55))
        zc = (bounds[2] + bounds[3]) / 2
        if moving:
            speed = cfg.walk_speed * rng.uniform(0.85, 1.15)
            dev = np.radians(rng.uniform(-8, 8))
            sgn = 1.0 if rng.uniform() < 0.5 else -1.0
            d = np.array([sgn * np.cos(dev), np.sin(dev)])
            length = speed * duration
            centre = np.array([rng.uniform(-0.7, 0.7), zc])
            start = centre - d * length / 2
            heading0 = float(np.arctan2(d[0], d[1]))
        else:
            speed, d = 0.0, np.array([0.0, 1.0])
            start = np.array([rng.uniform(-x_static, x_static), zc])
            heading0 = float(np.pi + rng.uniform(-1.2, 1.2))  # roughly facing the camera
        specs.append(PersonSpec(
            height=float(height), shirt=shirt, trousers=trousers,
            skin=skins[int(rng.integers(len(skins)))], hair=hairs[int(rng.integers(len(hairs)))],
            shoes=colorsys.hsv_to_rgb(rng.uniform(), 0.3, rng.uniform(0.1, 0.3)),
            seed=int(rng.integers(1, 1000)), moving=moving, speed=float(speed),
            start_xz=start, dir_xz=d, bounds=bounds, heading0=heading0,
            phase0=float(rng.uniform(0, 2 * np.pi)), pid=i + 1))
    return specs


def build_scene(cfg: SceneConfig) -> Scene:
    """Deterministic scene for a config."""
    room_rng = np.random.default_rng([cfg.seed, 1])
    people_rng = np.random.default_rng([cfg.seed, 2])
    cam_rng = np.random.default_rng([cfg.seed, 3])
    W, D, H = room_rng.uniform(6.4, 7.6), room_rng.uniform(6.1, 6.6), room_rng.uniform(2.6, 3.0)
    # a given size replaces the draw (which still happens, so the rest of the room's stream is unchanged)
    W = W if cfg.room_width is None else float(cfg.room_width)
    D = D if cfg.room_depth is None else float(cfg.room_depth)
    scaled = cfg.room_depth is not None
    corridor = corridor_z(cfg)
    mural = cfg.back_wall == "mural"
    b = _Builder(room_rng)
    t = 0.05  # wall thickness: the inner faces are exactly at the room bounds
    floor_c = _colour(room_rng, (0.1, 0.4), (0.5, 0.8))
    b.box([0, -t / 2, D / 2], [W + 2 * t, t, D + 2 * t], floor_c, mesh.STYLE_TILES, record=False)
    b.box([0, H + t / 2, D / 2], [W + 2 * t, t, D + 2 * t], _colour(room_rng, (0.0, 0.15), (0.75, 0.9)),
          mesh.STYLE_PLASTER, record=False)
    wall_c = _colour(room_rng, (0.1, 0.45), (0.6, 0.9))
    b.box([0, H / 2, D + t / 2], [W + 2 * t, H, t], wall_c, mesh.STYLE_PLASTER, record=False)
    b.box([0, H / 2, -t / 2], [W + 2 * t, H, t], wall_c, mesh.STYLE_PLASTER, record=False)
    for sx in (-1, 1):
        b.box([sx * (W / 2 + t / 2), H / 2, D / 2], [t, H, D + 2 * t], _colour(room_rng, (0.1, 0.45), (0.6, 0.9)),
              mesh.STYLE_PLASTER, record=False)
    if mural:
        # one large painted picture over nearly the whole back wall (its own random stream)
        mb = _Builder(np.random.default_rng([cfg.seed, 6]))
        mb.n = 900
        mx0 = -W / 2 + mb.rng.uniform(0.08, 0.3)
        mx1 = W / 2 - mb.rng.uniform(0.08, 0.3)
        my0, my1 = 0.12, H - mb.rng.uniform(0.08, 0.25)
        mb.box([(mx0 + mx1) / 2, (my0 + my1) / 2, D - 0.01], [mx1 - mx0, my1 - my0, 0.02],
               _colour(mb.rng, (0.4, 0.8), (0.55, 0.85)), mesh.STYLE_MURAL, record=False)
        b.parts.extend(mb.parts)
    # skirting boards and pictures on the walls (thin boxes just in front of the wall)
    skirt_c = _colour(room_rng, (0.0, 0.3), (0.3, 0.9))
    b.box([0, 0.05, D - 0.01], [W, 0.1, 0.02], skirt_c, mesh.STYLE_WOOD, record=False)
    for sx in (-1, 1):
        b.box([sx * (W / 2 - 0.01), 0.05, D / 2], [0.02, 0.1, D], skirt_c, mesh.STYLE_WOOD, record=False)
    for _ in range(int(room_rng.integers(3, 6))):
        wall = int(room_rng.integers(3))
        w, h = room_rng.uniform(0.4, 1.1), room_rng.uniform(0.3, 0.8)
        y = room_rng.uniform(1.3, H - 0.25 - h / 2)
        if wall == 0:
            if mural:  # the mural takes the whole back wall
                continue
            b.box([room_rng.uniform(-W / 2 + 0.8, W / 2 - 0.8), y, D - 0.015], [w, h, 0.03], _colour(room_rng),
                  mesh.STYLE_POSTER, record=False)
        else:
            sx = -1 if wall == 1 else 1
            b.box([sx * (W / 2 - 0.015), y, room_rng.uniform(2.0, D - 0.8)], [0.03, h, w], _colour(room_rng),
                  mesh.STYLE_POSTER, record=False)
    # a rug in front of the corridor (never under walking people)
    rw, rd = room_rng.uniform(1.5, 2.5), room_rng.uniform(0.8, 1.3)
    b.box([room_rng.uniform(-0.8, 0.8), 0.004, corridor[0] - 0.15 - rd / 2], [rw, 0.008, rd], _colour(room_rng),
          mesh.STYLE_CLOTH, record=False)
    back_depth = min(0.9, D - corridor[1] - 0.3)
    # in front of a mural only low furniture, so the picture stays in view above it
    back_kinds = ["sofa", "cabinet", "boxes", "cabinet"] if mural else ["sofa", "shelf", "cabinet", "boxes", "shelf"]
    _fill_wall(b, -W / 2, W / 2, back_depth, True, D, -1.0, back_kinds)
    for sx in (-1, 1):
        _fill_wall(b, 1.4, D - back_depth - 0.1, 0.85, False, sx * W / 2, -sx, ["table", "cabinet", "boxes", "shelf"])
    # a floor lamp or plant pole in a corner
    b.capsule([-W / 2 + 0.35, 0.0, D - back_depth - 0.35], 0.05, room_rng.uniform(1.2, 1.7),
              _colour(room_rng, val=(0.3, 0.6)), mesh.STYLE_GENERIC)
    if cfg.foreground_objects:
        # own random stream: the rest of the room stays as it is without them
        fg = _Builder(np.random.default_rng([cfg.seed, 5]))
        fg.n = 500
        fx = min(1.6, W / 2 - 1.0)  # clear of the side-wall furniture (1.6 in every randomly sized room)
        slots = np.linspace(-fx, fx, cfg.foreground_objects + 1)
        for k in range(cfg.foreground_objects):
            w = fg.rng.uniform(0.5, min(1.0, slots[k + 1] - slots[k] - 0.1))
            x0 = fg.rng.uniform(slots[k], slots[k + 1] - w)
            kind = ["cabinet", "boxes", "table"][int(fg.rng.integers(3))]
            depth_, wall_z = fg.rng.uniform(0.4, 0.65), fg.rng.uniform(2.3, 2.7)
            if scaled:  # keep the same gap before the (scaled) corridor
                wall_z += corridor[0] - CORRIDOR_Z[0]
            _furniture_item(fg, kind, x0, x0 + w, depth_, True, wall_z, -1.0)
        b.parts.extend(fg.parts)
        b.boxes.extend(fg.boxes)
    people = _people(cfg, people_rng, W, corridor)
    K = intrinsics(cfg.width, cfg.height, cfg.fov_deg)
    poses = _camera_path(cfg, cam_rng)
    # furniture first, room shell last: early depth rejection then skips shading hidden wall pixels
    return Scene(config=cfg, static_vertices=np.concatenate(b.parts[::-1]), K=K, world_to_cam=poses, people=people,
                 boxes=b.boxes, room=(float(W), float(D), float(H)), corridor=corridor)
