"""The compiled (numba) loops against their numpy references, to 1e-10.

Random models of every kind (dense ergodic, banded left-right, skips), and
the degenerate cases: a state no sequence visits, a one-frame sequence, a
sequence of exactly a left-right model's minimum length, observations of
zero probability, padding in a batch of unequal lengths.
"""

from __future__ import annotations

import numpy as np
import pytest

from hhmm_gym import backend
from hhmm_gym.hmm import GaussianHMM, ModelBank, expected_transitions, kernels, recursions
from hhmm_gym.hmm.emissions import diag_log_density
from tests.conftest import random_model

TOL = {"rtol": 1e-10, "atol": 1e-10}
KINDS = [("ergodic", 1), ("left-right", 1), ("left-right", 2)]


def _log(a: np.ndarray) -> np.ndarray:
    with np.errstate(divide="ignore"):
        return np.log(a)


def _batch(rng: np.random.Generator, m: GaussianHMM, lengths: list[int]) -> tuple[np.ndarray, np.ndarray]:
    """Padded (S, T, N) log observations of sampled sequences (0 after each end)."""
    T = max(lengths)
    lo = np.zeros((len(lengths), T, m.n_states))
    for s, n in enumerate(lengths):
        lo[s, :n] = m.log_emission(m.sample(n, random_state=rng)[0])
    return lo, np.array(lengths)


def close(a: np.ndarray, b: np.ndarray) -> None:
    a, b = np.asarray(a), np.asarray(b)
    assert np.array_equal(np.isneginf(a), np.isneginf(b)), "-inf in different places"
    fin = np.isfinite(b)
    np.testing.assert_allclose(a[fin], b[fin], **TOL)


@pytest.mark.parametrize("topology,jump", KINDS)
@pytest.mark.parametrize("n_states", [1, 2, 5, 8])
def test_forward_backward_batch(topology: str, jump: int, n_states: int, rng: np.random.Generator) -> None:
    m = random_model(n_states, 3, topology, "diag", rng, max_jump=jump)
    lengths = [max(m.min_length, int(rng.integers(1, 40))) for _ in range(6)]
    lo, L = _batch(rng, m, lengths)
    lpi, lA = _log(m.startprob_), _log(m.transmat_)
    la_np, ll_np = recursions.forward_batch_numpy(lo, L, lpi, lA)
    la_nb, ll_nb = kernels.forward_batch(lo, L, lpi[None], lA[None])
    close(la_nb, la_np)
    close(ll_nb, ll_np)
    close(kernels.backward_batch(lo, lA[None]), recursions.backward_batch_numpy(lo, lA))


def test_many_models_in_one_batch(rng: np.random.Generator) -> None:
    """A ModelBank: one (start, transmat) per batch entry, models of different sizes padded."""
    models = [random_model(n, 4, "left-right", "diag", rng, max_jump=j) for n, j in [(2, 1), (5, 2), (3, 1)]]
    x = models[1].sample(25, random_state=rng)[0]
    with backend.use_backend("numpy"):
        want = ModelBank(models).log_likelihood(x)
    with backend.use_backend("numba"):
        got = ModelBank(models).log_likelihood(x)
    close(got, want)
    close(got, [m.score(x) for m in models])


@pytest.mark.parametrize("topology,jump", KINDS)
def test_viterbi_and_expected_transitions(topology: str, jump: int, rng: np.random.Generator) -> None:
    m = random_model(5, 3, topology, "diag", rng, max_jump=jump)
    x = m.sample(30, random_state=rng)[0]
    lo = m.log_emission(x)
    with backend.use_backend("numpy"):
        vp, vpath = recursions.viterbi(lo, m.startprob_, m.transmat_)
        xi, g0, ll = expected_transitions(lo, m.startprob_, m.transmat_)
    with backend.use_backend("numba"):
        vp2, vpath2 = recursions.viterbi(lo, m.startprob_, m.transmat_)
        xi2, g02, ll2 = expected_transitions(lo, m.startprob_, m.transmat_)
    assert vp2 == pytest.approx(vp, rel=1e-10)
    np.testing.assert_array_equal(vpath2, vpath)
    close(xi2, xi)
    close(g02, g0)
    assert ll2 == pytest.approx(ll, rel=1e-10)
    if topology == "left-right":  # forbidden transitions stay exactly zero
        assert np.all(xi2[~m.transition_mask] == 0.0)


