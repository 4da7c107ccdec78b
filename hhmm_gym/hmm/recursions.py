"""Forward, backward and Viterbi recursions in log space.

Above the usual 400 lines: the numpy reference of each compiled kernel, one function per kernel,
side by side.

The recursions take precomputed log observation probabilities, so they serve
the Gaussian primitive models and the upper HMM (whose observations are the
likelihoods of whole segments under each primitive) alike.

The ``*_batch`` functions run many sequences (or many models) in one
recursion: the loop is over time only, every step is an array operation over
sequences and states. Shorter sequences are padded with log observation
probability 0 for every state; because every row of the transition matrix
sums to one, such padding leaves both the forward likelihood and the
backward variables of the real frames unchanged.
"""

from __future__ import annotations

import numpy as np

from .. import backend

__all__ = [
    "forward",
    "backward",
    "posteriors",
    "viterbi",
    "expected_transitions",
    "estep",
    "forward_batch",
    "backward_batch",
]


def _log(p: np.ndarray) -> np.ndarray:
    with np.errstate(divide="ignore"):
        return np.log(p)


def _lse(M: np.ndarray, axis: int) -> np.ndarray:
    """``log(sum(exp(M), axis))`` that returns -inf (not NaN) for all -inf."""
    mx = np.max(M, axis=axis, keepdims=True)
    mx = np.where(np.isfinite(mx), mx, 0.0)
    with np.errstate(divide="ignore"):
        out = np.log(np.sum(np.exp(M - mx), axis=axis, keepdims=True)) + mx
    return np.squeeze(out, axis=axis)


def _as_log_params(
    startprob: np.ndarray, transmat: np.ndarray, n_states: int
) -> tuple[np.ndarray, np.ndarray]:
    startprob = np.asarray(startprob, dtype=float)
    transmat = np.asarray(transmat, dtype=float)
    if startprob.shape[-1] != n_states or transmat.shape[-2:] != (n_states, n_states):
        raise ValueError(
            f"startprob {startprob.shape} and transmat {transmat.shape} do not match "
            f"{n_states} states in the observation log-probabilities"
        )
    return _log(startprob), _log(transmat)


# Floor for the running maxima of the log-sum-exp steps: keeps an all -inf
# column at -inf (exp(-inf - floor) = 0) without producing NaN.
_MAX_FLOOR = -1e300


def _lse_step(M: np.ndarray, axis: int, out: np.ndarray) -> np.ndarray:
    """In-place ``out = log(sum(exp(M), axis))``; destroys M."""
    mx = np.max(M, axis=axis, keepdims=True)
    np.maximum(mx, _MAX_FLOOR, out=mx)
    M -= mx
    np.exp(M, out=M)
    np.sum(M, axis=axis, out=out)
    with np.errstate(divide="ignore"):
        np.log(out, out=out)
    out += np.squeeze(mx, axis=axis)
    return out


def upper_band(log_transmat: np.ndarray) -> int | None:
    """Widest forward jump of a left-right transition matrix, or None.

    Parameters
    ----------
    log_transmat : ndarray, shape (N, N) or (S, N, N)

    Returns
    -------
    int or None
        ``d`` such that every allowed transition i -> j has ``i <= j <= i + d``;
        None when some backward transition is allowed (not left-right) or
        when the band would not be narrower than the full matrix.
    """
    N = log_transmat.shape[-1]
    allowed = np.any(log_transmat > -np.inf, axis=0) if log_transmat.ndim == 3 else log_transmat > -np.inf
    i, j = np.nonzero(allowed)
    if np.any(j < i):
        return None
    d = int((j - i).max()) if len(i) else 0
    return d if d + 1 < N else None


def _band_lse(terms: list[np.ndarray], out: np.ndarray) -> np.ndarray:
    """``out = log(sum_k exp(terms[k]))`` element-wise over a short list."""
    mx = terms[0].copy()
    for t in terms[1:]:
        np.maximum(mx, t, out=mx)
    np.maximum(mx, _MAX_FLOOR, out=mx)
    acc = np.zeros_like(mx)
    buf = np.empty_like(mx)
    for t in terms:
        np.subtract(t, mx, out=buf)
        # exp(-700) is below double precision next to the largest term (1);
        # clipping avoids numpy's slow path for underflowing exponentials.
        np.maximum(buf, -700.0, out=buf)
        np.exp(buf, out=buf)
        acc += buf
    with np.errstate(divide="ignore"):
        np.log(acc, out=out)
    out += mx
    return out


