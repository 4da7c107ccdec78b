"""Mean trajectories through the states of a Markov chain (generation from any of the HMMs here).

:meth:`GaussianHMM.generate_mean_trajectory`, :meth:`GMMHMM.generate_mean_trajectory` and
:meth:`FactorialHMM.generate_mean_trajectory` all visit their states in order, each for its
expected duration, and interpolate between the states' means; this module holds that shared part.
"""

from __future__ import annotations

import numpy as np
from scipy.ndimage import gaussian_filter1d


def state_order(startprob: np.ndarray, transmat: np.ndarray, left_right: bool) -> list[int]:
    """The order a chain visits its states: 0, 1, ... (left-right), or the most likely chain (ergodic).

    Parameters
    ----------
    startprob : ndarray, shape (N,)
    transmat : ndarray, shape (N, N)
    left_right : bool

    Returns
    -------
    list of int, length N
    """
    N = len(startprob)
    if left_right:
        return list(range(N))
    order = [int(np.argmax(startprob))]
    while len(order) < N:
        row = np.array(transmat[order[-1]], dtype=float)
        row[order] = -1.0
        order.append(int(np.argmax(row)))
    return order


def expected_durations(transmat: np.ndarray) -> np.ndarray:
    """Expected frames spent in each state per visit, ``1 / (1 - a_ii)``, shape (N,)."""
    stay = np.clip(np.diag(transmat), 0.0, 1.0 - 1e-6)
    return 1.0 / (1.0 - stay)


def finite_durations(durations: np.ndarray) -> np.ndarray:
    """Expected durations, shape (N,), with an absorbing state's (>= 1e5 frames, as the last state
    of a left-right chain) replaced by the mean of the others (1 if every state is absorbing)."""
    dur = np.array(durations, dtype=float)
    absorbing = dur >= 1e5
    if absorbing.any():
        dur[absorbing] = np.mean(dur[~absorbing]) if (~absorbing).any() else 1.0
    return dur


def _interp_columns(x: np.ndarray, xp: np.ndarray, fp: np.ndarray) -> np.ndarray:
    """``np.interp(x, xp, fp[:, k])`` for every column k at once (the same arithmetic), shape (len(x), K).

    ``xp`` increasing; outside it the end values, as np.interp.
    """
    if len(xp) == 1:
        return np.repeat(fp[:1], len(x), axis=0)
    j = np.clip(np.searchsorted(xp, x, side="right") - 1, 0, len(xp) - 2)
    slope = (fp[j + 1] - fp[j]) / (xp[j + 1] - xp[j])[:, None]
    out = slope * (x - xp[j])[:, None] + fp[j]
    out[x <= xp[0]] = fp[0]
    out[x >= xp[-1]] = fp[-1]
    return out


def mean_path(means: np.ndarray, durations: np.ndarray, n_frames: int | None = None) -> np.ndarray:
    """A smooth path through state means visited in the given order.

    Each state gets a share of the frames proportional to its expected
    duration (an absorbing state, as the last of a left-right chain, gets the
    mean share of the others); the piecewise-constant means are linearly
    interpolated between state centres and smoothed with a Gaussian of width
    a quarter of the shortest share.

    Parameters
    ----------
    means : ndarray, shape (N, K)
        The states' means, in the order they are visited.
    durations : ndarray, shape (N,)
        Their expected durations (frames), same order.
    n_frames : int, optional
        Defaults to the sum of the durations (rounded, at least N).

    Returns
    -------
    ndarray, shape (n_frames, K)
    """
    means = np.asarray(means, dtype=float)
    dur = finite_durations(durations)
    N = len(dur)
    if n_frames is None:
        n_frames = max(N, int(round(dur.sum())))
    n_frames = int(n_frames)
    if n_frames < 1:
        raise ValueError(f"n_frames must be >= 1, got {n_frames}")
    edges = np.concatenate([[0.0], np.cumsum(dur)]) / dur.sum() * n_frames
    centres = 0.5 * (edges[:-1] + edges[1:])
    t = np.arange(n_frames) + 0.5
    traj = _interp_columns(t, centres, means)
    sigma = 0.25 * float(np.min(np.diff(edges)))
    if sigma > 0.3:
        traj = gaussian_filter1d(traj, sigma, axis=0, mode="nearest")
    return traj


