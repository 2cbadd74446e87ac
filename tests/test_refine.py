"""The soft matte of the people masks: hard on colour edges, soft where the outline is a guess."""

from __future__ import annotations

import numpy as np

from mcfx.people.refine import RefineParams, guided_filter, refine_mask


def _scene(edge_col: int = 40) -> np.ndarray:
    rng = np.random.default_rng(0)
    img = np.full((64, 96, 3), 60, np.uint8)
    img[:, edge_col:] = (200, 170, 150)  # the person, right of a sharp colour edge
    return np.clip(img + rng.normal(0, 3, img.shape), 0, 255).astype(np.uint8)


def test_the_matte_is_hard_on_a_colour_edge_and_soft_across_uniform_colour():
    img = _scene(40)
    mask = np.zeros((64, 96), bool)
    mask[8:56, 40:90] = True  # left side on the colour edge; top and bottom cross uniform colour
    alpha, refined = refine_mask(img, mask, RefineParams(radius=4, eps=1e-3))
    rows = slice(16, 48)
    assert alpha[rows, 38].max() < 0.05 and alpha[rows, 41].min() > 0.9  # a step on the edge
    column = alpha[:, 60]
    assert 0.2 < column[6] < 0.5 and 0.5 < column[9] < 0.8  # a ramp centred on the mask's top row (8)
    assert (refined == mask).mean() > 0.99
    assert alpha[30:40, 55:80].min() == 1.0 and alpha[:, :30].max() == 0.0  # unchanged away from the boundary


def test_guided_filter_keeps_a_constant_and_an_empty_mask_stays_empty():
    img = _scene(40)
    flat = guided_filter(img, np.full((64, 96), 0.7, np.float32), 4, 1e-3)
    np.testing.assert_allclose(flat, 0.7, atol=1e-4)
    empty_alpha, empty = refine_mask(img, np.zeros((64, 96), bool))
    assert not empty.any() and not empty_alpha.any()
