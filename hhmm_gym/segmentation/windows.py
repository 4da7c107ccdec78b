"""Distances between sliding-window kernel densities (Kohlmorgen and Lemm).

A moment t of the stream is described by the density of its last W embedded
vectors, ``p_t(x) = (1/W) sum_{w<W} N(x; y_{t-w}, sigma^2 I)``. The L2
distance between two such densities has a closed form in Gaussian kernel
sums: with ``k(a, b) = exp(-|a - b|^2 / (4 sigma^2))`` and
``S(s, t) = sum_{a<W} sum_{b<W} k(y_{s-a}, y_{t-b})``,

    d(s, t) = (S(s, s) + S(t, t) - 2 S(s, t)) / W^2,

up to the constant factor ``(4 pi sigma^2)^(-D/2)``, which is dropped so that
d lies in [0, 2] whatever the dimension. Two implementations:

* :class:`WindowDistanceStream`: one vector at a time, with the kernel values
  between the last ``H + W`` vectors cached in a ring and the window sums
  updated incrementally; a step costs O((H + W) D), not O(H W^2).
* :func:`window_distance_band`: the same distances for a whole array, summed
  directly (for offline segmentation, plots, and as the stream's oracle).
"""

from __future__ import annotations

import numpy as np

from .. import backend, state_checks
from ..saving import Saved
from .compiled import kernels

_F8 = np.dtype(np.float64)  # `a.dtype is _F8`: the quick test of the fast path


class WindowDistanceStream:
    """Window-density distances from the newest moment to every live state.

    Parameters
    ----------
    n_dims : int
        D, the length of an embedded vector.
    window : int
        W, frames per window.
    horizon : int
        H: at time t the states are the windows ending at ``t - H .. t``.
    sigma : float
        Kernel width.
    """

    # what a learner file holds of it (hhmm_gym.saving)
    _saved = Saved(
        attributes={"_inv", "_k", "_r", "_self", "_y", "horizon", "n_dims", "sigma", "size", "t", "window"},
        caches={"_buffers_seen"},
        check=state_checks.windows_state,
    )  # fmt: skip

    def __init__(self, n_dims: int, window: int, horizon: int, sigma: float) -> None:
        if window < 1 or horizon < 1 or not sigma > 0:
            raise ValueError("window and horizon must be >= 1 and sigma > 0")
        self.n_dims, self.window, self.horizon, self.sigma = n_dims, window, horizon, float(sigma)
        self.size = horizon + window
        self._y = np.zeros((self.size, n_dims))
        self._k = np.zeros((self.size, self.size))
        self._r = np.zeros(self.size)  # r[i] = sum_{b<W} k(y_i, y_{t-b})
        self._self = np.zeros(self.size)  # S(s, s), stored when s was newest
        self._inv = 1.0 / (4.0 * self.sigma**2)
        self.t = -1  # index of the newest vector

    def _buffers_checked(self) -> bool:
        """Whether the ring buffers have the sizes the compiled step writes to.

        Checked once per set of buffers: ``_buffers_seen`` (a cache, not saved:
        :data:`hhmm_gym.persistence.SKIP`) holds the buffers last found right, and the sizes
        they were checked against.
        """
        y, k, r, s, B, D = self._y, self._k, self._r, self._self, self.size, self.n_dims
        seen = self.__dict__.get("_buffers_seen")
        if seen is not None and seen[0] is y and seen[1] is k and seen[2] is r and seen[3] is s:
            if seen[4] == (B, D):
                return True
        ok = y.shape == (B, D) and k.shape == (B, B) and r.shape == (B,) and s.shape == (B,)
        self._buffers_seen = (y, k, r, s, (B, D)) if ok else None
        return ok

    def n_live(self, t: int) -> int:
        """How many states are live at step ``t``: ``t - first + 1`` (0 until a window is full)."""
        W = self.window
        return t - max(W - 1, t - self.horizon) + 1 if t >= W - 1 else 0

    def _compiled_input(self, y: np.ndarray) -> np.ndarray:
        """``y`` as the compiled step takes it (C-contiguous float64), once the sizes are checked.

        Raises
        ------
        ValueError
            For a ``y`` or a buffer of another size: compiled code does not check bounds, so
            what would write past a buffer is refused.
        """
        if type(y) is not np.ndarray or y.dtype is not _F8 or y.strides != (8,):
            y = np.ascontiguousarray(y, dtype=np.float64)
        if y.shape != (self.n_dims,) or not self._buffers_checked():
            raise ValueError(
                f"window buffers of the wrong size for {self.size} states of {self.n_dims} values"
            )
        return y

    def push_args(self, y: np.ndarray, t: int, d: np.ndarray) -> tuple:
        """The arguments of the compiled step (:func:`~hhmm_gym.segmentation.kernels.window_push`)
        that brings frame ``y`` in as step ``t``, its distances written into ``d``, in its order:
        ``(y, ys, kmat, r, selfs, t, window, horizon, inv, d)``; ``window_viterbi_step`` reads ``t``
        and ``d`` from positions 5 and 9."""
        return (y, self._y, self._k, self._r, self._self, t, self.window, self.horizon, self._inv, d)

    def push(self, y: np.ndarray) -> tuple[int, np.ndarray]:
        """Add the newest embedded vector.

        Parameters
        ----------
        y : ndarray, shape (D,)

        Returns
        -------
        first : int
            Index of the oldest live state (-1 and an empty array until a
            full window has arrived).
        d : ndarray, shape (t - first + 1,)
            ``d[j] = d(first + j, t)``; the last entry (the state t itself) is 0.
        """
        if backend.compiled():
            y = self._compiled_input(y)
            t = self.t + 1
            d = np.empty(self.n_live(t))
            first = kernels().window_push(*self.push_args(y, t, d))
            self.t = t
            return first, d
        W, B = self.window, self.size
        t = self.t = self.t + 1
        slot = t % B
        self._y[slot] = y
        diff = self._y - y
        k = np.exp(-np.einsum("ij,ij->i", diff, diff) * self._inv)
        if t < B - 1:
            k[t + 1 :] = 0.0  # slots not yet filled
        self._k[slot, :] = k
        self._k[:, slot] = k
        if t >= W:
            self._r += k - self._k[:, (t - W) % B]
        else:
            self._r += k
        if t % B == B - 1:  # refresh the running sums once per lap: no drift on endless streams
            cols = np.arange(t - W + 1, t + 1) % B
            self._r = self._k[:, cols].sum(axis=1)
        else:
            lags = np.arange(t - min(W, t + 1) + 1, t + 1) % B
            self._r[slot] = k[lags].sum()
        if t < W - 1:
            return -1, np.empty(0)
        first = max(W - 1, t - self.horizon)
        idx = np.arange(first - W + 1, t + 1) % B
        cs = np.concatenate(([0.0], np.cumsum(self._r[idx])))
        s_cross = cs[W:] - cs[:-W]  # S(s, t) for s = first .. t
        s_tt = s_cross[-1]
        self._self[slot] = s_tt
        states = np.arange(first, t + 1) % B
        d = (self._self[states] + s_tt - 2.0 * s_cross) / W**2
        d[-1] = 0.0
        return first, np.maximum(d, 0.0)


