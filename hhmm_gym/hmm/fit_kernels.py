"""Compiled (numba) Baum-Welch of a diagonal Gaussian HMM: the whole ``fit`` loop in one call.

The learner trains a few thousand small left-right models while it watches
(every segment's own model, every primitive and its cross-validation
folds: 20-100 frames, 2-8 states, 60-120 features). Driving each iteration
from Python (E-step kernel, then the M-step on small arrays, the parameter
logs and checks) costs more than the arithmetic. Here the iterations run
in compiled code: :func:`diag_fit` repeats :func:`~hhmm_gym.hmm.kernels.diag_estep`
and the M-step of :meth:`hhmm_gym.hmm.GaussianHMM._maximise` until the
training log-likelihood gains less than ``tol``, :func:`diag_lr_init`
sums the frames of :meth:`~hhmm_gym.hmm.GaussianHMM._init_params`'s even
split in time, and :func:`diag_lr_fit_folds` trains one left-right model
per cross-validation fold, from the even split, in one call.

The Python loop in :meth:`~hhmm_gym.hmm.GaussianHMM.fit` stays the
reference (and the only path for full covariances, ergodic k-means
initialisation and the numpy backend); the tests check both give the same
parameters and history (to 1e-10: the E-step's sums may be vectorised in
another order). The M-step's sums run in numpy's order (pairwise over a
contiguous axis, :func:`_np_sum`), and the even split sums frame by frame
as numpy's axis-0 sum does, so that part is numpy's bit for bit.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from .kernels import diag_estep

# numpy's pairwise summation works in blocks of this many elements (numpy/_core/src/umath/loops_utils.h).
_PW_BLOCK = 128


@njit(cache=True, nogil=True)
def _np_sum(a: np.ndarray) -> float:  # pragma: no cover - compiled
    """Sum of a 1-D contiguous float64 array in numpy's pairwise order (``np.sum`` bit for bit)."""
    n = a.shape[0]
    if n < 8:
        s = 0.0
        for i in range(n):
            s += a[i]
        return s
    if n <= _PW_BLOCK:
        r = np.empty(8)
        for j in range(8):
            r[j] = a[j]
        i = 8
        while i < n - (n % 8):
            for j in range(8):
                r[j] += a[i + j]
            i += 8
        s = (r[0] + r[1]) + (r[2] + r[3]) + ((r[4] + r[5]) + (r[6] + r[7]))
        while i < n:
            s += a[i]
            i += 1
        return s
    half = n // 2
    half -= half % 8
    return _np_sum(a[:half]) + _np_sum(a[half:])


