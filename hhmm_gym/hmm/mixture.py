"""HMMs whose states emit a mixture of Gaussians (the paper's eq. 1-2).

Kulić et al. write the output distribution of a state as a mixture,
``b_j(O) = sum_m c_jm N(O; mu_jm, Sigma_jm)``. :class:`GMMHMM` is that model,
in log space throughout, on the same recursions as
:class:`~hhmm_gym.hmm.GaussianHMM`; it is checked against hmmlearn's
``GMMHMM`` (log-likelihoods, and one Baum-Welch step) in ``tests/test_hmm_mixture.py``.

Baum-Welch here is the textbook maximum-likelihood step: the new
covariances are centred on the new means. hmmlearn centres them on the old
means, so its covariances after a step exceed these by the squared change of
the means (diagonal) or its outer product (full); the test checks exactly that.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from .. import state_checks
from ..saving import Saved
from .base import COVARIANCE_TYPES, SAVED_SETTINGS, BaseHMM, check_choice, check_count
from .emissions import LOG_2PI, floor_diag, floor_full
from .recursions import _lse, estep
from .trajectory import mean_path, state_order


class GMMHMM(BaseHMM):
    """An HMM with a mixture of ``n_mix`` Gaussians per state.

    Parameters
    ----------
    n_states : int
    n_mix : int
        Gaussians per state (1 is a Gaussian HMM).
    covariance_type : {"diag", "full"}
    min_covar : float
        Variance floor (diag) or smallest eigenvalue (full) after each M-step.
    n_iter : int
        Most Baum-Welch iterations of :meth:`fit`.
    tol : float
        :meth:`fit` stops when the log-likelihood gains less than this.
    topology : {"ergodic", "left-right"}
        ``"left-right"``: start in state 0 and move only to the same or the
        next state (the primitives' topology); ``"ergodic"``: every transition
        is allowed.
    random_state : int, numpy.random.Generator or None
        Seed of the ``numpy.random.Generator`` that initialises the means.

    Attributes
    ----------
    startprob_ : ndarray, shape (N,)
    transmat_ : ndarray, shape (N, N)
    weights_ : ndarray, shape (N, M)
    means_ : ndarray, shape (N, M, K)
    covars_ : ndarray, shape (N, M, K) (diag) or (N, M, K, K) (full)
    history_, converged_, n_iter_
        As :class:`~hhmm_gym.hmm.base.BaseHMM`'s.
    """

    _saved = Saved(
        attributes=SAVED_SETTINGS
        | {"startprob_", "transmat_", "weights_", "means_", "covars_", "n_mix", "covariance_type"},
        upgrade=BaseHMM._upgrade_saved,
        check=state_checks.mixture_state,
    )  # what a learner file holds of it (hhmm_gym.saving)

    primitive_model = "gmm-hmm"
    _learned = ("startprob_", "transmat_", "weights_", "means_", "covars_")
    _features_at = ("means_", 2)

    def __init__(
        self,
        n_states: int,
        n_mix: int = 2,
        covariance_type: str = "diag",
        min_covar: float = 1e-3,
        n_iter: int = 10,
        tol: float = 1e-4,
        topology: str = "ergodic",
        random_state: int | np.random.Generator | None = 0,
    ) -> None:
        super().__init__(n_states, topology, min_covar, n_iter, tol, random_state)
        self.n_mix, self.covariance_type = n_mix, covariance_type

    @classmethod
    def for_primitive(cls, config, n_states: int) -> GMMHMM:
        """A left-right model of ``n_states`` states of ``config.n_mix`` components each."""
        return cls(
            n_states, config.n_mix, min_covar=config.min_covar, n_iter=config.n_iter, topology="left-right"
        )

    def _check_settings(self) -> None:
        self.n_mix = check_count(self.n_mix, "n_mix")
        check_choice(self.covariance_type, "covariance_type", COVARIANCE_TYPES)

    # ------------------------------------------------------------------ densities
    def component_log_density(self, X: np.ndarray) -> np.ndarray:
        """``log c_jm + log N(x_t; mu_jm, Sigma_jm)``, shape (T, N, M)."""
        self._check_fitted()
        return self._component_log_density(self._seqs([X], "X")[0])

    def _component_log_density(self, X: np.ndarray) -> np.ndarray:
        N, M, K = self.means_.shape
        if self.covariance_type == "diag":
            # expanded square, one matrix product for every component: (T, N*M)
            prec = (1.0 / self.covars_).reshape(N * M, K)
            mu = self.means_.reshape(N * M, K)
            quad = (X * X) @ prec.T - 2.0 * X @ (mu * prec).T + np.sum(mu * mu * prec, axis=1)
            quad = np.maximum(quad, 0.0).reshape(len(X), N, M)
            log_det = np.sum(np.log(self.covars_), axis=-1)
        else:
            diff = X[:, None, None, :] - self.means_[None]  # (T, N, M, K)
            L = np.linalg.cholesky(self.covars_)  # (N, M, K, K)
            z = np.linalg.solve(L[None], diff[..., None])[..., 0]
            quad = np.sum(z**2, axis=-1)
            log_det = 2.0 * np.sum(np.log(np.diagonal(L, axis1=-2, axis2=-1)), axis=-1)
        with np.errstate(divide="ignore"):
            lw = np.log(self.weights_)
        return lw[None] - 0.5 * (K * LOG_2PI + log_det[None] + quad)

    def _scorer(self):
        return self.startprob_, self.transmat_, self._log_emission

    def _log_emission(self, x: np.ndarray) -> np.ndarray:
        """``log b_j(x_t)`` of checked frames, shape (T, N): the mixture's log-density per state."""
        return _lse(self._component_log_density(x), axis=2)

    def _draw(self, states: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        cum = np.cumsum(self.weights_[states], axis=1)  # (T, M)
        comp = np.minimum((cum < rng.random(len(states))[:, None] * cum[:, -1:]).sum(axis=1), self.n_mix - 1)
        mu = self.means_[states, comp]
        z = rng.standard_normal(mu.shape)
        if self.covariance_type == "diag":
            return mu + z * np.sqrt(self.covars_[states, comp])
        return mu + np.einsum("tkl,tl->tk", np.linalg.cholesky(self.covars_[states, comp]), z)

    def generate_mean_trajectory(self, n_frames: int | None = None) -> np.ndarray:
        """A smooth path through the states' mixture means (``sum_m c_jm mu_jm``), shape (n_frames, K).

        As :meth:`GaussianHMM.generate_mean_trajectory`: states in order, each
        for its expected duration (:func:`~hhmm_gym.hmm.trajectory.mean_path`).
        """
        self._check_fitted()
        order = state_order(self.startprob_, self.transmat_, self.left_right)
        means = np.einsum("nm,nmk->nk", self.weights_, self.means_)
        return mean_path(means[order], self.expected_durations()[order], n_frames)

    # ------------------------------------------------------------------ learning
    def em_step(self, sequences: Sequence[np.ndarray] | np.ndarray) -> float:
        """One Baum-Welch iteration; returns the log-likelihood before it."""
        self._check_fitted()
        seqs = self._seqs(sequences)
        N, M, K = self.means_.shape
        xi = np.zeros((N, N))
        g0 = np.zeros(N)
        w = np.zeros((N, M))
        s1 = np.zeros((N, M, K))
        s2 = np.zeros((N, M, K)) if self.covariance_type == "diag" else np.zeros((N, M, K, K))
        total = 0.0
        for x in seqs:
            comp = self._component_log_density(x)  # (T, N, M)
            lo = _lse(comp, axis=2)
            gamma, x_sum, ll = estep(lo, self.startprob_, self.transmat_)  # (T, N), (N, N)
            gamma0 = gamma[0]
            r = gamma[:, :, None] * np.exp(comp - lo[:, :, None])  # (T, N, M)
            xi += x_sum
            g0 += gamma0
            w += r.sum(axis=0)
            s1 += np.einsum("tnm,tk->nmk", r, x)
            if self.covariance_type == "diag":
                s2 += np.einsum("tnm,tk->nmk", r, x * x)
            else:
                s2 += np.einsum("tnm,tk,tl->nmkl", r, x, x)
            total += ll
        self.startprob_ = g0 / g0.sum()
        rows = xi.sum(axis=1, keepdims=True)
        self.transmat_ = np.where(rows > 0, xi / np.where(rows > 0, rows, 1.0), self.transmat_)
        denom = np.maximum(w, 1e-300)
        self.weights_ = np.where(
            w.sum(axis=1, keepdims=True) > 0,
            w / np.maximum(w.sum(axis=1, keepdims=True), 1e-300),
            self.weights_,
        )
        means = s1 / denom[..., None]
        if self.covariance_type == "diag":
            cov = s2 / denom[..., None] - means**2
            cov = floor_diag(cov, self.min_covar)
        else:
            cov = s2 / denom[..., None, None] - means[..., :, None] * means[..., None, :]
            cov = floor_full(cov.reshape(N * M, K, K), self.min_covar).reshape(N, M, K, K)
        used = w > 1e-10  # a component nothing was assigned to keeps its parameters
        self.means_ = np.where(used[..., None], means, self.means_)
        pad = (slice(None), slice(None)) + (None,) * (cov.ndim - 2)
        self.covars_ = np.where(used[pad], cov, self.covars_)
        return total

    def _init(self, seqs: list[np.ndarray]) -> None:
        from .gaussian import kmeans

        rng = self._rng()
        X = np.concatenate(seqs)
        N, M = self.n_states, self.n_mix
        K = X.shape[1]
        if self.left_right:
            # frames to states by their place in the sequence, then k-means within each state
            parts = [[] for _ in range(N)]
            for x in seqs:
                for j, chunk in enumerate(np.array_split(x, N)):
                    parts[j].append(chunk)
            groups = [np.concatenate(p) if p else X for p in parts]
            self.startprob_ = np.eye(N)[0]
            A = np.zeros((N, N))
            for j in range(N):
                A[j, j] = 0.5 if j + 1 < N else 1.0
                if j + 1 < N:
                    A[j, j + 1] = 0.5
            self.transmat_ = A
        else:
            lab = kmeans(X, N, rng)[1]
            groups = [X[lab == j] if np.any(lab == j) else X for j in range(N)]
            self.startprob_ = np.full(N, 1.0 / N)
            self.transmat_ = np.full((N, N), 1.0 / N)
        self.weights_ = np.full((N, M), 1.0 / M)
        self.means_ = np.empty((N, M, K))
        var = np.var(X, axis=0) + self.min_covar
        self.covars_ = np.empty((N, M, K)) if self.covariance_type == "diag" else np.empty((N, M, K, K))
        for j, g in enumerate(groups):
            if len(g) >= M:
                self.means_[j] = kmeans(g, M, rng)[0]
            else:
                self.means_[j] = g[rng.integers(len(g), size=M)]
            v = np.var(g, axis=0) + self.min_covar if len(g) > 1 else var
            self.covars_[j] = v if self.covariance_type == "diag" else np.diag(v)
