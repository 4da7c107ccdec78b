"""Recognising a segment: its score under every primitive, and the one that accepts it.

A part of :class:`~hhmm_gym.primitives.PrimitiveLibrary`, which combines one class per job;
the methods read and change the library's tree, settings and caches.
"""

from __future__ import annotations

import numpy as np

from ..hmm import GaussianHMM, ModelBank
from .common import _Models
from .tree import Exemplar


class _Recognition:
    """The recognition part of :class:`~hhmm_gym.primitives.PrimitiveLibrary`."""

    def score(self, frames: np.ndarray) -> np.ndarray:
        """Log-likelihood of a segment (pose features, shape (T, K)) under every primitive, shape (M,)."""
        return self._score(self.observation(frames))

    def _score(self, z: np.ndarray) -> np.ndarray:
        if self.n_primitives == 0:
            return np.zeros(0)
        if self._bank is None:
            models = [self.nodes_[i].model for i in self.primitives]
            if all(isinstance(m, GaussianHMM) for m in models):
                self._bank = ModelBank(models)
            else:  # mixture and factorial primitives: one recursion per model
                self._bank = _Models(models)
        return self._bank.log_likelihood(z)

    def recognise(self, frames: np.ndarray) -> tuple[int | None, np.ndarray, np.ndarray]:
        """Recognise without learning.

        Parameters
        ----------
        frames : ndarray, shape (T, K)
            Pose features.

        Returns
        -------
        primitive : int or None
        loglik : ndarray, shape (M,)
        accepted : ndarray of bool, shape (M,)
        """
        z = self.observation(frames)
        return self._recognise(z, None)

    def _recognise(self, z: np.ndarray, ex: Exemplar | None) -> tuple[int | None, np.ndarray, np.ndarray]:
        ll = self._score(z)
        per = ll / len(z)
        acc = np.array([per[i] >= self.nodes_[i].accept for i in self.primitives], dtype=bool)
        return self._pick(per, acc, z, ex), ll, acc

    def _pick(self, per: np.ndarray, acc: np.ndarray, z: np.ndarray, ex: Exemplar | None) -> int | None:
        """The primitive a segment is recognised as, from its per-frame scores ``per`` and acceptances.

        ``ex`` is the segment's own model (encoded here if None and needed; a
        segment too short to encode falls back to the likelihood rule).
        """
        ok = np.flatnonzero(acc)
        if len(ok) == 0:
            return None
        short = ex is None and len(z) < self.config.segment_states  # too short for its own model
        if len(ok) == 1 or self.config.recognition == "likelihood" or short:
            return int(ok[np.argmax(per[ok])])
        if ex is None:
            ex = self._encode(z, -1, None)
        d = [self._distance(ex, self.nodes_[self.primitives[k]], float(per[k])) for k in ok]
        return int(ok[int(np.argmin(d))])
