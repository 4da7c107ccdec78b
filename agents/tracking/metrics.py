"""Closing the loop: which primitives the library recognises in executed motion, against the intended ones."""

from __future__ import annotations

import numpy as np

from hhmm_gym.motion import Motion


def edit_distance(a: list, b: list) -> int:
    """Levenshtein distance between two sequences."""
    d = list(range(len(b) + 1))
    for i, x in enumerate(a, start=1):
        prev, d[0] = d[0], i
        for j, y in enumerate(b, start=1):
            prev, d[j] = d[j], min(d[j] + 1, d[j - 1] + 1, prev + (x != y))
    return d[-1]


def sequence_accuracy(library, references: list[Motion], executed: list[np.ndarray]) -> float:
    """Mean over episodes of 1 - edit distance / length between intended and recognised primitives."""
    accs = []
    for m, q in zip(references, executed, strict=True):
        intended = [int(m.labels[s]) for s in m.boundaries]
        got = recognised_sequence(library, q, m.rate)
        accs.append(max(0.0, 1 - edit_distance(got, intended) / len(intended)))
    return float(np.mean(accs))


def recognised_sequence(library, qpos: np.ndarray, rate: float) -> list[int]:
    """Primitives the library recognises in an executed motion (segmented offline; unknown ones dropped)."""
    from hhmm_gym.motion import pose_features
    from hhmm_gym.segmentation import segment_offline

    segs, _ = segment_offline(pose_features(Motion(qpos, rate)).values, rate)
    out = []
    for s in segs:
        if not s.idle and s.n_frames >= library.config.min_frames:
            pid = library.recognise(s.frames).primitive
            if pid is not None:
                out.append(pid)
    return out
