"""Per-frame labels from a learner's segments: one helper for the report, the sweep and the evaluations."""

from __future__ import annotations

from collections import deque

import numpy as np
import pytest

from agents.commands.learn_report import _final_labels
from agents.commands.sweep import frame_labels
from hhmm_gym.evaluation.recognition import online_and_final_labels, paint_frames, recognise_segments
from hhmm_gym.motion import paper_protocol, pose_features
from tests.conftest import watched


def test_paint_clips_to_the_window_and_leaves_unknown_at_minus_one():
    segs = [{"start": 0, "end": 5}, {"start": 5, "end": 9}, {"start": 9, "end": 14}]
    np.testing.assert_array_equal(
        paint_frames(segs, [2, None, 7], 10, start=3), [2, 2, -1, -1, -1, -1, 7, 7, 7, 7]
    )
    with pytest.raises(ValueError):
        paint_frames(segs, [1, 2], 10)


def test_final_labels_agree_between_the_report_the_sweep_and_the_evaluation():
    lr = watched(0, 1500)
    F = pose_features(paper_protocol(0).slice(0, 1500)).values
    assert lr.library.n_primitives >= 3
    online, final = online_and_final_labels(lr, F)
    ids = recognise_segments(lr.library, lr.segments, F)
    moving = [i for s, i in zip(lr.segments, ids, strict=True) if not s["idle"]]
    assert sum(i is not None for i in moving) >= 0.8 * len(moving)  # the final library knows its movements
    np.testing.assert_array_equal(final, _final_labels(lr, len(F)))  # from the frames the learner kept
    for a, b in zip(frame_labels(lr, 0, len(F), F), (online, final), strict=True):
        np.testing.assert_array_equal(a, b)
    # a window of the stream: the same labels, clipped
    on_w, fin_w = online_and_final_labels(lr, F[300:900], start=300)
    np.testing.assert_array_equal(on_w, online[300:900])
    inner = [s for s in lr.segments if s["start"] >= 300 and s["end"] <= 900]
    for s in inner:
        np.testing.assert_array_equal(fin_w[s["start"] - 300 : s["end"] - 300], final[s["start"] : s["end"]])
    assert (online[[s["start"] for s in lr.segments if s["idle"]]] == -1).all()
    with pytest.raises(ValueError, match="either"):
        recognise_segments(lr.library, lr.segments)


def test_the_reports_final_labels_cover_segments_older_than_the_kept_history():
    """A learner keeps the frames of its newest ``max_history`` segments only; the report, given
    the frames it observed, still re-recognises every segment, as if all had been kept."""
    lr = watched(0, 1500)
    F = pose_features(paper_protocol(0).slice(0, 1500)).values
    full = _final_labels(lr, len(F))
    np.testing.assert_array_equal(_final_labels(lr, len(F), F), full)  # all kept: the same either way
    kept = 10
    assert len(lr.segments) > 3 * kept
    lr.history = deque(list(lr.history)[-kept:], maxlen=kept)  # as LearnerConfig(max_history=10) keeps
    old = lr.segments[-kept - 1]["end"]  # frames before it belong to segments no longer kept
    short = _final_labels(lr, len(F))
    assert (short[:old] == -1).all() and (full[:old] >= 0).any()
    np.testing.assert_array_equal(short[old:], full[old:])
    np.testing.assert_array_equal(_final_labels(lr, len(F), F), full)
