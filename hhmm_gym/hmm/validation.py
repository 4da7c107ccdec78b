"""Input checks at the boundary of the HMM core."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from ..validation import as_float_array, check_finite


def as_sequences(
    sequences: Sequence[np.ndarray] | np.ndarray, n_features: int | None, name: str = "sequences"
) -> list[np.ndarray]:
    """Validate observation sequences and return them as float64 arrays.

    Parameters
    ----------
    sequences : list of array-like, each shape (T_i, K), or one (T, K) array
    n_features : int or None
        Required K; None takes it from the first sequence.
    name : str
        How the argument is called in error messages.

    Returns
    -------
    list of ndarray, each shape (T_i, K), C-contiguous float64

    Raises
    ------
    ValueError
        Naming the sequence index and the problem: an empty list, a sequence
        that is not 2-D or has no frames, a wrong number of columns, NaN or
        inf values.
    """
    if isinstance(sequences, np.ndarray) and sequences.ndim == 2:
        sequences = [sequences]
    if isinstance(sequences, np.ndarray) and sequences.ndim != 2:
        raise ValueError(
            f"{name}: expected a list of (T, K) arrays or one (T, K) array, got an array of shape "
            f"{sequences.shape}"
        )
    try:
        items = list(sequences)
    except TypeError:
        raise ValueError(
            f"{name}: expected a list of (T, K) arrays, got {type(sequences).__name__}"
        ) from None
    if not items:
        raise ValueError(f"{name} is empty: give at least one (T, K) sequence")
    out = []
    for i, s in enumerate(items):
        what = f"{name}[{i}]"
        a = as_float_array(s, what, ndim=2, expect="2-D (frames, features)", width=n_features, copy=False)
        if a.shape[0] == 0:
            raise ValueError(f"{what} has no frames")
        K = a.shape[1]
        check_finite(a, what, advice="drop or interpolate those frames first")
        if n_features is None:
            n_features = K
        out.append(a)
    return out


def stacked(arrays: Sequence[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """Arrays one after another along axis 0, and where each starts (as the compiled kernels take them).

    Parameters
    ----------
    arrays : sequence of ndarray, each shape (T_i, K)

    Returns
    -------
    X : ndarray, shape (sum T_i, K), C-contiguous float64
    offsets : ndarray of int64, shape (len(arrays) + 1,)
        Array i is ``X[offsets[i]:offsets[i + 1]]``.
    """
    offsets = np.zeros(len(arrays) + 1, dtype=np.int64)
    np.cumsum([len(a) for a in arrays], out=offsets[1:])
    X = arrays[0] if len(arrays) == 1 else np.concatenate(arrays)
    return np.ascontiguousarray(X, dtype=np.float64), offsets
