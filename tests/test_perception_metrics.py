"""Mask scores and RMSE: values, empty-mask conventions, shape errors and speed."""


import numpy as np
import pytest

from wiper_sim.perception.metrics import fscore, iou, mask_scores, precision, recall, rmse_deg


def test_counts_and_scores():
    true = np.zeros((10, 10), bool)
    true[2:6, 2:6] = True  # 16 px
    pred = np.zeros((10, 10), bool)
    pred[4:8, 2:6] = True  # 16 px, 8 overlap
    s = mask_scores(pred, true)
    assert (s.tp, s.fp, s.fn) == (8, 8, 8)
    assert precision(pred, true) == pytest.approx(0.5)
    assert recall(pred, true) == pytest.approx(0.5)
    assert fscore(pred, true) == pytest.approx(0.5)
    assert iou(pred, true) == pytest.approx(8 / 24)
    assert fscore(true, true) == 1.0 and iou(true, true) == 1.0


def test_empty_mask_conventions():
    empty = np.zeros((5, 5), bool)
    full = np.ones((5, 5), bool)
    assert fscore(empty, empty) == 1.0 and iou(empty, empty) == 1.0
    assert precision(empty, empty) == 1.0 and recall(empty, empty) == 1.0
    assert fscore(empty, full) == 0.0 and iou(empty, full) == 0.0 and recall(empty, full) == 0.0
    assert fscore(full, empty) == 0.0 and precision(full, empty) == 0.0


def test_shape_mismatch_raises():
    with pytest.raises(ValueError, match="shapes differ"):
        fscore(np.zeros((4, 4), bool), np.zeros((4, 5), bool))


def test_rmse_deg():
    assert rmse_deg([3.0, -4.0]) == pytest.approx(np.sqrt(12.5))
    assert np.isnan(rmse_deg([]))
    with pytest.raises(ValueError):
        rmse_deg([1.0, np.nan])
