"""The primitive library: a tree of motion-primitive HMMs grown from segments.

:class:`PrimitiveLibrary` is here, with what it is (its tree, settings, caches and the
``observe`` step); each of its jobs is a module of its own, combined into the class:
how it sees a segment (``encoding.py``), recognition (``recognition.py``), growing the tree
(``growth.py``: the search, placement, training, clustering), one primitive per movement
(``merging.py``) and motion from a primitive (``library_generation.py``). The settings
(``config.py``), the tree's nodes (``tree.py``), the shared helpers (``common.py``) and the
pictures (``plot.py``) live apart too.

Every motion segment is (1) scored under every known primitive, and
recognised by the best one that accepts it; (2) encoded as its own small
left-right HMM and placed in the tree by a search from the root on the
symmetrised KL distance (:mod:`hhmm_gym.primitives.tree`): it descends into
the child whose subtree holds the nearest primitive that has it within its
radius; (3) kept at the node it reached; then (4) the node's exemplars are
clustered by average linkage, and a cluster of at least ``min_exemplars``
that is tight relative to everything else at the node, and not made of two
groups far apart, becomes a new child: a primitive whose HMM is trained on
the cluster's segments. Nobody says how many primitives there are.

Every node of the tree is a primitive (Kulic et al.: "each node in the tree
represents a motion primitive"): a child forms only if its parent keeps at
least ``min_exemplars`` segments of its own, and the parent is then
retrained on what it kept. The primitives observe each frame's pose and its
direction of movement (:meth:`PrimitiveLibrary.observation`).
"""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np

from .. import state_checks
from ..hmm import ModelBank
from ..saving import Saved
from .common import ROOT, PrimitiveModel
from .config import LibraryConfig
from .encoding import _Encoding
from .growth import _Growth
from .library_generation import _Generation
from .merging import _Merging
from .recognition import Recognition, _Recognition
from .tree import Node

# How many of the primitives that scored a segment highest it keeps, to ask first for its distance
# to the nearest child when it is clustered: a speed hint (the nearest was nearly always the first
# or second, docs/benchmarks.md, round 5); more would cost memory per exemplar.
LIKELY_KEPT = 8