def sample_durations(transmat: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Frames spent in each state on one pass of a left-right chain, drawn from its self-transitions.

    A state left with probability ``1 - a_ii`` per frame stays a geometric
    number of frames, ``P(d) = a_ii^(d - 1) (1 - a_ii)``, d >= 1 (mean ``1 / (1 - a_ii)``);
    an absorbing state (the last of a left-right chain) gets the mean of the
    others' expected durations (:func:`finite_durations`), as the mean path gives it.

    Parameters
    ----------
    transmat : ndarray, shape (N, N)
    rng : numpy.random.Generator

    Returns
    -------
    ndarray, shape (N,), float, each >= 1
    """
    stay = np.clip(np.diag(np.asarray(transmat, dtype=float)), 0.0, 1.0 - 1e-6)
    expected = finite_durations(1.0 / (1.0 - stay))
    drawn = rng.geometric(1.0 - stay).astype(float)
    absorbing = stay >= 1.0 - 1e-5
    drawn[absorbing] = expected[absorbing]
    return drawn


def path_through(means: np.ndarray, durations: np.ndarray, sigma: float) -> np.ndarray:
    """Piecewise-linear path through state means held for the given frames, Gaussian-smoothed.

    As :func:`mean_path`, with the frame counts given (rounded, at least one
    frame in all per state on average) and the smoothing width chosen by the
    caller, so a drawn duration that is short does not make the path jerky.

    Parameters
    ----------
    means : ndarray, shape (N, K)
    durations : ndarray, shape (N,)
        Frames in each state (floats; their sum, rounded, is the length).
    sigma : float
        Standard deviation of the smoothing Gaussian, frames (<= 0.3: none).

    Returns
    -------
    ndarray, shape (max(N, round(sum durations)), K)
    """
    means = np.asarray(means, dtype=float)
    dur = np.asarray(durations, dtype=float)
    n = max(len(dur), int(round(dur.sum())))
    edges = np.concatenate([[0.0], np.cumsum(dur)]) / dur.sum() * n
    traj = _interp_columns(np.arange(n) + 0.5, 0.5 * (edges[:-1] + edges[1:]), means)
    if sigma > 0.3:
        traj = gaussian_filter1d(traj, sigma, axis=0, mode="nearest")
    return traj


def restore_range(path: np.ndarray, target: np.ndarray, max_gain: float = 3.0) -> np.ndarray:
    """Stretch each column of a path about its mean so its range (max - min) reaches ``target``.

    Averaging repetitions into state means and smoothing shrinks a movement;
    HMM speech synthesis restores the lost "global variance" of each feature
    the same way (Toda and Tokuda, 2007). Columns already as wide are left
    alone (the gain is never below 1) and the gain is capped at ``max_gain``.

    Parameters
    ----------
    path : ndarray, shape (T, K)
    target : ndarray, shape (K,)
        The range each column should have (e.g. the mean range of the repetitions).
    max_gain : float

    Returns
    -------
    ndarray, shape (T, K)
    """
    p = np.array(path, dtype=float)
    return stretch(p, range_gain(p, target, max_gain))


def range_gain(path: np.ndarray, target: np.ndarray, max_gain: float = 3.0) -> np.ndarray:
    """Per-column gain (K,) taking the range of ``path`` (T, K) to ``target`` (K,), within [1, max_gain]."""
    have = np.ptp(np.asarray(path, dtype=float), axis=0)
    return np.clip(np.asarray(target, dtype=float) / np.maximum(have, 1e-12), 1.0, max_gain)


def stretch(path: np.ndarray, gain: np.ndarray) -> np.ndarray:
    """Each column of ``path`` (T, K) scaled about its mean by ``gain`` (K,)."""
    p = np.asarray(path, dtype=float)
    mu = p.mean(axis=0)
    return mu + (p - mu) * gain
