"""Flow backends and the forward-backward check."""

import cv2
import numpy as np
import pytest

from mcfx.flow import PRESETS, DISFlow, FlowBackend, flow_pair, forward_backward_error, to_grey


def _texture(h=144, w=256, seed=0):
    rng = np.random.default_rng(seed)
    img = cv2.GaussianBlur((rng.random((h, w, 3)) * 255).astype(np.uint8), (0, 0), 1.5)
    return cv2.normalize(img, None, 0, 255, cv2.NORM_MINMAX)


def _shift(img, dx, dy):
    M = np.float32([[1, 0, dx], [0, 1, dy]])
    return cv2.warpAffine(img, M, (img.shape[1], img.shape[0]), flags=cv2.INTER_CUBIC, borderMode=cv2.BORDER_REFLECT)


@pytest.mark.parametrize("preset", PRESETS)
def test_dis_recovers_subpixel_translation(preset):
    a = _texture()
    b = _shift(a, 2.3, -1.6)
    f = DISFlow(preset).flow(a, b)
    assert f.shape == (144, 256, 2) and f.dtype == np.float32
    inner = f[16:-16, 16:-16].reshape(-1, 2)
    err = np.linalg.norm(inner - [2.3, -1.6], axis=1)
    assert np.median(err) < 0.15


def test_dis_is_a_flow_backend_and_rejects_bad_input():
    assert isinstance(DISFlow(), FlowBackend)
    with pytest.raises(ValueError):
        DISFlow("finest")
    with pytest.raises(ValueError):
        DISFlow().flow(np.zeros((10, 10, 3), np.uint8), np.zeros((12, 10, 3), np.uint8))


def test_to_grey_accepts_rgb_grey_and_float():
    rgb = _texture(8, 8)
    g = to_grey(rgb)
    assert g.shape == (8, 8) and g.dtype == np.uint8
    assert np.array_equal(to_grey(g), g)
    assert np.abs(to_grey(rgb / 255.0).astype(int) - g).max() <= 1


def test_forward_backward_error_exact_fields():
    h, w = 40, 60
    fw = np.zeros((h, w, 2), np.float32)
    fw[..., 0] = 2.5
    bw = -fw
    r = forward_backward_error(fw, bw)
    inner = r[:, : w - 3]
    assert np.allclose(inner, 0.0, atol=1e-5)
    # Pixels flowing past the right border have no check.
    assert np.isinf(r[:, w - 2 :]).all()
    # A backward field that disagrees by 0.7 px gives r = 0.7.
    r2 = forward_backward_error(fw, bw + np.float32([0.0, 0.7]))
    assert np.allclose(r2[:, : w - 3], 0.7, atol=1e-5)


def test_forward_backward_error_small_on_real_flow():
    a = _texture(seed=3)
    b = _shift(a, -3.0, 1.2)
    fw, bw = flow_pair(DISFlow("medium"), a, b)
    r = forward_backward_error(fw, bw)
    assert np.median(r[np.isfinite(r)]) < 0.1
