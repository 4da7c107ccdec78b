"""Baum-Welch: monotone, recovers known models, keeps structural zeros."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.optimize import linear_sum_assignment

from hhmm_gym.hmm import GaussianHMM
from tests.conftest import random_model


@pytest.mark.parametrize("topology", ["left-right", "ergodic"])
@pytest.mark.parametrize("cov", ["diag", "full"])
def test_log_likelihood_never_decreases(topology: str, cov: str, rng: np.random.Generator) -> None:
    truth = random_model(4, 3, topology, cov, rng)
    seqs = [truth.sample(60, random_state=rng)[0] for _ in range(6)]
    m = GaussianHMM(4, topology=topology, covariance_type=cov, n_iter=30, tol=-np.inf, random_state=0)
    m.fit(seqs)
    h = np.array(m.history_)
    assert len(h) == 30
    assert np.all(np.diff(h) >= -1e-7 * np.abs(h[1:])), np.diff(h).min()
    assert h[-1] > h[0]


def test_recovers_known_ergodic_model() -> None:
    rng = np.random.default_rng(3)
    truth = GaussianHMM(3, topology="ergodic")
    truth.startprob_ = np.array([0.6, 0.3, 0.1])
    truth.transmat_ = np.array([[0.8, 0.15, 0.05], [0.1, 0.8, 0.1], [0.2, 0.1, 0.7]])
    truth.means_ = np.array([[0.0, 0.0], [4.0, 0.0], [0.0, 4.0]])
    truth.covars_ = np.array([[0.5, 0.4], [0.3, 0.6], [0.6, 0.3]])
    seqs = [truth.sample(300, random_state=rng)[0] for _ in range(20)]
    m = GaussianHMM(3, topology="ergodic", n_iter=100, tol=1e-6, random_state=1).fit(seqs)
    cost = ((m.means_[:, None] - truth.means_[None]) ** 2).sum(-1)
    rows, cols = linear_sum_assignment(cost)
    perm = np.empty(3, dtype=int)
    perm[cols] = rows  # perm[true state] = learned state
    np.testing.assert_allclose(m.means_[perm], truth.means_, atol=0.05)
    np.testing.assert_allclose(m.covars_[perm], truth.covars_, atol=0.05)
    np.testing.assert_allclose(m.transmat_[np.ix_(perm, perm)], truth.transmat_, atol=0.03)


def test_recovers_known_left_right_model() -> None:
    rng = np.random.default_rng(4)
    truth = GaussianHMM(4, topology="left-right")
    truth.startprob_ = np.array([1.0, 0, 0, 0])
    truth.transmat_ = np.array([[0.9, 0.1, 0, 0], [0, 0.85, 0.15, 0], [0, 0, 0.9, 0.1], [0, 0, 0, 1.0]])
    truth.means_ = np.array([[0.0, 1.0], [1.0, 2.0], [2.0, 1.0], [3.0, 0.0]])
    truth.covars_ = np.full((4, 2), 0.05)
    seqs = []
    for _ in range(150):
        x, states = truth.sample(80, random_state=rng)
        # A segment ends shortly after its motion does: cut ~10 frames into the last state.
        seqs.append(x[: np.argmax(states == 3) + 10])
    m = GaussianHMM(4, n_iter=100, tol=1e-6).fit(seqs)
    np.testing.assert_allclose(m.means_, truth.means_, atol=0.05)
    np.testing.assert_allclose(np.diag(m.transmat_)[:3], np.diag(truth.transmat_)[:3], atol=0.03)


@pytest.mark.parametrize("max_jump", [1, 2])
def test_left_right_zeros_stay_exactly_zero(max_jump: int, rng: np.random.Generator) -> None:
    # Data that an ergodic model would explain with backward jumps.
    seqs = [np.concatenate([rng.normal(0, 1, (20, 2)), rng.normal(5, 1, (20, 2)), rng.normal(0, 1, (20, 2))])]
    m = GaussianHMM(5, max_jump=max_jump, n_iter=25).fit(seqs)
    forbidden = ~m.transition_mask
    assert np.all(m.transmat_[forbidden] == 0.0)
    assert np.all(m.startprob_[1:] == 0.0) and m.startprob_[0] == 1.0
    np.testing.assert_allclose(m.transmat_.sum(1), 1.0)


def test_unvisited_state_keeps_its_parameters(rng: np.random.Generator) -> None:
    m = GaussianHMM(3, topology="ergodic", init_params="", n_iter=5)
    m.startprob_ = np.array([0.5, 0.5, 0.0])
    m.transmat_ = np.array([[0.5, 0.5, 0.0], [0.5, 0.5, 0.0], [1 / 3, 1 / 3, 1 / 3]])
    m.means_ = np.array([[0.0], [3.0], [1e4]])
    m.covars_ = np.array([[1.0], [1.0], [0.01]])
    m.fit([rng.normal(0, 1, (50, 1)), rng.normal(3, 1, (50, 1))])
    assert m.means_[2, 0] == 1e4 and m.covars_[2, 0] == 0.01
    np.testing.assert_array_equal(m.transmat_[2], [1 / 3, 1 / 3, 1 / 3])
    assert np.all(np.isfinite(m.transmat_)) and np.all(np.isfinite(m.means_))


@pytest.mark.parametrize("cov", ["diag", "full"])
def test_still_joint_gives_floored_nonsingular_model(cov: str, rng: np.random.Generator) -> None:
    X = rng.normal(size=(80, 3))
    X[:, 1] = 0.25  # a joint that never moves
    m = GaussianHMM(3, covariance_type=cov, min_covar=1e-3).fit([X, X[::-1].copy()])
    if cov == "diag":
        assert np.all(m.covars_ >= 1e-3)
    else:
        assert np.all(np.linalg.eigvalsh(m.covars_) >= 1e-3 * (1 - 1e-9))
    assert np.isfinite(m.score(X))


def test_sample_and_mean_trajectory(rng: np.random.Generator) -> None:
    m = random_model(4, 2, "left-right", "diag", rng)
    X, states = m.sample(200, random_state=np.random.default_rng(0))
    X2, states2 = m.sample(200, random_state=np.random.default_rng(0))
    np.testing.assert_array_equal(X, X2)
    assert np.all(np.diff(states) >= 0)  # left-right never goes back
    traj = m.generate_mean_trajectory(120)
    assert traj.shape == (120, 2)
    # Smooth: no step larger than a fraction of the total excursion.
    span = np.ptp(m.means_, axis=0)
    assert np.all(np.abs(np.diff(traj, axis=0)).max(0) < 0.2 * span)
    # Starts near the first state mean, ends near the last.
    np.testing.assert_allclose(traj[0], m.means_[0], atol=0.15 * span.max())
    np.testing.assert_allclose(traj[-1], m.means_[-1], atol=0.15 * span.max())


def test_kl_distance(rng: np.random.Generator) -> None:
    a = random_model(3, 2, "left-right", "diag", rng)
    b = random_model(3, 2, "left-right", "diag", rng)
    assert a.kl_distance(a, random_state=0) == pytest.approx(0.0, abs=1e-12)
    d_ab = a.kl_distance(b, n_sequences=20, random_state=0)
    assert d_ab > 0.5
    assert b.kl_distance(a, n_sequences=20, random_state=0) == pytest.approx(d_ab, rel=0.3)
    # The variant on given observations is exactly the formula.
    sa = [a.sample(30, random_state=rng)[0] for _ in range(3)]
    sb = [b.sample(40, random_state=rng)[0] for _ in range(3)]
    want = 0.5 * (
        np.mean((a.log_likelihood(sa) - b.log_likelihood(sa)) / 30)
        + np.mean((b.log_likelihood(sb) - a.log_likelihood(sb)) / 40)
    )
    assert a.kl_distance(b, sequences=sa, other_sequences=sb) == pytest.approx(want, rel=1e-12)
