"""The per-frame label of the movement in progress (hhmm_gym.primitives.online) and its measures."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from envs.sources import load_source
from hhmm_gym import backend
from hhmm_gym.errors import FormatError
from hhmm_gym.evaluation.recognition import label_runs, per_frame_report
from hhmm_gym.learner import IncrementalHHMMLearner
from hhmm_gym.metrics import latencies, majority_map
from hhmm_gym.motion import pose_features
from hhmm_gym.motion.features import feature_names
from hhmm_gym.primitives import LibraryConfig, PrimitiveLibrary
from hhmm_gym.primitives.online import UNKNOWN, OnlineRecognizer

LEGACY = Path(__file__).parent / "data" / "legacy"
RATE = 30.0


def _movement(which: int, n: int, rng: np.random.Generator) -> np.ndarray:
    """Out and back from rest on two of four features (``which`` 0: the first two, 1: the last two)."""
    t = np.linspace(0.0, 1.0, n)
    x = np.zeros((n, 4))
    x[:, 2 * which] = np.sin(np.pi * t)
    x[:, 2 * which + 1] = 0.5 * np.sin(2 * np.pi * t)
    return x + rng.normal(0.0, 0.01, x.shape)


@pytest.fixture(scope="module")
def two_primitives():
    """A library that learned two movements from six segments of each (their true order interleaved)."""
    rng = np.random.default_rng(0)
    lib = PrimitiveLibrary(rate=RATE)
    for i in range(12):
        lib.observe(_movement(i % 2, int(rng.integers(28, 34)), rng), label="AB"[i % 2])
    assert lib.n_primitives == 2
    test, truth = [], []
    for i in range(10):  # a continuous stream: A B A B ..., each from rest to rest
        seg = _movement(i % 2, 30, rng)
        test.append(seg)
        truth += [i % 2] * len(seg)
    pid = {w: lib.recognise(_movement(w, 30, rng)).primitive for w in (0, 1)}
    assert sorted(pid.values()) == [0, 1]
    return lib, np.concatenate(test), np.array([pid[w] for w in truth])


def test_the_label_names_each_movement_while_it_happens(two_primitives):
    lib, frames, want = two_primitives
    rec = OnlineRecognizer()
    got = np.array([rec.step(lib, x) for x in frames])
    assert np.array_equal(rec.labels, got)
    assert np.mean(got == want) >= 0.9
    # from each movement's start: right within a sixth of a second, long before it ends (30 frames)
    lag = [np.flatnonzero(got[a:b] == p)[0] for a, b, p in label_runs(want)[1:]]
    assert max(lag) <= 5
    # the label of the last closed segment (what the library knows without it) is always a movement late
    late = np.concatenate([np.full(30, UNKNOWN)] + [np.full(30, want[30 * (i - 1)]) for i in range(1, 10)])
    assert np.mean(late == want) < 0.1
    post = rec.posterior()
    assert post.shape == (2,) and post.sum() == pytest.approx(1.0) and post[want[-1]] > 0.9


def test_compiled_and_numpy_steps_give_the_same_filter(two_primitives):
    lib, frames, _ = two_primitives
    runs = {}
    for name in ("numpy", "numba"):
        with backend.use_backend(name):
            rec = OnlineRecognizer()
            labels = [rec.step(lib, x) for x in frames]
            runs[name] = (labels, rec._alpha.copy())
    assert runs["numpy"][0] == runs["numba"][0]
    np.testing.assert_allclose(runs["numpy"][1], runs["numba"][1], rtol=1e-10, atol=1e-14)


@pytest.mark.parametrize("weight", [1.0, 0.5])
def test_a_frame_is_encoded_as_the_library_observes_the_frames_before_it(weight):
    rng = np.random.default_rng(1)
    K = len(feature_names())
    lib = PrimitiveLibrary(n_features=K, config=LibraryConfig(extremity_weight=weight))
    lib.observe(rng.normal(size=(20, K)))  # a segment, so that the library has its settings in use
    net_rows = [rng.normal(size=K) for _ in range(6)]
    from hhmm_gym.primitives.online import _Network

    enc = _Network.encode.__get__(type("N", (), {"library": lib, "span": 2, "rate": lib.rate})())
    for n in (1, 2, 3, 6):
        recent = net_rows[:n][-3:]
        np.testing.assert_allclose(enc(recent), lib.observation(np.array(recent))[-1], rtol=1e-12)


def test_a_merge_renumbers_past_labels_and_pools_the_filter():
    rec = OnlineRecognizer()
    rec._labels[:6] = [UNKNOWN, 0, 1, 2, 1, 2]
    rec._n = 6
    rec._alpha = np.array([[0.1, 0.1], [0.3, 0.2], [0.2, 0.1]])
    rec._n_states = [2, 2, 2]
    rec.renumber(0, 1)
    assert rec.labels.tolist() == [UNKNOWN, 0, 0, 1, 0, 1]
    np.testing.assert_allclose(rec._alpha, [[0.4, 0.3], [0.2, 0.1]])
    assert rec._n_states == [2, 2] and rec._net is None


def test_the_learner_labels_every_frame_and_a_checkpoint_goes_on_as_the_uninterrupted_run(tmp_path):
    motion = load_source("synthetic", "paper", seed=0)
    F = pose_features(motion).values[:1500]
    full = IncrementalHHMMLearner()
    for x in F:
        full.observe(x)
    part = IncrementalHHMMLearner()
    for x in F[:900]:
        part.observe(x)
    part.save(tmp_path / "l.npz")
    resumed = IncrementalHHMMLearner.load(tmp_path / "l.npz")
    for x in F[900:]:
        resumed.observe(x)
    assert len(full.online.labels) == full.n_frames == 1500
    np.testing.assert_array_equal(resumed.online.labels, full.online.labels)
    M = full.library.n_primitives
    assert full.online.labels.max() < M
    assert (full.online.labels[-300:] >= 0).all()  # once primitives exist, every frame is named


def test_a_learner_file_from_before_the_labels_loads_with_its_frames_unlabelled_and_goes_on():
    learner = IncrementalHHMMLearner.load(LEGACY / "learner_gmm-hmm_v2.npz")  # a mixture library
    n0 = learner.n_frames
    assert (learner.online.labels == UNKNOWN).all() and len(learner.online.labels) == n0
    F = pose_features(load_source("synthetic", "paper", seed=0)).values
    for x in F[n0 : n0 + 90]:
        learner.observe(x)
    new = learner.online.labels[n0:]
    assert len(new) == 90 and (new >= 0).all() and new.max() < learner.library.n_primitives


def test_a_checkpoint_whose_labels_name_a_missing_primitive_is_refused(tmp_path):
    learner = IncrementalHHMMLearner()
    F = pose_features(load_source("synthetic", "paper", seed=0)).values
    for x in F[:600]:
        learner.observe(x)
    IncrementalHHMMLearner.load(learner.save(tmp_path / "good.npz"))  # as it is: accepted
    learner.online._labels[3] = learner.library.n_primitives
    learner.save(tmp_path / "bad.npz")
    with pytest.raises(FormatError, match="labels a frame with a primitive the library does not have"):
        IncrementalHHMMLearner.load(tmp_path / "bad.npz")


def test_the_settings_are_checked():
    with pytest.raises(ValueError, match="OnlineRecognizer.restart"):
        OnlineRecognizer(restart=1.5)
    from hhmm_gym.learner import LearnerConfig

    with pytest.raises(ValueError, match="LearnerConfig.online_upper_weight"):
        LearnerConfig(online_upper_weight=-0.1)


def test_latencies_and_the_majority_map_on_known_labels():
    pred = np.array([-1, 0, 0, 1, 1, 1, 2, 2, 0, 0])
    spans = [(0, 3, 0), (3, 6, 1), (6, 8, 0), (8, 10, 0)]
    lat = latencies(pred, spans, rate=10.0)
    # reached after 0.1 s, at once, never, at once
    assert lat["n"] == 4 and lat["reached"] == 0.75
    assert lat["median_reached_s"] == pytest.approx(0.0)
    assert lat["median_s"] == pytest.approx(0.05)  # (0, 0, 0.1, never): the middle two
    assert latencies(pred, [(6, 8, 0), (6, 8, 1)], 10.0)["median_s"] is None  # half never: no median
    true = np.array([5, 5, 5, 7, 7, 7, 7, -1, 5, 5])
    assert majority_map(pred, true).tolist() == [-1, 5, 5, 7, 7, 7, 7, 7, 5, 5]
    assert label_runs(true) == [(0, 3, 5), (3, 7, 7), (8, 10, 5)]


def test_the_report_scores_the_learners_own_labels():
    learner = IncrementalHHMMLearner()
    motion = load_source("synthetic", "paper", seed=0)
    F = pose_features(motion).values[:1200]
    for x in F:
        learner.observe(x)
    true = motion.labels[:1200]
    rep = per_frame_report(learner, true)
    assert 0 < rep["strict_many_to_one_accuracy"] <= 1
    assert rep["repetition_latency"]["n"] == sum(s["primitive"] is not None for s in learner.segments)
    assert rep["bout_latency"]["n"] == len(label_runs(true))
    with pytest.raises(ValueError, match="labelled 200 frames"):
        per_frame_report(learner, true, start=1000)


@pytest.mark.parametrize("name", ["numpy", "numba"])
def test_a_frame_only_an_unreachable_state_explains_moves_the_filter_there(name):
    # primitive 0 holds the probability; only primitive 1's second state explains the frame, by
    # more than exp can tell apart from zero (what sharp real-motion emissions give: a crash before)
    from hhmm_gym.primitives.online import _Network

    alpha = np.array([[0.0, 1.0], [0.0, 0.0]])
    log_b = np.array([[-2000.0, -2000.0], [-2000.0, 0.0]])
    trans = np.array([[[0.9, 0.1], [0.0, 0.8]], [[0.9, 0.1], [0.0, 0.8]]])
    leave = np.array([[0.0, 0.2], [0.0, 0.2]])
    start = np.array([[1.0, 0.0], [1.0, 0.0]])
    args = (log_b, trans, leave, np.full((2, 2), 0.5), start, np.array([2, 2], dtype=np.int64), 1e-3)
    if name == "numpy":
        label = _Network.step_numpy(alpha, *args)
    else:
        from hhmm_gym.hmm.kernels import network_step

        label = network_step(alpha, *args)
    assert label == 1
    np.testing.assert_allclose(alpha, [[0.0, 0.0], [0.0, 1.0]])


def test_a_long_markov_stream_is_labelled_frame_for_frame():
    # the stream on which such a frame first came up (frame 4339 of 120 Markov primitives)
    motion = load_source("synthetic", "markov", seed=0, n_primitives=120)
    learner = IncrementalHHMMLearner()
    for x in pose_features(motion).values:
        learner.observe(x)
    labels = learner.online.labels
    assert len(labels) == learner.n_frames and np.isfinite(learner.online._alpha).all()
    assert learner.online._alpha.sum() == pytest.approx(1.0)
    assert (labels[-1000:] >= 0).all()


def test_a_network_built_from_kept_chains_is_the_network_built_afresh():
    from hhmm_gym.primitives.online import _Network

    motion = load_source("synthetic", "paper", seed=0)
    learner = IncrementalHHMMLearner()
    for x in pose_features(motion).values[:2400]:  # primitives form, retrain and take exemplars
        learner.observe(x)
    lib = learner.library
    kept = learner.online.__dict__["_parts"]
    assert len(kept) == lib.n_primitives
    a = _Network(lib, lib.model_bank(), None, 0.0, kept)
    b = _Network(lib, lib.model_bank(), None, 0.0, None)
    for name in ("n_states", "start", "trans", "leave", "switch"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
    z = lib.observation(pose_features(motion).values[2400:2403])[-1]
    np.testing.assert_array_equal(a.log_emission(z).copy(), b.log_emission(z))  # -inf on padding alike
    assert np.isneginf(a.log_emission(z)[np.arange(a.start.shape[1]) >= a.n_states[:, None]]).all()


@pytest.mark.parametrize("name", ["numpy", "numba"])
def test_a_banks_one_frame_emission_is_its_sequence_emission_of_that_frame(two_primitives, name):
    lib, frames, _ = two_primitives
    bank = lib.model_bank()
    z = lib.observation(frames[40:43])[-1]
    out = np.full((bank.n_models, bank._log_start.shape[1]), -7.0)
    with backend.use_backend(name):
        got = bank.frame_log_emission(z, out)
    want = bank.log_emission(z[None])[:, 0, :]
    pad = np.arange(out.shape[1]) >= bank._n_states[:, None]
    np.testing.assert_allclose(got[~pad], want[~pad], rtol=1e-10)
    assert (got[pad] == -7.0).all()  # padding left as it was
