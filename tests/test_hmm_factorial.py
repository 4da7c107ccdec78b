"""Factorial HMMs: exact log-likelihood against brute-force enumeration, one chain against hmmlearn."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from hmmlearn.hmm import GaussianHMM as Oracle
from scipy.special import logsumexp
from scipy.stats import norm

from hhmm_gym.hmm.factorial import FactorialHMM


def random_fhmm(rng, C, K, D) -> FactorialHMM:
    m = FactorialHMM(C, K, min_covar=1e-9)
    m.startprob_ = rng.dirichlet(np.ones(K), size=C)
    m.transmat_ = rng.dirichlet(np.ones(K), size=(C, K))
    m.weights_ = rng.normal(0, 1.5, (C, D, K))
    m.covars_ = rng.uniform(0.3, 1.5, D)
    return m


def brute_force(m: FactorialHMM, X: np.ndarray) -> float:
    C, K = m.n_chains, m.n_states
    T = len(X)
    terms = []
    for path in itertools.product(itertools.product(range(K), repeat=C), repeat=T):
        lp = 0.0
        for t, s in enumerate(path):
            for c in range(C):
                lp += np.log(m.startprob_[c, s[c]] if t == 0 else m.transmat_[c, path[t - 1][c], s[c]])
            mean = sum(m.weights_[c][:, s[c]] for c in range(C))
            lp += norm.logpdf(X[t], mean, np.sqrt(m.covars_)).sum()
        terms.append(lp)
    return float(logsumexp(terms))


def test_log_likelihood_equals_the_sum_over_every_joint_path():
    rng = np.random.default_rng(0)
    for C, K, T in ((2, 2, 4), (3, 2, 3), (2, 3, 3)):
        m = random_fhmm(rng, C, K, 3)
        X = rng.normal(0, 2, (T, 3))
        assert m.score(X) == pytest.approx(brute_force(m, X), rel=1e-10)


def test_one_chain_is_a_gaussian_hmm():
    rng = np.random.default_rng(1)
    m = random_fhmm(rng, 1, 4, 3)
    o = Oracle(4, covariance_type="diag", init_params="", params="")
    o.n_features = 3
    o.startprob_, o.transmat_ = m.startprob_[0], m.transmat_[0]
    o.means_, o.covars_ = m.weights_[0].T, np.tile(m.covars_, (4, 1))
    X = rng.normal(0, 2, (50, 3))
    assert m.score(X) == pytest.approx(o.score(X), rel=1e-10)


def test_em_never_lowers_the_likelihood_and_finds_two_independent_causes():
    rng = np.random.default_rng(2)
    # two chains: one moves feature 0 between -2 and 2 slowly, the other feature 1 between -1 and 1
    true = FactorialHMM(2, 2)
    true.startprob_ = np.full((2, 2), 0.5)
    true.transmat_ = np.array([[[0.95, 0.05], [0.05, 0.95]], [[0.9, 0.1], [0.1, 0.9]]])
    true.weights_ = np.array([[[-2.0, 2.0], [0.0, 0.0]], [[0.0, 0.0], [-1.0, 1.0]]])
    true.covars_ = np.array([0.05, 0.05])
    seqs = []
    for _ in range(4):
        s = [rng.integers(2), rng.integers(2)]
        x = []
        for _t in range(100):
            s = [rng.choice(2, p=true.transmat_[c, s[c]]) for c in range(2)]
            x.append(sum(true.weights_[c][:, s[c]] for c in range(2)) + rng.normal(0, np.sqrt(0.05), 2))
        seqs.append(np.array(x))
    m = FactorialHMM(2, 2, random_state=3)
    m._init(seqs)
    lls = [m.em_step(seqs) for _ in range(25)]
    assert all(b >= a - 1e-6 for a, b in zip(lls[:-1], lls[1:], strict=True))
    assert m.score(np.concatenate(seqs)) > true.score(np.concatenate(seqs)) - 50  # as good as the truth
    spans = sorted(np.ptp(m.weights_[c], axis=1).round(0).tolist() for c in range(2))
    assert spans == [[0.0, 2.0], [4.0, 0.0]]  # one chain per cause


def test_bad_input_is_refused():
    X = np.random.default_rng(0).normal(size=(40, 3))
    with pytest.raises(ValueError, match="too many"):
        FactorialHMM(6, 5).fit(X)
    with pytest.raises(ValueError, match="n_chains"):
        FactorialHMM(0, 2).fit(X)
    with pytest.raises(ValueError, match="random_state"):
        FactorialHMM(2, 2, random_state=-1).fit(X)
    with pytest.raises(RuntimeError, match="fit"):
        FactorialHMM().score(np.zeros((4, 2)))
    m = FactorialHMM(2, 2).fit(np.random.default_rng(0).normal(size=(40, 3)))
    with pytest.raises(ValueError, match="features"):
        m.score(np.zeros((4, 2)))
