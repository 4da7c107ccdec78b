"""Scoring one sequence against many HMMs in a single recursion.

Recognition asks, for every incoming segment, how likely it is under every
known primitive. Calling each model in turn costs a Python-level recursion
per model; a :class:`ModelBank` stacks the models (padding smaller ones with
unreachable states) so that one forward pass over time scores the segment
under all of them at once.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from .. import backend
from .emissions import LOG_2PI, full_log_density
from .gaussian import GaussianHMM
from .recursions import forward_batch
from .validation import as_sequences


class ModelBank:
    """A frozen stack of fitted :class:`GaussianHMM` models with equal K.

    Parameters
    ----------
    models : sequence of GaussianHMM
        Fitted models, any mix of state counts, topologies and covariance
        types. The bank copies their parameters: rebuild it after a model
        changes.

    Attributes
    ----------
    n_models : int
    n_features : int
    """

    def __init__(self, models: Sequence[GaussianHMM]) -> None:
        models = list(models)
        if not models:
            raise ValueError("a ModelBank needs at least one model")
        for i, m in enumerate(models):
            m._check_fitted()
            if m.n_features_ != models[0].n_features_:
                raise ValueError(
                    f"model {i} has {m.n_features_} features, model 0 has {models[0].n_features_}"
                )
        self.n_models = len(models)
        self.n_features = models[0].n_features_
        self._n_states = np.array([m.n_states for m in models], dtype=np.int64)
        M, Nmax = self.n_models, int(self._n_states.max())
        self._log_start = np.full((M, Nmax), -np.inf)
        self._log_trans = np.full((M, Nmax, Nmax), -np.inf)
        with np.errstate(divide="ignore"):
            for k, m in enumerate(models):
                n = m.n_states
                self._log_start[k, :n] = np.log(m.startprob_)
                self._log_trans[k, :n, :n] = np.log(m.transmat_)
                # Padding states: unreachable, with a self-loop so rows sum to 1.
                pad = np.arange(n, Nmax)
                self._log_trans[k, pad, pad] = 0.0
        # Diagonal models share one matrix product for all their states.
        diag = [k for k, m in enumerate(models) if m.covariance_type == "diag"]
        self._diag_slots = [(k, j) for k in diag for j in range(models[k].n_states)]
        if diag:
            means = np.concatenate([models[k].means_ for k in diag])
            covars = np.concatenate([models[k].covars_ for k in diag])
            prec = 1.0 / covars
            self._prec_t = np.ascontiguousarray(prec.T)
            self._mprec_t = np.ascontiguousarray((-2.0 * means * prec).T)
            self._mu2p = np.sum(means * means * prec, 1)
            self._norm = -0.5 * (self.n_features * LOG_2PI + np.sum(np.log(covars), 1))
        self._full = [
            (k, m.means_.copy(), m.covars_.copy())
            for k, m in enumerate(models)
            if m.covariance_type == "full"
        ]
        self._diag_model = np.array([k for k, _ in self._diag_slots], dtype=int)
        self._diag_state = np.array([j for _, j in self._diag_slots], dtype=int)

    def log_emission(self, X: np.ndarray) -> np.ndarray:
        """Emission log-densities under every state of every model.

        Parameters
        ----------
        X : ndarray, shape (T, K)
            One sequence of observations, in the models' feature space.

        Returns
        -------
        ndarray, shape (M, T, Nmax)
            ``log b_j(x_t)`` of model ``m``'s state ``j`` at ``[m, t, j]``; padding states (beyond a
            model's own ``n_states``) get 0, as they are unreachable.
        """
        T = X.shape[0]
        out = np.zeros((self.n_models, T, self._log_start.shape[1]))
        if self._diag_slots:
            quad = (X * X) @ self._prec_t + X @ self._mprec_t + self._mu2p  # (T, S)
            # A squared norm: clip the cancellation error, as diag_log_density does.
            dens = self._norm - 0.5 * np.maximum(quad, 0.0)
            out[self._diag_model, :, self._diag_state] = dens.T
        for k, means, covars in self._full:
            out[k, :, : len(means)] = full_log_density(X, means, covars)
        return out

    def frame_log_emission(self, z: np.ndarray, out: np.ndarray) -> np.ndarray:
        """One frame's emission log-densities under every state of every model, written into ``out``.

        What :meth:`log_emission` gives for ``z[None]``, without its allocations (a per-frame
        filter calls it once a frame; compiled for the diagonal models).

        Parameters
        ----------
        z : ndarray, shape (K,)
        out : ndarray, shape (M, Nmax)
            Filled at every model's states; padding entries are left as they are.

        Returns
        -------
        ndarray
            ``out``.
        """
        if self._diag_slots:
            if backend.compiled():
                backend.compiled_module("hhmm_gym.hmm.kernels").diag_frame_density(
                    z, self._prec_t, self._mprec_t, self._mu2p, self._norm, self._diag_model,
                    self._diag_state, out,
                )  # fmt: skip
            else:
                quad = (z * z) @ self._prec_t + z @ self._mprec_t + self._mu2p
                out[self._diag_model, self._diag_state] = self._norm - 0.5 * np.maximum(quad, 0.0)
        for k, means, covars in self._full:
            out[k, : len(means)] = full_log_density(z[None], means, covars)[0]
        return out

    def log_likelihood(self, X: np.ndarray) -> np.ndarray:
        """Log-likelihood of one sequence under every model.

        Parameters
        ----------
        X : ndarray, shape (T, K)
            One sequence; checked for shape and finiteness first.

        Returns
        -------
        ndarray, shape (M,)
            ``log P(X | model m)`` by the forward procedure, in the order the models were given.
        """
        (X,) = as_sequences([X], n_features=self.n_features, name="X")
        log_obs = self.log_emission(X)
        _, ll = forward_batch(log_obs, np.full(self.n_models, len(X)), self._log_start, self._log_trans)
        return ll
