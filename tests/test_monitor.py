"""Activity monitoring: each injected anomaly is flagged, a normal performance is not."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import envs  # noqa: F401  (registers the ids)
from hhmm_gym.errors import BadFrameError
from hhmm_gym.learner import IncrementalHHMMLearner
from hhmm_gym.monitor import SIGNALS, ActivityMonitor, MonitorConfig
from hhmm_gym.motion import paper_protocol, pose_features
from hhmm_gym.motion.anomalies import KINDS, anomalous_stream, cycle_chain, normal_features

FLAG = {
    "unseen": "unknown movement",
    "order": "unusual order",
    "slow": "unusual execution: slower",
    "small": "unusual execution: smaller",
    "tremor": "unusual execution: shaky",
}


@pytest.fixture(scope="module")
def trained() -> IncrementalHHMMLearner:
    rng = np.random.default_rng(0)
    lr = IncrementalHHMMLearner()
    for f in normal_features(120, rng):
        lr.observe(f)
    lr.flush()
    return lr


def test_the_anomalous_stream_is_what_it_says():
    P, names = cycle_chain()
    assert np.allclose(P.sum(axis=1), 1.0)
    F, anomalies, _ = anomalous_stream(120, np.random.default_rng(5), per_kind=2)
    kinds = [a.kind for a in anomalies]
    for k in KINDS:
        assert kinds.count(k) >= 2  # a jump in the order may break the next transition too
    assert all(0 <= a.start < a.end <= len(F) for a in anomalies)
    assert np.isfinite(F).all()
    slow = next(a for a in anomalies if a.kind == "slow")
    assert slow.end - slow.start > 2 * 1.6 * 30  # a go and its return, at half speed
    with pytest.raises(ValueError, match="kinds"):
        anomalous_stream(120, np.random.default_rng(5), kinds=("sneeze",))


def test_each_injected_anomaly_is_flagged_by_its_own_flag(trained):
    F, anomalies, _ = anomalous_stream(120, np.random.default_rng(1), per_kind=1)
    reps = ActivityMonitor(trained).watch(F)
    for a in anomalies:
        over = [r for r in reps if not r.idle and min(r.end, a.end) > max(r.start, a.start)]
        flags = {f for r in over for f in r.flags}
        assert FLAG[a.kind] in flags, (a, flags)
        assert max(r.score for r in over) > 4.0


def test_a_normal_performance_is_not_flagged(trained):
    F = normal_features(60, np.random.default_rng(2))
    mon = ActivityMonitor(trained)
    reps = [r for r in mon.watch(F) if not r.idle]
    assert len(reps) >= 50
    assert all(r.primitive is not None for r in reps)  # every movement known
    assert sum(bool(r.flags) for r in reps) <= 0.03 * len(reps)
    assert np.median([r.score for r in reps]) < 2.0
    assert mon.summary()["segments"] == len(reps)
    # a threshold is a threshold: higher, fewer flags
    strict = [r for r in ActivityMonitor(trained, MonitorConfig(threshold=8.0)).watch(F) if r.flags]
    assert len(strict) <= sum(bool(r.flags) for r in reps)


def test_calibration_sets_each_signal_threshold_from_a_normal_performance(trained):
    mon = ActivityMonitor(trained)
    before = dict(mon.thresholds)
    with pytest.raises(ValueError, match="at least 10"):
        mon.calibrate(normal_features(3, np.random.default_rng(4)))
    with pytest.raises(ValueError, match="false_alarm"):
        mon.calibrate(normal_features(60, np.random.default_rng(4)), false_alarm=0.7)
    assert mon.thresholds == before  # a refused calibration changes nothing
    cal = mon.calibrate(normal_features(60, np.random.default_rng(4)), false_alarm=0.01)
    th = mon.thresholds
    assert set(th) == set(SIGNALS) and cal["thresholds"] == th and cal["segments"] >= 40
    assert all(v >= 2.0 for v in th.values())
    assert len({round(v, 3) for v in th.values()}) > 1  # one per signal, not one number for all
    assert mon.reports == []  # the calibration stream is not reported
    reps = []
    for seed in (2, 7):  # other normal performances: about the target share flagged (all at 2 z: 0.2)
        reps += [r for r in mon.watch(normal_features(60, np.random.default_rng(seed))) if not r.idle]
        mon.reset()
    assert sum(bool(r.flags) for r in reps) <= 0.03 * len(reps)
    for r in reps:
        assert (r.level > 1.0) == bool(r.flags)  # every flag is a signal past its own threshold
    mon.reset()
    F, anomalies, _ = anomalous_stream(120, np.random.default_rng(1), per_kind=1)
    reps = mon.watch(F)
    for a in anomalies:  # and the anomalies are still flagged, each by its own flag
        over = [r for r in reps if not r.idle and min(r.end, a.end) > max(r.start, a.start)]
        assert FLAG[a.kind] in {f for r in over for f in r.flags}, a


def test_bad_input_is_refused_and_changes_nothing(trained):
    with pytest.raises(ValueError, match="no primitives"):
        ActivityMonitor(IncrementalHHMMLearner())
    with pytest.raises(ValueError, match="threshold"):
        MonitorConfig(threshold=float("nan"))
    mon = ActivityMonitor(trained)
    F = normal_features(6, np.random.default_rng(3))
    for f in F[:50]:
        mon.push(f)
    bad = F[50].copy()
    bad[3] = np.nan
    with pytest.raises(BadFrameError):
        mon.push(bad)
    assert mon.n_frames == 50
    with pytest.raises(ValueError):
        mon.push(F[50][:10])
    rest = [r for f in F[50:] for r in mon.push(f)] + mon.flush()
    clean = ActivityMonitor(trained).watch(F)
    assert [(r.start, r.end, r.primitive) for r in mon.reports] == [
        (r.start, r.end, r.primitive) for r in clean
    ]
    assert rest or mon.reports


def test_demo_stream_reports_the_monitor_in_info():
    lr = IncrementalHHMMLearner()
    m = paper_protocol(0)
    for f in pose_features(m).values:
        lr.observe(f)
    lr.flush()
    mon = ActivityMonitor(lr)
    env = gym.make("hhmm_gym/DemoStream-v0", source="synthetic", seed=1, monitor=mon)
    obs, info = env.reset()
    got = list(info["monitor"])
    done = False
    while not done:
        obs, _, term, trunc, info = env.step(np.clip(obs, -10, 10))
        got += info["monitor"]
        done = term or trunc
    assert len(got) == len(mon.reports) > 50
    assert {"start", "end", "primitive", "score", "flags", "z"} <= set(got[0])
    assert sum(bool(r["flags"]) for r in got if not r["idle"]) <= 0.1 * len(got)
    env.reset()
    assert mon.reports == [] and mon.n_frames == 1  # a new episode, a new stream
    env.close()
    with pytest.raises(TypeError, match="ActivityMonitor"):
        gym.make("hhmm_gym/DemoStream-v0", monitor="yes")


def test_a_learner_that_monitors_judges_each_segment_before_learning_it(tmp_path):
    rng = np.random.default_rng(4)
    lr = IncrementalHHMMLearner()
    lr.start_monitoring()
    F = normal_features(80, rng)
    events = [e for f in F for e in lr.observe(f)] + lr.flush()
    reports = [e.report for e in events if e.kind == "monitor"]
    segs = [e for e in events if e.kind == "segment"]
    assert len(reports) == len(segs) == len(lr.segments)
    moving = [r for r in reports if not r.idle]
    first = moving[0]
    assert first.flags == ["unknown movement"] and first.primitive is None  # nothing learned yet
    late = moving[len(moving) // 2 :]
    assert sum(r.primitive is not None for r in late) >= 0.8 * len(late)  # once primitives formed
    assert sum(bool(r.flags) for r in late) <= 0.2 * len(late)
    for r, s in zip(reports, lr.segments, strict=True):
        assert (r.start, r.end) == (s["start"], s["end"])
    # the monitor is not saved with the learner; a loaded learner learns on without it
    path = lr.save(tmp_path / "learner.npz")
    back = IncrementalHHMMLearner.load(path)
    assert back.monitor is None
    unknown = anomalous_stream(60, np.random.default_rng(6), per_kind=1, kinds=("unseen",))
    lr2 = IncrementalHHMMLearner()
    for f in F:
        lr2.observe(f)
    mon = lr2.start_monitoring()
    t0 = lr2.n_frames  # the learner's frames go on counting
    ev = [e for f in unknown[0] for e in lr2.observe(f)]
    a = unknown[1][0]
    over = [e.report for e in ev if e.kind == "monitor"]
    over = [r for r in over if min(r.end, t0 + a.end) > max(r.start, t0 + a.start)]
    assert any("unknown movement" in r.flags for r in over)
    assert mon.reports and all(r in mon.reports for r in over)


def test_watched_transitions_count_direct_successions_only():
    from hhmm_gym.monitor import watched_transitions

    w = watched_transitions([0, 1, None, 2, 1, 2, 7], 3)
    expect = np.zeros((3, 3), dtype=int)
    expect[0, 1] = expect[2, 1] = expect[1, 2] = 1  # 1 -> 2 across the idle span is not counted once more
    np.testing.assert_array_equal(w, expect)


def test_a_watched_transition_the_upper_hmm_missed_is_not_an_unusual_order(trained, monkeypatch):
    """The upper HMM learns online, from partial sequences cut where a segment was not known yet
    (often at a change of exercise): a transition the learner watched can be missing from its rows."""
    import copy

    import hhmm_gym.monitor as monitor_module
    from hhmm_gym.evaluation.recognition import recognise_watched

    def successions(ids):
        return [(a, b) for a, b in zip(ids[:-1], ids[1:], strict=True) if a is not None and b is not None]

    lr = copy.deepcopy(trained)
    watched = successions(recognise_watched(lr))
    F = normal_features(60, np.random.default_rng(2))
    seen = successions([r.primitive for r in ActivityMonitor(lr).watch(F) if not r.idle])
    # the rarest watched transition that the monitored stream makes too (a change of exercise is rare)...
    a, b = min((p for p in set(watched) if p in seen), key=watched.count)
    A = lr.upper.transmat_
    A[a, b] = 1e-3  # ...and that the upper HMM's row has not learned
    A[a] /= A[a].sum()

    def order_flags(mon):
        reps = [r for r in mon.watch(F) if not r.idle]
        hits = [r for r, s in zip(reps[1:], reps[:-1], strict=True) if (s.primitive, r.primitive) == (a, b)]
        assert hits  # the monitored stream makes that transition
        return sum("unusual order" in r.flags for r in hits), len(hits)

    flagged, n = order_flags(ActivityMonitor(lr))
    assert flagged == 0, (flagged, n)
    # without the watched transitions, each one is flagged: the mechanism is what keeps them usual
    monkeypatch.setattr(monitor_module, "watched_transitions", lambda ids, n: np.zeros((n, n), dtype=int))
    flagged, n = order_flags(ActivityMonitor(lr))
    assert flagged >= n // 2, (flagged, n)
