"""temporal_consistency: exact depth reprojects onto itself; a per-frame scale flicker shows up as its size."""

from __future__ import annotations

import numpy as np
import pytest

from mcfx.engines.temporal import reprojection_disagreement, temporal_consistency
from tests.test_weight_free import _camera, _render


def test_exact_depth_is_consistent_and_flicker_is_measured():
    cams = [_camera(72, 128, x=0.08 * i) for i in range(4)]
    renders = [_render(c, [(-1.0, 4.5, -0.2)]) for c in cams]
    depths = [r[1] for r in renders]
    static = [r[2] == 0 for r in renders]
    assert temporal_consistency(depths, cams, static) < 1e-3
    flicker = [d * (1.1 if i % 2 else 1.0) for i, d in enumerate(depths)]
    # every pair has one frame scaled by 1.1: |z - 1.1 z| / 1.1 z or |1.1 z - z| / z -> between 0.09 and 0.1
    assert 0.085 < temporal_consistency(flicker, cams, static) < 0.105
    assert temporal_consistency(depths, cams, static, gap=2) < 1e-3
    # unregistered frames are skipped; nothing left -> NaN
    assert np.isnan(temporal_consistency(depths[:2], [cams[0], None], static[:2]))


def test_reprojection_disagreement_drops_points_outside():
    cam_a, cam_b = _camera(72, 128), _camera(72, 128, x=5.0)  # moved far: most points leave the view
    _, d, ids = _render(cam_a, [])
    out = reprojection_disagreement(d, d, cam_a, cam_b, ids == 0)
    assert out.size < d.size
    with pytest.raises(ValueError):
        temporal_consistency([d], [cam_a, cam_b], [ids == 0])