def test_diag_density(rng: np.random.Generator) -> None:
    X = rng.normal(size=(40, 62))
    means = rng.normal(size=(7, 62))
    covars = rng.uniform(1e-3, 2.0, size=(7, 62))
    close(kernels.diag_log_density(X, means, covars), diag_log_density(X, means, covars))


def _fit_both(seqs: list[np.ndarray], **kw) -> tuple[GaussianHMM, GaussianHMM]:
    with backend.use_backend("numpy"):
        ref = GaussianHMM(**kw).fit(seqs)
    with backend.use_backend("numba"):
        got = GaussianHMM(**kw).fit(seqs)
    return got, ref


@pytest.mark.parametrize("topology,jump", KINDS)
def test_fit_and_score_agree(topology: str, jump: int, rng: np.random.Generator) -> None:
    truth = random_model(4, 5, topology, "diag", rng, max_jump=jump)
    seqs = [truth.sample(int(rng.integers(10, 50)), random_state=rng)[0] for _ in range(7)]
    kw = {"n_states": 4, "topology": topology, "max_jump": jump, "n_iter": 8, "random_state": 0}
    got, ref = _fit_both(seqs, **kw)
    assert got.n_iter_ == ref.n_iter_
    np.testing.assert_allclose(got.history_, ref.history_, rtol=1e-10)
    for a in ("startprob_", "transmat_", "means_", "covars_"):
        close(getattr(got, a), getattr(ref, a))
    with backend.use_backend("numpy"):
        want = ref.log_likelihood(seqs)
    close(got.log_likelihood(seqs), want)


def test_state_never_visited_keeps_its_parameters(rng: np.random.Generator) -> None:
    """States no sequence can reach (the chain never leaves states 0-1) keep their parameters."""
    m = random_model(4, 2, "ergodic", "diag", rng)
    m.transmat_ = np.array(
        [[0.9, 0.1, 0.0, 0.0], [0.0, 1.0, 0.0, 0.0], [0.0, 0.0, 0.5, 0.5], [0.0, 0.0, 0.5, 0.5]]
    )
    m.startprob_ = np.array([1.0, 0.0, 0.0, 0.0])
    m.init_params, m.n_iter = "", 1
    seqs = [rng.normal(size=(12, 2)), rng.normal(size=(1, 2))]  # states 2 and 3 unreachable
    stats = {}
    for name in backend.BACKENDS:
        with backend.use_backend(name):
            stats[name] = m._accumulate([np.ascontiguousarray(s) for s in seqs])
    for key in ("start", "trans", "post", "obs", "obs2"):
        close(stats["numba"][key], stats["numpy"][key])
    assert stats["numba"]["post"][2:].max() == 0.0
    before = m.means_.copy()
    with backend.use_backend("numba"):
        m.fit(seqs)
    np.testing.assert_array_equal(m.means_[2:], before[2:])


def test_one_frame_and_minimum_length(rng: np.random.Generator) -> None:
    m = random_model(3, 2, "left-right", "diag", rng)
    one = rng.normal(size=(1, 2))
    exact = rng.normal(size=(m.min_length, 2))  # just long enough to reach the last state
    for x in (one, exact):
        with backend.use_backend("numpy"):
            want = m.log_likelihood([x])
            wl, wpath = m.decode(x)
        with backend.use_backend("numba"):
            got = m.log_likelihood([x])
            gl, gpath = m.decode(x)
        close(got, want)
        assert gl == pytest.approx(wl, rel=1e-10)
        np.testing.assert_array_equal(gpath, wpath)
    got, ref = _fit_both([exact, exact + 0.1], n_states=3, n_iter=3)
    close(got.means_, ref.means_)


