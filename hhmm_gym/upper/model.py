"""The upper HMM: one state per motion primitive, trained incrementally (Kulić et al., Section III).

The observation of state i for a segment O^s is ``b_i(O^s) = P(O^s | lambda_i)``,
the likelihood of the segment under primitive i's HMM (eq. 3), so an update
takes the (T_s, N_h) matrix of those log-likelihoods for the T_s segments of
one partial sequence. Each row is first shifted by its maximum (this changes
no posterior and keeps the numbers finite). Then:

1. **Affected states.** A state whose likelihood is below the best by more
   than ``prune`` nats in every segment of the sequence can take no part in
   it (its posterior is below ``exp(-prune)``); the E-step runs on the other
   states only (their observation probability is exactly that of the full
   model with the pruned ones set to zero). The cost follows the states the
   sequence visits, not N_h, as the paper's conclusion proposes.
2. **Baum-Welch** (eq. 5-8): ``N_ij`` and ``D_i`` (expected transitions),
   ``abar_ij = N_ij / D_i`` and ``pibar_i = P(q_1 = i | O)``; ``n_iter`` re-estimations.
3. **Incremental rule** (eq. 11-12), only for rows with ``D_i > min_visits``:
   ``a_ij <- (abar_ij + (n_i - 1) a_ij) / n_i`` with n_i the number of
   sequences that have trained row i so far (a counter per state, as the
   paper prescribes); the start distribution uses the count of all sequences.
   Rows are floored at ``min_prob`` and renormalised, so a transition never
   seen stays possible (a later sequence that takes it is not impossible).

Rows that no sequence has trained are *not trained* (NT in the paper's
Table I): ``trained_`` marks them, and they hold their initialisation.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .. import state_checks
from ..hmm.recursions import _lse, forward
from ..saving import Saved
from ..validation import as_float_array


@dataclass
class UpdateReport:
    """What one incremental update did.

    Attributes
    ----------
    states : ndarray of int
        The states the E-step ran on (after pruning).
    updated : ndarray of int
        Rows changed (``D_i > min_visits``).
    visits : ndarray, shape (N_h,)
        ``D_i`` per state (0 for pruned states).
    log_likelihood : float
        Of the shifted observations under the model before the update.
    """

    states: np.ndarray
    updated: np.ndarray
    visits: np.ndarray
    log_likelihood: float


def scaled_estep(rel: np.ndarray, pi: np.ndarray, A: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
    """Baum-Welch E-step with scaling, for shifted segment log-likelihoods.

    Every row of ``rel`` has its maximum at 0 (shifted by the caller), so
    ``b = exp(rel)`` lies in (0, 1] with a 1 in every row, and the scaled
    forward-backward recursion cannot underflow; for the few states of a
    partial sequence it is several times faster than the log-space batch
    recursion of :mod:`hhmm_gym.hmm.recursions` (the tests check the two agree).

    Parameters
    ----------
    rel : ndarray, shape (T, S)
        Each segment's log-likelihoods under the ``S`` states' primitives, every row's maximum 0.
    pi : ndarray, shape (S,)
        Initial probabilities of the ``S`` states (a sub-vector of the upper HMM's, online).
    A : ndarray, shape (S, S)
        Their transitions (online, the block of the states kept: rows need not sum to one).

    Returns
    -------
    xi_sum : ndarray, shape (S, S)
        Expected transitions ``N_ij`` (eq. 5); row sums ``D_i`` (eq. 6).
    gamma0 : ndarray, shape (S,)
        ``P(q_1 = i | O)`` (eq. 8).
    log_likelihood : float
    """
    B = np.exp(rel)
    T, S = B.shape
    alpha = np.empty((T, S))
    c = np.empty(T)
    a = pi * B[0]
    c[0] = a.sum()
    alpha[0] = a / c[0]
    for t in range(1, T):
        a = (alpha[t - 1] @ A) * B[t]
        c[t] = a.sum()
        alpha[t] = a / c[t]
    if not np.all(c > 0):
        raise ValueError("the sequence has zero probability under the model")
    beta = np.empty((T, S))
    beta[-1] = 1.0
    for t in range(T - 2, -1, -1):
        beta[t] = A @ (B[t + 1] * beta[t + 1]) / c[t + 1]
    w = B[1:] * beta[1:] / c[1:, None]
    xi = A * (alpha[:-1].T @ w)
    return xi, alpha[0] * beta[0], float(np.log(c).sum())


def check_loglik(seg_loglik: np.ndarray, n_states: int, min_len: int = 1) -> np.ndarray:
    """Validate a (T_s, N_h) matrix of segment log-likelihoods; return it as float64.

    Raises
    ------
    ValueError
        Wrong shape or width, too few segments, NaN or +inf, or a segment
        with zero likelihood under every state.
    """
    L = as_float_array(
        seg_loglik, "the segment log-likelihood matrix", ndim=2, expect="(T_s, N_h)", width=n_states,
        unit="columns (states)", hint="call add_state() when the library forms a primitive",
    )  # fmt: skip
    if L.shape[0] < min_len:
        raise ValueError(f"need at least {min_len} segments, got {L.shape[0]}")
    if np.isnan(L).any() or np.isposinf(L).any():
        raise ValueError("segment log-likelihoods contain NaN or +inf")
    bad = np.flatnonzero(~np.isfinite(L.max(axis=1)))
    if len(bad):
        raise ValueError(f"segment {int(bad[0])} has zero likelihood under every primitive (all -inf)")
    return L


class UpperHMM:
    """An ergodic HMM over motion primitives that grows and learns from partial sequences.

    Parameters
    ----------
    n_states : int
        Initial number of states (primitives); more are added with :meth:`add_state`.
    new_state_prob : float
        Probability given to a new state in every existing row and in the
        start distribution before renormalising (0.01, as the paper's Table III shows).
    min_visits : float
        A row is updated only when the sequence gives it more expected
        transitions ``D_i`` than this.
    min_prob : float
        Floor of every transition and start probability after an update.
    prune : float
        Nats below the best state in every segment at which a state is left
        out of the E-step.
    n_iter : int
        Baum-Welch re-estimations per update (1: eq. 5-8 applied once).

    Attributes
    ----------
    transmat_ : ndarray, shape (N_h, N_h)
    startprob_ : ndarray, shape (N_h,)
    trained_ : ndarray of bool, shape (N_h,)
        Rows trained by at least one sequence (the others are NT).
    row_counts_ : ndarray of int, shape (N_h,)
        Sequences that have trained each row (the paper's N_ts^i).
    n_sequences_ : int
    """

    # what a learner file holds of it (hhmm_gym.saving)
    _saved = Saved(
        attributes={
            "min_prob", "min_visits", "n_iter", "n_sequences_", "new_state_prob", "prune", "row_counts_",
            "startprob_", "trained_", "transmat_"
        },
        check=state_checks.upper_state,
    )  # fmt: skip

    def __init__(
        self,
        n_states: int = 0,
        new_state_prob: float = 0.01,
        min_visits: float = 0.5,
        min_prob: float = 1e-3,
        prune: float = 30.0,
        n_iter: int = 1,
    ) -> None:
        if not 0 < new_state_prob < 1 or not 0 <= min_prob < 0.1 or prune <= 0 or n_iter < 1:
            raise ValueError("need 0 < new_state_prob < 1, 0 <= min_prob < 0.1, prune > 0, n_iter >= 1")
        self.new_state_prob, self.min_visits, self.min_prob = new_state_prob, min_visits, min_prob
        self.prune, self.n_iter = prune, int(n_iter)
        self.transmat_ = np.zeros((0, 0))
        self.startprob_ = np.zeros(0)
        self.trained_ = np.zeros(0, dtype=bool)
        self.row_counts_ = np.zeros(0, dtype=np.int64)
        self.n_sequences_ = 0
        for _ in range(int(n_states)):
            self.add_state()

    @property
    def n_states(self) -> int:
        return len(self.startprob_)

    # ----------------------------------------------------------------- growth
    def add_state(self) -> int:
        """Add a state for a new primitive; return its index.

        Every existing row, and the start distribution, gives the new state
        ``new_state_prob`` and is renormalised; the new state's own row is
        uniform and not trained.
        """
        N = self.n_states
        eps = self.new_state_prob
        if N == 0:
            A, pi = np.ones((1, 1)), np.ones(1)
        else:
            A = np.zeros((N + 1, N + 1))
            A[:N, :N] = self.transmat_
            A[:N, N] = eps
            A[:N] /= A[:N].sum(axis=1, keepdims=True)
            A[N] = 1.0 / (N + 1)
            pi = np.append(self.startprob_, eps)
            pi /= pi.sum()
        self.transmat_, self.startprob_ = A, pi
        self.trained_ = np.append(self.trained_, False)
        self.row_counts_ = np.append(self.row_counts_, 0)
        return N

    def merge_states(self, keep: int, drop: int) -> None:
        """Merge state ``drop`` into ``keep`` (their primitives were merged); later states shift down.

        Transitions into either go to the merged state; its row is the
        mean of the two rows weighted by the sequences that trained each
        (a row never trained counts only if neither was), floored and
        renormalised like every row.
        """
        N = self.n_states
        if not (0 <= keep < N and 0 <= drop < N) or keep == drop:
            raise ValueError(f"cannot merge states {keep} and {drop} of {N}")
        A, pi = self.transmat_.copy(), self.startprob_.copy()
        w = np.array([self.row_counts_[keep], self.row_counts_[drop]], dtype=float)
        if w.sum() == 0:
            w[:] = 1.0
        A[keep] = (w[0] * A[keep] + w[1] * A[drop]) / w.sum()
        A[:, keep] += A[:, drop]
        pi[keep] += pi[drop]
        rest = np.array([i for i in range(N) if i != drop])
        A = A[np.ix_(rest, rest)]
        self.transmat_ = np.vstack([self._floor(row) for row in A]) if len(A) else A
        self.startprob_ = self._floor(pi[rest])
        self.trained_[keep] |= self.trained_[drop]
        self.row_counts_[keep] += self.row_counts_[drop]
        self.trained_ = self.trained_[rest]
        self.row_counts_ = self.row_counts_[rest]

    # --------------------------------------------------------------- learning
    def affected_states(self, seg_loglik: np.ndarray) -> np.ndarray:
        """States within ``prune`` nats of the best in at least one segment, sorted."""
        L = check_loglik(seg_loglik, self.n_states)
        rel = L - L.max(axis=1, keepdims=True)
        return np.flatnonzero((rel > -self.prune).any(axis=0))

    def update(self, seg_loglik: np.ndarray) -> UpdateReport:
        """Train on one partial sequence (Baum-Welch, then the incremental rule).

        Parameters
        ----------
        seg_loglik : ndarray, shape (T_s, N_h)
            ``log P(O^s_t | lambda_i)`` for each segment t of the sequence
            and each primitive i; T_s >= 2.

        Returns
        -------
        UpdateReport

        Raises
        ------
        ValueError
            Bad input (see :func:`check_loglik`); the model is unchanged.
        """
        L = check_loglik(seg_loglik, self.n_states, min_len=2)
        rel = L - L.max(axis=1, keepdims=True)
        S = np.flatnonzero((rel > -self.prune).any(axis=0))
        obs = rel[:, S]
        A = self.transmat_[np.ix_(S, S)]  # rows need not sum to one: pruned states have b = 0
        pi = self.startprob_[S]
        ll = 0.0
        for it in range(self.n_iter):
            xi0, g0, ll_it = scaled_estep(obs, pi, A)
            ll = ll_it if it == 0 else ll
            visits = xi0.sum(axis=1)
            if it < self.n_iter - 1:  # re-estimate the visited rows and go again
                rows = visits > self.min_visits
                A = A.copy()
                A[rows] = xi0[rows] / visits[rows, None]
        upd = visits > self.min_visits
        full_visits = np.zeros(self.n_states)
        full_visits[S] = visits
        rows = {}
        for k in np.flatnonzero(upd):  # compute every new row first, then write: no half-updated model
            i = S[k]
            bar = np.zeros(self.n_states)
            bar[S] = xi0[k] / xi0[k].sum()
            n = self.row_counts_[i] + 1
            rows[i] = self._floor((bar + (n - 1) * self.transmat_[i]) / n if self.trained_[i] else bar)
        for i, row in rows.items():
            self.transmat_[i] = row
            self.row_counts_[i] += 1
            self.trained_[i] = True
        self.n_sequences_ += 1
        pibar = np.zeros(self.n_states)
        pibar[S] = g0 / g0.sum()
        n = self.n_sequences_
        self.startprob_ = self._floor((pibar + (n - 1) * self.startprob_) / n)
        return UpdateReport(S, S[upd], full_visits, float(ll))

    def _floor(self, p: np.ndarray) -> np.ndarray:
        """Floor probabilities at ``min_prob`` and renormalise along the last axis (a row or each row)."""
        p = np.maximum(p, self.min_prob)
        return p / p.sum(axis=-1, keepdims=True)

    def fit_offline(
        self, seg_loglik: np.ndarray | list[np.ndarray], n_iter: int = 50, tol: float = 1e-6
    ) -> UpperHMM:
        """Standard Baum-Welch on whole segmented streams (the paper's Table IV).

        Parameters
        ----------
        seg_loglik : ndarray (T, N_h), or a list of them
            Every segment, recognised or not.
        n_iter, tol : int, float

        Returns
        -------
        UpperHMM
            ``self``, refitted from scratch (uniform start, then Baum-Welch), with every row
            visited by the data trained; what an incremental update had learned is replaced.
        """
        seqs = [seg_loglik] if isinstance(seg_loglik, np.ndarray) else list(seg_loglik)
        obs = [check_loglik(s, self.n_states, min_len=2) for s in seqs]
        obs = [o - o.max(axis=1, keepdims=True) for o in obs]
        N = self.n_states
        A = np.full((N, N), 1.0 / N)
        pi = np.full(N, 1.0 / N)
        prev = -np.inf
        visits = np.zeros(N)
        for _ in range(n_iter):
            xi_sum, g_sum, ll = np.zeros((N, N)), np.zeros(N), 0.0
            for o in obs:
                xi, g0, l_seq = scaled_estep(o, pi, A)
                xi_sum += xi
                g_sum += g0
                ll += l_seq
            visits = xi_sum.sum(axis=1)
            ok = visits > self.min_visits
            A = A.copy()
            A[ok] = xi_sum[ok] / visits[ok, None]
            A = self._floor(A)
            pi = self._floor(g_sum / g_sum.sum())
            if ll - prev < tol:
                break
            prev = ll
        self.transmat_, self.startprob_ = A, pi
        self.trained_ = visits > self.min_visits
        self.row_counts_ = np.where(self.trained_, len(obs), 0)
        self.n_sequences_ = len(obs)
        return self

    def train_untrained(self, seg_loglik: np.ndarray | list[np.ndarray]) -> np.ndarray:
        """Train the rows no sequence has trained (NT) on sequences seen again; the others stay as they are.

        A primitive formed late in a stream has had few partial sequences, or
        none, that the upper HMM could see it in (its state did not exist
        while earlier ones were learned). Given the stored segments re-scored
        by the final primitives, this runs the E-step (eq. 5-8) of the current
        model over them and sets each NT row with ``D_i > min_visits`` to its
        re-estimate ``abar_ij = N_ij / D_i`` (floored), as the first sequence
        to train a row would; trained rows and the start distribution keep
        what the incremental rule learned.

        Parameters
        ----------
        seg_loglik : ndarray (T, N_h), or a list of them
            Segment log-likelihoods under every primitive, each sequence T >= 2.

        Returns
        -------
        ndarray of int
            The rows it trained.
        """
        seqs = [seg_loglik] if isinstance(seg_loglik, np.ndarray) else list(seg_loglik)
        obs = [check_loglik(s, self.n_states, min_len=2) for s in seqs]
        xi_sum = np.zeros((self.n_states, self.n_states))
        for o in obs:
            xi, _, _ = scaled_estep(o - o.max(axis=1, keepdims=True), self.startprob_, self.transmat_)
            xi_sum += xi
        visits = xi_sum.sum(axis=1)
        rows = np.flatnonzero(~self.trained_ & (visits > self.min_visits))
        for i in rows:
            self.transmat_[i] = self._floor(xi_sum[i] / visits[i])
            self.trained_[i] = True
            self.row_counts_[i] = 1
        return rows

    # -------------------------------------------------------------------- use
    def sample(
        self, n: int, random_state: int | np.random.Generator | None = None, start: int | None = None
    ) -> list[int]:
        """A sequence of ``n`` primitives drawn from the model.

        A walk that reaches a state whose row is not trained stops there
        (an NT row holds no learned behaviour), so the result can be shorter.
        It returns the primitive ids alone, a list, not the ``(frames, states)``
        tuple of :meth:`GaussianHMM.sample`: the upper HMM's states are the
        primitives, so the states are the sample.
        """
        rng = np.random.default_rng(random_state)
        if self.n_states == 0 or n < 1:
            return []
        pi = np.where(self.trained_, self.startprob_, 0.0) if self.trained_.any() else self.startprob_
        s = int(rng.choice(self.n_states, p=pi / pi.sum())) if start is None else int(start)
        out = [s]
        while len(out) < n and self.trained_[s]:
            s = int(rng.choice(self.n_states, p=self.transmat_[s]))
            out.append(s)
        return out

    def predict_next(self, history) -> np.ndarray:
        """Distribution over the next primitive, shape (N_h,).

        Parameters
        ----------
        history : list of int, or ndarray (T, N_h) of segment log-likelihoods
            Recognised primitives so far (the last one is taken as known), or
            the soft observations, which are filtered with the forward recursion.
        """
        H = np.asarray(history)
        if H.ndim == 1:
            if len(H) == 0:
                return self.startprob_.copy()
            return self.transmat_[int(H[-1])].copy()
        L = check_loglik(H, self.n_states)
        la, _ = forward(L - L.max(axis=1, keepdims=True), self.startprob_, self.transmat_)
        post = np.exp(la[-1] - _lse(la[-1], 0))
        return post @ self.transmat_

    def log_likelihood(self, sequences) -> np.ndarray:
        """Log-likelihood of each sequence, shape (n_sequences,), as :meth:`GaussianHMM.log_likelihood`.

        Parameters
        ----------
        sequences : list of sequences, or one
            Each a primitive sequence (list of int) or segment observations
            (ndarray (T, N_h) of segment log-likelihoods). For observations
            the value is ``log P(O^s_1 .. O^s_T | upper HMM and primitives)``,
            the quantity to monitor activity with (low: behaviour unlike what
            was learned). One sequence given alone counts as a list of one.
        """
        return np.array([self._log_likelihood_one(s) for s in as_upper_sequences(sequences)])

    def score(self, sequences) -> float:
        """Total log-likelihood of the sequences (a float), as :meth:`GaussianHMM.score`."""
        return float(self.log_likelihood(sequences).sum())

    def _log_likelihood_one(self, sequence) -> float:
        S = np.asarray(sequence)
        if S.ndim == 1:
            return chain_log_likelihood(self.startprob_, self.transmat_, S)
        L = check_loglik(S, self.n_states)
        shift = L.max(axis=1, keepdims=True)
        _, ll = forward(L - shift, self.startprob_, self.transmat_)
        return float(ll + shift.sum())


def chain_log_likelihood(startprob: np.ndarray, transmat: np.ndarray, ids) -> float:
    """``log P(ids)`` under a first-order chain (``-inf`` where it takes a zero-probability step)."""
    S = np.asarray(ids)
    if len(S) == 0:
        raise ValueError("empty sequence")
    with np.errstate(divide="ignore"):
        return float(np.log(startprob[S[0]]) + np.log(transmat[S[:-1], S[1:]]).sum())


def as_upper_sequences(sequences) -> list:
    """One sequence (ids, or a (T, N_h) array) or a list of them, as a list of sequences."""
    if isinstance(sequences, np.ndarray):
        return [sequences] if sequences.ndim in (1, 2) else list(sequences)
    items = list(sequences)
    if not items:
        raise ValueError("no sequence given")
    if all(isinstance(x, (int, np.integer)) for x in items):
        return [items]  # one sequence of primitive ids
    return items
