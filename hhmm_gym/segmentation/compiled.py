"""The segmenter's compiled kernels, imported on first use.

:mod:`hhmm_gym.segmentation.kernels` imports numba, which the numpy backend
never needs; the per-frame code asks for the module here
(:func:`hhmm_gym.backend.compiled_module`, a cached lookup) instead of an
``import`` statement (half a microsecond each time).
"""

from __future__ import annotations

from types import ModuleType

from .. import backend


def kernels() -> ModuleType:
    """:mod:`hhmm_gym.segmentation.kernels`, imported the first time it is asked for."""
    return backend.compiled_module("hhmm_gym.segmentation.kernels")
