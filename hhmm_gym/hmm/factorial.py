"""Factorial HMMs (Ghahramani and Jordan, 1997), with exact inference for small chains.

Several Markov chains run side by side; the frame is Gaussian around the sum
of what each chain's state contributes:

    y_t ~ N( sum_c W_c[:, s_t^c], diag(sigma^2) ),   s^c_t a Markov chain (pi_c, A_c).

Kulić et al. name factorial HMMs as the primitive model that tells similar
motions apart better than a single chain (a dynamic chain and a posture
chain, say). Inference here is exact: the chains' joint state has K^C values
and runs on the same log-space recursions as the other models, which is
right for the few small chains a primitive needs (2-3 chains of 2-6 states);
Ghahramani and Jordan's structured variational inference is for more.
``tests/test_hmm_factorial.py`` checks the log-likelihood against brute-force
enumeration of every joint state path, and one chain against hmmlearn's
``GaussianHMM``.
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence

import numpy as np

from .. import state_checks
from ..saving import Saved
from .base import SAVED_SETTINGS, BaseHMM, check_count
from .emissions import diag_log_density
from .recursions import estep
from .trajectory import expected_durations, finite_durations, mean_path, state_order

# Joint states beyond this are too many for exact inference.
MAX_JOINT_STATES = 4096


class FactorialHMM(BaseHMM):
    """A factorial HMM: ``n_chains`` chains of ``n_states`` states, Gaussian output around their sum.

    Parameters
    ----------
    n_chains : int
        C.
    n_states : int
        K, states per chain.
    min_covar : float
        Variance floor of the output.
    n_iter, tol : int, float
        Baum-Welch iterations of :meth:`fit`, and the gain at which it stops.
    topology : {"ergodic", "left-right"}
        ``"left-right"``: every chain starts in state 0 and moves only to the
        same or the next state (the primitives' topology: each chain a phase
        of the movement, advancing at its own pace); ``"ergodic"``: every
        transition is allowed.
    random_state : int, numpy.random.Generator or None
        Seed of the ``numpy.random.Generator`` that initialises the contributions.

    Attributes
    ----------
    startprob_ : ndarray, shape (C, K)
    transmat_ : ndarray, shape (C, K, K)
    weights_ : ndarray, shape (C, D, K)
        ``W_c``: what each state of each chain adds to the frame's mean.
    covars_ : ndarray, shape (D,)
    history_, converged_, n_iter_
        As :class:`~hhmm_gym.hmm.base.BaseHMM`'s.
    """

    _saved = Saved(
        attributes=SAVED_SETTINGS | {"startprob_", "transmat_", "weights_", "covars_", "n_chains"},
        upgrade=BaseHMM._upgrade_saved,
        check=state_checks.factorial_state,
    )  # what a learner file holds of it (hhmm_gym.saving)

    primitive_model = "fhmm"
    _learned = ("startprob_", "transmat_", "weights_", "covars_")
    _features_at = ("weights_", 1)

    def __init__(
        self,
        n_chains: int = 2,
        n_states: int = 2,
        min_covar: float = 1e-3,
        n_iter: int = 20,
        tol: float = 1e-4,
        topology: str = "ergodic",
        random_state: int | np.random.Generator | None = 0,
    ) -> None:
        super().__init__(n_states, topology, min_covar, n_iter, tol, random_state)
        self.n_chains = n_chains

    @classmethod
    def for_primitive(cls, config, n_states: int) -> FactorialHMM:
        """``config.n_chains`` left-right chains of ``n_states`` states each."""
        return cls(
            config.n_chains, n_states, min_covar=config.min_covar, n_iter=config.n_iter, topology="left-right"
        )

    def _check_settings(self) -> None:
        self.n_chains = check_count(self.n_chains, "n_chains")
        if self.n_states ** min(self.n_chains, 13) > MAX_JOINT_STATES:  # (2^13 is above it)
            raise ValueError(
                f"{self.n_states}^{self.n_chains} joint states is too many for exact inference; "
                "use fewer chains or states"
            )

    @property
    def _joint(self) -> np.ndarray:
        """Each joint state's state of every chain, shape (K^C, C) (joint index = mixed radix)."""
        return np.array(list(itertools.product(range(self.n_states), repeat=self.n_chains)))

    # ------------------------------------------------------------------ joint model
    def joint_params(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The equivalent HMM over joint states: start (S,), transitions (S, S), output means (S, D)."""
        self._check_fitted()
        J = self._joint
        pi = np.prod([self.startprob_[c, J[:, c]] for c in range(self.n_chains)], axis=0)
        A = np.ones((len(J), len(J)))
        for c in range(self.n_chains):
            A *= self.transmat_[c][J[:, c][:, None], J[:, c][None, :]]
        means = sum(self.weights_[c][:, J[:, c]].T for c in range(self.n_chains))
        return pi, A, means

    def _scorer(self):
        pi, A, means = self.joint_params()
        return pi, A, lambda x: self._emission(x, means)

    def _emission(self, x: np.ndarray, means: np.ndarray) -> np.ndarray:
        """Log-density of checked frames ``x`` under the joint states' output means, shape (T, K^C)."""
        return diag_log_density(x, means, np.broadcast_to(self.covars_, means.shape))

    def _draw(self, states: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        means = self.joint_params()[2]
        return means[states] + rng.standard_normal((len(states), len(self.covars_))) * np.sqrt(self.covars_)

    def expected_durations(self) -> np.ndarray:
        """Expected frames each chain spends in each of its states per visit, shape (C, K)."""
        self._check_fitted()
        return np.stack([expected_durations(a) for a in self.transmat_])

    def generate_mean_trajectory(self, n_frames: int | None = None) -> np.ndarray:
        """The sum of each chain's path through its contributions, shape (n_frames, D).

        Each chain visits its states in order for their expected durations
        (:func:`~hhmm_gym.hmm.trajectory.mean_path`); ``n_frames`` defaults to
        the mean over chains of their expected lengths.
        """
        self._check_fitted()
        paths = []
        orders = [
            state_order(self.startprob_[c], self.transmat_[c], self.left_right) for c in range(self.n_chains)
        ]
        durs = [expected_durations(self.transmat_[c])[o] for c, o in enumerate(orders)]
        if n_frames is None:
            n_frames = max(self.n_states, int(round(np.mean([finite_durations(d).sum() for d in durs]))))
        for c, (o, d) in enumerate(zip(orders, durs, strict=True)):
            paths.append(mean_path(self.weights_[c].T[o], d, n_frames))
        return np.sum(paths, axis=0)

    # ------------------------------------------------------------------ learning
    def em_step(self, sequences: Sequence[np.ndarray] | np.ndarray) -> float:
        """One exact EM iteration (Ghahramani and Jordan's M-step); returns the log-likelihood before it."""
        self._check_fitted()
        seqs = self._seqs(sequences)
        C, K = self.n_chains, self.n_states
        D = seqs[0].shape[1]
        J = self._joint
        S = len(J)
        # one-hot of each joint state over the C*K chain states, shape (S, C*K)
        onehot = np.zeros((S, C * K))
        for c in range(C):
            onehot[np.arange(S), c * K + J[:, c]] = 1.0
        pi, A, means = self.joint_params()
        ys = np.zeros((D, C * K))
        ss = np.zeros((C * K, C * K))
        yy = np.zeros(D)
        g0 = np.zeros((C, K))
        xi_c = np.zeros((C, K, K))
        n, total = 0, 0.0
        for x in seqs:
            lo = self._emission(x, means)
            gamma, xi, ll = estep(lo, pi, A)  # (T, S), (S, S)
            gamma0 = gamma[0]
            es = gamma @ onehot  # E[S_t], (T, C*K)
            ys += x.T @ es
            ss += onehot.T @ (gamma.sum(axis=0)[:, None] * onehot)  # sum_t E[S_t S_t^T]
            yy += np.sum(x * x, axis=0)
            for c in range(C):
                g0[c] += np.bincount(J[:, c], weights=gamma0, minlength=K)
                E = np.eye(K)[J[:, c]]  # (S, K): which state chain c is in
                xi_c[c] += E.T @ xi @ E
            n += len(x)
            total += ll
        W = ys @ np.linalg.pinv(ss)  # (D, C*K)
        self.weights_ = np.stack([W[:, c * K : (c + 1) * K] for c in range(C)])
        self.covars_ = np.maximum((yy - np.sum(W * ys, axis=1)) / n, self.min_covar)
        self.startprob_ = g0 / g0.sum(axis=1, keepdims=True)
        rows = xi_c.sum(axis=2, keepdims=True)
        self.transmat_ = np.where(rows > 0, xi_c / np.where(rows > 0, rows, 1.0), self.transmat_)
        return total

    def _init(self, seqs: list[np.ndarray]) -> None:
        rng = self._rng()
        X = np.concatenate(seqs)
        C, K = self.n_chains, self.n_states
        D = X.shape[1]
        sd = X.std(axis=0) + np.sqrt(self.min_covar)
        self.covars_ = np.maximum(X.var(axis=0), self.min_covar)
        if self.left_right:
            # chain 0 from the frames' place in each sequence (as a left-right HMM starts); the
            # others add small zero-mean contributions that EM grows where they explain something
            chunks = [[] for _ in range(K)]
            for x in seqs:
                for j, part in enumerate(np.array_split(x, K)):
                    if len(part):
                        chunks[j].append(part)
            first = np.stack(
                [np.concatenate(c).mean(axis=0) if c else X.mean(axis=0) for c in chunks], axis=1
            )
            rest = rng.normal(0, 0.3, (C - 1, D, K)) * sd[None, :, None]
            self.weights_ = np.concatenate([first[None], rest - rest.mean(axis=2, keepdims=True)])
            self.startprob_ = np.tile(np.eye(K)[0], (C, 1))
            stay = 1.0 - 1.0 / max(float(np.mean([len(x) for x in seqs])) / K, 1.5)
            A = np.eye(K) * stay + np.eye(K, k=1) * (1.0 - stay)
            A[-1, -1] = 1.0
            self.transmat_ = np.tile(A, (C, 1, 1))
            return
        self.weights_ = (
            X.mean(axis=0)[None, :, None] / C + rng.normal(0, 1, (C, D, K)) * sd[None, :, None] / C
        )
        self.startprob_ = np.full((C, K), 1.0 / K)
        self.transmat_ = np.full((C, K, K), 0.2 / max(K - 1, 1)) + np.eye(K)[None] * (
            0.8 - 0.2 / max(K - 1, 1)
        )
        if K == 1:
            self.transmat_ = np.ones((C, 1, 1))
