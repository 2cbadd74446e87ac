"""mcfx.metrics against values computed by hand on tiny arrays, and against brute-force pair sums."""

from __future__ import annotations

import math

import numpy as np
import pytest

from mcfx.metrics import (
    METRIC_NAMES,
    DepthMetrics,
    average_metrics,
    clip_metrics,
    depth_metrics,
    format_table,
)


def _tiny():
    # gt = 1 everywhere, so the log residual d equals the log prediction: d = [[0, 1], [2, 3]].
    gt = np.ones((2, 2))
    log_pred = np.array([[0.0, 1.0], [2.0, 3.0]])
    human = np.array([[False, False], [False, True]])  # H = {3}, E = {0, 1, 2}
    return gt, log_pred, human


def test_si_metrics_hand_computed():
    gt, log_pred, human = _tiny()
    m = depth_metrics(log_pred, gt, human_mask=human, pred_is_log=True)
    # si-full: ordered pairs of {0,1,2,3}: mean (di-dj)^2 = 2 * var = 2 * 1.25 = 2.5
    assert m.si_full == pytest.approx(math.sqrt(2.5), rel=1e-6)
    # si-env: {0,1,2}: 2 * var = 2 * 2/3
    assert m.si_env == pytest.approx(math.sqrt(4.0 / 3.0), rel=1e-6)
    # si-intra: one human pixel: every pair is (3,3) -> 0
    assert m.si_intra == pytest.approx(0.0, abs=1e-9)
    # si-inter: (3,0), (3,1), (3,2) -> 9, 4, 1 -> mean 14/3
    assert m.si_inter == pytest.approx(math.sqrt(14.0 / 3.0), rel=1e-6)
    # si-hum: (3, j) for j in F -> 9, 4, 1, 0 -> mean 3.5
    assert m.si_hum == pytest.approx(math.sqrt(3.5), rel=1e-6)


def test_linear_and_log_prediction_agree_and_scale_invariance():
    gt, log_pred, human = _tiny()
    a = depth_metrics(log_pred, gt, human_mask=human, pred_is_log=True)
    b = depth_metrics(7.5 * np.exp(log_pred), gt, human_mask=human)
    for k in METRIC_NAMES:
        assert getattr(a, k) == pytest.approx(getattr(b, k), rel=1e-9), k


def test_rmse_rel_hand_computed():
    gt = np.array([[1.0, 1.0]])
    pred = np.array([[1.0, 2.0]])
    m = depth_metrics(pred, gt)
    # s = sum(pd*g)/sum(pd^2) = 3/5; residual g - s*pd = [0.4, -0.2]
    assert m.rmse == pytest.approx(math.sqrt((0.16 + 0.04) / 2), rel=1e-6)
    assert m.rel == pytest.approx((0.4 + 0.2) / 2, rel=1e-5)  # EPS = 1e-6 in denominators
    exact = depth_metrics(3.0 * np.array([[2.0, 5.0, 1.0]]), np.array([[2.0, 5.0, 1.0]]))
    assert exact.rmse == pytest.approx(0.0, abs=1e-9) and exact.rel == pytest.approx(0.0, abs=1e-9)
    assert exact.si_full == pytest.approx(0.0, abs=1e-7)


def test_matches_brute_force_pairs_and_invalid_pixels_ignored():
    rng = np.random.default_rng(3)
    gt = rng.uniform(1, 10, (9, 11))
    gt[0, :4] = 0.0  # invalid ground truth
    pred = gt * np.exp(rng.normal(0, 0.3, gt.shape))
    pred[0, :4] = 1e6  # anything on invalid pixels must not matter
    human = np.zeros(gt.shape, bool)
    human[3:7, 4:8] = True
    valid = np.ones(gt.shape, bool)
    valid[8, 8:] = False
    m = depth_metrics(pred, gt, valid, human)
    full = (gt > 1e-8) & valid
    d = np.log(pred) - np.log(np.where(full, gt, 1.0))

    def brute(a, b):
        da, db = d[a], d[b]
        return math.sqrt(np.mean((da[:, None] - db[None, :]) ** 2))

    assert m.si_full == pytest.approx(brute(full, full), rel=1e-6)
    assert m.si_env == pytest.approx(brute(full & ~human, full & ~human), rel=1e-6)
    assert m.si_intra == pytest.approx(brute(full & human, full & human), rel=1e-6)
    assert m.si_hum == pytest.approx(brute(full & human, full), rel=1e-6)
    assert m.si_inter == pytest.approx(brute(full & human, full & ~human), rel=1e-6)
    p, g = pred[full], gt[full]
    s = np.sum(p * g) / np.sum(p * p)
    assert m.rmse == pytest.approx(math.sqrt(np.mean((g - s * p) ** 2)), rel=1e-6)
    assert m.rel == pytest.approx(np.mean(np.abs(g - s * p) / g), rel=1e-6)


def test_empty_human_set_is_nan_and_clip_average_rules():
    gt, log_pred, human = _tiny()
    no_people = depth_metrics(log_pred, gt, human_mask=None, pred_is_log=True)
    assert math.isnan(no_people.si_hum) and math.isnan(no_people.si_intra) and math.isnan(no_people.si_inter)
    assert no_people.si_env == pytest.approx(no_people.si_full)
    with_people = depth_metrics(log_pred, gt, human_mask=human, pred_is_log=True)
    official = average_metrics([with_people, no_people], empty="official")
    skip = average_metrics([with_people, no_people], empty="skip")
    # official: the empty frame contributes 0 but counts in the denominator
    assert official.si_inter == pytest.approx(with_people.si_inter / 2, rel=1e-9)
    assert skip.si_inter == pytest.approx(with_people.si_inter, rel=1e-9)
    assert official.si_full == pytest.approx(skip.si_full, rel=1e-9)
    via_clip = clip_metrics([log_pred, log_pred], [gt, gt], [human, None], pred_is_log=True, empty="skip")
    assert via_clip == skip


def test_bad_inputs_raise():
    gt, log_pred, human = _tiny()
    with pytest.raises(ValueError):
        depth_metrics(np.zeros((2, 2)), gt)  # non-positive linear prediction
    with pytest.raises(ValueError):
        depth_metrics(np.ones((2, 3)), gt)
    with pytest.raises(ValueError):
        average_metrics([])


def test_format_table_has_paper_columns():
    m = DepthMetrics(*[0.1 * i for i in range(7)])
    text = format_table({"x": m}, extra={"x": {"s/frame": "0.5"}})
    assert text.splitlines()[0].startswith("| method | si-full | si-env | si-hum | si-intra | si-inter | RMSE | Rel")
    assert "| x | 0.0000 | 0.1000" in text and "0.5" in text
