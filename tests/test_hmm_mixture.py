"""Mixture-of-Gaussians HMMs against hmmlearn's GMMHMM as the oracle."""

from __future__ import annotations

import numpy as np
import pytest
from hmmlearn.hmm import GMMHMM as Oracle

from hhmm_gym.hmm.mixture import GMMHMM


def random_model(rng, N, M, K, cov):
    m = GMMHMM(N, M, covariance_type=cov, min_covar=1e-12)
    m.startprob_ = rng.dirichlet(np.ones(N))
    m.transmat_ = rng.dirichlet(np.ones(N), size=N)
    m.weights_ = rng.dirichlet(np.ones(M), size=N)
    m.means_ = rng.normal(0, 2, (N, M, K))
    if cov == "diag":
        m.covars_ = rng.uniform(0.3, 2.0, (N, M, K))
    else:
        B = rng.normal(0, 0.6, (N, M, K, K))
        m.covars_ = B @ np.swapaxes(B, -1, -2) + 0.5 * np.eye(K)
    return m


def oracle_of(m: GMMHMM) -> Oracle:
    N, M, K = m.means_.shape
    o = Oracle(N, M, covariance_type=m.covariance_type, init_params="", params="stmcw", n_iter=1, tol=-np.inf)
    o.n_features = K
    o.startprob_, o.transmat_ = m.startprob_.copy(), m.transmat_.copy()
    o.weights_, o.means_, o.covars_ = m.weights_.copy(), m.means_.copy(), m.covars_.copy()
    return o


@pytest.mark.parametrize("cov", ["diag", "full"])
def test_log_likelihood_matches_hmmlearn(cov):
    rng = np.random.default_rng(0)
    for N, M, K in ((2, 2, 3), (3, 4, 2), (4, 1, 5)):
        m = random_model(rng, N, M, K, cov)
        o = oracle_of(m)
        for T in (1, 7, 40):
            X = rng.normal(0, 2, (T, K))
            assert m.score(X) == pytest.approx(o.score(X), rel=1e-10, abs=1e-8)


@pytest.mark.parametrize("cov", ["diag", "full"])
def test_one_baum_welch_step_matches_hmmlearn(cov):
    """Same start, transitions, weights and means; hmmlearn centres the new covariances on the
    old means, so its covariances are ours plus the squared change of the means."""
    rng = np.random.default_rng(1)
    N, M, K = 3, 2, 3
    m = random_model(rng, N, M, K, cov)
    o = oracle_of(m)
    seqs = [rng.normal(0, 2, (T, K)) for T in (30, 45, 25)]
    old = m.means_.copy()
    before = sum(o.score(x) for x in seqs)
    assert m.em_step(seqs) == pytest.approx(before, rel=1e-10)  # the likelihood before the step
    o.fit(np.concatenate(seqs), lengths=[len(x) for x in seqs])
    for name in ("startprob_", "transmat_", "weights_", "means_"):
        np.testing.assert_allclose(getattr(m, name), getattr(o, name), rtol=1e-8, atol=1e-10, err_msg=name)
    d = m.means_ - old
    shift = d**2 if cov == "diag" else d[..., :, None] * d[..., None, :]
    np.testing.assert_allclose(m.covars_ + shift, o.covars_, rtol=1e-8, atol=1e-10)


def test_fit_raises_the_likelihood_and_a_mixture_fits_two_clusters_better():
    rng = np.random.default_rng(2)
    # one state emitting from two well-separated clusters
    X = np.concatenate([rng.normal(-3, 0.3, (200, 2)), rng.normal(3, 0.3, (200, 2))])
    X = X[rng.permutation(len(X))]
    one = GMMHMM(1, 1, n_iter=20).fit(X)
    two = GMMHMM(1, 2, n_iter=20).fit(X)
    assert two.score(X) > one.score(X) + 100
    assert sorted(np.round(two.means_[0, :, 0])) == [-3.0, 3.0]
    m = GMMHMM(2, 2, n_iter=1, topology="left-right")
    seqs = [rng.normal(0, 1, (40, 2)) + np.linspace(0, 4, 40)[:, None] for _ in range(4)]
    m.fit(seqs)
    lls = [m.em_step(seqs) for _ in range(6)]
    assert all(b >= a - 1e-6 for a, b in zip(lls[:-1], lls[1:], strict=True))  # EM never goes down
    assert m.transmat_[1, 0] == 0.0  # left-right stays left-right


def test_bad_input_is_refused():
    X = np.random.default_rng(0).normal(size=(50, 3))
    with pytest.raises(ValueError, match="covariance_type"):
        GMMHMM(2, 2, covariance_type="tied").fit(X)
    with pytest.raises(ValueError, match="n_states"):
        GMMHMM(0, 2).fit(X)
    with pytest.raises(ValueError, match="n_mix"):
        GMMHMM(2, 0).fit(X)
    with pytest.raises(ValueError, match="topology"):
        GMMHMM(2, 2, topology="left_right").fit(X)
    with pytest.raises(RuntimeError, match="fit"):
        GMMHMM(2, 2).score(np.zeros((5, 2)))
    m = GMMHMM(1, 2).fit(np.random.default_rng(0).normal(size=(50, 3)))
    with pytest.raises(ValueError, match="features"):
        m.score(np.zeros((5, 2)))
    bad = np.zeros((5, 3))
    bad[2, 1] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        m.score(bad)
