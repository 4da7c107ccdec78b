"""Compiled (numba) step of the window-density distances.

The twin of the numpy code in
:meth:`hhmm_gym.segmentation.windows.WindowDistanceStream.push`, which stays
the reference (the tests check both give the same distances); which one runs
is chosen in :mod:`hhmm_gym.backend`. Compiled on first use and cached on
disk.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit


@njit(cache=True, nogil=True, fastmath={"reassoc", "contract"})
def window_push(
    y: np.ndarray,
    ys: np.ndarray,
    kmat: np.ndarray,
    r: np.ndarray,
    selfs: np.ndarray,
    t: int,
    window: int,
    horizon: int,
    inv: float,
) -> tuple[int, np.ndarray]:  # pragma: no cover - compiled
    """One step of the Kohlmorgen-Lemm window distances, in place on the ring buffers.

    The compiled twin of
    :meth:`hhmm_gym.segmentation.windows.WindowDistanceStream.push` (same
    buffers, same arithmetic): ``ys`` (B, D) the ring of embedded vectors,
    ``kmat`` (B, B) the kernel values between them, ``r`` (B,) the running
    sums ``sum_{b<W} k(y_i, y_{t-b})`` and ``selfs`` (B,) the stored
    ``S(s, s)``; ``t`` is the index of the new vector ``y`` (D,).

    Returns
    -------
    first : int
        Oldest live state, -1 until a full window has arrived.
    d : ndarray, shape (t - first + 1,)
    """
    W = window
    B, D = ys.shape
    slot = t % B
    for c in range(D):
        ys[slot, c] = y[c]
    k = np.empty(B)
    for i in range(B):
        acc = 0.0
        for c in range(D):
            e = ys[i, c] - y[c]
            acc += e * e
        k[i] = math.exp(-acc * inv)
    if t < B - 1:
        for i in range(t + 1, B):
            k[i] = 0.0
    for i in range(B):
        kmat[slot, i] = k[i]
        kmat[i, slot] = k[i]
    if t >= W:
        old = (t - W) % B
        for i in range(B):
            r[i] += k[i] - kmat[i, old]
    else:
        for i in range(B):
            r[i] += k[i]
    if t % B == B - 1:  # refresh once per lap: no drift on endless streams
        for i in range(B):
            acc = 0.0
            for j in range(t - W + 1, t + 1):
                acc += kmat[i, j % B]
            r[i] = acc
    else:
        acc = 0.0
        for j in range(t - min(W, t + 1) + 1, t + 1):
            acc += k[j % B]
        r[slot] = acc
    if t < W - 1:
        return -1, np.empty(0)
    first = max(W - 1, t - horizon)
    n = t - first + 1
    cs = np.empty(n + W)
    cs[0] = 0.0
    for j in range(n + W - 1):
        cs[j + 1] = cs[j] + r[(first - W + 1 + j) % B]
    d = np.empty(n)
    s_tt = cs[n + W - 1] - cs[n - 1]
    selfs[slot] = s_tt
    for j in range(n):
        cross = cs[j + W] - cs[j]
        v = (selfs[(first + j) % B] + s_tt - 2.0 * cross) / (W * W)
        d[j] = v if v > 0.0 else 0.0
    d[n - 1] = 0.0
    return first, d


def warm_up() -> None:
    """Compile (or load from the cache) :func:`window_push` on a tiny input."""
    B, D = 6, 3
    window_push(np.zeros(D), np.zeros((B, D)), np.zeros((B, B)), np.zeros(B), np.zeros(B), 0, 2, 4, 1.0)
