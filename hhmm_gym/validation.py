"""One set of input checks for every boundary of the core: an array of the right kind, or a clear error.

Each boundary (a segment given to the library, a frame pushed to the
segmenter, log-likelihoods given to the upper HMM, sequences given to an
HMM, executions given to an evaluation) says in its own words *what* the
input is; these helpers give the same checks and the same wording of
what is wrong with it.
"""

from __future__ import annotations

import dataclasses
import datetime
import math
import numbers
from collections.abc import Iterable
from typing import Any

import numpy as np

# What a value is, for the message that refuses it, by numpy's dtype kind.
_NOT_NUMBERS = {
    "c": ("complex numbers", "pass np.real(x) if the imaginary part is only noise"),
    "U": ("text", "convert it to numbers where it is read (np.asarray(x, dtype=float)), so that a "
          "value that is no number is caught there"),
    "M": ("dates or times", "pass the measured quantities, not time stamps"),
    "V": ("records", "pass a plain array of numbers"),
}  # fmt: skip
_NOT_NUMBERS["S"] = _NOT_NUMBERS["U"]
_NOT_NUMBERS["m"] = _NOT_NUMBERS["M"]


def _kind_of(x) -> str:
    """numpy's dtype kind of ``x`` as given: for an object array, the kind of its first non-number."""
    a = x if isinstance(x, np.ndarray) else np.asarray(x) if not np.isscalar(x) else np.asarray([x])
    if a.dtype != object:
        return a.dtype.kind
    for v in a.flat:
        if isinstance(v, (str, bytes)):
            return "U"
        if isinstance(v, (datetime.date, datetime.timedelta, np.datetime64, np.timedelta64)):
            return "M"
        if isinstance(v, numbers.Complex) and not isinstance(v, numbers.Real):
            return "c"
    return "O"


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
        ``x`` is not numeric (complex numbers, text such as ``"1.5"``, dates and records are
        refused, not converted), has another number of dimensions, or another width.
    """
    try:
        kind = x.dtype.kind if isinstance(x, np.ndarray) and x.dtype != object else _kind_of(x)
    except (TypeError, ValueError) as exc:  # a ragged list
        raise error(f"{what} is not a numeric array: {exc}") from None
    if kind in _NOT_NUMBERS:
        held, advice = _NOT_NUMBERS[kind]
        raise error(f"{what} is not a numeric array: it holds {held}; {advice}")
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
    if np.isfinite(a).all():  # the common case, without building the index of bad values
        return
    bad = np.argwhere(~np.isfinite(a))
    if len(bad):
        names = axes[-a.ndim :] if a.ndim <= len(axes) else tuple(f"axis {k}" for k in range(a.ndim))
        where = ", ".join(f"{n} {int(i)}" for n, i in zip(names, bad[0], strict=True))
        raise error(
            f"{what} contains NaN or inf (first at {where}; {len(bad)} in all)"
            + (f": {advice}" if advice else "")
        )


def check_fields(
    settings, flags: tuple[str, ...] = (), texts: tuple[str, ...] = (), optional: tuple[str, ...] = ()
) -> None:
    """Every field of a settings dataclass is a finite real number, but for ``flags`` (True or
    False), ``texts`` (strings) and ``optional`` ones (a finite real number or None).

    Raises
    ------
    ValueError
        Naming the first field of another type (``LibraryConfig.still_range must be a finite
        number, got [1, 2]``); the ranges are each class's own checks.
    """
    for field in dataclasses.fields(settings):
        v = getattr(settings, field.name)
        if field.name in flags:
            ok, want = isinstance(v, (bool, np.bool_)), "True or False"
        elif field.name in texts:
            ok, want = isinstance(v, str), "a string"
        else:
            ok = (v is None and field.name in optional) or (
                isinstance(v, numbers.Real) and not isinstance(v, (bool, np.bool_)) and math.isfinite(v)
            )
            want = "a finite number" + (" or None" if field.name in optional else "")
        if not ok:
            raise ValueError(f"{type(settings).__name__}.{field.name} must be {want}, got {v!r}")


def check_number(
    value,
    name: str,
    low: float | None = None,
    high: float | None = None,
    *,
    open_low: bool = False,
    open_high: bool = False,
    integer: bool = False,
):
    """``value`` if it is a finite number (an integer where ``integer``) within the bounds.

    The one scalar check of the settings classes: ``low`` and ``high`` are inclusive unless
    ``open_low`` / ``open_high``; ``name`` is how the message names the value
    (``"LearnerConfig.rate"``).

    Raises
    ------
    ValueError
        ``LearnerConfig.rate must be a finite number > 0, got 0``.
    """
    is_int = isinstance(value, (int, np.integer)) and not isinstance(value, (bool, np.bool_))
    is_num = is_int or (isinstance(value, numbers.Real) and not isinstance(value, (bool, np.bool_)))
    ok = is_int if integer else is_num and math.isfinite(value)
    if ok and low is not None:
        ok = value > low if open_low else value >= low
    if ok and high is not None:
        ok = value < high if open_high else value <= high
    if not ok:
        kind = "an integer" if integer else "a finite number"
        if low is not None and high is not None:
            span = f" in {'(' if open_low else '['}{low:g}, {high:g}{')' if open_high else ']'}"
        elif low is not None:
            span = f" {'>' if open_low else '>='} {low:g}"
        elif high is not None:
            span = f" {'<' if open_high else '<='} {high:g}"
        else:
            span = ""
        raise ValueError(f"{name} must be {kind}{span}, got {value!r}")
    return value


def check_numbers(
    settings: Any, names: tuple[str, ...], low: float | None = None, high: float | None = None, **kw: Any
) -> None:
    """:func:`check_number` on each named field of ``settings``, each named ``Class.field``.

    ``check_numbers(self, ("threshold", "smooth"), 0, open_low=True)`` in a dataclass's
    ``__post_init__``: the keywords are :func:`check_number`'s.
    """
    for name in names:
        check_number(getattr(settings, name), f"{type(settings).__name__}.{name}", low, high, **kw)


def check_choice(value: Any, name: str, choices: Iterable, note: str = "") -> Any:
    """``value`` if it is one of ``choices``, else a ValueError listing them.

    ``note`` follows the list in the message (what each choice means, where they come from):
    ``root must be 'fixed' or 'free', got 'loose'``; ``termination must be one of 'joint', 'pose',
    'fall' (envs.TrackingEnv), got 'x'``.
    """
    if isinstance(choices, str):  # tuple("ab") would be ("a", "b")
        raise TypeError(f"check_choice takes the choices as a sequence of values, got the string {choices!r}")
    choices = tuple(choices)
    if value not in choices:
        names = [repr(c) for c in choices]
        listed = " or ".join(names) if len(names) <= 2 else "one of " + ", ".join(names)
        raise ValueError(f"{name} must be {listed}{note}, got {value!r}")
    return value
