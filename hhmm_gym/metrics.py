"""Evaluation measures, named as in the design guide so results compare.

* :func:`boundary_scores`: boundary precision, recall and F1 within a tolerance.
* :func:`change_recall`: the fraction of true changes with a boundary nearby.
* :func:`many_to_one_accuracy`: frame accuracy when each estimated label takes its majority true label.
* :func:`hamming`: error after a one-to-one (Hungarian) alignment of labels.
* :func:`majority_map`: each estimated label as its majority true label (the many-to-one map).
* :func:`latencies`: how long after each span's start a label first becomes right, and their summary.
"""

from __future__ import annotations

import numpy as np
from scipy.optimize import linear_sum_assignment


def _match(est: np.ndarray, true: np.ndarray, tol: float) -> int:
    """Largest one-to-one matching of estimated to true boundaries within ``tol``."""
    if len(est) == 0 or len(true) == 0:
        return 0
    dist = np.abs(est[:, None] - true[None, :])
    cost = np.where(dist <= tol, dist, 1e9)
    r, c = linear_sum_assignment(cost)
    return int(np.sum(cost[r, c] <= tol))


def boundary_scores(estimated, true, tolerance: float) -> dict[str, float]:
    """Precision, recall and F1 of boundaries, each true boundary matched at most once.

    Parameters
    ----------
    estimated, true : array-like of int or float, shape (n,) and (m,)
        Boundary positions (frames or seconds, the same unit as ``tolerance``).
    tolerance : float

    Returns
    -------
    dict
        ``boundary_precision``, ``boundary_recall``, ``boundary_f1``, ``n_estimated``, ``n_true``.
    """
    est = np.asarray(estimated, dtype=float).ravel()
    tru = np.asarray(true, dtype=float).ravel()
    tp = _match(est, tru, tolerance)
    p = tp / len(est) if len(est) else 0.0
    r = tp / len(tru) if len(tru) else 0.0
    f = 2 * p * r / (p + r) if p + r else 0.0
    return {
        "boundary_precision": p,
        "boundary_recall": r,
        "boundary_f1": f,
        "n_estimated": len(est),
        "n_true": len(tru),
    }


def change_recall(estimated, changes, tolerance: float) -> float:
    """Fraction of true changes with at least one estimated boundary within ``tolerance``."""
    est = np.asarray(estimated, dtype=float).ravel()
    ch = np.asarray(changes, dtype=float).ravel()
    if len(ch) == 0:
        return 1.0
    if len(est) == 0:
        return 0.0
    return float(np.mean(np.min(np.abs(ch[:, None] - est[None, :]), axis=1) <= tolerance))


def label_changes(labels: np.ndarray) -> np.ndarray:
    """Frames where a per-frame label sequence changes value, shape (n,)."""
    labels = np.asarray(labels)
    return np.flatnonzero(labels[1:] != labels[:-1]) + 1


def _labelled(estimated, true) -> tuple[np.ndarray, np.ndarray]:
    """Integer label arrays of equal length, frames with a negative true label dropped."""
    e, t = np.asarray(estimated).ravel(), np.asarray(true).ravel()
    if e.shape != t.shape:
        raise ValueError(f"estimated {e.shape} and true {t.shape} labels differ in length")
    keep = t >= 0
    if not keep.any():
        raise ValueError("no labelled frames (every true label is negative)")
    return e[keep].astype(np.int64), t[keep].astype(np.int64)


def many_to_one_accuracy(estimated, true) -> float:
    """Frame accuracy when every estimated label is mapped to its majority true label.

    Parameters
    ----------
    estimated, true : array-like of int, shape (T,)
        Frames with a negative true label are ignored.
    """
    e, t = _labelled(estimated, true)
    correct = 0
    for lab in np.unique(e):
        correct += np.bincount(t[e == lab]).max()
    return correct / len(t)


def hamming(estimated, true) -> float:
    """Fraction of frames wrong after the best one-to-one map of estimated to true labels.

    Estimated labels left without a partner (more estimated than true labels)
    count as errors. Frames with a negative true label are ignored.
    """
    e, t = _labelled(estimated, true)
    eu, ei = np.unique(e, return_inverse=True)
    tu, ti = np.unique(t, return_inverse=True)
    overlap = np.zeros((len(eu), len(tu)))
    np.add.at(overlap, (ei, ti), 1)
    r, c = linear_sum_assignment(-overlap)
    return 1.0 - overlap[r, c].sum() / len(t)