def window_distance_band(y: np.ndarray, window: int, horizon: int, sigma: float) -> np.ndarray:
    """All window-density distances within the horizon, for a whole array.

    Parameters
    ----------
    y : ndarray, shape (T, D)
        Embedded vectors.
    window, horizon : int
    sigma : float

    Returns
    -------
    ndarray, shape (T, horizon + 1)
        ``band[t, k] = d(t - k, t)``; NaN where the window of ``t - k`` would
        start before the array (``t - k < window - 1``).
    """
    y = np.asarray(y, dtype=np.float64)
    T, W, H = len(y), window, horizon
    L = H + W  # kernel offsets 0 .. L-1
    inv = 1.0 / (4.0 * sigma**2)
    kb = np.zeros((L, T))  # kb[j, t] = k(y_{t-j}, y_t)
    for j in range(min(L, T)):
        diff = y[j:] - y[: T - j]
        kb[j, j:] = np.exp(-np.einsum("ij,ij->i", diff, diff) * inv)

    def kern(j: int, b: int) -> np.ndarray:
        """k(y_{t-j}, y_{t-b}) for every t (0 where an index is negative)."""
        off, lo = abs(j - b), max(j, b)
        out = np.zeros(T)
        if off < L and lo < T:
            out[lo:] = kb[off, lo - min(j, b) : T - min(j, b)]
        return out

    r = np.zeros((L, T))  # r[j, t] = sum_{b<W} k(y_{t-j}, y_{t-b})
    for j in range(L):
        for b in range(W):
            r[j] += kern(j, b)
    s = np.zeros((H + 1, T))  # s[k, t] = S(t - k, t)
    for k in range(H + 1):
        s[k] = r[k : k + W].sum(axis=0)
    band = np.full((T, H + 1), np.nan)
    s_self = s[0]
    for k in range(H + 1):
        t = np.arange(k + W - 1, T)
        band[t, k] = (s_self[t - k] + s_self[t] - 2.0 * s[k, t]) / W**2
    band[:, 0] = np.where(np.isnan(band[:, 0]), np.nan, 0.0)
    return np.maximum(band, 0.0)
