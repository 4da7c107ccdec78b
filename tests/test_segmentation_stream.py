"""The online segmenter on the demonstrator's motion: accuracy, online = offline, bad input, memory."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from hhmm_gym.metrics import boundary_scores, change_recall, label_changes
from hhmm_gym.motion import load_cmu_trial, paper_protocol, pose_features
from hhmm_gym.motion.synthetic import markov_script
from hhmm_gym.segmentation import OnlineSegmenter, SegmenterConfig, segment_offline
from hhmm_gym.segmentation.plot import plot_segmentation

DATA = Path(__file__).resolve().parents[2] / "shared" / "data" / "cmu"


@pytest.fixture(scope="module")
def protocol():
    m = paper_protocol(0)
    return m, pose_features(m).values


def stream(frames, **kw):
    seg = OnlineSegmenter(rate=30.0, config=SegmenterConfig(**kw))
    out = []
    for x in frames:
        out += seg.push(x)
    return out + seg.flush(), seg


def spans(segs):
    return [(s.start, s.end, s.idle) for s in segs]


def test_online_equals_offline_and_finds_the_primitives(protocol):
    m, F = protocol
    online, seg = stream(F)
    offline, info = segment_offline(F, 30.0)
    assert spans(online) == spans(offline)
    assert seg.forced == 0 and seg.sigma_ == pytest.approx(info["sigma"])
    # segments tile the stream and carry its frames
    assert online[0].start == 0 and online[-1].end == len(F)
    assert all(a.end == b.start for a, b in zip(online, online[1:], strict=False))
    s = online[5]
    np.testing.assert_array_equal(s.frames, F[s.start : s.end])
    scores = boundary_scores(info["boundaries"], m.boundaries[1:], tolerance=0.2 * 30)
    assert scores["boundary_f1"] >= 0.9, scores
    # idle segments lie on the demonstrator's idle spans
    idle_truth = np.array([m.label_names[k] == "idle" for k in m.labels])
    for s in online:
        if s.idle:
            assert idle_truth[s.start : s.end].mean() > 0.6, s
    assert sum(s.idle for s in online) == 3
    # boundaries come out while streaming, a bounded time after they happen
    assert max(seg.settle_delays) < 10 * seg.fs.horizon


def test_bad_frames_are_refused_and_change_nothing(protocol):
    _, F = protocol
    F = F[:600]
    clean, _ = stream(F)
    seg = OnlineSegmenter(rate=30.0)
    out = []
    for i, x in enumerate(F):
        if i == 100:
            with pytest.raises(ValueError, match="59"):
                seg.push(x[:-1])
            with pytest.raises(ValueError, match="NaN"):
                seg.push(np.where(np.arange(59) == 3, np.nan, x))
            with pytest.raises(ValueError, match="1-D"):
                seg.push(np.stack([x, x]))
        out += seg.push(x)
    assert spans(out + seg.flush()) == spans(clean)
    with pytest.raises(RuntimeError, match="flushed"):
        seg.push(F[0])


def test_still_stream_is_one_idle_span_and_no_nan():
    rng = np.random.default_rng(1)
    F = 0.3 + rng.normal(0, 0.002, (400, 10))
    out, seg = stream(F)
    assert [s.idle for s in out] == [True] * len(out)
    assert sum(s.n_frames for s in out) == 400
    assert seg.sigma_ is None  # never calibrated: nothing moved
    const, _ = stream(np.ones((100, 4)))
    assert len(const) == 1 and const[0].idle


def test_short_and_empty_streams():
    seg = OnlineSegmenter(rate=30.0)
    assert seg.flush() == []
    out, _ = stream(np.random.default_rng(0).normal(size=(3, 5)))
    assert sum(s.n_frames for s in out) == 3


def test_memory_stays_bounded_on_a_long_stream():
    m = markov_script(320, seed=3)  # ~6 minutes
    F = pose_features(m).values
    seg = OnlineSegmenter(rate=30.0)
    sizes = []
    n_out = 0
    for i, x in enumerate(F):
        n_out += len(seg.push(x))
        if i % 500 == 499:
            sizes.append(
                (len(seg._frames), len(seg._viterbi._parent), len(seg._pending), seg._smooth.data.size)
            )
    n_out += len(seg.flush())
    assert n_out > 200
    late = np.array(sizes[len(sizes) // 2 :])
    cap = seg.fs.max_segment + 10 * seg.fs.horizon
    assert late.max(axis=0)[0] < cap and late.max(axis=0)[1] < cap
    assert len(set(late[:, 3])) == 1  # the speed history does not grow


def test_config_rules_and_overrides():
    with pytest.raises(ValueError, match="window"):
        SegmenterConfig(window=0)
    with pytest.raises(ValueError, match="horizon"):
        SegmenterConfig(horizon=0.5, window=0.6)
    seg = OnlineSegmenter(rate=120.0, config=SegmenterConfig(window=0.5))
    assert seg.fs.window == 60
    m = paper_protocol(1)
    F = pose_features(m).values
    _, a = segment_offline(F, 30.0, config=SegmenterConfig(direction_speed=None))
    _, b = segment_offline(F * 2.0, 30.0, config=SegmenterConfig(idle_speed=0.1, direction_speed=None))
    # sigma and C follow the data's scale: doubling the motion doubles sigma, C is unitless
    assert b["sigma"] == pytest.approx(2 * a["sigma"], rel=1e-6)
    assert b["switch_cost"] == pytest.approx(a["switch_cost"], rel=1e-6)
    _, c = segment_offline(F, 30.0, config=SegmenterConfig(sigma=1.0, switch_cost=2.5))
    assert (c["sigma"], c["switch_cost"]) == (1.0, 2.5)


@pytest.mark.skipif(not DATA.is_dir(), reason=f"CMU data not found at {DATA}")
def test_cmu_exercise_changes_are_found(tmp_path):
    m = load_cmu_trial("14_14", rate=30.0, data_dir=DATA)
    feats = pose_features(m)
    segs, info = segment_offline(feats.values, 30.0)
    assert change_recall(info["boundaries"], label_changes(m.labels), tolerance=30) >= 0.8
    png = plot_segmentation(
        feats.values, feats.names, 30.0, segs, tmp_path / "seg.png", m.labels, m.label_names
    )
    assert png.stat().st_size > 10_000


def test_a_long_still_spell_is_cut_while_streaming_and_memory_stays_bounded():
    m = paper_protocol(0).slice(0, 300)
    F = pose_features(m).values
    still = np.repeat(F[-1:], 30 * 150, axis=0) + np.random.default_rng(0).normal(0, 1e-3, (4500, 59))
    seg = OnlineSegmenter(rate=30.0, config=SegmenterConfig(max_segment=20.0))
    out, held = [], []
    for x in np.concatenate([F, still]):
        out += seg.push(x)
        held.append(len(seg._frames))
    idle = [s for s in out if s.idle]
    assert len(idle) >= 5 and all(s.n_frames <= 600 for s in idle)  # cut every 20 s, while it lasts
    assert max(held[-3000:]) < 2 * 600 + 400
    offline, _ = segment_offline(np.concatenate([F, still]), 30.0, config=SegmenterConfig(max_segment=20.0))
    assert spans(out + seg.flush()) == spans(offline)
