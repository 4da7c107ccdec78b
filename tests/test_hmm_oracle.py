"""The HMM core against hmmlearn, with identical parameters set into both."""

from __future__ import annotations

import numpy as np
import pytest
from hmmlearn import hmm as hl
from scipy.stats import multivariate_normal

from hhmm_gym.hmm import GaussianHMM, ModelBank, forward, viterbi
from tests.conftest import random_model

CASES = [(t, c) for t in ("left-right", "ergodic") for c in ("diag", "full")]


def to_hmmlearn(m: GaussianHMM, params: str = "") -> hl.GaussianHMM:
    ref = hl.GaussianHMM(
        n_components=m.n_states, covariance_type=m.covariance_type, init_params="", params=params
    )
    ref.n_features = m.n_features_
    ref.startprob_ = m.startprob_.copy()
    ref.transmat_ = m.transmat_.copy()
    ref.means_ = m.means_.copy()
    ref.covars_ = m.covars_.copy()
    return ref


def sequences(m: GaussianHMM, rng: np.random.Generator, n: int = 5) -> list[np.ndarray]:
    return [m.sample(int(rng.integers(20, 60)), random_state=rng)[0] for _ in range(n)]


@pytest.mark.parametrize("topology,cov", CASES)
def test_emissions_match_scipy(topology: str, cov: str, rng: np.random.Generator) -> None:
    m = random_model(3, 4, topology, cov, rng)
    X = rng.normal(size=(30, 4))
    got = m.log_emission(X)
    for i in range(3):
        C = np.diag(m.covars_[i]) if cov == "diag" else m.covars_[i]
        want = multivariate_normal(m.means_[i], C).logpdf(X)
        np.testing.assert_allclose(got[:, i], want, rtol=1e-10)


@pytest.mark.parametrize("topology,cov", CASES)
def test_likelihood_posteriors_viterbi_match_hmmlearn(
    topology: str, cov: str, rng: np.random.Generator
) -> None:
    m = random_model(4, 3, topology, cov, rng, max_jump=2 if topology == "left-right" else 1)
    ref = to_hmmlearn(m)
    seqs = sequences(m, rng)
    ours = m.log_likelihood(seqs)
    for i, x in enumerate(seqs):
        want = ref.score(x)
        assert ours[i] == pytest.approx(want, rel=1e-8)
        ll, post = m.score_samples(x)
        ref_ll, ref_post = ref.score_samples(x)
        assert ll == pytest.approx(ref_ll, rel=1e-8)
        np.testing.assert_allclose(post, ref_post, atol=1e-8)
        lp, path = m.decode(x)
        ref_lp, ref_path = ref.decode(x, algorithm="viterbi")
        assert lp == pytest.approx(ref_lp, rel=1e-8)
        np.testing.assert_array_equal(path, ref_path)


@pytest.mark.parametrize("topology,cov", CASES)
def test_one_baum_welch_step_matches_hmmlearn(topology: str, cov: str, rng: np.random.Generator) -> None:
    m = random_model(3, 2, topology, cov, rng)
    seqs = sequences(m, rng, n=8)
    start = random_model(3, 2, topology, cov, np.random.default_rng(7))
    ref = to_hmmlearn(start, params="stmc")
    ref.n_iter = 1
    ref.covars_prior = 0.0  # plain maximum likelihood, as ours (our floor is far below)
    ref.fit(np.concatenate(seqs), lengths=[len(s) for s in seqs])
    ours = random_model(3, 2, topology, cov, np.random.default_rng(7))
    ours.init_params = ""
    ours.n_iter = 1
    ours.min_covar = 1e-12
    ours.fit(seqs)
    np.testing.assert_allclose(ours.startprob_, ref.startprob_, atol=1e-10)
    np.testing.assert_allclose(ours.transmat_, ref.transmat_, atol=1e-10)
    np.testing.assert_allclose(ours.means_, ref.means_, rtol=1e-8, atol=1e-10)
    ref_cov = ref._covars_ if cov == "diag" else ref.covars_
    np.testing.assert_allclose(ours.covars_, ref_cov, rtol=1e-7, atol=1e-10)


def test_forward_entry_point_on_precomputed_log_obs(rng: np.random.Generator) -> None:
    m = random_model(5, 3, "ergodic", "diag", rng)
    x = m.sample(40, random_state=rng)[0]
    log_obs = m.log_emission(x)
    la, ll = forward(log_obs, m.startprob_, m.transmat_)
    assert la.shape == (40, 5)
    assert ll == pytest.approx(to_hmmlearn(m).score(x), rel=1e-10)
    lp, path = viterbi(log_obs, m.startprob_, m.transmat_)
    np.testing.assert_array_equal(path, m.decode(x)[1])


def test_model_bank_matches_each_model(rng: np.random.Generator) -> None:
    models = [
        random_model(3, 4, "left-right", "diag", rng),
        random_model(6, 4, "ergodic", "diag", rng),
        random_model(4, 4, "left-right", "full", rng),
        random_model(2, 4, "ergodic", "full", rng),
    ]
    bank = ModelBank(models)
    x = models[1].sample(35, random_state=rng)[0]
    want = np.array([mm.score(x) for mm in models])
    np.testing.assert_allclose(bank.log_likelihood(x), want, rtol=1e-10)


def test_model_bank_survives_huge_emission_range(rng: np.random.Generator) -> None:
    # A left-right model must start in state 0 and pass states whose density
    # is ~1e4 nats below the best state's: a scaled (probability-space)
    # recursion loses that path; the log-space one must not.
    m = random_model(4, 30, "left-right", "diag", rng)
    m.covars_ = np.full((4, 30), 1e-3)
    x = np.tile(m.means_[3], (25, 1))
    ll = ModelBank([m]).log_likelihood(x)[0]
    assert np.isfinite(ll)
    assert ll == pytest.approx(to_hmmlearn(m).score(x), rel=1e-10)


def test_model_bank_refuses_mixed_feature_counts(rng: np.random.Generator) -> None:
    with pytest.raises(ValueError, match="model 1 has 2 features"):
        ModelBank([random_model(3, 3, "ergodic", "diag", rng), random_model(3, 2, "ergodic", "diag", rng)])


def test_long_sequences_do_not_underflow(rng: np.random.Generator) -> None:
    m = random_model(4, 10, "left-right", "diag", rng)
    x = m.sample(5000, random_state=rng)[0]
    ll = m.score(x)
    assert np.isfinite(ll)
    assert ll == pytest.approx(to_hmmlearn(m).score(x), rel=1e-8)
