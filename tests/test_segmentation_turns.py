"""Turning-point cuts: a movement and its return, repeated back to back, come out as separate segments."""

from __future__ import annotations

import numpy as np
import pytest

from hhmm_gym.metrics import boundary_scores
from hhmm_gym.motion import pose_features
from hhmm_gym.motion.synthetic import generate
from hhmm_gym.segmentation import OnlineSegmenter, SegmenterConfig, segment_offline
from hhmm_gym.segmentation.stages import turning_points


def strokes(ends: list[float], n: int = 40) -> np.ndarray:
    """A 1-feature path through ``ends`` with a minimum-jerk stroke of n frames between each."""
    u = np.linspace(0, 1, n, endpoint=False)
    s = 10 * u**3 - 15 * u**4 + 6 * u**5
    path = [a + (b - a) * s for a, b in zip(ends[:-1], ends[1:], strict=True)]
    return np.concatenate(path + [np.array([ends[-1]])])[:, None]


def test_one_stroke_is_not_cut_and_a_stroke_and_its_return_are():
    fs = SegmenterConfig().frames(30.0)
    assert turning_points(strokes([0.0, 0.5]), fs) == []
    cuts = turning_points(strokes([0.0, 0.5, 0.0, 0.5]), fs)
    assert len(cuts) == 2
    assert abs(cuts[0] - 40) <= 2 and abs(cuts[1] - 80) <= 2  # at the stops
    # a stroke that only slows down (to half its speed) is one movement
    slow = np.concatenate([strokes([0.0, 0.3])[:-1, 0], 0.3 + np.linspace(0, 0.4, 60)])[:, None]
    assert turning_points(slow, fs) == []


def test_cuts_respect_min_stroke_and_can_be_turned_off():
    fs = SegmenterConfig().frames(30.0)
    # a long stroke, then a short return of 0.2 s: any cut leaves min_stroke on both sides
    tail = np.concatenate([strokes([0.0, 0.5])[:-1], strokes([0.5, 0.2], n=6)])
    for x in (tail, tail[::-1].copy()):
        cuts = turning_points(x, fs)
        assert all(fs.min_stroke <= c <= len(x) - fs.min_stroke for c in cuts)
    assert turning_points(tail, SegmenterConfig(min_stroke=0.5).frames(30.0)) == []  # 15 frames: no room
    off = SegmenterConfig(turn_ratio=None).frames(30.0)
    assert turning_points(strokes([0.0, 0.5, 0.0, 0.5]), off) == []
    with pytest.raises(ValueError, match="turn_ratio"):
        SegmenterConfig(turn_ratio=1.5)


def test_repeated_twists_come_out_one_stroke_per_segment():
    # Side arm raises first (the segmenter calibrates its switching cost on
    # them), then six small twists and returns back to back: the window
    # densities see one back-and-forth regime; the stops between strokes cut it.
    m = generate(["SAR", "SAL"] * 2 + ["TL", "TR"] * 6, np.random.default_rng(0))
    x = pose_features(m).values
    seg = OnlineSegmenter(rate=30.0)
    segs = [s for f in x for s in seg.push(f)] + seg.flush()
    assert [(s.start, s.end) for s in segs] == [(s.start, s.end) for s in segment_offline(x, 30.0)[0]]
    moving = [s for s in segs if not s.idle]
    assert len(moving) == 16
    for s in moving:
        lab = m.labels[s.start : s.end]
        assert np.bincount(lab).max() >= 0.8 * len(lab)  # one stroke each
    found = np.array([s.start for s in segs[1:]])
    assert boundary_scores(found, m.boundaries[1:], tolerance=0.2 * 30)["boundary_f1"] >= 0.9
    off = segment_offline(x, 30.0, config=SegmenterConfig(turn_ratio=None))[0]
    assert sum(not s.idle for s in off) <= 10  # without the turning points, twists merge