class PrimitiveLibrary(_Encoding, _Recognition, _Growth, _Merging, _Generation):
    """Incrementally learned motion primitives in a tree of left-right HMMs.

    Parameters
    ----------
    n_features : int or None
        Length of a frame; None takes it from the first segment.
    rate : float
        Frames per second of the segments (for generation).
    config : LibraryConfig, optional
        Every setting (default ``LibraryConfig()``), e.g. ``LibraryConfig(min_exemplars=4)``.

    Attributes
    ----------
    nodes_ : dict of int to Node
        The root (-1) and the primitives (0, 1, ...).
    n_observed : int
    """

    # what a learner file holds of it (hhmm_gym.saving)
    _saved = Saved(
        attributes={"config", "n_features", "n_observed", "nodes_", "rate"},
        caches={
            "_bank", "_exemplar_banks", "_pair_ll", "_pair_ll_limit", "_stack_cache", "_stamp_count",
            "_stamps", "_train_cache",
        },
        renamed={"nodes": "nodes_"},  # files before the trailing underscore
        restore=lambda lib: setattr(lib, "_bank", None),  # the model bank, rebuilt on first use
        check=state_checks.library_state,
    )  # fmt: skip

    def __init__(
        self,
        n_features: int | None = None,
        rate: float = 30.0,
        config: LibraryConfig | None = None,
    ) -> None:
        self.config = config or LibraryConfig()
        self.n_features = n_features
        self.rate = float(rate)
        self.nodes_: dict[int, Node] = {ROOT: Node(ROOT, None)}
        self.n_observed = 0
        self._bank: ModelBank | None = None

    # ------------------------------------------------------------------ queries
    @property
    def primitives(self) -> list[int]:
        return [i for i in self.nodes_ if i >= 0]

    @property
    def n_primitives(self) -> int:
        return len(self.nodes_) - 1

    @property
    def leaves(self) -> list[int]:
        return [i for i in self.primitives if not self.nodes_[i].children]

    def name(self, pid: int) -> str:
        """``"P3"``, or ``"P3:AR"`` with the majority true label where labels were given."""
        lab = self.nodes_[pid].majority_label()
        return f"P{pid}:{lab}" if lab else f"P{pid}"

    def walk(self) -> Iterator[tuple[int, Node]]:
        """Depth-first (depth, node) pairs from the root."""
        stack = [(0, ROOT)]
        while stack:
            depth, nid = stack.pop()
            node = self.nodes_[nid]
            yield depth, node
            stack.extend((depth + 1, c) for c in reversed(node.children))

    def describe(self) -> str:
        """The tree as indented text."""
        lines = []
        for depth, node in self.walk():
            if node.is_root:
                lines.append(f"root ({len(node.exemplars)} unassigned segments)")
                continue
            labels = ", ".join(f"{k} {v}" for k, v in node.labels.most_common(3))
            lines.append(
                f"{'  ' * depth}{self.name(node.id)}: {len(node.exemplars)} exemplars, "
                f"formed at segment {node.formed_at}" + (f" [{labels}]" if labels else "")
            )
        return "\n".join(lines)

    def model(self, pid: int) -> PrimitiveModel:
        if pid not in self.nodes_ or pid < 0:
            raise KeyError(f"no primitive {pid}; known: {self.primitives}")
        return self.nodes_[pid].model

    # ------------------------------------------------------------------ learning
    def observe(self, segment, label: str | None = None) -> Recognition:
        """Recognise a segment, then learn from it.

        Parameters
        ----------
        segment : Segment or ndarray, shape (T, K)
            An idle :class:`~hhmm_gym.segmentation.Segment` is skipped.
        label : str, optional
            The true label, kept for reports (which primitive is which); never used to learn.

        Returns
        -------
        Recognition

        Raises
        ------
        ValueError
            Frames of the wrong width, not 2-D, or with NaN/inf: nothing is changed.
        """
        x, idle = self._frames(segment)
        cfg = self.config
        index = self.n_observed
        self.n_observed += 1
        M = self.n_primitives
        empty = Recognition(None, np.zeros(M), len(x), np.zeros(M, dtype=bool))
        if idle:
            empty.skipped = "idle"
            return empty
        if len(x) < cfg.min_frames:
            empty.skipped = "too short"
            return empty
        if np.ptp(x, axis=0).max() < cfg.still_range:
            empty.skipped = "still"
            return empty
        if self.n_features is None:
            self.n_features = x.shape[1]
        z = self._augment(x)
        ex = self._encode(z, index, label)
        best, ll, acc = self._recognise(z, ex)
        # the primitives most likely nearest, asked first when ex is clustered (_Growth._child_row)
        top = np.argsort(-ll, kind="stable")[:LIKELY_KEPT]
        ex._likely = (tuple(np.asarray(self.primitives)[top].tolist()), M)
        rec = Recognition(best, ll, len(x), acc)
        node = self._descend(ex, ll / len(x))
        version = node.version
        self._place(node, ex, ll / len(x))
        rec.node = node.id
        pid = self._cluster(node, index)
        if pid is not None and self.config.merge:
            rec.merged = self._merge_new(pid)
        grown = rec.merged if rec.merged is not None else pid
        rec.formed = pid if rec.merged is None else None
        if grown is not None and self.config.rerecognise:
            rec.adopted = self._rerecognise(grown)
        if grown is None and not node.is_root and self.config.merge_existing and node.version != version:
            rec.renumbered = self._merge_existing(node.id)
        return rec

    def _bank_scores(self, X: np.ndarray, offsets: np.ndarray) -> np.ndarray:
        """Per-frame log-likelihood of stacked segments under every primitive, shape (n, M)."""
        lens = np.diff(offsets)
        out = np.empty((len(lens), self.n_primitives))
        for k, q in enumerate(self.primitives):
            out[:, k] = self.nodes_[q].model.log_likelihood_stacked(X, offsets) / lens
        return out