def _band_weights(log_transmat: np.ndarray, d: int, at_arrival: bool) -> list[np.ndarray]:
    """The left-right band's diagonals, each of shape (S, N) with -inf where it has no entry.

    ``[k][s, i + k] = log A[s, i, i + k]`` (``at_arrival``: indexed by the state a jump of k
    arrives at, as the forward recursion reads it) or ``[k][s, i]`` (by the state it leaves, as
    the backward one does).
    """
    A = log_transmat if log_transmat.ndim == 3 else log_transmat[None]
    N = A.shape[-1]
    i = np.arange(N)
    out = []
    for k in range(d + 1):
        w = np.full((A.shape[0], N), -np.inf)
        diagonal = A[:, i[: N - k], i[: N - k] + k]
        if at_arrival:
            w[:, k:] = diagonal
        else:
            w[:, : N - k] = diagonal
        out.append(w)
    return out


def _forward_band(
    log_obs: np.ndarray, log_startprob: np.ndarray, log_transmat: np.ndarray, d: int
) -> np.ndarray:
    """Forward recursion for left-right models: O(S N d) work per frame."""
    S, T, N = log_obs.shape
    W = _band_weights(log_transmat, d, at_arrival=True)
    la = np.empty((S, T, N))
    pad = np.full((S, d + N), -np.inf)  # pad[:, d:] holds la_{t-1}
    pad[:, d:] = log_startprob + log_obs[:, 0]
    la[:, 0] = pad[:, d:]
    for t in range(1, T):
        terms = [pad[:, d - k : d - k + N] + W[k] for k in range(d + 1)]
        _band_lse(terms, pad[:, d:])
        pad[:, d:] += log_obs[:, t]
        la[:, t] = pad[:, d:]
    return la


def _backward_band(log_obs: np.ndarray, log_transmat: np.ndarray, d: int) -> np.ndarray:
    """Backward recursion for left-right models: O(S N d) work per frame."""
    S, T, N = log_obs.shape
    V = _band_weights(log_transmat, d, at_arrival=False)
    lb = np.zeros((S, T, N))
    pad = np.full((S, N + d), -np.inf)  # pad[:, :N] holds log_obs_{t+1} + lb_{t+1}
    for t in range(T - 2, -1, -1):
        np.add(log_obs[:, t + 1], lb[:, t + 1], out=pad[:, :N])
        terms = [pad[:, k : k + N] + V[k] for k in range(d + 1)]
        _band_lse(terms, lb[:, t])
    return lb


def _finish(la: np.ndarray) -> np.ndarray:
    """Turn the floored stand-ins for log 0 back into -inf."""
    la[la < 0.5 * _MAX_FLOOR] = -np.inf
    return la


def _kernels():
    return backend.compiled_module("hhmm_gym.hmm.kernels")


