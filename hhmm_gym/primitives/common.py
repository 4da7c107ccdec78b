"""What the parts of the primitive library share: constants and small helpers."""

from __future__ import annotations

import functools
import logging

import numpy as np

from ..hmm.base import BaseHMM
from ..motion.features import feature_names

# The angles LibraryConfig.extremity_weight scales, by the parts of their names.
EXTREMITIES = ("hand", "wrist", "fingers", "thumb", "toes", "neck", "head")
_POSE_NAMES = {len(n): n for n in (feature_names(), feature_names(velocities=True))}


@functools.lru_cache(maxsize=8)
def _extremity_weights(n_columns: int, weight: float) -> np.ndarray:
    """The per-column scales of the humanoid's ``n_columns`` pose features (read-only, shared)."""
    names = _POSE_NAMES[n_columns]
    w = np.array([weight if any(part in n for part in EXTREMITIES) else 1.0 for n in names])
    w.flags.writeable = False
    return w


log = logging.getLogger("hhmm_gym.primitives.library")
ROOT = -1


def _whole(x: np.ndarray) -> np.ndarray:
    """The offsets of one sequence (``log_likelihood_stacked``'s), shape (2,)."""
    return np.array([0, len(x)], dtype=np.int64)


PrimitiveModel = BaseHMM


class _Models:
    """Scores a segment under models that a :class:`ModelBank` cannot stack, one at a time."""

    def __init__(self, models: list) -> None:
        self.models = models

    def log_likelihood(self, X: np.ndarray) -> np.ndarray:
        return np.array([float(m.log_likelihood([X])[0]) for m in self.models])
