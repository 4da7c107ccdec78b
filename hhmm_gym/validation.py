"""One set of input checks for every boundary of the core: an array of the right kind, or a clear error.

Each boundary (a segment given to the library, a frame pushed to the
segmenter, log-likelihoods given to the upper HMM, sequences given to an
HMM, executions given to an evaluation) says in its own words *what* the
input is; these helpers give the same checks and the same wording of
what is wrong with it.
"""

from __future__ import annotations

import numpy as np


def as_float_array(
    x,
    what: str,
    ndim: int | None = None,
    expect: str = "",
    width: int | None = None,
    unit: str = "features",
    hint: str = "",
    error: type[Exception] = ValueError,
    copy: bool = True,
) -> np.ndarray:
    """``x`` as a float64 array, checked: a new one, or with ``copy=False`` ``x`` itself where it
    already is a C-contiguous float64 array (the hot paths).

    Parameters
    ----------
    x : array-like
    what : str
        How the input is called in a message ("frame 12", "segment frames").
    ndim : int, optional
        Required number of dimensions.
    expect : str
        The required shape in words, for the message ("2-D (frames, features)").
    width : int, optional
        Required length of the last axis.
    unit : str
        What the last axis counts, for the message.
    hint : str
        What to do about a wrong width, appended to its message.
    error : exception class
        Raised instead of ValueError (e.g. ``BadFrameError``).
    copy : bool

    Raises
    ------
    error
        ``x`` is not numeric, has another number of dimensions, or another width.
    """
    try:
        a = np.array(x, dtype=np.float64) if copy else np.ascontiguousarray(x, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise error(f"{what} is not a numeric array: {exc}") from None
    if ndim is not None and a.ndim != ndim:
        raise error(f"{what} must be {expect or f'{ndim}-D'}, got shape {a.shape}")
    if width is not None and a.ndim and a.shape[-1] != width:
        raise error(f"{what} has {a.shape[-1]} {unit}, expected {width}" + (f"; {hint}" if hint else ""))
    return a


def check_finite(
    a: np.ndarray,
    what: str,
    axes: tuple[str, ...] = ("frame", "feature"),
    advice: str = "",
    error: type[Exception] = ValueError,
) -> None:
    """Raise ``error`` if ``a`` has NaN or inf, naming the first one by ``axes`` and saying what to do.

    Example message: ``sequences[1] contains NaN or inf (first at frame 7, feature 2; 3 in all):
    drop or interpolate those frames first``.
    """
    bad = np.argwhere(~np.isfinite(a))
    if len(bad):
        names = axes[-a.ndim :] if a.ndim <= len(axes) else tuple(f"axis {k}" for k in range(a.ndim))
        where = ", ".join(f"{n} {int(i)}" for n, i in zip(names, bad[0], strict=True))
        raise error(
            f"{what} contains NaN or inf (first at {where}; {len(bad)} in all)"
            + (f": {advice}" if advice else "")
        )