@njit(cache=True, nogil=True)
def diag_lr_init(
    X: np.ndarray, offsets: np.ndarray, n_states: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:  # pragma: no cover - compiled
    """Frame sums of a left-right model's even split in time.

    Frame t of a length-T sequence goes to state ``floor(t N / T)``; a state
    that gets no frame of a sequence takes the frame nearest its middle,
    ``min(T - 1, int((k + 0.5) T / N))``.

    Parameters
    ----------
    X : ndarray, shape (sum T_s, K)
    offsets : ndarray of int64, shape (S + 1,)
    n_states : int

    Returns
    -------
    sums, squares : ndarray, shape (N, K)
        Per state, the sum of its frames and of their squares.
    counts : ndarray, shape (N,)
    """
    N, K = n_states, X.shape[1]
    sums = np.zeros((N, K))
    sq = np.zeros((N, K))
    counts = np.zeros(N)
    part = np.empty(K)
    part2 = np.empty(K)
    for s in range(offsets.shape[0] - 1):
        a, T = offsets[s], offsets[s + 1] - offsets[s]
        for k in range(N):
            # the state's frames are the run lo..hi-1 of t with t N // T == k (the last state also
            # takes any t past it), summed frame by frame as numpy's axis-0 sum does
            lo, hi, n = -1, -1, 0
            for t in range(T):
                st = min((t * N) // T, N - 1)
                if st == k:
                    if lo < 0:
                        lo = t
                    hi = t + 1
                    n += 1
            if n == 0:
                lo = min(T - 1, int((k + 0.5) * T / N))
                hi = lo + 1
                n = 1
            for c in range(K):
                part[c] = 0.0
                part2[c] = 0.0
            for t in range(lo, hi):
                for c in range(K):
                    v = X[a + t, c]
                    part[c] += v
                    part2[c] += v * v
            for c in range(K):
                sums[k, c] += part[c]
                sq[k, c] += part2[c]
            counts[k] += n
    return sums, sq, counts


@njit(cache=True, nogil=True)
def _log(a: np.ndarray) -> np.ndarray:  # pragma: no cover - compiled
    out = np.empty_like(a)
    flat, o = a.ravel(), out.ravel()
    for i in range(flat.shape[0]):
        o[i] = np.log(flat[i]) if flat[i] > 0.0 else -np.inf
    return out


@njit(cache=True, nogil=True)
def diag_fit(
    X: np.ndarray,
    offsets: np.ndarray,
    startprob: np.ndarray,
    transmat: np.ndarray,
    means: np.ndarray,
    covars: np.ndarray,
    mask: np.ndarray,
    min_covar: float,
    n_iter: int,
    tol: float,
    visit_eps: float,
    update: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, int, bool, int]:  # pragma: no cover
    """Baum-Welch iterations of a diagonal Gaussian HMM, from the given parameters.

    Each iteration: the E-step (:func:`~hhmm_gym.hmm.kernels.diag_estep`),
    its total log-likelihood recorded, a stop if it gained less than ``tol``
    on the last one, else the M-step: start and transition rows renormalised
    where they were visited (forbidden transitions stay zero through
    ``mask``), means and floored variances of the states that were visited
    (the others keep theirs).

    Parameters
    ----------
    X : ndarray, shape (sum T_s, K)
    offsets : ndarray of int64, shape (S + 1,)
    startprob : ndarray, shape (N,)
    transmat : ndarray, shape (N, N)
    means, covars : ndarray, shape (N, K)
        The initial parameters (not changed; the trained ones are returned).
    mask : ndarray of bool, shape (N, N)
        Allowed transitions.
    min_covar, n_iter, tol : float, int, float
        As :class:`~hhmm_gym.hmm.GaussianHMM`'s.
    visit_eps : float
        Expected counts below this leave a state's (or a row's) parameters as they were.
    update : ndarray of bool, shape (4,)
        Which of start, transitions, means, covariances the M-step updates (``params``).

    Returns
    -------
    startprob, transmat, means, covars
        The parameters after the last M-step.
    history : ndarray, shape (n_iter_,)
        Total log-likelihood before each M-step.
    n_iter_ : int
    converged : bool
    bad : int
        The first sequence of zero probability under the parameters of iteration
        ``n_iter_`` (the parameters returned), or -1.
    """
    N, K = means.shape
    pi, A = startprob.copy(), transmat.copy()
    mu, var = means.copy(), covars.copy()
    history = np.empty(max(n_iter, 0))
    n_done, converged = 0, False
    for it in range(n_iter):
        ll, start, trans, post, obs, obs2 = diag_estep(X, offsets, mu, var, _log(pi), _log(A))
        for s in range(ll.shape[0]):
            if not np.isfinite(ll[s]):
                return pi, A, mu, var, history[:n_done], n_done, converged, s
        total = _np_sum(ll)
        history[it] = total
        n_done = it + 1
        if it > 0 and total - history[it - 1] < tol:
            converged = True
            break
        if update[0]:
            z = _np_sum(start)
            if z > visit_eps:
                pi = start / z
        if update[1]:
            A = A.copy()
            row = np.empty(N)
            for i in range(N):
                for j in range(N):
                    row[j] = trans[i, j] if mask[i, j] else 0.0
                z = _np_sum(row)
                if z > visit_eps:
                    for j in range(N):
                        A[i, j] = row[j] / z
        if update[2] or update[3]:
            new_mu, new_var = mu.copy(), var.copy()
            for i in range(N):
                if not post[i] > visit_eps:
                    continue
                d = post[i]
                for c in range(K):
                    m = obs[i, c] / d
                    if update[3]:
                        new_var[i, c] = max(obs2[i, c] / d - m**2, min_covar)
                    if update[2]:
                        new_mu[i, c] = m
            mu, var = new_mu, new_var
    return pi, A, mu, var, history[:n_done], n_done, converged, -1


@njit(cache=True, nogil=True)
def _rows(
    X: np.ndarray, offsets: np.ndarray, which: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:  # pragma: no cover - compiled
    """The sequences ``which`` (in order) of stacked ``X``, stacked again, and where each starts."""
    off = np.zeros(which.shape[0] + 1, dtype=np.int64)
    for j in range(which.shape[0]):
        off[j + 1] = off[j] + offsets[which[j] + 1] - offsets[which[j]]
    out = np.empty((off[-1], X.shape[1]))
    for j in range(which.shape[0]):
        a = offsets[which[j]]
        for t in range(off[j + 1] - off[j]):
            out[off[j] + t] = X[a + t]
    return out, off


@njit(cache=True, nogil=True)
def diag_lr_fit_folds(
    X: np.ndarray,
    offsets: np.ndarray,
    folds: np.ndarray,
    mask: np.ndarray,
    min_covar: float,
    n_iter: int,
    tol: float,
    visit_eps: float,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:  # pragma: no cover - compiled
    """One left-right model per fold, each trained from the even split without the fold's sequences.

    For fold ``f``, what :meth:`~hhmm_gym.hmm.GaussianHMM.fit` does with the sequences whose
    ``folds`` entry is not ``f`` (in their order): :meth:`~hhmm_gym.hmm.GaussianHMM._init_params`'
    even split (:func:`diag_lr_init`; the stay probability from the mean length, the rest of each
    row spread over its other allowed moves, start in the first state, variances floored), then
    :func:`diag_fit`. The same operations in the same order, so each fold's parameters are those
    of the model fitted on its own, bit for bit; in one call, without a model object and its
    checks per fold (cross-validated acceptance trains up to five folds per primitive retraining).

    Parameters
    ----------
    X : ndarray, shape (sum T_s, K)
    offsets : ndarray of int64, shape (S + 1,)
    folds : ndarray of int64, shape (S,)
        Each sequence's fold, ``0 .. F - 1``, every one with a sequence; at least two folds.
    mask : ndarray of bool, shape (N, N)
        The left-right model's allowed transitions.
    min_covar : float
    n_iter : int
    tol : float
    visit_eps : float
        As :func:`diag_fit`'s, which updates every parameter (``params="stmc"``).

    Returns
    -------
    startprob : ndarray, shape (F, N)
    transmat : ndarray, shape (F, N, N)
    means, covars : ndarray, shape (F, N, K)
    bad : ndarray of int64, shape (F,)
        :func:`diag_fit`'s ``bad`` per fold, counted in that fold's training sequences (-1: none).
    """
    N, K = mask.shape[0], X.shape[1]
    S = offsets.shape[0] - 1
    n_folds = folds.max() + 1
    update = np.ones(4, dtype=np.bool_)
    pis = np.zeros((n_folds, N))
    As = np.zeros((n_folds, N, N))
    mus = np.zeros((n_folds, N, K))
    vs = np.zeros((n_folds, N, K))
    bad = np.full(n_folds, -1, dtype=np.int64)
    for f in range(n_folds):
        n_train = 0
        for s in range(S):
            if folds[s] != f:
                n_train += 1
        which = np.empty(n_train, dtype=np.int64)
        j = 0
        total_len = 0.0
        for s in range(S):
            if folds[s] != f:
                which[j] = s
                j += 1
                total_len += float(offsets[s + 1] - offsets[s])
        Xf, off = _rows(X, offsets, which)
        sums, sq, counts = diag_lr_init(Xf, off, N)
        means = np.empty((N, K))
        covs = np.empty((N, K))
        for i in range(N):
            for c in range(K):
                m = sums[i, c] / counts[i]
                means[i, c] = m
                covs[i, c] = max(sq[i, c] / counts[i] - m * m, min_covar)
        mean_len = total_len / n_train
        stay = min(max(1.0 - N / mean_len, 0.1), 0.99) if mean_len > N else 0.5
        trans = np.zeros((N, N))
        for i in range(N):
            n_allowed = 0
            for k in range(N):
                if mask[i, k]:
                    n_allowed += 1
            if n_allowed == 1:
                trans[i, i] = 1.0
                continue
            trans[i, i] = stay
            for k in range(N):
                if mask[i, k] and k != i:
                    trans[i, k] = (1.0 - stay) / (n_allowed - 1)
        start = np.zeros(N)
        start[0] = 1.0
        pi, A, mu, var, _, _, _, b = diag_fit(
            Xf, off, start, trans, means, covs, mask, min_covar, n_iter, tol, visit_eps, update
        )
        pis[f], As[f], mus[f], vs[f], bad[f] = pi, A, mu, var, b
    return pis, As, mus, vs, bad


def warm_up() -> None:
    """Compile (or load from the cache) the kernels above, on tiny inputs."""
    X = np.linspace(0.0, 1.0, 24).reshape(6, 4)
    offsets = np.array([0, 3, 6], dtype=np.int64)
    sums, sq, counts = diag_lr_init(X, offsets, 2)
    mask = np.array([[True, True], [False, True]])
    mask.flags.writeable = False  # as GaussianHMM.transition_mask hands it over (another compiled type)
    diag_fit(
        X, offsets, np.array([1.0, 0.0]), np.array([[0.5, 0.5], [0.0, 1.0]]), sums / counts[:, None],
        np.ones((2, 4)), mask, 1e-3, 3, 1e-3, 1e-10, np.ones(4, dtype=np.bool_),
    )  # fmt: skip
    folds = np.array([0, 1], dtype=np.int64)
    diag_lr_fit_folds(X, offsets, folds, mask, 1e-3, 3, 1e-3, 1e-10)
    _np_sum(np.arange(300.0))
