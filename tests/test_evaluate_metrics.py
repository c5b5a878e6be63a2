"""Per-image accuracy/precision/recall against hand (sklearn-style) cases."""
import numpy as np
import pytest

from tools.evaluate.metrics import MetricAccumulator, per_image_metrics, summarize


def test_hand_case():
    scores = np.array([[0.9, 0.2, 0.6, 0.4], [0.9, 0.1, 0.8, 0.7], [0.5, 0.49, 0.51, 0.0]])
    labels = np.array([[1, 0, 0, 1], [1, 0, 1, 1], [1, 1, 0, 0]])
    m = per_image_metrics(scores, labels)
    # img0: TP1 FP1 FN1 TN1; img1: all right; img2: pred [1,0,1,0]: TP1 FN1 FP1 TN1
    assert np.allclose(m["accuracy"], [0.5, 1.0, 0.5])
    assert np.allclose(m["precision"], [0.5, 1.0, 0.5])
    assert np.allclose(m["recall"], [0.5, 1.0, 0.5])
    s = summarize(m)
    assert s.mean["accuracy"] == pytest.approx(2 / 3)
    assert s.std["accuracy"] == pytest.approx(np.std([0.5, 1.0, 0.5]))


def test_asymmetric_case():
    # TP 3, FP 1, FN 2, TN 4 -> acc 0.7, prec 0.75, rec 0.6
    labels = np.array([[1, 1, 1, 1, 1, 0, 0, 0, 0, 0]])
    scores = np.array([[0.9, 0.8, 0.7, 0.1, 0.2, 0.6, 0.1, 0.2, 0.3, 0.4]])
    m = per_image_metrics(scores, labels)
    assert m["accuracy"][0] == pytest.approx(0.7)
    assert m["precision"][0] == pytest.approx(0.75)
    assert m["recall"][0] == pytest.approx(0.6)


def test_undefined_ratios_are_nan_and_skipped():
    m = per_image_metrics(np.array([[0.1, 0.2], [0.9, 0.1]]), np.array([[0, 0], [1, 0]]))
    assert np.isnan(m["precision"][0]) and np.isnan(m["recall"][0])
    s = summarize(m)
    assert s.count["precision"] == 1 and s.mean["precision"] == 1.0
    assert s.count["accuracy"] == 2


def test_accumulator_and_shape_check():
    acc = MetricAccumulator()
    acc.add(np.array([[0.9, 0.1]]), np.array([[1, 0]]))
    acc.add(np.array([[0.9, 0.9]]), np.array([[1, 0]]))
    s = acc.summary()
    assert s.mean["accuracy"] == pytest.approx(0.75)
    assert s.to_dict()["precision"]["n_images"] == 2
    with pytest.raises(ValueError):
        per_image_metrics(np.zeros((2, 3)), np.zeros((2, 4)))
