"""Compiled (numba) loops of the HMM core.

Above the usual 400 lines on purpose: every compiled kernel in one module, so numba compiles and
caches them together; their numpy references are in recursions.py.

Each function here has a numpy twin that stays the reference: the
recursions in :mod:`hhmm_gym.hmm.recursions`, the emission densities in
:mod:`hhmm_gym.hmm.emissions` and the E-step in
:meth:`hhmm_gym.hmm.gaussian.GaussianHMM._accumulate`. The tests check that
both give the same numbers (to 1e-10). Which one runs is chosen in
:mod:`hhmm_gym.backend`.

Why compiled loops: the learner scores thousands of short segments
(20-100 frames) under small left-right models (2-8 states) while it
watches. In numpy every frame of every recursion is a handful of array
calls on arrays of a few elements, so the time goes into call overhead, not
arithmetic; a compiled loop over frames and states does the same arithmetic
without it. All loops are in log space, as the numpy versions are, and skip
transitions that are exactly zero (``log A = -inf``), so a banded left-right
model costs O(T N d), not O(T N^2).

Every function is compiled on first use and cached on disk
(``cache=True``), so only the first run on a machine pays the compile time
(measured in ``scripts/bench_learner.py``).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

LOG_2PI = math.log(2.0 * math.pi)
NEG_INF = -np.inf
# In a log-sum-exp, a term this far (in log) below the largest adds less than 1e-16 of it: skipped,
# its exp and, where only the largest is left, the log too. Motion emissions over 60-120 features
# are so peaked that most terms are (the result moves by less than N x 1e-16).
_LSE_CUT = -36.9
# exp of anything below this is 0.0 in float64 (the smallest subnormal is exp(-745.13)).
_EXP_ZERO = -745.2


@njit(cache=True, nogil=True)
def _lse_row(v: np.ndarray) -> float:  # pragma: no cover - compiled
    m = NEG_INF
    for x in v:
        if x > m:
            m = x
    if m == NEG_INF:
        return NEG_INF
    acc = 0.0
    for x in v:
        acc += math.exp(x - m)
    return m + math.log(acc)


@njit(cache=True, nogil=True, inline="always")
def _lse_sum(u: np.ndarray, v: np.ndarray) -> float:  # pragma: no cover - compiled
    """``log sum_k exp(u[k] + v[k])`` over the k with ``v[k] > -inf`` (the allowed transitions).

    Inlined where it is called (numba's ``inline="always"``): as a called function it measured
    12% slower per Baum-Welch iteration (scripts/bench_hmm.py).
    """
    m = NEG_INF
    for k in range(u.shape[0]):
        a = v[k]
        if a == NEG_INF:
            continue
        x = u[k] + a
        if x > m:
            m = x
    if m == NEG_INF:
        return NEG_INF
    acc = 0.0
    for k in range(u.shape[0]):
        a = v[k]
        if a == NEG_INF:
            continue
        d = u[k] + a - m
        if d > _LSE_CUT:
            acc += math.exp(d)
    return m if acc == 1.0 else m + math.log(acc)


@njit(cache=True, nogil=True)
def _forward_one(
    log_obs: np.ndarray, lpi: np.ndarray, lA: np.ndarray, la: np.ndarray
) -> None:  # pragma: no cover
    """``la[t, j]`` for one (T, N) sequence, written in place (``log_obs`` without NaN or +inf, as
    the callers check)."""
    T, N = log_obs.shape
    for j in range(N):
        la[0, j] = lpi[j] + log_obs[0, j]
    for t in range(1, T):
        for j in range(N):
            la[t, j] = _lse_sum(la[t - 1], lA[:, j]) + log_obs[t, j]


@njit(cache=True, nogil=True)
def _backward_one(log_obs: np.ndarray, lA: np.ndarray, lb: np.ndarray) -> None:  # pragma: no cover
    """``lb[t, i]`` for one (T, N) sequence, written in place."""
    T, N = log_obs.shape
    nxt = np.empty(N)
    for i in range(N):
        lb[T - 1, i] = 0.0
    for t in range(T - 2, -1, -1):
        for j in range(N):
            nxt[j] = log_obs[t + 1, j] + lb[t + 1, j]
        for i in range(N):
            lb[t, i] = _lse_sum(nxt, lA[i])


@njit(cache=True, nogil=True)
def forward_batch(
    log_obs: np.ndarray, lengths: np.ndarray, log_start: np.ndarray, log_trans: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:  # pragma: no cover - compiled
    """Forward recursion for padded sequences (see ``recursions.forward_batch``).

    Parameters
    ----------
    log_obs : ndarray, shape (S, T, N)
    lengths : ndarray of int64, shape (S,)
    log_start : ndarray, shape (1, N) or (S, N)
    log_trans : ndarray, shape (1, N, N) or (S, N, N)

    Returns
    -------
    log_alpha : ndarray, shape (S, T, N)
    log_likelihood : ndarray, shape (S,)
    """
    S, T, N = log_obs.shape
    la = np.empty((S, T, N))
    ll = np.empty(S)
    for s in range(S):
        ks = s if log_start.shape[0] > 1 else 0
        ka = s if log_trans.shape[0] > 1 else 0
        _forward_one(log_obs[s], log_start[ks], log_trans[ka], la[s])
        ll[s] = _lse_row(la[s, lengths[s] - 1])
    return la, ll


@njit(cache=True, nogil=True)
def backward_batch(log_obs: np.ndarray, log_trans: np.ndarray) -> np.ndarray:  # pragma: no cover
    """Backward recursion for padded sequences (see ``recursions.backward_batch``).

    Parameters
    ----------
    log_obs : ndarray, shape (S, T, N)
    log_trans : ndarray, shape (1, N, N) or (S, N, N)

    Returns
    -------
    log_beta : ndarray, shape (S, T, N)
    """
    S, T, N = log_obs.shape
    lb = np.empty((S, T, N))
    for s in range(S):
        ka = s if log_trans.shape[0] > 1 else 0
        _backward_one(log_obs[s], log_trans[ka], lb[s])
    return lb


@njit(cache=True, nogil=True)
def viterbi(
    log_obs: np.ndarray, lpi: np.ndarray, lA: np.ndarray
) -> tuple[float, np.ndarray]:  # pragma: no cover
    """Most likely path of one (T, N) sequence; ties go to the lowest state, as ``np.argmax``."""
    T, N = log_obs.shape
    delta = np.empty(N)
    new = np.empty(N)
    back = np.zeros((T, N), dtype=np.int64)
    for j in range(N):
        delta[j] = lpi[j] + log_obs[0, j]
    for t in range(1, T):
        for j in range(N):
            best = 0
            bv = delta[0] + lA[0, j]
            for i in range(1, N):
                v = delta[i] + lA[i, j]
                if v > bv:
                    bv = v
                    best = i
            back[t, j] = best
            new[j] = bv + log_obs[t, j]
        for j in range(N):
            delta[j] = new[j]
    path = np.empty(T, dtype=np.int64)
    k = 0
    for j in range(1, N):
        if delta[j] > delta[k]:
            k = j
    path[T - 1] = k
    for t in range(T - 1, 0, -1):
        path[t - 1] = back[t, path[t]]
    return delta[k], path


@njit(cache=True, nogil=True, inline="always")
def _add_transitions(
    out: np.ndarray, la_t: np.ndarray, ll: float, lA: np.ndarray, lo_next: np.ndarray, lb_next: np.ndarray
) -> None:  # pragma: no cover - compiled
    """Add ``P(q_t = i, q_{t+1} = j | O)`` to ``out[i, j]``: one step of the expected transitions.

    ``la_t`` is ``log alpha_t``, ``ll`` the sequence's (finite) log-likelihood, ``lo_next`` and
    ``lb_next`` the emissions and ``log beta`` at ``t + 1``. Terms whose exp is 0.0 are skipped (so
    would NaN ones be: the callers refuse a sequence of zero probability before).
    """
    N = la_t.shape[0]
    for i in range(N):
        src = la_t[i] - ll
        if src == NEG_INF:
            continue
        for j in range(N):
            a = lA[i, j]
            if a == NEG_INF:
                continue
            lx = src + a + lo_next[j] + lb_next[j]
            if lx >= _EXP_ZERO:
                out[i, j] += math.exp(lx)


@njit(cache=True, nogil=True)
def xi_sum(
    la: np.ndarray, lb: np.ndarray, log_obs: np.ndarray, lA: np.ndarray, ll: np.ndarray, lengths: np.ndarray
) -> np.ndarray:  # pragma: no cover - compiled
    """``sum_{s, t < T_s - 1} P(q_t = i, q_{t+1} = j | O_s)``, shape (N, N), exactly in log space."""
    S, T, N = log_obs.shape
    out = np.zeros((N, N))
    for s in range(S):
        for t in range(lengths[s] - 1):
            _add_transitions(out, la[s, t], ll[s], lA, log_obs[s, t + 1], lb[s, t + 1])
    return out


@njit(cache=True, nogil=True)
def _diag_norm(covars: np.ndarray) -> np.ndarray:  # pragma: no cover - compiled
    N, K = covars.shape
    norm = np.empty(N)
    for i in range(N):
        acc = 0.0
        for k in range(K):
            acc += math.log(covars[i, k])
        norm[i] = -0.5 * (K * LOG_2PI + acc)
    return norm


# Reassociation lets the compiler vectorise the sums over features (about 2x); it keeps
# inf and NaN semantics, and the results stay within 1e-12 of the numpy reference.
_FAST = {"reassoc", "contract"}


@njit(cache=True, nogil=True, fastmath=_FAST)
def _diag_fill(
    X: np.ndarray, means: np.ndarray, prec: np.ndarray, norm: np.ndarray, out: np.ndarray
) -> None:  # pragma: no cover
    T, K = X.shape
    N = means.shape[0]
    for t in range(T):
        for i in range(N):
            q = 0.0
            for k in range(K):
                d = X[t, k] - means[i, k]
                q += d * d * prec[i, k]
            out[t, i] = norm[i] - 0.5 * q


@njit(cache=True, nogil=True)
def diag_log_density(X: np.ndarray, means: np.ndarray, covars: np.ndarray) -> np.ndarray:  # pragma: no cover
    """``log N(X[t]; means[i], diag(covars[i]))``, shape (T, N)."""
    out = np.empty((X.shape[0], means.shape[0]))
    _diag_fill(X, means, 1.0 / covars, _diag_norm(covars), out)
    return out


@njit(cache=True, nogil=True, fastmath=_FAST)
def diag_log_likelihood(
    X: np.ndarray, offsets: np.ndarray, means: np.ndarray, covars: np.ndarray, lpi: np.ndarray, lA: np.ndarray
) -> np.ndarray:  # pragma: no cover - compiled
    """Log-likelihood of each of S concatenated sequences under one diagonal Gaussian HMM.

    Parameters
    ----------
    X : ndarray, shape (sum T_s, K)
        The sequences one after another; sequence s is ``X[offsets[s]:offsets[s + 1]]``.
    offsets : ndarray of int64, shape (S + 1,)
    means, covars : ndarray, shape (N, K)
    lpi : ndarray, shape (N,)
    lA : ndarray, shape (N, N)

    Returns
    -------
    ndarray, shape (S,)
    """
    S = offsets.shape[0] - 1
    N = means.shape[0]
    prec = 1.0 / covars
    norm = _diag_norm(covars)
    out = np.empty(S)
    Tmax = 0
    for s in range(S):
        Tmax = max(Tmax, offsets[s + 1] - offsets[s])
    lo = np.empty((Tmax, N))
    la = np.empty((Tmax, N))
    for s in range(S):
        a, b = offsets[s], offsets[s + 1]
        T = b - a
        _diag_fill(X[a:b], means, prec, norm, lo[:T])
        _forward_one(lo[:T], lpi, lA, la[:T])
        out[s] = _lse_row(la[T - 1])
    return out


@njit(cache=True, nogil=True, fastmath=_FAST)
def diag_estep(
    X: np.ndarray, offsets: np.ndarray, means: np.ndarray, covars: np.ndarray, lpi: np.ndarray, lA: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:  # pragma: no cover
    """Baum-Welch E-step of a diagonal Gaussian HMM over S concatenated sequences.

    Parameters
    ----------
    X, offsets, means, covars, lpi, lA
        As :func:`diag_log_likelihood`.

    Returns
    -------
    ll : ndarray, shape (S,)
        Per-sequence log-likelihood; where one is -inf the statistics are not valid.
    start : ndarray, shape (N,)
        Summed ``P(q_0 = i | O)``.
    trans : ndarray, shape (N, N)
        Summed expected transitions.
    post : ndarray, shape (N,)
        Summed state posteriors.
    obs, obs2 : ndarray, shape (N, K)
        Posterior-weighted sums of the frames and of their squares.
    """
    S = offsets.shape[0] - 1
    N, K = means.shape
    prec = 1.0 / covars
    norm = _diag_norm(covars)
    ll = np.empty(S)
    start = np.zeros(N)
    trans = np.zeros((N, N))
    post = np.zeros(N)
    obs = np.zeros((N, K))
    obs2 = np.zeros((N, K))
    Tmax = 0
    for s in range(S):
        Tmax = max(Tmax, offsets[s + 1] - offsets[s])
    lo = np.empty((Tmax, N))
    la = np.empty((Tmax, N))
    lb = np.empty((Tmax, N))
    g = np.empty(N)
    for s in range(S):
        a, b = offsets[s], offsets[s + 1]
        T = b - a
        x = X[a:b]
        _diag_fill(x, means, prec, norm, lo[:T])
        _forward_one(lo[:T], lpi, lA, la[:T])
        L = _lse_row(la[T - 1])
        ll[s] = L
        if L == NEG_INF:
            continue
        _backward_one(lo[:T], lA, lb[:T])
        for t in range(T):
            for i in range(N):
                lg = la[t, i] + lb[t, i] - L
                if lg < _EXP_ZERO:  # a state this frame cannot be in (most of a left-right band): adds 0
                    g[i] = 0.0
                    continue
                g[i] = math.exp(lg)
                post[i] += g[i]
                for k in range(K):
                    v = x[t, k]
                    obs[i, k] += g[i] * v
                    obs2[i, k] += g[i] * v * v
            if t == 0:
                for i in range(N):
                    start[i] += g[i]
            if t < T - 1:
                _add_transitions(trans, la[t], L, lA, lo[t + 1], lb[t + 1])
    return ll, start, trans, post, obs, obs2


@njit(cache=True, nogil=True, fastmath=_FAST)
def diag_frame_density(
    z: np.ndarray,
    prec_t: np.ndarray,
    mprec_t: np.ndarray,
    mu2p: np.ndarray,
    norm: np.ndarray,
    rows: np.ndarray,
    cols: np.ndarray,
    out: np.ndarray,
) -> None:  # pragma: no cover - compiled
    """One frame's diagonal-Gaussian log-density under S states, written to ``out[rows[s], cols[s]]``.

    The expanded square of :meth:`hhmm_gym.hmm.bank.ModelBank.log_emission` (its numpy twin), for
    one frame: ``norm - 0.5 max(z^2 . prec + z . (-2 mu prec) + mu^2 . prec, 0)``.

    Parameters
    ----------
    z : ndarray, shape (D,)
    prec_t, mprec_t : ndarray, shape (D, S)
        The states' inverse variances, and ``-2 mean / variance``.
    mu2p, norm : ndarray, shape (S,)
        ``sum mean^2 / variance`` and ``-0.5 (D log 2 pi + sum log variance)``.
    rows, cols : ndarray of int64, shape (S,)
        Where in ``out`` each state's density goes.
    out : ndarray, shape (M, N)
    """
    D, S = prec_t.shape
    q = mu2p.copy()
    for d in range(D):
        zd = z[d]
        z2 = zd * zd
        for s in range(S):
            q[s] += z2 * prec_t[d, s] + zd * mprec_t[d, s]
    for s in range(S):
        out[rows[s], cols[s]] = norm[s] - 0.5 * max(q[s], 0.0)


@njit(cache=True, nogil=True)
def network_step(
    alpha: np.ndarray,
    log_b: np.ndarray,
    trans: np.ndarray,
    leave: np.ndarray,
    switch: np.ndarray,
    start: np.ndarray,
    n_states: np.ndarray,
    restart: float,
) -> int:  # pragma: no cover - compiled
    """One forward step of M chains joined end to start, in place; the chain with the most probability.

    The numpy reference is :meth:`hhmm_gym.primitives.online._Network.step_numpy` (same arguments).

    Parameters
    ----------
    alpha : ndarray, shape (M, N)
        Filtered probabilities (summing to 1), replaced by those after the frame.
    log_b : ndarray, shape (M, N)
        The frame's log-density under each state (padding: -inf).
    trans : ndarray, shape (M, N, N)
        Within-chain transitions, rows scaled by ``1 - leave``.
    leave : ndarray, shape (M, N)
        Probability of leaving the chain from each state.
    switch : ndarray, shape (M, M)
        Where a chain hands over to.
    start : ndarray, shape (M, N)
        Each chain's start distribution.
    n_states : ndarray of int64, shape (M,)
    restart : float
        Probability per frame of starting a chain afresh (spread evenly over the chains).
    """
    M = alpha.shape[0]
    pred = np.zeros(alpha.shape)
    out = np.zeros(M)
    for k in range(M):
        n = n_states[k]
        for i in range(n):
            a = alpha[k, i]
            if a == 0.0:
                continue
            out[k] += a * leave[k, i]
            for j in range(n):
                t = trans[k, i, j]
                if t != 0.0:
                    pred[k, j] += a * t
    top = NEG_INF
    for k in range(M):
        for j in range(n_states[k]):
            if log_b[k, j] > top:
                top = log_b[k, j]
    total = 0.0
    for k in range(M):
        into = 0.0
        for i in range(M):
            into += out[i] * switch[i, k]
        for j in range(n_states[k]):
            p = (1.0 - restart) * (pred[k, j] + into * start[k, j]) + (restart / M) * start[k, j]
            v = p * math.exp(log_b[k, j] - top)
            alpha[k, j] = v
            total += v
    if not total > 0.0:  # nothing reachable explains the frame: start afresh on it
        for k in range(M):
            for j in range(n_states[k]):
                v = start[k, j] * math.exp(log_b[k, j] - top)
                alpha[k, j] = v
                total += v
    if not total > 0.0:  # no first state explains it either: the states that do, wherever they are
        for k in range(M):
            for j in range(n_states[k]):
                v = math.exp(log_b[k, j] - top)  # 1 at the best state
                alpha[k, j] = v
                total += v
    best, best_mass = 0, -1.0
    for k in range(M):
        mass = 0.0
        for j in range(n_states[k]):
            alpha[k, j] /= total
            mass += alpha[k, j]
        if mass > best_mass:
            best, best_mass = k, mass
    return best


def warm_up() -> None:
    """Compile (or load from the cache) every kernel above, on tiny inputs."""
    X = np.linspace(0.0, 1.0, 24).reshape(6, 4)
    means, covars = X[:3].copy(), np.ones((3, 4))
    with np.errstate(divide="ignore"):
        lpi = np.log(np.array([1.0, 0.0, 0.0]))
        lA = np.log(np.array([[0.5, 0.5, 0.0], [0.0, 0.5, 0.5], [0.0, 0.0, 1.0]]))
    offsets = np.array([0, 3, 6], dtype=np.int64)
    lengths = np.array([3, 3], dtype=np.int64)
    diag_log_likelihood(X, offsets, means, covars, lpi, lA)
    diag_estep(X, offsets, means, covars, lpi, lA)
    lo = np.stack([diag_log_density(X[:3], means, covars), diag_log_density(X[3:], means, covars)])
    la, ll = forward_batch(lo, lengths, lpi[None], lA[None])
    lb = backward_batch(lo, lA[None])
    xi_sum(la, lb, lo, lA, ll, lengths)
    viterbi(lo[0], lpi, lA)
    log_b = np.zeros((2, 3))
    rows, cols = np.array([0, 0, 1], dtype=np.int64), np.array([0, 1, 2], dtype=np.int64)
    ones = np.ones(3)  # contiguous, as the model bank passes them
    diag_frame_density(X[0], covars.T.copy(), covars.T.copy(), ones, ones, rows, cols, log_b)
    n_states = np.array([3, 3], dtype=np.int64)
    start, A = np.exp(np.stack([lpi, lpi])), np.exp(np.stack([lA, lA]))
    network_step(start / 2, log_b, A, start * 0.1, np.full((2, 2), 0.5), start, n_states, 1e-3)
