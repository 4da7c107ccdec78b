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

from .emissions import diag_log_density
from .recursions import estep, forward
from .trajectory import expected_durations, finite_durations, mean_path, state_order
from .validation import as_sequences


class FactorialHMM:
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
    seed : int
        Seed of the ``numpy.random.Generator`` that initialises the contributions.
    left_right : bool
        Every chain starts in state 0 and moves only to the same or the next
        state (the primitives' topology: each chain a phase of the movement,
        advancing at its own pace); else every transition is allowed.

    Attributes
    ----------
    startprob_ : ndarray, shape (C, K)
    transmat_ : ndarray, shape (C, K, K)
    weights_ : ndarray, shape (C, D, K)
        ``W_c``: what each state of each chain adds to the frame's mean.
    covars_ : ndarray, shape (D,)
    """

    def __init__(
        self,
        n_chains: int = 2,
        n_states: int = 2,
        min_covar: float = 1e-3,
        n_iter: int = 20,
        tol: float = 1e-4,
        seed: int = 0,
        left_right: bool = False,
    ) -> None:
        for name, v in (("n_chains", n_chains), ("n_states", n_states)):
            if int(v) != v or v < 1:
                raise ValueError(f"{name} must be an integer >= 1, got {v!r}")
        if n_states ** min(n_chains, 13) > 4096:  # (2^13 is above it: no need to raise to more)
            raise ValueError(
                f"{n_states}^{n_chains} joint states is too many for exact inference; "
                "use fewer chains or states"
            )
        if not (np.isfinite(min_covar) and min_covar > 0):
            raise ValueError(f"min_covar must be a finite number > 0, got {min_covar!r}")
        self.n_chains, self.n_states = int(n_chains), int(n_states)
        self.min_covar, self.n_iter, self.tol, self.seed = (
            float(min_covar),
            int(n_iter),
            float(tol),
            int(seed),
        )
        self.left_right = bool(left_right)
        self.startprob_: np.ndarray | None = None
        self.transmat_: np.ndarray | None = None
        self.weights_: np.ndarray | None = None
        self.covars_: np.ndarray | None = None

    @property
    def _joint(self) -> np.ndarray:
        """Each joint state's state of every chain, shape (K^C, C) (joint index = mixed radix)."""
        return np.array(list(itertools.product(range(self.n_states), repeat=self.n_chains)))

    @property
    def n_features_(self) -> int | None:
        return None if self.weights_ is None else int(self.weights_.shape[1])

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

    def log_emission(self, X: np.ndarray) -> np.ndarray:
        """Log-density of each frame under each joint state, shape (T, K^C)."""
        _, _, means = self.joint_params()
        return self._emission(self._frames(X), means)

    def _emission(self, x: np.ndarray, means: np.ndarray) -> np.ndarray:
        """:meth:`log_emission` of checked frames ``x``, given the joint means of :meth:`joint_params`."""
        return diag_log_density(x, means, np.broadcast_to(self.covars_, means.shape))

    def log_likelihood(self, sequences: Sequence[np.ndarray] | np.ndarray) -> np.ndarray:
        """Log-likelihood of each sequence, shape (n_sequences,)."""
        return self._log_likelihood(self._seqs(sequences))

    def log_likelihood_stacked(self, X: np.ndarray, offsets: np.ndarray) -> np.ndarray:
        """Log-likelihood of sequences stored one after another, shape (S,).

        ``X`` has shape (sum T_s, D); sequence s is ``X[offsets[s]:offsets[s + 1]]``
        (the interface :class:`~hhmm_gym.hmm.GaussianHMM` offers the primitive library).
        """
        return self._log_likelihood([X[a:b] for a, b in zip(offsets[:-1], offsets[1:], strict=True)])

    def _log_likelihood(self, seqs: list[np.ndarray]) -> np.ndarray:
        pi, A, means = self.joint_params()  # once for all the sequences
        return np.array([forward(self._emission(x, means), pi, A)[1] for x in seqs])

    def score(self, X: np.ndarray) -> float:
        """Log-likelihood of one sequence ``X``, shape (T, D)."""
        return float(self.log_likelihood([X])[0])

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
    def fit(self, sequences: Sequence[np.ndarray] | np.ndarray) -> FactorialHMM:
        """Exact EM from the current parameters (initialised from the data if there are none); ``self``."""
        seqs = self._seqs(sequences)
        if self.weights_ is None:
            self._init(seqs)
        prev = -np.inf
        for _ in range(self.n_iter):
            ll = self.em_step(seqs)
            if ll - prev < self.tol:
                break
            prev = ll
        return self

    def em_step(self, sequences: Sequence[np.ndarray] | np.ndarray) -> float:
        """One exact EM iteration (Ghahramani and Jordan's M-step); returns the log-likelihood before it."""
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
        rng = np.random.default_rng(self.seed)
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

    # ------------------------------------------------------------------ checks
    def _check_fitted(self) -> None:
        if self.weights_ is None:
            raise RuntimeError("the model has no parameters yet: fit it or set them first")

    def _frames(self, X) -> np.ndarray:
        return self._seqs([X], "frames")[0]

    def _seqs(self, sequences, name: str = "sequences") -> list[np.ndarray]:
        return as_sequences(sequences, None if self.weights_ is None else self.weights_.shape[1], name)