def test_zero_probability_is_minus_inf_not_nan(rng: np.random.Generator) -> None:
    """A left-right model whose start state is the only one with a path: -inf, never NaN."""
    lo = np.zeros((1, 4, 3))
    lpi = _log(np.array([1.0, 0.0, 0.0]))
    lA = _log(np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [0.0, 0.0, 1.0]]))
    lo[0, 1, 1] = -np.inf  # the only path is blocked at frame 1
    la_np, ll_np = recursions.forward_batch_numpy(lo, np.array([4]), lpi, lA)
    la_nb, ll_nb = kernels.forward_batch(lo, np.array([4]), lpi[None], lA[None])
    assert ll_nb[0] == -np.inf and ll_np[0] == -np.inf
    assert not np.isnan(la_nb).any()
    close(la_nb, la_np)
    # the fused E-step flags such a sequence (the caller raises) instead of returning NaN statistics
    X = np.full((3, 2), 1e200)  # every emission density underflows to 0
    ll, *stats = kernels.diag_estep(X, np.array([0, 3]), np.zeros((3, 2)), np.ones((3, 2)), lpi, lA)
    assert ll[0] == -np.inf
    assert all(np.isfinite(s).all() for s in stats)


def test_backend_switch() -> None:
    assert backend.get_backend() in backend.BACKENDS
    with backend.use_backend("numpy"):
        assert not backend.compiled()
    with pytest.raises(ValueError, match="backend must be one of"):
        backend.set_backend("cuda")


def test_window_distances_stream(rng: np.random.Generator) -> None:
    """The compiled window-distance step against the numpy one, past a lap of the ring buffer."""
    from hhmm_gym.segmentation.windows import WindowDistanceStream

    y = np.cumsum(rng.normal(scale=0.3, size=(140, 6)), axis=0)
    streams = {}
    for name in backend.BACKENDS:
        with backend.use_backend(name):
            ws = WindowDistanceStream(6, window=7, horizon=20, sigma=0.8)
            streams[name] = [ws.push(v) for v in y]
    for (f1, d1), (f2, d2) in zip(streams["numba"], streams["numpy"], strict=True):
        assert f1 == f2
        close(d1, d2)


def test_whole_learner_agrees(rng: np.random.Generator) -> None:
    """The learner on 40 s of the paper protocol: the same segments, primitives, upper HMM and predictions."""
    from agents import IncrementalHHMMLearner
    from hhmm_gym.motion import paper_protocol, pose_features

    m = paper_protocol(0).slice(0, 1200)
    F = pose_features(m).values
    out = {}
    for name in backend.BACKENDS:
        with backend.use_backend(name):
            lr = IncrementalHHMMLearner()
            preds = []
            for t in range(len(F)):
                lr.observe(F[t], m.label_name(t))
                preds.append(lr.act(F[t]))
            lr.flush()
            out[name] = lr, np.array(preds)
    (a, pa), (b, pb) = out["numba"], out["numpy"]
    assert a.library.n_primitives == b.library.n_primitives >= 2
    assert [(s["start"], s["end"], s["primitive"]) for s in a.segments] == [
        (s["start"], s["end"], s["primitive"]) for s in b.segments
    ]
    close(a.upper.transmat_, b.upper.transmat_)
    close(pa, pb)


def test_checked_parameters_are_checked_again_when_replaced(rng: np.random.Generator) -> None:
    """The validation cache holds the arrays it checked: a new array assigned is checked anew."""
    m = random_model(3, 2, "left-right", "diag", rng)
    x = rng.normal(size=(10, 2))
    m.score(x)
    bad = m.transmat_.copy()
    bad[0] = [0.5, 0.2, 0.0]  # row sums to 0.7
    m.transmat_ = bad
    with pytest.raises(ValueError, match="must sum to 1"):
        m.score(x)
    m.covars_ = np.full((3, 2), np.nan)
    with pytest.raises(ValueError):
        m.score(x)
