"""The upper HMM: growth, the incremental rule, pruning, offline training, uses, bad input."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from hhmm_gym.primitives import Recognition
from hhmm_gym.upper import PartialSequences, TransitionGraph, UpperHMM, format_table


def confident(ids, n, margin=50.0, rng=None):
    """Segment log-likelihoods that point clearly at ``ids``."""
    L = np.full((len(ids), n), -margin)
    L[np.arange(len(ids)), ids] = 0.0
    if rng is not None:
        L += rng.normal(0, 1.0, L.shape)
    return L


def test_add_state_gives_new_states_a_small_probability():
    u = UpperHMM(4, new_state_prob=0.01)
    u.transmat_ = np.eye(4)[[1, 0, 3, 2]]
    u.add_state()
    assert u.transmat_.shape == (5, 5)
    np.testing.assert_allclose(u.transmat_[0], [0, 1 / 1.01, 0, 0, 0.01 / 1.01])
    np.testing.assert_allclose(u.transmat_[4], 0.2)
    np.testing.assert_allclose(u.transmat_.sum(1), 1.0)
    assert not u.trained_.any() and u.startprob_.sum() == pytest.approx(1.0)


def test_first_sequence_trains_only_its_rows():
    u = UpperHMM(4)
    before = u.transmat_.copy()
    rep = u.update(confident([2, 3, 2, 3, 2, 3], 4))
    assert list(rep.updated) == [2, 3] and list(rep.states) == [2, 3]
    assert list(u.trained_) == [False, False, True, True]
    np.testing.assert_array_equal(u.transmat_[:2], before[:2])  # NT rows untouched
    assert u.transmat_[2, 3] > 0.99 and u.transmat_[3, 2] > 0.99
    assert u.transmat_[2].min() >= u.min_prob * 0.99  # floored, then renormalised
    table = format_table(u.transmat_, ["AR", "AL", "BL", "BR"], u.trained_)
    assert table.splitlines()[1].split()[1:] == ["NT"] * 4


def test_state_seen_only_last_is_not_updated():
    u = UpperHMM(3)
    rep = u.update(confident([0, 1, 0, 1, 2], 3))
    assert 2 not in rep.updated and not u.trained_[2]


def brute_force_expected(L, pi, A):
    """Expected transition counts by enumerating every state path."""
    T, N = L.shape
    num = np.zeros((N, N))
    total = 0.0
    for path in itertools.product(range(N), repeat=T):
        p = pi[path[0]] * np.exp(L[0, path[0]])
        for t in range(1, T):
            p *= A[path[t - 1], path[t]] * np.exp(L[t, path[t]])
        total += p
        for t in range(T - 1):
            num[path[t], path[t + 1]] += p
    return num / total


def test_update_is_baum_welch_then_the_incremental_rule(rng):
    N, T = 3, 5
    u = UpperHMM(N, min_prob=0.0, min_visits=0.0)
    L1 = rng.normal(0, 1.5, (T, N))
    L2 = rng.normal(0, 1.5, (T, N))
    A0, pi0 = u.transmat_.copy(), u.startprob_.copy()
    xi1 = brute_force_expected(L1, pi0, A0)
    u.update(L1)
    bar1 = xi1 / xi1.sum(1, keepdims=True)
    np.testing.assert_allclose(u.transmat_, bar1, atol=1e-10)  # n_i = 1: the Baum-Welch estimate
    A1, pi1 = u.transmat_.copy(), u.startprob_.copy()
    xi2 = brute_force_expected(L2, pi1, A1)
    u.update(L2)
    bar2 = xi2 / xi2.sum(1, keepdims=True)
    np.testing.assert_allclose(u.transmat_, (bar2 + A1) / 2, atol=1e-10)  # eq. 11 with n_i = 2
    assert list(u.row_counts_) == [2, 2, 2]


def test_pruning_changes_nothing_that_matters(rng):
    N = 40
    ids = [3, 7, 3, 7, 11, 3]
    L = confident(ids, N, margin=200.0, rng=rng)
    a, b = UpperHMM(N), UpperHMM(N, prune=1e6)
    ra, rb = a.update(L), b.update(L)
    assert len(ra.states) == 3 and len(rb.states) == N
    np.testing.assert_allclose(a.transmat_, b.transmat_, atol=1e-9)
    np.testing.assert_allclose(a.startprob_, b.startprob_, atol=1e-9)


def test_offline_baum_welch_recovers_a_known_chain(rng):
    true = np.array([[0.1, 0.8, 0.1], [0.1, 0.1, 0.8], [0.7, 0.2, 0.1]])
    s, ids = 0, []
    for _ in range(600):
        ids.append(s)
        s = rng.choice(3, p=true[s])
    L = confident(ids, 3, margin=6.0, rng=rng)
    off = UpperHMM(3).fit_offline(L)
    assert off.trained_.all()
    assert np.abs(off.transmat_ - true).max() < 0.06


def test_uses_sample_predict_and_likelihood():
    u = UpperHMM(3)
    for _ in range(3):
        u.update(confident([0, 1, 0, 1, 0], 3))
    np.testing.assert_allclose(u.predict_next([1, 0]), u.transmat_[0])
    p = u.predict_next(confident([1, 0], 3))
    assert np.argmax(p) == 1 and p.sum() == pytest.approx(1.0)
    lp = u.score([0, 1, 0])
    assert isinstance(lp, float) and lp == pytest.approx(
        np.log(u.startprob_[0]) + np.log(u.transmat_[0, 1]) + np.log(u.transmat_[1, 0])
    )
    assert u.score(confident([0, 1, 0], 3)) > u.score(confident([0, 2, 2], 3))
    # as GaussianHMM: log_likelihood gives one value per sequence, score their sum
    per = u.log_likelihood([[0, 1, 0], [1, 0]])
    assert per.shape == (2,) and u.score([[0, 1, 0], [1, 0]]) == pytest.approx(per.sum())
    assert u.log_likelihood(confident([0, 1, 0], 3)).shape == (1,)
    seq = u.sample(20, random_state=4)
    assert seq == u.sample(20, random_state=4)
    assert set(seq) <= {0, 1} and all(a != b for a, b in zip(seq, seq[1:], strict=False))


@pytest.mark.parametrize(
    "bad, match",
    [
        (np.zeros((4, 2)), "columns"),
        (np.zeros((1, 3)), "at least 2"),
        (np.array([[0.0, np.nan, 0.0], [0.0, 0.0, 0.0]]), "NaN"),
        (np.array([[-np.inf] * 3, [0.0, 0.0, 0.0]]), "zero likelihood"),
        (np.zeros(3), "T_s, N_h"),
    ],
)
def test_bad_input_leaves_the_model_unchanged(bad, match):
    u = UpperHMM(3)
    u.update(confident([0, 1, 0], 3))
    A, pi, c = u.transmat_.copy(), u.startprob_.copy(), u.row_counts_.copy()
    with pytest.raises(ValueError, match=match):
        u.update(bad)
    np.testing.assert_array_equal(u.transmat_, A)
    np.testing.assert_array_equal(u.startprob_, pi)
    np.testing.assert_array_equal(u.row_counts_, c)


def rec(pid, n=3, skipped=None, formed=None):
    ll = np.zeros(n)
    return Recognition(pid, ll, 30, np.zeros(n, bool), formed=formed, skipped=skipped)


def test_partial_sequences_follow_the_paper():
    s = PartialSequences()
    assert s.feed(rec(0)) is None and s.feed(rec(1)) is None and s.feed(rec(0)) is None
    done = s.feed(rec(None))  # an unknown primitive ends the run
    assert done.shape == (3, 3) and s.last_ids == [0, 1, 0]
    assert s.feed(rec(1)) is None
    assert s.feed(rec(None, skipped="idle")) is None  # a run of one is no sequence
    s.feed(rec(2))
    s.feed(rec(1))
    assert s.feed(rec(None, skipped="idle")).shape == (2, 3)  # an idle span ends it
    s.feed(rec(0))
    s.feed(rec(1, n=3))
    assert s.feed(rec(2, n=4)).shape == (2, 3)  # the library grew: the run ends before the wider row
    assert s.flush() is None and s.finished == 3


def test_transition_graph_counts():
    g = TransitionGraph(3)
    g.update(confident([0, 1, 0, 1], 3))
    g.update(confident([0, 2], 3))
    np.testing.assert_allclose(g.transmat_[0], [0, 2 / 3, 1 / 3])
    assert list(g.trained_) == [True, True, False]
    np.testing.assert_allclose(g.predict_next([1]), [1, 0, 0])
    g.add_state()
    assert g.transmat_.shape == (4, 4)


def test_scaled_estep_agrees_with_the_log_space_recursion(rng):
    from hhmm_gym.hmm import expected_transitions
    from hhmm_gym.upper.model import scaled_estep

    L = rng.normal(0, 20, (15, 5))
    rel = L - L.max(axis=1, keepdims=True)
    A = rng.random((5, 5)) + 0.01
    A /= A.sum(1, keepdims=True)
    pi = np.full(5, 0.2)
    xa, ga, la = scaled_estep(rel, pi, A)
    xb, gb, lb = expected_transitions(rel, pi, A)
    np.testing.assert_allclose(xa, xb, atol=1e-10)
    np.testing.assert_allclose(ga, gb, atol=1e-12)
    assert la == pytest.approx(lb, abs=1e-9)


def test_fit_offline_fits_the_model_itself(rng):
    up = UpperHMM(3)
    L = rng.normal(size=(12, 3))
    assert up.fit_offline(L) is up and up.trained_.any() and up.n_sequences_ == 1
    np.testing.assert_allclose(up.transmat_.sum(1), 1.0)
