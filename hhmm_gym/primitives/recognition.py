"""Recognising a segment: its score under every primitive, and the one that accepts it.

:class:`Recognition` is what the library made of a segment, from :meth:`recognise` (without
learning) and from ``observe`` alike.

A part of :class:`~hhmm_gym.primitives.PrimitiveLibrary`, which combines one class per job;
the methods read and change the library's tree, settings and caches.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..hmm import GaussianHMM, ModelBank
from .common import _Models
from .tree import Exemplar


@dataclass
class Recognition:
    """What the library made of one segment.

    Attributes
    ----------
    primitive : int or None
        The recognised primitive, None if unknown (or skipped).
    loglik : ndarray, shape (M,)
        Log-likelihood of the segment under every primitive known before it
        (ids 0 .. M-1): the observation vector of the upper HMM (eq. 3).
    n_frames : int
    accepted : ndarray of bool, shape (M,)
        Which primitives accept it.
    formed : int or None
        A primitive this observation completed.
    merged : int or None
        The existing primitive that a cluster this observation completed
        turned out to be (``merge``): the cluster joined it instead of forming.
    adopted : list of int
        Observation indices of the root's unknown segments that the new or
        grown primitive recognised and took in (``rerecognise``).
    renumbered : tuple of int or None
        ``(keep, drop)``: two existing primitives were found to be one
        movement and ``drop`` was merged into ``keep``; every id above
        ``drop`` is now one lower (``primitive``, ``loglik`` and
        ``accepted`` still use the ids from before).
    node : int or None
        Where it was placed in the tree (-1 = root).
    skipped : str or None
        Why it was not encoded (``"idle"``, ``"too short"``, ``"still"``).
    """

    primitive: int | None
    loglik: np.ndarray
    n_frames: int
    accepted: np.ndarray
    formed: int | None = None
    node: int | None = None
    skipped: str | None = None
    merged: int | None = None
    adopted: list[int] = field(default_factory=list)
    renumbered: tuple[int, int] | None = None

    @property
    def known(self) -> bool:
        return self.primitive is not None

    @property
    def idle(self) -> bool:
        return self.skipped == "idle"

    @property
    def loglik_per_frame(self) -> np.ndarray:
        return self.loglik / max(self.n_frames, 1)

    def __iter__(self):
        """``primitive, loglik, accepted = recognition`` (what :meth:`PrimitiveLibrary.recognise`
        returned as a tuple before it returned a Recognition)."""
        return iter((self.primitive, self.loglik, self.accepted))


class _Recognition:
    """The recognition part of :class:`~hhmm_gym.primitives.PrimitiveLibrary`."""

    def score(self, frames: np.ndarray) -> np.ndarray:
        """Log-likelihood of a segment (pose features, shape (T, K)) under every primitive, shape (M,)."""
        return self._score(self.observation(frames))

    def _score(self, z: np.ndarray) -> np.ndarray:
        if self.n_primitives == 0:
            return np.zeros(0)
        return self.model_bank().log_likelihood(z)

    def model_bank(self) -> ModelBank | _Models:
        """Every primitive's model, stacked for scoring (built again after the primitives change:
        a new object is a changed library). The library must have primitives."""
        if self._bank is None:
            models = [self.nodes_[i].model for i in self.primitives]
            if all(isinstance(m, GaussianHMM) for m in models):
                self._bank = ModelBank(models)
            else:  # mixture and factorial primitives: one recursion per model
                self._bank = _Models(models)
        return self._bank

    def recognise(self, frames: np.ndarray) -> Recognition:
        """Recognise without learning: the tree, the primitives and their counts stay as they are.

        Parameters
        ----------
        frames : ndarray, shape (T, K)
            Pose features of one segment, encoded by :meth:`observation` first.

        Returns
        -------
        Recognition
            ``primitive``, ``loglik`` (shape (M,)) and ``accepted`` (shape (M,)), as
            :meth:`observe` gives them; it unpacks as ``primitive, loglik, accepted``.
        """
        return self.recognise_observation(self.observation(frames))

    def recognise_observation(self, z: np.ndarray) -> Recognition:
        """:meth:`recognise` of a segment whose :meth:`observation` ``z`` (shape (T, D)) is made."""
        best, ll, acc = self._recognise(z, None)
        return Recognition(best, ll, len(z), acc)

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