def strict_scores(pred: np.ndarray, true: np.ndarray) -> dict[str, float]:
    """Many-to-one accuracy and Hungarian Hamming distance, unknown frames (-1) wrong and as a class.

    Parameters
    ----------
    pred, true : ndarray of int, shape (T,)
        Primitive per frame (-1 unknown) and true exercise (frames with a
        negative true label are ignored).

    Returns
    -------
    dict
        ``strict_many_to_one_accuracy`` (each primitive mapped to its
        majority label, unknown frames wrong), ``many_to_one_accuracy``
        (unknown a class of its own), ``strict_hamming`` (one-to-one map of
        primitives to labels, unknown frames wrong), ``hamming`` (unknown a
        class of its own) and ``unknown_fraction``.
    """
    pred, true = np.asarray(pred), np.asarray(true)
    if pred.shape != true.shape or pred.ndim != 1:
        raise ValueError(f"pred {pred.shape} and true {true.shape} must be equal-length 1-D label arrays")
    if not (true >= 0).any():
        raise ValueError("no labelled frames (every true label is negative)")
    keep = true >= 0
    p, t = pred[keep], true[keep]
    n = len(t)
    known = p >= 0
    m2o = sum(np.bincount(t[known & (p == k)]).max() for k in np.unique(p[known])) / n if known.any() else 0.0
    pu, pi = np.unique(p, return_inverse=True)
    tu, ti = np.unique(t, return_inverse=True)
    overlap = np.zeros((len(pu), len(tu)))
    np.add.at(overlap, (pi, ti), 1)
    lenient_ham = 1.0 - overlap[linear_sum_assignment(-overlap)].sum() / n
    ov = overlap[pu >= 0]
    strict_ham = 1.0 - (ov[linear_sum_assignment(-ov)].sum() / n if len(ov) else 0.0)
    return {
        "strict_many_to_one_accuracy": float(m2o),
        "many_to_one_accuracy": float(many_to_one_accuracy(p, t)),
        "strict_hamming": float(strict_ham),
        "hamming": float(lenient_ham),
        "unknown_fraction": float(1 - known.mean()),
    }


def majority_map(pred: np.ndarray, true: np.ndarray) -> np.ndarray:
    """Each frame's estimated label replaced by that label's majority true label (-1: unknown).

    Parameters
    ----------
    pred, true : ndarray of int, shape (T,)
        Estimated labels (-1 unknown) and true labels (frames with a negative one do not vote).

    Returns
    -------
    ndarray of int, shape (T,)
        What :func:`strict_scores`' many-to-one accuracy compares with ``true``.
    """
    pred, true = np.asarray(pred), np.asarray(true)
    if pred.shape != true.shape or pred.ndim != 1:
        raise ValueError(f"pred {pred.shape} and true {true.shape} must be equal-length 1-D label arrays")
    out = np.full(len(pred), -1, dtype=np.int64)
    for k in np.unique(pred[pred >= 0]):
        votes = true[(pred == k) & (true >= 0)]
        if len(votes):
            out[pred == k] = np.bincount(votes).argmax()
    return out


def latencies(pred: np.ndarray, spans, rate: float) -> dict[str, float | int | None]:
    """How long after each span's start the label first equals the span's target.

    Parameters
    ----------
    pred : ndarray of int, shape (T,)
        The label of every frame, as known at that frame.
    spans : iterable of (start, end, target)
        Frame ranges ``[start, end)`` of ``pred`` and the label each should take.
    rate : float
        Frames per second.

    Returns
    -------
    dict
        ``n`` spans; ``reached``, the fraction whose label became right before the span ended;
        ``median_s``, the median latency in seconds with a span never reached counted as
        never (None when half or more were never reached); ``median_reached_s``, the median over
        the spans reached (None if none); ``p90_reached_s``.
    """
    pred = np.asarray(pred)
    lags, never = [], 0
    for a, b, target in spans:
        hit = np.flatnonzero(pred[a:b] == target)
        if len(hit):
            lags.append(hit[0] / rate)
        else:
            never += 1
    n = len(lags) + never
    if n == 0:
        return {"n": 0, "reached": None, "median_s": None, "median_reached_s": None, "p90_reached_s": None}
    ranked = np.sort(lags + [np.inf] * never)
    mid = float(np.median(ranked)) if never < n / 2 else None
    return {
        "n": n,
        "reached": len(lags) / n,
        "median_s": None if mid is None or not np.isfinite(mid) else mid,
        "median_reached_s": float(np.median(lags)) if lags else None,
        "p90_reached_s": float(np.percentile(lags, 90)) if lags else None,
    }
