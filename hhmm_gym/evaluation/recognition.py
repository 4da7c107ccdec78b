"""Watched segments re-recognised by a library, and segment labels painted onto frames.

The one place that turns a learner's segments into per-frame primitive
labels: the main job's report, the sweep, ``scripts/eval_cmu.py`` and the
generation report all use it, so "final labels" mean the same everywhere.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from ..metrics import label_changes, latencies, majority_map, strict_scores


def _field(s, key: str, default=None):
    return s.get(key, default) if isinstance(s, dict) else getattr(s, key, default)


def recognise_segments(
    library,
    segments: Sequence,
    features: np.ndarray | None = None,
    start: int = 0,
    frames: Sequence[np.ndarray | None] | None = None,
) -> list[int | None]:
    """The library's primitive for each segment (None: idle, skipped, too short, unknown or not given).

    Parameters
    ----------
    library : PrimitiveLibrary
    segments : list of dict or Segment
        With ``start``, ``end`` (stream frames) and ``idle``; a dict may mark ``skipped``.
    features : ndarray, shape (T, K), optional
        The frames from stream frame ``start`` on; a segment is clipped to them.
    start : int
        Stream frame of ``features[0]``.
    frames : list of ndarray or None, optional
        Instead of ``features``: each segment's own frames, shape (end - start, K)
        (None where they were not kept).

    Returns
    -------
    list of int or None, one per segment
    """
    if (features is None) == (frames is None):
        raise ValueError("give either features or frames")
    out: list[int | None] = []
    for i, s in enumerate(segments):
        if _field(s, "idle") or _field(s, "skipped") or library.n_primitives == 0:
            out.append(None)
            continue
        if frames is not None:
            x = frames[i]
        else:
            a, b = max(int(_field(s, "start")) - start, 0), min(int(_field(s, "end")) - start, len(features))
            x = features[a:b] if b > a else None
        out.append(None if x is None or len(x) < 2 else library.recognise(x).primitive)
    return out


def recognise_watched(learner) -> list[int | None]:
    """Each of the learner's segments re-recognised by its library, from the frames it kept.

    ``history`` keeps the newest segments' frames; older ones are None. From
    the learner's own frames, so frames it was never given (skipped bad
    frames) shift nothing.
    """
    return recognise_segments(learner.library, learner.segments, frames=learner.watched_frames())


def paint_frames(segments: Sequence, ids: Sequence[int | None], n: int, start: int = 0) -> np.ndarray:
    """Per-frame ids for stream frames ``start .. start + n``: each segment's id over its frames.

    Parameters
    ----------
    segments : list of dict or Segment
    ids : list of int or None
        One per segment; None is painted -1 (unknown or idle).
    n, start : int

    Returns
    -------
    ndarray of int, shape (n,)
    """
    out = np.full(n, -1, dtype=np.int64)
    for s, i in zip(segments, ids, strict=True):
        a, b = max(int(_field(s, "start")) - start, 0), min(int(_field(s, "end")) - start, n)
        if i is not None and b > a:
            out[a:b] = i
    return out


def online_and_final_labels(learner, features: np.ndarray, start: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Per-frame primitive ids (-1 unknown or idle) for the frames ``features`` the learner watched.

    Parameters
    ----------
    learner : IncrementalHHMMLearner
    features : ndarray, shape (n, K)
        What it watched from stream frame ``start`` on.
    start : int

    Returns
    -------
    online : ndarray of int, shape (n,)
        Each segment's primitive as recognised when it arrived.
    final : ndarray of int, shape (n,)
        Every segment re-recognised by the final library.
    """
    segs = learner.segments
    n = len(features)
    online = paint_frames(segs, [s["primitive"] for s in segs], n, start)
    final = paint_frames(segs, recognise_segments(learner.library, segs, features, start), n, start)
    return online, final


def label_runs(labels: np.ndarray) -> list[tuple[int, int, int]]:
    """``(start, end, label)`` of each run of equal labels, runs of negative labels left out."""
    labels = np.asarray(labels)
    edges = np.concatenate([[0], label_changes(labels), [len(labels)]]).astype(int)
    return [(a, b, int(labels[a])) for a, b in zip(edges[:-1], edges[1:], strict=True) if labels[a] >= 0]


def per_frame_report(learner, true: np.ndarray, start: int = 0) -> dict:
    """The learner's per-frame online labels of stream frames ``start .. start + len(true)``, scored.

    Parameters
    ----------
    learner : IncrementalHHMMLearner
    true : ndarray of int, shape (n,)
        The true exercise of each frame (-1: unlabelled).
    start : int

    Returns
    -------
    dict
        :func:`~hhmm_gym.metrics.strict_scores` of the labels; ``repetition_latency``: from each
        segment's start until the label is the primitive the segment was recognised as when it
        closed (the revised label; segments not recognised then are left out); ``bout_latency``:
        from the start of each run of one true exercise until the label's exercise (its majority
        exercise over these frames) is that one (:func:`~hhmm_gym.metrics.latencies`).
    """
    n = len(true)
    per = learner.online.labels[start : start + n]
    if len(per) < n:
        raise ValueError(f"the learner labelled {len(per)} frames from frame {start}, not {n}")
    rate = learner.config.rate
    spans = [
        (max(s["start"] - start, 0), min(s["end"] - start, n), s["primitive"])
        for s in learner.segments
        if s["primitive"] is not None and s["end"] > start and s["start"] < start + n
    ]
    return {
        **strict_scores(per, true),
        "repetition_latency": latencies(per, spans, rate),
        "bout_latency": latencies(majority_map(per, true), label_runs(true), rate),
    }