def _as_batch_params(log_startprob: np.ndarray, log_transmat: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    lpi = np.ascontiguousarray(log_startprob, dtype=np.float64)
    lA = np.ascontiguousarray(log_transmat, dtype=np.float64)
    return (lpi[None] if lpi.ndim == 1 else lpi), (lA[None] if lA.ndim == 2 else lA)


def forward_batch(
    log_obs: np.ndarray, lengths: np.ndarray, log_startprob: np.ndarray, log_transmat: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Forward recursion for a batch of padded sequences.

    Parameters
    ----------
    log_obs : ndarray, shape (S, T, N)
        Log observation probabilities, padded with 0 after each sequence's end.
    lengths : ndarray of int, shape (S,)
        True length of each sequence (>= 1).
    log_startprob : ndarray, shape (N,) or (S, N)
    log_transmat : ndarray, shape (N, N) or (S, N, N)
        Shared by all sequences, or one per batch entry (many models).

    Returns
    -------
    log_alpha : ndarray, shape (S, T, N)
    log_likelihood : ndarray, shape (S,)
    """
    if backend.compiled():
        lpi, lA = _as_batch_params(log_startprob, log_transmat)
        lengths = np.ascontiguousarray(lengths, dtype=np.int64)
        return _kernels().forward_batch(np.ascontiguousarray(log_obs, dtype=np.float64), lengths, lpi, lA)
    return forward_batch_numpy(log_obs, lengths, log_startprob, log_transmat)


def forward_batch_numpy(
    log_obs: np.ndarray, lengths: np.ndarray, log_startprob: np.ndarray, log_transmat: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """The numpy reference of :func:`forward_batch` (same arguments and results)."""
    S, T, N = log_obs.shape
    d = upper_band(log_transmat)
    if d is not None:
        la = _finish(_forward_band(log_obs, log_startprob, log_transmat, d))
        return la, _lse(la[np.arange(S), np.asarray(lengths) - 1], axis=1)
    la = np.empty((S, T, N))
    la[:, 0] = log_startprob + log_obs[:, 0]
    A = log_transmat if log_transmat.ndim == 3 else log_transmat[None]
    M = np.empty((S, N, N))
    for t in range(1, T):
        np.add(la[:, t - 1, :, None], A, out=M)
        _lse_step(M, 1, la[:, t])
        la[:, t] += log_obs[:, t]
    ll = _lse(la[np.arange(S), np.asarray(lengths) - 1], axis=1)
    return la, ll


def backward_batch(log_obs: np.ndarray, log_transmat: np.ndarray) -> np.ndarray:
    """Backward recursion for a batch of padded sequences.

    Parameters
    ----------
    log_obs : ndarray, shape (S, T, N)
        Padded with 0 after each sequence's end (see module notes).
    log_transmat : ndarray, shape (N, N) or (S, N, N)

    Returns
    -------
    log_beta : ndarray, shape (S, T, N)
    """
    if backend.compiled():
        _, lA = _as_batch_params(np.zeros(1), log_transmat)
        return _kernels().backward_batch(np.ascontiguousarray(log_obs, dtype=np.float64), lA)
    return backward_batch_numpy(log_obs, log_transmat)


def backward_batch_numpy(log_obs: np.ndarray, log_transmat: np.ndarray) -> np.ndarray:
    """The numpy reference of :func:`backward_batch` (same arguments and results)."""
    S, T, N = log_obs.shape
    d = upper_band(log_transmat)
    if d is not None:
        return _finish(_backward_band(log_obs, log_transmat, d))
    lb = np.zeros((S, T, N))
    A = log_transmat if log_transmat.ndim == 3 else log_transmat[None]
    M = np.empty((S, N, N))
    nxt = np.empty((S, N))
    for t in range(T - 2, -1, -1):
        np.add(log_obs[:, t + 1], lb[:, t + 1], out=nxt)
        np.add(A, nxt[:, None, :], out=M)
        _lse_step(M, 2, lb[:, t])
    return lb


def forward(log_obs: np.ndarray, startprob: np.ndarray, transmat: np.ndarray) -> tuple[np.ndarray, float]:
    """Forward recursion on precomputed log observation probabilities.

    Parameters
    ----------
    log_obs : ndarray, shape (T, N)
        ``log b_i(O_t)`` for every frame (or segment) t and state i.
    startprob : ndarray, shape (N,)
    transmat : ndarray, shape (N, N)

    Returns
    -------
    log_alpha : ndarray, shape (T, N)
        ``log P(O_1..O_t, q_t = i)``.
    log_likelihood : float
        ``log P(O_1..O_T)``.
    """
    log_obs = _check_log_obs(log_obs)
    lpi, lA = _as_log_params(startprob, transmat, log_obs.shape[1])
    la, ll = forward_batch(log_obs[None], np.array([len(log_obs)]), lpi, lA)
    return la[0], float(ll[0])


def backward(log_obs: np.ndarray, transmat: np.ndarray) -> np.ndarray:
    """Backward recursion on precomputed log observation probabilities.

    Parameters
    ----------
    log_obs : ndarray, shape (T, N)
    transmat : ndarray, shape (N, N)

    Returns
    -------
    log_beta : ndarray, shape (T, N)
        ``log P(O_{t+1}..O_T | q_t = i)``.
    """
    log_obs = _check_log_obs(log_obs)
    _, lA = _as_log_params(np.ones(log_obs.shape[1]), transmat, log_obs.shape[1])
    return backward_batch(log_obs[None], lA)[0]


def posteriors(log_obs: np.ndarray, startprob: np.ndarray, transmat: np.ndarray) -> tuple[np.ndarray, float]:
    """State posteriors ``P(q_t = i | O)``, shape (T, N), and the log-likelihood: :func:`estep`'s first
    and last result, from the same arguments."""
    gamma, _, ll = estep(log_obs, startprob, transmat)
    return gamma, ll


def expected_transitions(
    log_obs: np.ndarray, startprob: np.ndarray, transmat: np.ndarray
) -> tuple[np.ndarray, np.ndarray, float]:
    """Expected transition counts and start posteriors (Baum-Welch E-step), from :func:`estep`.

    Same arguments as :func:`estep`. Returns ``xi_sum`` (N, N), ``N_ij = sum_t P(q_t = i,
    q_{t+1} = j | O)`` (paper eq. 5; its row sums are ``D_i``, eq. 6), ``gamma0`` (N,),
    ``P(q_1 = i | O)`` (eq. 8), and the log-likelihood.
    """
    gamma, xi, ll = estep(log_obs, startprob, transmat)
    return xi, gamma[0], ll


def estep(
    log_obs: np.ndarray, startprob: np.ndarray, transmat: np.ndarray
) -> tuple[np.ndarray, np.ndarray, float]:
    """State posteriors and expected transition counts from one forward-backward pass.

    Parameters
    ----------
    log_obs : ndarray, shape (T, N)
        ``log b_i(o_t)``, the emission log-densities of one sequence.
    startprob : ndarray, shape (N,)
        ``pi``; zero entries are allowed (a left-right model).
    transmat : ndarray, shape (N, N)
        ``A``, rows summing to 1; zero entries are skipped, not floored.

    Returns
    -------
    gamma : ndarray, shape (T, N)
        ``P(q_t = i | O)``.
    xi_sum : ndarray, shape (N, N)
        ``sum_t P(q_t = i, q_{t+1} = j | O)``.
    log_likelihood : float
        ``log P(O)``.
    """
    log_obs = _check_log_obs(log_obs)
    lpi, lA = _as_log_params(startprob, transmat, log_obs.shape[1])
    la, ll = forward_batch(log_obs[None], np.array([len(log_obs)]), lpi, lA)
    lb = backward_batch(log_obs[None], lA)
    ll0 = float(ll[0])
    if not np.isfinite(ll0):
        raise ValueError("the observations have zero probability under the model")
    la, lb = la[0], lb[0]
    gamma = np.exp(la + lb - ll0)
    if len(log_obs) < 2:
        return gamma, np.zeros_like(lA), ll0
    if backend.compiled():
        xi = _kernels().xi_sum(
            la[None],
            lb[None],
            log_obs[None],
            np.ascontiguousarray(lA),
            np.array([ll0]),
            np.array([len(log_obs)]),
        )
        return gamma, xi, ll0
    log_xi = la[:-1, :, None] + lA[None] + (log_obs[1:] + lb[1:])[:, None, :] - ll0
    return gamma, np.exp(log_xi).sum(axis=0), ll0


def viterbi(log_obs: np.ndarray, startprob: np.ndarray, transmat: np.ndarray) -> tuple[float, np.ndarray]:
    """Most likely state path, of the sequence and model that :func:`estep` takes.

    Returns
    -------
    log_prob : float
        Log-probability of the best path jointly with the observations.
    path : ndarray of int, shape (T,)
    """
    log_obs = _check_log_obs(log_obs)
    T, N = log_obs.shape
    lpi, lA = _as_log_params(startprob, transmat, N)
    if backend.compiled():
        lp, path = _kernels().viterbi(log_obs, np.ascontiguousarray(lpi), np.ascontiguousarray(lA))
        return float(lp), path.astype(np.intp)
    return viterbi_numpy_log(log_obs, lpi, lA)


def viterbi_numpy_log(log_obs: np.ndarray, lpi: np.ndarray, lA: np.ndarray) -> tuple[float, np.ndarray]:
    """The numpy reference of :func:`viterbi`, on log parameters."""
    T, N = log_obs.shape
    delta = lpi + log_obs[0]
    back = np.empty((T, N), dtype=np.intp)
    for t in range(1, T):
        M = delta[:, None] + lA  # (from, to)
        back[t] = np.argmax(M, axis=0)
        delta = M[back[t], np.arange(N)] + log_obs[t]
    path = np.empty(T, dtype=np.intp)
    path[-1] = int(np.argmax(delta))
    for t in range(T - 1, 0, -1):
        path[t - 1] = back[t, path[t]]
    return float(delta[path[-1]]), path


def _check_log_obs(log_obs: np.ndarray) -> np.ndarray:
    log_obs = np.asarray(log_obs, dtype=float)
    if log_obs.ndim != 2 or log_obs.shape[0] == 0 or log_obs.shape[1] == 0:
        raise ValueError(
            f"log observation probabilities must be a (T, N) array with T, N >= 1, got shape {log_obs.shape}"
        )
    if np.isnan(log_obs).any() or np.isposinf(log_obs).any():
        raise ValueError("log observation probabilities contain NaN or +inf")
    return log_obs
