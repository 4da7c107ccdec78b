"""Which implementation of the hot loops runs: compiled (numba) or the numpy reference.

The default is ``"numba"``: the loops in :mod:`hhmm_gym.hmm.kernels`. The
numpy versions stay as the reference the tests compare against and as a
fallback; choose them with the environment variable
``HHMM_GYM_BACKEND=numpy`` (read at import), :func:`set_backend`, or the
:func:`use_backend` context manager. Both give the same numbers (to 1e-10),
so a benchmark can run the same work on each side by side
(``scripts/bench_learner.py --backend numpy``).

Examples
--------
>>> from hhmm_gym import backend
>>> with backend.use_backend("numpy"):
...     backend.get_backend()
'numpy'
"""

from __future__ import annotations

import functools
import importlib
import logging
import os
from collections.abc import Iterator
from contextlib import contextmanager
from types import ModuleType

log = logging.getLogger(__name__)

BACKENDS = ("numba", "numpy")
_ENV = "HHMM_GYM_BACKEND"


def _initial() -> str:
    name = os.environ.get(_ENV, "numba").strip().lower() or "numba"
    if name not in BACKENDS:
        raise ValueError(f"{_ENV}={name!r} is not a backend; use one of {', '.join(BACKENDS)}")
    if name == "numba":
        try:
            import numba  # noqa: F401
        except ImportError:  # pragma: no cover - numba is a dependency
            log.warning("numba is not installed: the HMM loops run in numpy (pip install numba)")
            return "numpy"
    return name


_current = _initial()


def get_backend() -> str:
    """The backend in use: ``"numba"`` or ``"numpy"``."""
    return _current


def compiled() -> bool:
    """Whether the compiled loops are in use."""
    return _current == "numba"


def set_backend(name: str) -> None:
    """Choose the backend for the whole process.

    Parameters
    ----------
    name : {"numba", "numpy"}

    Raises
    ------
    ValueError
        For another name.
    """
    global _current
    if name not in BACKENDS:
        raise ValueError(f"backend must be one of {', '.join(BACKENDS)}, got {name!r}")
    _current = name


def warm_up() -> float:
    """Compile the kernels now (or load them from numba's on-disk cache); seconds it took.

    The first use on a machine compiles them (20-35 s on 2 cores); later
    processes load them from the cache in ``__pycache__`` (under a second). Call it before
    timing a run so that compilation is reported on its own. With the numpy
    backend it compiles nothing.

    Either way it ends with a full garbage collection (``gc.collect()``, not
    counted in the seconds returned). The imports (numpy, scipy, numba) and
    the compilation leave some hundred thousand objects waiting for Python's
    first full collection, and the learner's own allocations would set it
    off within its first seconds of watching: a pause of 0.13-0.17 s in the
    middle of the stream on this project's 2-core machine (on the three CMU
    trials, about a sixth of the whole run). After it, the learner allocates
    too few lasting objects to set off another soon (none over the CMU trials).
    """
    import gc
    import time

    t0 = time.perf_counter()
    if compiled():
        from .hmm import fit_kernels, kernels
        from .segmentation import kernels as segmentation_kernels

        kernels.warm_up()
        fit_kernels.warm_up()
        segmentation_kernels.warm_up()
    took = time.perf_counter() - t0
    gc.collect()
    return took


@functools.cache
def compiled_module(name: str) -> ModuleType:
    """A module of compiled kernels (``"hhmm_gym.hmm.kernels"``, ...), imported the first time it is
    asked for: they import numba, which the numpy backend never needs. Cached, so a hot path pays a
    dictionary lookup, not an ``import`` statement, per call."""
    return importlib.import_module(name)


@contextmanager
def use_backend(name: str) -> Iterator[None]:
    """Run a block with another backend, then restore the previous one."""
    before = _current
    set_backend(name)
    try:
        yield
    finally:
        set_backend(before)
