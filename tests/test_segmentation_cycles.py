"""Cycle cuts: a bout of a periodic movement comes out one repetition per segment, cut at one phase."""

from __future__ import annotations

import numpy as np
import pytest

from hhmm_gym.motion import load_amc, pose_features
from hhmm_gym.motion.amc import default_data_dir
from hhmm_gym.segmentation import OnlineSegmenter, SegmenterConfig, segment_offline
from hhmm_gym.segmentation.cycles import cycle_cuts, period

RATE = 30.0


def circles(n: int, period_frames: float, phase: float = 0.0) -> np.ndarray:
    """Circles in features 2-3 (and a smaller swing in 4): shape (n, 6); the speed never drops."""
    w = 2 * np.pi * (np.arange(n) / period_frames) + phase
    x = np.zeros((n, 6))
    x[:, 2], x[:, 3], x[:, 4] = 0.5 * np.cos(w), 0.5 * np.sin(w), 0.2 * np.cos(w)
    return x


def test_cuts_fall_one_period_apart_at_the_same_phase_wherever_the_segment_starts():
    fs = SegmenterConfig().frames(RATE)
    for phase in (0.0, 1.0, 2.5, 4.0):
        x = circles(130, 24.0, phase)
        cuts = cycle_cuts(x, fs)
        assert len(cuts) >= 4
        assert np.all(np.abs(np.diff(cuts) - 24) <= 1)
        # the phase at every cut is the same, and the same for every start phase
        at = (2 * np.pi * np.array(cuts) / 24.0 + phase) % (2 * np.pi)
        assert np.ptp(np.unwrap(at)) < 0.3
        if phase == 0.0:
            first = at[0]
        assert abs(np.angle(np.exp(1j * (at[0] - first)))) < 0.3
    assert all(fs.min_stroke <= c <= len(x) - fs.min_stroke for c in cuts)


def test_a_movement_that_does_not_repeat_is_not_cut():
    fs = SegmenterConfig().frames(RATE)
    u = np.linspace(0, 1, 90)[:, None]
    stroke = np.hstack([10 * u**3 - 15 * u**4 + 6 * u**5, u**2])  # one smooth stroke
    assert cycle_cuts(stroke, fs) == []
    walk = np.cumsum(np.random.default_rng(0).standard_normal((200, 4)), axis=0) * 0.05
    assert period(walk - walk.mean(0), fs.min_period, fs.max_period, fs.cycle_corr) is None
    assert cycle_cuts(circles(40, 24.0), fs) == []  # fewer than two cycles
    assert cycle_cuts(circles(130, 24.0), SegmenterConfig(cycle_corr=None).frames(RATE)) == []
    with pytest.raises(ValueError, match="cycle_corr"):
        SegmenterConfig(cycle_corr=1.5)
    with pytest.raises(ValueError, match="min_period"):
        SegmenterConfig(min_period=3.0, max_period=2.0)


def test_a_bout_of_circles_streams_out_one_circle_per_segment():
    # 4 s of a slow swing (the segmenter calibrates on it), then 8 s of circles of 0.8 s: the
    # window densities see the circles as one regime, and no stop is there for a turning point
    rng = np.random.default_rng(0)
    t = np.arange(120) / RATE
    swing = np.zeros((120, 6))
    swing[:, 0], swing[:, 1] = 0.6 * np.sin(np.pi * t), 0.3 * np.sin(np.pi * t)
    x = np.concatenate([swing, circles(240, 24.0)]) + 0.005 * rng.standard_normal((360, 6))
    seg = OnlineSegmenter(rate=RATE)
    online = [s for f in x for s in seg.push(f)] + seg.flush()
    offline = segment_offline(x, RATE)[0]
    assert [(s.start, s.end, s.cut) for s in online] == [(s.start, s.end, s.cut) for s in offline]
    inside = [s for s in online if s.start >= 130 and s.end <= 345]
    assert len(inside) >= 7 and sum(s.cut == "cycle" for s in online) >= 5
    assert all(s.n_frames <= 1.4 * 24 for s in inside)
    # the cuts are one period apart (a boundary the window densities put inside the bout may
    # cut a cycle short, so only most of them)
    phase = np.array([s.start for s in inside]) % 24
    assert np.mean(np.abs(((phase - np.median(phase)) + 12) % 24 - 12) <= 2) >= 0.7
    without = segment_offline(x, RATE, SegmenterConfig(cycle_corr=None))[0]
    assert max(s.n_frames for s in without if s.start >= 120) > 2 * 24


def test_real_arm_circles_come_out_one_circle_each():
    # CMU 14_14, 19.5-29.5 s: about 12 arm circles, which the window densities and the turning
    # points cut into pieces of 1 to 4 circles
    m = load_amc(default_data_dir() / "14_14.amc", rate=RATE)
    x = pose_features(m).values
    labels = np.asarray(load_amc(default_data_dir() / "14_14.amc", rate=RATE, labels=_labels()).labels)
    arm = np.flatnonzero(labels == 4)  # ArmCircle
    a, b = arm[0], arm[-1] + 1

    def pieces(cfg: SegmenterConfig) -> list[int]:
        segs = segment_offline(x, RATE, cfg)[0]
        return [s.n_frames for s in segs if s.start >= a and s.end <= b and not s.idle]

    P = period(x[a:b] - x[a:b].mean(0), 12, 75, 0.5)
    assert P is not None and 24 <= P <= 40  # about 1 s a circle
    with_cycles, without = pieces(SegmenterConfig()), pieces(SegmenterConfig(cycle_corr=None))
    assert max(without) > 3 * P  # several circles in one segment
    assert max(with_cycles) <= 1.6 * P
    assert len(with_cycles) > len(without)


def _labels():
    return default_data_dir() / "labels" / "14_14.txt"
