"""The segmenter's compiled kernels, imported on first use.

:mod:`hhmm_gym.segmentation.kernels` imports numba, which the numpy backend
never needs; the per-frame code asks for the module here, once per call,
instead of an ``import`` statement (half a microsecond each time).
"""

from __future__ import annotations

from types import ModuleType

_module: ModuleType | None = None


def kernels() -> ModuleType:
    """:mod:`hhmm_gym.segmentation.kernels`, imported the first time it is asked for."""
    global _module
    if _module is None:
        from . import kernels as module

        _module = module
    return _module
