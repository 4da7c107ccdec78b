"""The baseline: a deterministic motion-primitive graph (Kulić et al.'s earlier work [17]).

Transitions between recognised primitives are counted and each row is
normalised. It takes the same (T_s, N_h) matrices as :class:`UpperHMM`, and
keeps only each segment's best primitive, so the two can be compared on
the same partial sequences.
"""

from __future__ import annotations

import numpy as np

from ..saving import Saved
from .model import as_upper_sequences, chain_log_likelihood, check_loglik


class TransitionGraph:
    """Counts of transitions between recognised primitives.

    Attributes
    ----------
    counts_ : ndarray, shape (N_h, N_h)
    start_counts_ : ndarray, shape (N_h,)
    """

    # what a learner file holds of it (hhmm_gym.saving)
    _saved = Saved(
        attributes={"counts_", "start_counts_"},
    )  # fmt: skip

    def __init__(self, n_states: int = 0) -> None:
        self.counts_ = np.zeros((n_states, n_states))
        self.start_counts_ = np.zeros(n_states)

    @property
    def n_states(self) -> int:
        return len(self.start_counts_)

    def add_state(self) -> int:
        N = self.n_states
        c = np.zeros((N + 1, N + 1))
        c[:N, :N] = self.counts_
        self.counts_ = c
        self.start_counts_ = np.append(self.start_counts_, 0.0)
        return N

    @property
    def trained_(self) -> np.ndarray:
        return self.counts_.sum(axis=1) > 0

    @property
    def transmat_(self) -> np.ndarray:
        """Row-normalised counts; untrained rows uniform."""
        rows = self.counts_.sum(axis=1, keepdims=True)
        N = self.n_states
        return np.where(rows > 0, self.counts_ / np.maximum(rows, 1e-300), 1.0 / max(N, 1))

    @property
    def startprob_(self) -> np.ndarray:
        s = self.start_counts_.sum()
        return self.start_counts_ / s if s > 0 else np.full(self.n_states, 1.0 / max(self.n_states, 1))

    def update(self, seg_loglik) -> np.ndarray:
        """Count the transitions of one partial sequence; return the recognised ids."""
        L = check_loglik(seg_loglik, self.n_states, min_len=2)
        ids = np.argmax(L, axis=1)
        self.add_sequence(ids)
        return ids

    def add_sequence(self, ids) -> None:
        """Count the transitions of a sequence of recognised primitive ids (at least one)."""
        ids = np.asarray(ids, dtype=int)
        if ids.ndim != 1 or len(ids) == 0 or ids.min() < 0 or ids.max() >= self.n_states:
            raise ValueError(
                f"ids must be a non-empty list of ints in 0..{self.n_states - 1}, got {ids.tolist()}"
            )
        np.add.at(self.counts_, (ids[:-1], ids[1:]), 1.0)
        self.start_counts_[ids[0]] += 1

    def sample(
        self, n: int, random_state: int | np.random.Generator | None = None, start: int | None = None
    ) -> list[int]:
        rng = np.random.default_rng(random_state)
        if self.n_states == 0 or n < 1:
            return []
        A, trained = self.transmat_, self.trained_
        s = int(rng.choice(self.n_states, p=self.startprob_)) if start is None else int(start)
        out = [s]
        while len(out) < n and trained[s]:
            s = int(rng.choice(self.n_states, p=A[s]))
            out.append(s)
        return out

    def predict_next(self, history) -> np.ndarray:
        H = np.asarray(history)
        if H.ndim == 2:
            H = np.argmax(check_loglik(H, self.n_states), axis=1)
        if len(H) == 0:
            return self.startprob_
        return self.transmat_[int(H[-1])].copy()

    def log_likelihood(self, sequences) -> np.ndarray:
        """Log-likelihood of each sequence, shape (n_sequences,) (see :meth:`UpperHMM.log_likelihood`)."""
        out = []
        for seq in as_upper_sequences(sequences):
            S = np.asarray(seq)
            if S.ndim == 2:
                S = np.argmax(check_loglik(S, self.n_states), axis=1)
            out.append(chain_log_likelihood(self.startprob_, self.transmat_, S))
        return np.array(out)

    def score(self, sequences) -> float:
        """Total log-likelihood of the sequences (a float)."""
        return float(self.log_likelihood(sequences).sum())
