"""Cycles of a periodic movement, cut at one phase: one repetition per segment.

The window densities see a bout of a periodic movement (arm circles,
jogging strides) as one stationary regime, so the segmenter's boundaries
fall only where the exercise changes, and the turning-point cuts do not fire
on a movement that never stops (a circle keeps its speed). A segment of
several cycles, or of a cycle and a half, does not look like a segment of
one: repetitions of the same movement would then differ in length and in
where they start.

:func:`cycle_cuts` finds the period of a segment from its autocorrelation and
cuts it where its first principal component is lowest in each cycle, so that
every repetition starts and ends at the same pose. The principal direction's
sign is fixed by its largest loading, so the same movement is cut at the
same phase in every segment it appears in (the lowest point of a squat's
knee flexion; the same point of an arm circle).
"""

from __future__ import annotations

from contextlib import AbstractContextManager, nullcontext

import numpy as np

from .config import FrameSettings


def period(x: np.ndarray, lo: int, hi: int, min_contrast: float) -> int | None:
    """The period of a multivariate signal from its normalised autocorrelation.

    Parameters
    ----------
    x : ndarray, shape (T, D)
        Frames, centred.
    lo, hi : int
        Shortest and longest period, in frames.
    min_contrast : float
        At the period the autocorrelation r has a positive peak, after a
        negative trough at a shorter lag (half a cycle away the pose is on
        the other side of its mean), and half the rise from the trough to
        the peak, ``(r(P) - min r(lag < P)) / 2``, is at least this (1 for a
        pure sinusoid). A smooth movement is correlated with itself at every
        short lag: that is not a period.

    Returns
    -------
    int or None
        The lag of the first autocorrelation peak in ``[lo, hi]`` that passes,
        or None when the signal is not periodic there.
    """
    T = len(x)
    hi = min(hi, T // 2)
    if hi < lo or T < 2 * lo:
        return None
    r = np.empty(hi + 2)
    r[0] = 1.0
    for lag in range(1, hi + 2):
        a, b = x[:-lag], x[lag:]
        den = np.sqrt(np.einsum("ij,ij->", a, a) * np.einsum("ij,ij->", b, b))
        r[lag] = np.einsum("ij,ij->", a, b) / den if den > 0 else 0.0
    trough = np.minimum.accumulate(r)
    for lag in range(max(lo, 2), hi + 1):
        peak = r[lag] > 0 and r[lag] >= r[lag - 1] and r[lag] >= r[lag + 1]
        if peak and trough[lag - 1] < 0 and (r[lag] - trough[lag - 1]) / 2 >= min_contrast:
            return lag
    return None


def phase_signal(x: np.ndarray) -> np.ndarray:
    """The projection on the first principal direction, its largest loading made positive.

    Parameters
    ----------
    x : ndarray, shape (T, D)
        Frames, centred.

    Returns
    -------
    ndarray, shape (T,)
    """
    with _one_blas_thread():
        _, _, vt = np.linalg.svd(x, full_matrices=False)
        v = vt[0]
        if v[np.argmax(np.abs(v))] < 0:
            v = -v
        return x @ v


def _one_blas_thread() -> AbstractContextManager:
    """BLAS on one thread for the block (where threadpoolctl is installed; else as it is).

    A segment's SVD is far too small to gain from threads, and where the
    cores are busy (another process, or the learner's own work) OpenBLAS's
    threads wait on one another: the same SVD then takes a hundred times
    longer. On one thread OpenBLAS gives the same result, bit for bit (each
    product is summed the same way whatever the split between threads).
    """
    blas = blas_libraries()
    return blas.limit(limits=1) if blas else nullcontext()


def blas_libraries():
    """numpy's BLAS as threadpoolctl controls it, looked up once (tens of milliseconds: every loaded
    library is examined); None without threadpoolctl. :func:`hhmm_gym.backend.warm_up` looks it up."""
    global _BLAS
    if _BLAS is None:
        try:
            from threadpoolctl import ThreadpoolController
        except ImportError:  # pragma: no cover - an optional speed-up
            _BLAS = False
        else:
            _BLAS = ThreadpoolController().select(user_api="blas")
    return _BLAS or None


_BLAS = None  # numpy's BLAS, as threadpoolctl controls it (False: not installed)


def cycle_cuts(frames: np.ndarray, fs: FrameSettings) -> list[int]:
    """Interior cuts that split a periodic segment into whole cycles at one phase.

    Parameters
    ----------
    frames : ndarray, shape (T, D)
    fs : FrameSettings
        ``min_period``, ``max_period`` (frames), ``cycle_corr``; nothing is cut
        when ``min_period`` is 0.

    Returns
    -------
    list of int
        Sorted cut positions, each at least half a period and ``fs.min_stroke``
        frames from both ends; empty when the segment holds fewer than two cycles or is not
        periodic.
    """
    if fs.min_period <= 0 or len(frames) < 2 * fs.min_period:
        return []
    x = frames - frames.mean(axis=0)
    P = period(x, fs.min_period, fs.max_period, fs.cycle_corr)
    if P is None:
        return []
    p = phase_signal(x)
    T = len(p)
    lo, hi = int(round(0.6 * P)), int(round(1.4 * P))
    cuts = [int(np.argmin(p[:P]))]
    while cuts[-1] + lo < T:
        a = cuts[-1] + lo
        b = min(cuts[-1] + hi, T)
        cuts.append(a + int(np.argmin(p[a:b])))
        if b == T and cuts[-1] > T - lo:
            cuts.pop()  # the last stretch is shorter than a cycle: no cut inside it
            break
    # a stretch of less than half a cycle at either end is no repetition: it joins its neighbour
    m = max(fs.min_stroke, int(round(0.5 * P)))
    return [c for c in cuts if m <= c <= T - m]
