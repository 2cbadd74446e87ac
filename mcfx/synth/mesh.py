"""Triangle-soup primitives (boxes, capsules, ellipsoids) packed into the renderer's vertex layout.

Every vertex carries its own texture coordinate: a 3-D point in the object's (or body part's) local frame,
in metres. The fragment shader computes the surface pattern from that point, so the pattern is attached to
the object and looks the same from every camera (multi-view consistent), and moves with a body part.
"""

from __future__ import annotations

import numpy as np

# Vertex layout, one float32 row per vertex:
# position (3, world) | normal (3, world) | texcoord (3, local metres) | colour (3) | seed, style (2) | person id (1)
VERTEX_FLOATS = 15

# Surface styles understood by the fragment shader.
STYLE_GENERIC = 0
STYLE_TILES = 1
STYLE_WOOD = 2
STYLE_CLOTH = 3
STYLE_SKIN = 4
STYLE_HAIR = 5
STYLE_POSTER = 6
STYLE_PLASTER = 7
STYLE_MURAL = 8  # a large painted picture: strong texture from metres down to centimetres


def pack(pos: np.ndarray, nrm: np.ndarray, tex: np.ndarray, color, seed: int, style: int, pid: int = 0) -> np.ndarray:
    """Pack (V, 3) positions, normals and texcoords plus per-object constants into (V, 15) float32."""
    v = len(pos)
    out = np.empty((v, VERTEX_FLOATS), np.float32)
    out[:, 0:3] = pos
    out[:, 3:6] = nrm
    out[:, 6:9] = tex
    out[:, 9:12] = np.asarray(color, np.float32)
    out[:, 12] = float(seed % 65536)  # exact in float32; the shader uses it as an integer hash seed
    out[:, 13] = float(style)
    out[:, 14] = float(pid)
    return out


def box_local(size) -> tuple[np.ndarray, np.ndarray]:
    """Triangles of an axis-aligned box centred at the origin: positions (36, 3) and outward normals (36, 3)."""
    hx, hy, hz = np.asarray(size, np.float64) / 2
    faces = []
    # (normal axis, sign): each face as 4 corners in counter-clockwise order seen from outside
    for axis in range(3):
        for sign in (-1.0, 1.0):
            u_ax, v_ax = [a for a in range(3) if a != axis]
            corners = []
            for cu, cv in ((-1, -1), (1, -1), (1, 1), (-1, 1)):
                p = np.zeros(3)
                p[axis] = sign
                p[u_ax] = cu
                p[v_ax] = cv
                corners.append(p)
            n = np.zeros(3)
            n[axis] = sign
            quad = np.array(corners) * [hx, hy, hz]
            faces.append((quad[[0, 1, 2, 0, 2, 3]], np.tile(n, (6, 1))))
    pos = np.concatenate([f[0] for f in faces])
    nrm = np.concatenate([f[1] for f in faces])
    return pos, nrm


def capsule_local(radius: float, length: float, sx: float = 1.0, sz: float = 1.0,
                  segments: int = 16, cap_rings: int = 5) -> tuple[np.ndarray, np.ndarray]:
    """Capsule along +y from y=0 to y=length with hemispherical ends of ``radius`` (they reach beyond both
    ends), cross-section scaled by (sx, sz) to make it elliptic. length=0 gives an ellipsoid.
    Returns triangle positions (T*3, 3) and normals (T*3, 3)."""
    a = np.concatenate([np.linspace(-np.pi / 2, 0, cap_rings + 1), np.linspace(0, np.pi / 2, cap_rings + 1)])
    y0 = np.concatenate([np.zeros(cap_rings + 1), np.full(cap_rings + 1, length)])
    phi = np.linspace(0, 2 * np.pi, segments + 1)
    ca, sa = np.cos(a)[:, None], np.sin(a)[:, None]
    cp, sp = np.cos(phi)[None, :], np.sin(phi)[None, :]
    scale = np.array([sx, 1.0, sz])
    unit_n = np.stack(np.broadcast_arrays(ca * cp, sa, ca * sp), axis=-1)  # (R, S+1, 3) unit sphere normals
    pos = unit_n * radius
    pos[..., 1] += y0[:, None]
    pos = pos * scale
    nrm = unit_n / scale
    nrm /= np.maximum(np.linalg.norm(nrm, axis=-1, keepdims=True), 1e-12)
    r, s = pos.shape[:2]
    i, j = np.mgrid[0:r - 1, 0:s - 1]
    i, j = i.ravel(), j.ravel()
    tri = np.stack([
        np.stack([i, j], -1), np.stack([i + 1, j], -1), np.stack([i + 1, j + 1], -1),
        np.stack([i, j], -1), np.stack([i + 1, j + 1], -1), np.stack([i, j + 1], -1),
    ], axis=1).reshape(-1, 2)
    return pos[tri[:, 0], tri[:, 1]], nrm[tri[:, 0], tri[:, 1]]


def frame_from_axis(axis_y: np.ndarray, hint_x: np.ndarray) -> np.ndarray:
    """(3, 3) rotation whose columns are (x, y, z) with y along ``axis_y`` and x as close to ``hint_x`` as
    possible: used to orient a limb with a stable roll."""
    y = axis_y / np.linalg.norm(axis_y)
    x = hint_x - np.dot(hint_x, y) * y
    nx = np.linalg.norm(x)
    if nx < 1e-6:  # hint parallel to the axis: pick any perpendicular
        x = np.cross(y, [0.0, 0.0, 1.0]) if abs(y[2]) < 0.9 else np.cross(y, [1.0, 0.0, 0.0])
        nx = np.linalg.norm(x)
    x = x / nx
    z = np.cross(x, y)
    return np.stack([x, y, z], axis=1)


def yaw_matrix(yaw: float) -> np.ndarray:
    """(3, 3) rotation about the world up axis (+y)."""
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def place(pos_local: np.ndarray, nrm_local: np.ndarray, R: np.ndarray, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Rigidly move local triangles (V, 3) into the world: world = R @ local + t."""
    return pos_local @ R.T + t, nrm_local @ R.T
