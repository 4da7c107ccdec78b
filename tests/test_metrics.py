"""Evaluation measures on cases with known answers."""

import numpy as np
import pytest

from hhmm_gym.metrics import boundary_scores, change_recall, hamming, label_changes, many_to_one_accuracy


def test_boundary_scores_match_each_true_boundary_once():
    s = boundary_scores([10, 11, 50, 90], [10, 52, 70], tolerance=3)
    assert s["boundary_precision"] == pytest.approx(2 / 4)  # 11 cannot reuse the match of 10
    assert s["boundary_recall"] == pytest.approx(2 / 3)
    assert s["boundary_f1"] == pytest.approx(2 * 0.5 * (2 / 3) / (0.5 + 2 / 3))
    assert boundary_scores([], [5], 1)["boundary_f1"] == 0.0


def test_change_recall_and_label_changes():
    labels = np.array([1, 1, 2, 2, 2, 3, 3])
    np.testing.assert_array_equal(label_changes(labels), [2, 5])
    assert change_recall([3], [2, 5], tolerance=1) == 0.5
    assert change_recall([], [2], 1) == 0.0


def test_many_to_one_and_hamming():
    true = np.array([0, 0, 0, 1, 1, 1, 2, 2])
    est = np.array([5, 5, 6, 7, 7, 7, 9, 9])  # label 0 split in two primitives
    assert many_to_one_accuracy(est, true) == 1.0
    assert hamming(est, true) == pytest.approx(1 / 8)  # one of the two parts of 0 is unmatched
    assert hamming(true, true) == 0.0
    with pytest.raises(ValueError, match="length"):
        hamming(est[:-1], true)
    with pytest.raises(ValueError, match="no labelled"):
        many_to_one_accuracy(est, -np.ones(8, int))


def test_hamming_is_at_least_one_minus_many_to_one():
    """The bound docs/primitives.md uses: Hungarian Hamming >= 1 - many-to-one accuracy, for any labels.

    So a labelling beats a baseline's Hamming h only if its many-to-one accuracy exceeds 1 - h.
    """
    rng = np.random.default_rng(0)
    for _ in range(200):
        n_true, n_est = rng.integers(1, 7), rng.integers(1, 20)
        true = rng.integers(0, n_true, 60)
        est = np.where(rng.random(60) < 0.5, true, rng.integers(0, n_est, 60))  # partly right
        assert hamming(est, true) >= 1 - many_to_one_accuracy(est, true) - 1e-12
    true = np.repeat([0, 1, 2], 5)
    assert hamming(true + 10, true) == 1 - many_to_one_accuracy(true + 10, true) == 0.0  # equal: one-to-one


def test_strict_scores_count_unknown_frames_as_wrong():
    from hhmm_gym.metrics import strict_scores

    true = np.array([0, 0, 0, 0, 1, 1, 1, 1])
    pred = np.array([5, 5, -1, -1, 7, 7, 7, -1])
    s = strict_scores(pred, true)
    pred2 = np.array([5, 5, 5, -1, 7, 7, 7, 7])  # unknown a class: alone it can still win a label
    assert strict_scores(pred2, true)["hamming"] == pytest.approx(1 / 8)
    assert s["strict_many_to_one_accuracy"] == pytest.approx(5 / 8)
    # unknown a class of its own: it maps to label 0 (2 frames) and gains them
    assert s["many_to_one_accuracy"] == pytest.approx(7 / 8)
    assert s["strict_hamming"] == pytest.approx(3 / 8)
    assert s["hamming"] == pytest.approx(3 / 8)  # one-to-one: 5 (or -1) -> 0, 7 -> 1
    assert s["unknown_fraction"] == pytest.approx(3 / 8)
    with pytest.raises(ValueError, match="equal-length"):
        strict_scores(pred[:-1], true)
