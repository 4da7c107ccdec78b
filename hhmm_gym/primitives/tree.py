"""Nodes and exemplars of the primitive tree, and the distances between them.

Distances are the symmetrised per-frame Kullback-Leibler estimate between
HMMs, evaluated on the data each model was built from:
``D(a, b) = ((l_a(O_a) - l_b(O_a)) + (l_b(O_b) - l_a(O_b))) / 2`` with
``l_m(O)`` the log-likelihood of O under model m per frame.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field
from typing import ClassVar

import numpy as np

from ..hmm import GMMHMM, FactorialHMM, GaussianHMM
from ..saving import Saved


@dataclass
class Exemplar:
    """One observed segment, kept at a node.

    Attributes
    ----------
    frames : ndarray, shape (T, K')
        The segment as the primitives observe it
        (:meth:`~hhmm_gym.primitives.PrimitiveLibrary.observation`: poses, then scaled velocities).
    model : GaussianHMM
        The segment's own small left-right HMM.
    self_ll : float
        Per-frame log-likelihood of ``frames`` under ``model``.
    index : int
        Which observation of the library it was.
    label : str or None
        The true label if the caller knew it (for reports only; never used to learn).
    """

    # the distances to a node's children (rebuilt on use) and the primitives that scored it highest
    # (a hint of which distance to ask first, lost on save: a loaded exemplar asks in child order),
    # kept by the library to cluster faster; never written
    _saved: ClassVar[Saved] = Saved(caches={"_child_cache", "_near_cache", "_likely"})

    frames: np.ndarray
    model: GaussianHMM
    self_ll: float
    index: int
    label: str | None = None


@dataclass
class Node:
    """A node of the tree: the root (no model) or a primitive.

    Attributes
    ----------
    id : int
        Primitive id (creation order, from 0); -1 for the root.
    parent : int or None
    exemplars : list of Exemplar
    cross : ndarray, shape (n, n)
        ``cross[i, j]`` = per-frame log-likelihood of exemplar i under exemplar j's model.
    children : list of int
    model : GaussianHMM, GMMHMM, FactorialHMM or None
        The primitive's model (``LibraryConfig.model``).
    member_ll : ndarray, shape (n,)
        Per-frame log-likelihood of each exemplar under the node's model.
    accept : float
        Per-frame log-likelihood above which the primitive accepts a segment.
    radius : float
        Largest distance of a training exemplar to the node, times ``radius_scale``.
    formed_at : int
        Observation index at which the primitive formed.
    labels : Counter
        True labels of every segment ever assigned to it (reports only).
    """

    id: int
    parent: int | None
    exemplars: list[Exemplar] = field(default_factory=list)
    cross: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))
    children: list[int] = field(default_factory=list)
    model: GaussianHMM | GMMHMM | FactorialHMM | None = None
    member_ll: np.ndarray = field(default_factory=lambda: np.zeros(0))
    version: int = 0
    accept: float = -np.inf
    radius: float = 0.0
    formed_at: int = -1
    added_since_training: int = 0
    labels: Counter = field(default_factory=Counter)

    @property
    def is_root(self) -> bool:
        return self.id < 0

    def distances(self) -> np.ndarray:
        """Pairwise symmetrised distances between the exemplars, shape (n, n)."""
        s = np.array([e.self_ll for e in self.exemplars])
        d = s[:, None] - self.cross
        return 0.5 * (d + d.T) * (1 - np.eye(len(s)))

    def add(
        self, ex: Exemplar, ll_under_members: np.ndarray, members_under_new: np.ndarray, ll_node: float
    ) -> None:
        """Append an exemplar.

        Parameters
        ----------
        ll_under_members : ndarray, shape (n,)
            Per-frame log-likelihood of ``ex`` under each current exemplar's model.
        members_under_new : ndarray, shape (n,)
            Per-frame log-likelihood of each current exemplar under ``ex.model``.
        ll_node : float
            Per-frame log-likelihood of ``ex`` under the node's model (0 for the root).
        """
        n = len(self.exemplars)
        cross = np.empty((n + 1, n + 1))
        cross[:n, :n] = self.cross
        cross[n, :n] = ll_under_members
        cross[:n, n] = members_under_new
        cross[n, n] = ex.self_ll
        self.exemplars.append(ex)
        self.cross = cross
        self.member_ll = np.append(self.member_ll, ll_node)
        self.added_since_training += 1

    def remove(self, keep: np.ndarray) -> list[Exemplar]:
        """Keep the exemplars where ``keep`` is True; return the others."""
        gone = [e for e, k in zip(self.exemplars, keep, strict=True) if not k]
        self.exemplars = [e for e, k in zip(self.exemplars, keep, strict=True) if k]
        self.cross = self.cross[np.ix_(keep, keep)]
        self.member_ll = self.member_ll[keep]
        return gone

    def majority_label(self) -> str | None:
        if not self.labels:
            return None
        return self.labels.most_common(1)[0][0]
