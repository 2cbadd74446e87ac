"""Nuke `.chan` hand-off: one line per frame, ``frame tx ty tz rx ry rz vfov``.

The columns Nuke's Camera "import chan file" reads: translation (export units), rotation in degrees for
Nuke's default rotation order ZXY (Z applied first, then X, then Y: ``R = Ry @ Rx @ Rz`` on column vectors)
and the vertical field of view in degrees. The camera looks down -Z with +Y up. A chan file has no film
back or principal point: set the Camera's horizontal / vertical aperture to the image's aspect ratio
(e.g. 24.576 x 24.576 * H / W mm) and Nuke derives the focal length from the field of view.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from mcfx.handoff.scene import HandoffScene, frame_times, gl_cam_to_world
from mcfx.workspace import atomic_write_bytes

ROTATION_ORDER = "zxy"  # scipy extrinsic axes: z first, then x, then y (= Nuke's ZXY)


def chan_rows(scene: HandoffScene, first_frame: int = 1) -> np.ndarray:
    """(N, 8) rows: frame, tx, ty, tz, rx, ry, rz (degrees), vertical field of view (degrees)."""
    rows = []
    for i, frame in enumerate(frame_times(scene, first_frame)):
        m = gl_cam_to_world(scene, i)
        rz, rx, ry = Rotation.from_matrix(m[:3, :3]).as_euler(ROTATION_ORDER, degrees=True)
        vfov = math.degrees(2.0 * math.atan(scene.height / (2.0 * scene.K[i][1, 1])))
        rows.append([frame, *m[:3, 3], rx, ry, rz, vfov])
    return np.asarray(rows, float)


def write_chan(scene: HandoffScene, path: str | Path, first_frame: int = 1) -> dict:
    rows = chan_rows(scene, first_frame)
    text = "".join(f"{int(r[0])}\t" + "\t".join(f"{v:.9g}" for v in r[1:]) + "\n" for r in rows)
    atomic_write_bytes(path, text.encode())
    return {"frames": len(rows)}
