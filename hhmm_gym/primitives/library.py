"""The primitive library: a tree of motion-primitive HMMs grown from segments.

One module, one class, above the usual 400 lines: placement, clustering, merging and re-recognition
all read and change the same tree and its caches; the settings (config.py), the tree's nodes
(tree.py) and the pictures (plot.py) live apart.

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

import functools
import logging
import os
from collections import OrderedDict
from collections.abc import Iterator
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field

import numpy as np
from scipy.cluster.hierarchy import linkage
from scipy.spatial.distance import squareform

from .. import state_checks
from ..hmm import GaussianHMM, ModelBank
from ..hmm.base import PRIMITIVE_MODELS, BaseHMM
from ..hmm.validation import stacked
from ..motion import Motion, features_to_qpos
from ..motion.features import feature_names
from ..motion.humanoid import plant_feet
from ..saving import Saved
from ..validation import as_float_array, check_finite
from .config import LibraryConfig
from .tree import Exemplar, Node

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


log = logging.getLogger(__name__)
ROOT = -1


@functools.lru_cache(maxsize=1)
def _fold_pool() -> ThreadPoolExecutor:
    """Threads for the held-out folds' training, one per core (made on first use, kept)."""
    return ThreadPoolExecutor(max_workers=max(1, os.cpu_count() or 1), thread_name_prefix="hhmm-fold")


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


class PrimitiveLibrary:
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
        caches={"_bank", "_exemplar_banks", "_pair_ll", "_pair_ll_limit", "_stack_cache"},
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

    # --------------------------------------------------------------- recognition
    def _frames(self, segment) -> tuple[np.ndarray, bool]:
        frames = getattr(segment, "frames", segment)
        idle = bool(getattr(segment, "idle", False))
        x = as_float_array(
            frames, "segment", ndim=2, expect="(T, K) frames", width=self.n_features,
            unit="features per frame", hint="use the same feature extractor for every segment", copy=False,
        )  # fmt: skip
        check_finite(x, "segment", advice="repair or drop those frames before observing")
        return x, idle

    def observation(self, frames) -> np.ndarray:
        """A segment as the primitive HMMs observe it.

        Parameters
        ----------
        frames : ndarray, shape (T, K)
            Pose features.

        Returns
        -------
        ndarray, shape (T, K) or (T, 2K)
            The pose features, then (with ``direction_scale`` > 0) the
            direction of movement times ``direction_scale``:
            ``v_t / (|v_t| + direction_speed sqrt(K))``, with ``v_t`` the
            central difference over ``velocity_window`` (one-sided at the
            segment's ends).
        """
        x, _ = self._frames(frames)
        return self._augment(x)

    def pose_weights(self, n_columns: int) -> np.ndarray | None:
        """The scale of each pose column in the models (``LibraryConfig.extremity_weight``), shape (K,).

        None where every column keeps its scale: a weight of 1, or frames
        that are not the humanoid's pose features (with or without velocities).
        """
        w = self.config.extremity_weight
        return None if w == 1 or n_columns not in _POSE_NAMES else _extremity_weights(n_columns, w)

    def pose_frames(self, z: np.ndarray) -> np.ndarray:
        """Model-space frames (an exemplar's, a trajectory's), shape (T, >= K), as pose features (T, K)."""
        K = self.n_features or z.shape[1]
        x = z[:, :K]
        w = self.pose_weights(K)
        return x if w is None else x / w

    def _augment(self, x: np.ndarray) -> np.ndarray:
        cfg = self.config
        w = self.pose_weights(x.shape[1])
        if w is not None:
            x = x * w
        if cfg.direction_scale == 0:
            return x
        T, K = x.shape
        if T < 2:
            return np.hstack([x, np.zeros_like(x)])
        span = max(1, int(round(cfg.velocity_window * self.rate / 2)))
        t = np.arange(T)
        a, b = np.maximum(t - span, 0), np.minimum(t + span, T - 1)
        v = (x[b] - x[a]) * (self.rate / (b - a))[:, None]
        norm = np.linalg.norm(v, axis=1, keepdims=True) + cfg.direction_speed * np.sqrt(K)
        return np.hstack([x, v * (cfg.direction_scale / norm)])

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

    def _encode(self, x: np.ndarray, index: int, label: str | None) -> Exemplar:
        cfg = self.config
        m = GaussianHMM(cfg.segment_states, min_covar=cfg.min_covar, n_iter=cfg.n_iter).fit(x)
        return Exemplar(x, m, float(m.log_likelihood_stacked(x, _whole(x))[0]) / len(x), index, label)

    def _under(self, model: GaussianHMM, exemplars: list[Exemplar]) -> np.ndarray:
        """Per-frame log-likelihood of each exemplar under ``model``."""
        if not exemplars:
            return np.zeros(0)
        X, offsets = self._stacked(exemplars)
        return model.log_likelihood_stacked(X, offsets) / np.diff(offsets)

    def _exemplar_scores(self, scorer: Exemplar, scored: list[Exemplar]) -> np.ndarray:
        """Per-frame log-likelihood of each of ``scored`` under ``scorer``'s own model, shape (n,).

        Cached by pair of observation indices: an exemplar's frames and model never
        change, and the same pairs are scored again and again (a cluster that
        forms from a node and merges back, a node's members against its
        children). The numbers are those of :meth:`_under` (each sequence is
        scored on its own, however many are stacked). The cache drops the pairs
        of exemplars no node keeps whenever it has doubled.
        """
        if scorer.index < 0:  # a segment's model made only to recognise it: not kept
            return self._under(scorer.model, scored)
        cache = self.__dict__.setdefault("_pair_ll", {})
        i = scorer.index
        out = np.array([cache.get((i, e.index), np.nan) for e in scored])
        miss = np.flatnonzero(np.isnan(out))
        if len(miss) == len(scored) > 1:
            out[:] = self._under(scorer.model, scored)  # a node's whole list: its stacked frames are cached
        elif len(miss):  # a few new ones: stacked here, not kept (they would push a node's list out)
            X, offsets = stacked([scored[k].frames for k in miss])
            out[miss] = scorer.model.log_likelihood_stacked(X, offsets) / np.diff(offsets)
        if len(miss):
            for k, v in zip(miss, out[miss], strict=True):
                cache[(i, scored[k].index)] = float(v)
            if len(cache) > self.__dict__.get("_pair_ll_limit", 20_000):
                live = {e.index for n in self.nodes_.values() for e in n.exemplars}
                for key in [k for k in cache if k[0] not in live or k[1] not in live]:
                    del cache[key]
                self._pair_ll_limit = max(20_000, 2 * len(cache))
        return out

    def _stacked(self, exemplars: list[Exemplar]) -> tuple[np.ndarray, np.ndarray]:
        """The exemplars' frames one after another, and where each starts; cached per list of exemplars.

        The cache keeps the lists used most recently, two per node (a node's
        contents before and after a change): what the nodes hold now comes back
        at once, and a long stream's old contents do not pile up in memory.
        """
        cache = self.__dict__.setdefault("_stack_cache", OrderedDict())
        key = tuple(map(id, exemplars))
        hit = cache.get(key)
        if hit is None or any(a is not b for a, b in zip(hit[0], exemplars, strict=True)):
            X, offsets = stacked([e.frames for e in exemplars])
            hit = cache[key] = (tuple(exemplars), X, offsets)
            while len(cache) > 2 * len(self.nodes_) + 8:
                cache.popitem(last=False)
        else:
            cache.move_to_end(key)
        return hit[1], hit[2]

    def _distance(self, ex: Exemplar, node: Node, ll_node: float) -> float:
        """Symmetrised distance between a segment's model and a primitive's model.

        Every primitive keeps at least ``min_exemplars`` segments of its own
        (:meth:`_splits`), so both directions can be measured.
        """
        members = self._exemplar_scores(ex, node.exemplars)
        return 0.5 * ((ex.self_ll - ll_node) + float(np.mean(node.member_ll - members)))

    def _descend(self, ex: Exemplar, per_frame: np.ndarray) -> Node:
        """The node a new exemplar belongs to.

        From the root, it enters the child whose subtree holds the nearest
        primitive that has the exemplar within its radius, and goes on from
        there; it stops where no child's subtree does, or where the primitive
        it is in is nearer than any below it. Looking into the
        subtrees (not only at the children) finds a movement that a child
        split off from its parent: the parent, retrained on what it kept,
        no longer covers it.

        The search skips the distance of a primitive whose radius cannot hold
        the exemplar: the distance is half the sum of the exemplar's loss under
        the primitive's model (known from recognition) and the primitive's
        exemplars' loss under the exemplar's model, and that second loss is
        positive (a one-segment model is far narrower than a primitive's; its
        smallest over every search of the CMU trials was +32 nats per frame,
        +0.9 on the paper protocol), so a first half above the radius rules it
        out without scoring the primitive's exemplars.
        """
        node = self.nodes_[ROOT]
        pos = {pid: k for k, pid in enumerate(self.primitives)}
        dist: dict[int, float] = {}

        def near(u: int) -> float:
            if u not in dist:
                dist[u] = self._distance(ex, self.nodes_[u], per_frame[pos[u]])
            return dist[u]

        def within(u: int) -> float | None:
            """u's distance if u may have the exemplar within its radius, else None."""
            if u not in dist and 0.5 * (ex.self_ll - per_frame[pos[u]]) > self.nodes_[u].radius:
                return None
            d = near(u)
            return d if d <= self.nodes_[u].radius else None

        while node.children:
            best: tuple[float, int] | None = None
            for c in node.children:
                stack = [c]
                while stack:
                    u = stack.pop()
                    stack.extend(self.nodes_[u].children)
                    d = within(u)
                    if d is not None and (best is None or d < best[0]):
                        best = (d, c)
            if best is None or (not node.is_root and near(node.id) <= best[0]):
                break  # no child's subtree has it, or this primitive is nearer
            node = self.nodes_[best[1]]
        return node

    def _under_members(self, ex: Exemplar, node: Node) -> np.ndarray:
        """Per-frame log-likelihood of ``ex`` under each of the node's exemplar models, shape (n,)."""
        return np.array([self._exemplar_scores(e, [ex])[0] for e in node.exemplars])

    def _place(self, node: Node, ex: Exemplar, per_frame: np.ndarray) -> None:
        under_members = self._under_members(ex, node)
        members_under = self._exemplar_scores(ex, node.exemplars)
        ll_node = 0.0
        if not node.is_root:
            ll_node = float(per_frame[self.primitives.index(node.id)])
            if ex.label is not None:
                node.labels[ex.label] += 1
        node.add(ex, under_members, members_under, ll_node)
        cap = self.config.max_unknown if node.is_root else self.config.max_exemplars
        while len(node.exemplars) > cap:
            keep = np.ones(len(node.exemplars), dtype=bool)
            keep[0] = False
            node.remove(keep)
        if not node.is_root and node.added_since_training >= self.config.retrain_every:
            self._train(node)

    def _train(self, node: Node) -> None:
        cfg = self.config
        seqs = [e.frames for e in node.exemplars]
        node.model = self._primitive_hmm(seqs).fit(seqs)
        node.member_ll = self._under(node.model, node.exemplars)
        spread = (
            self._held_out(seqs, node.model) if cfg.held_out_folds >= 2 and len(seqs) >= 3 else node.member_ll
        )
        sd = float(np.std(spread, ddof=1)) if len(spread) > 1 else 0.0
        node.accept = float(np.mean(spread)) - cfg.accept_sigmas * max(sd, cfg.accept_floor)
        s = np.array([e.self_ll for e in node.exemplars])
        d = 0.5 * ((s - node.member_ll) + np.mean(node.member_ll[:, None] - node.cross, axis=0))
        node.radius = cfg.radius_scale * float(np.max(d))
        node.added_since_training = 0
        node.version += 1
        self._bank = None

    def _primitive_hmm(self, seqs: list[np.ndarray]) -> PrimitiveModel:
        """An untrained left-right model (``LibraryConfig.model``) for a primitive with exemplars ``seqs``.

        One state per ``state_duration`` seconds of the exemplars' median
        length, between 2 and ``primitive_states``: a state needs several
        frames of every exemplar to estimate its mean and variance, so short
        movements get fewer states. A factorial primitive has that many
        states in each chain.
        """
        cfg = self.config
        frames = float(np.median([len(x) for x in seqs])) / (cfg.state_duration * self.rate)
        n = int(np.clip(round(frames), 2, cfg.primitive_states))
        return PRIMITIVE_MODELS[cfg.model].for_primitive(cfg, n)

    def _held_out(self, seqs: list[np.ndarray], model: PrimitiveModel | None = None) -> np.ndarray:
        """Per-frame log-likelihood of each training segment under a model trained without it.

        ``held_out_folds``-fold cross-validation (every segment held out once):
        a model scores its own training segments far higher than new
        repetitions of the same movement, so an acceptance rule set on
        in-sample scores rejects nearly everything new. With ``held_out =
        "downdate"`` and a Gaussian primitive ``model`` trained on all of
        ``seqs``, each fold's model is ``model`` re-estimated without the fold
        (:meth:`~hhmm_gym.hmm.GaussianHMM.held_out_log_likelihood`, one E-step
        in all); otherwise (``"refit"``) one is trained per fold.

        Returns
        -------
        ndarray, shape (len(seqs),)
        """
        cfg = self.config
        n = len(seqs)
        folds = np.arange(n) % min(cfg.held_out_folds, n)
        lengths = np.array([len(x) for x in seqs])
        if cfg.held_out == "downdate" and isinstance(model, GaussianHMM):
            return model.held_out_log_likelihood(seqs, folds) / lengths

        def fold(f: int) -> tuple[np.ndarray, np.ndarray]:
            train = [x for x, k in zip(seqs, folds, strict=True) if k != f]
            m = self._primitive_hmm(seqs).fit(train)
            idx = np.flatnonzero(folds == f)
            return idx, m.log_likelihood([seqs[i] for i in idx]) / lengths[idx]

        out = np.empty(n)
        # the folds are independent and the compiled Baum-Welch releases the GIL: one thread per core
        for idx, scores in _fold_pool().map(fold, np.unique(folds)):
            out[idx] = scores
        return out

    def _child_distance(self, ex: Exemplar, cid: int) -> float:
        """Mean exemplar-to-exemplar distance from ``ex`` to the exemplars of child ``cid``.

        Like with like: a primitive's model, trained on many segments, is
        broader than any one segment's, so distances to it are not
        comparable with the distances between exemplars a cluster is judged by.
        Cached on the exemplar until the child changes (one entry per child: the
        child as it is now).
        """
        c = self.nodes_[cid]
        key = (cid, c.version, tuple(e.index for e in c.exemplars))
        cache = ex.__dict__.setdefault("_child_cache", {})
        hit = cache.get(cid)
        if hit is None or hit[0] != key:
            mine = self._exemplar_scores(ex, c.exemplars)  # theirs under ex's model
            theirs = self._exemplar_bank(cid, key).log_likelihood(ex.frames) / len(ex.frames)
            selfs = np.array([e.self_ll for e in c.exemplars])
            hit = cache[cid] = (key, float(np.mean(0.5 * ((ex.self_ll - theirs) + (selfs - mine)))))
        return hit[1]

    def _exemplar_bank(self, cid: int, key: tuple) -> ModelBank:
        """The models of child ``cid``'s exemplars as one bank (one call scores a segment under all)."""
        banks = self.__dict__.setdefault("_exemplar_banks", {})
        if banks.get(cid, (None,))[0] != key:
            banks[cid] = (key, ModelBank([e.model for e in self.nodes_[cid].exemplars]))
        return banks[cid][1]

    def _splits(self, D: np.ndarray, inside: np.ndarray) -> bool:
        """Whether a primitive may give the cluster ``inside`` to a new child.

        Only if what it keeps is a movement of its own: at least
        ``min_exemplars`` segments (fewer would be trimming outliers), whose
        mean distance to one another is below ``tightness`` x their mean
        distance to the cluster. Otherwise the cluster is one end of the
        primitive's own variation (its fastest or deepest repetitions), not
        a new primitive (and if it forms anyway, :meth:`_merge_new` may give
        it back to the parent).
        """
        cfg = self.config
        rest = ~inside
        r = int(rest.sum())
        if r < max(2, cfg.min_exemplars):
            return False
        spread = float(D[np.ix_(rest, rest)].sum()) / (r * (r - 1))
        return spread < cfg.tightness * float(D[np.ix_(inside, rest)].mean())

    def _cluster(self, node: Node, index: int) -> int | None:
        """Form a new child of ``node`` from a tight cluster of its exemplars, if there is one."""
        cfg = self.config
        n = len(node.exemplars)
        if n < cfg.min_exemplars:
            return None
        D = node.distances()
        Z = linkage(squareform(D, checks=False), method="average")
        members: list[list[int]] = [[i] for i in range(n)]
        height = [0.0] * n + [float(h) for h in Z[:, 2]]
        composite = [False] * n  # holds two groups far apart for their size
        best = None
        near_child: dict[int, float] = {}

        def nearest_child(i: int) -> float:
            if i not in near_child:
                near_child[i] = min(self._child_distance(node.exemplars[i], c) for c in node.children)
            return near_child[i]

        for a, b, h, size in Z:
            a, b = int(a), int(b)
            members.append(members[a] + members[b])
            # both sides tight for how far apart they are: two movements (or one and an outlier)
            far = max(height[a], height[b]) < cfg.split_ratio * h
            groups = len(members[a]) >= 2 and len(members[b]) >= 2
            composite.append(composite[a] or composite[b] or (groups and far))
            if size < cfg.min_exemplars or composite[-1] or far:
                continue
            inside = np.zeros(n, dtype=bool)
            inside[members[-1]] = True
            if not node.is_root and not self._splits(D, inside):
                continue
            # each member's separation: its mean distance to the rest of the node, or to a child
            idx = np.flatnonzero(inside)
            parts = []
            if (~inside).any():
                parts.append(D[np.ix_(idx, np.flatnonzero(~inside))].mean(axis=1))
            if node.children:
                parts.append(np.array([nearest_child(i) for i in idx]))
            if not parts:
                continue
            seps = np.min(parts, axis=0)
            if h < cfg.tightness * float(np.mean(seps)):
                cand = (int(size), -h, inside)
                if best is None or cand[:2] > best[:2]:
                    best = cand
        if best is None:
            return None
        inside = best[2]
        pid = self.n_primitives
        child = Node(pid, node.id, formed_at=index)
        child.cross = node.cross[np.ix_(inside, inside)]
        child.exemplars = [e for e, k in zip(node.exemplars, inside, strict=True) if k]
        child.member_ll = np.zeros(len(child.exemplars))
        for e in child.exemplars:
            if e.label is not None:
                child.labels[e.label] += 1
        node.remove(~inside)
        self.nodes_[pid] = child
        node.children.append(pid)
        self._train(child)
        if not node.is_root:
            node.labels -= child.labels  # its segments went to the child
            self._train(node)  # the parent is now the primitive of what it kept
        log.info(
            "segment %d formed primitive %s from %d segments (diameter %.3g)",
            index,
            self.name(pid),
            len(child.exemplars),
            -best[1],
        )
        return pid

    def _accepted(self, pid: int, exemplars: list[Exemplar]) -> np.ndarray:
        """Which of ``exemplars`` primitive ``pid`` accepts, shape (len(exemplars),) bool."""
        node = self.nodes_[pid]
        return self._under(node.model, exemplars) >= node.accept

    def _member_spread(self, node: Node) -> np.ndarray:
        """Each exemplar's mean distance to the node's other exemplars, shape (n,)."""
        D = node.distances()
        n = len(D)
        return D.sum(axis=1) / max(n - 1, 1)

    def _between(self, a: Node, b: Node) -> float:
        """Mean exemplar-to-exemplar distance between two primitives' segments (like with like)."""
        return float(np.mean([self._child_distance(e, b.id) for e in a.exemplars]))

    def _merge_new(self, pid: int) -> int | None:
        """Merge the primitive that just formed into an existing one of the same movement.

        Primitives may form from few, loosely similar segments (``min_exemplars``);
        repetitions of the movement that the first one does not yet accept
        then gather at the root and form a second primitive of the same
        movement. The clustering's own rule decides: two groups are two
        movements when each is tighter than ``split_ratio`` x the distance
        between them (:meth:`_cluster`'s composite test), so the new
        primitive is the same movement as an existing one (its parent too:
        the split was then one end of the parent's own variation) when the
        mean distance between their segments is at most ``1 / split_ratio``
        x the larger of their mean inner distances, and they accept each
        other's segments: each at least ``merge_accept / 2`` of the other's,
        and ``merge_accept`` of all of them together (a broad model accepts a
        narrow one's segments, but not the other way round: on real motion
        two exercises can be that near for their spread). Its segments then go to the nearest
        such primitive, which is retrained, and the new id is given back (no
        other id changes).

        Returns
        -------
        int or None
            The primitive it was merged into.
        """
        new = self.nodes_[pid]
        best = self._same_movement(pid, [q for q in self.primitives if q != pid])
        if best is None:
            return None
        q = best[1]
        parent = self.nodes_[new.parent]
        parent.children.remove(pid)
        for c in new.children:  # (a child formed this very step has none, but keep the tree whole)
            self.nodes_[c].parent = q
            self.nodes_[q].children.append(c)
        del self.nodes_[pid]
        self._adopt(self.nodes_[q], new.exemplars)
        self._bank = None
        log.info(
            "the new cluster is primitive %s's movement (distance %.2f x their spread): merged into it",
            self.name(q),
            best[0],
        )
        return q

    def _same_movement(self, pid: int, others: list[int]) -> tuple[float, int] | None:
        """The primitive of ``others`` that is ``pid``'s movement (:meth:`_merge_new`'s rule), or None.

        Returns
        -------
        (ratio, id) or None
            The nearest such primitive and its distance over the spread.
        """
        new = self.nodes_[pid]
        inner_new = float(np.mean(self._member_spread(new)))
        share = self.config.merge_accept
        best: tuple[float, int] | None = None
        for q in others:
            old = self.nodes_[q]
            if len(old.exemplars) < 2:
                continue
            # acceptance first: a few likelihoods, where the distance needs every pair of segments
            a, b = self._accepted(q, new.exemplars), self._accepted(pid, old.exemplars)
            if min(a.mean(), b.mean()) < share / 2 or (a.sum() + b.sum()) / (len(a) + len(b)) < share:
                continue
            between = 0.5 * (self._between(new, old) + self._between(old, new))
            inner = max(inner_new, float(np.mean(self._member_spread(old))))
            ratio = between / max(inner, 1e-12)
            if self.config.split_ratio * ratio <= 1.0 and (best is None or ratio < best[0]):
                best = (ratio, q)
        return best

    def _ancestors(self, pid: int) -> set[int]:
        out, u = set(), self.nodes_[pid].parent
        while u is not None and u != ROOT:
            out.add(u)
            u = self.nodes_[u].parent
        return out

    def _merge_existing(self, pid: int) -> tuple[int, int] | None:
        """Merge a primitive that was just retrained with an existing one of the same movement.

        Two primitives of one movement can both form (the first did not yet
        accept the second's segments) and become alike as they learn. When
        ``pid`` is retrained it is checked against its parent, its children
        and every primitive that is neither its ancestor nor its descendant,
        by :meth:`_merge_new`'s rule; the younger of the two is merged into the older
        (:meth:`merge`).

        Returns
        -------
        (keep, drop) or None
        """
        near = {self.nodes_[pid].parent, *self.nodes_[pid].children}  # a parent and child may merge
        up = self._ancestors(pid)
        others = [
            q
            for q in self.primitives
            if q != pid and (q in near or (q not in up and pid not in self._ancestors(q)))
        ]
        best = self._same_movement(pid, others)
        if best is None:
            return None
        keep, drop = sorted((pid, best[1]))
        self.merge(keep, drop)
        log.info("primitives P%d and P%d are one movement: merged into P%d", keep, drop, keep)
        return keep, drop

    def merge(self, keep: int, drop: int) -> np.ndarray:
        """Merge primitive ``drop`` into ``keep``; every id above ``drop`` becomes one lower.

        ``keep`` takes ``drop``'s segments (retrained) and children. They may
        be parent and child, but not further ancestor and descendant.

        Returns
        -------
        ndarray of int, shape (M,)
            The new id of every old id (``drop`` -> ``keep``'s new id).
        """
        if keep == drop or keep not in self.nodes_ or drop not in self.nodes_ or min(keep, drop) < 0:
            raise ValueError(f"cannot merge primitive {drop} into {keep}; known: {self.primitives}")
        direct = self.nodes_[drop].parent == keep or self.nodes_[keep].parent == drop
        if not direct and (drop in self._ancestors(keep) or keep in self._ancestors(drop)):
            raise ValueError(f"primitives {keep} and {drop} are ancestor and descendant: not merged")
        if self.nodes_[keep].parent == drop:  # the child stays, in its parent's place
            k = self.nodes_[keep]
            up = self.nodes_[self.nodes_[drop].parent]
            self.nodes_[drop].children.remove(keep)
            up.children[up.children.index(drop)] = keep
            up.children.append(drop)  # removed again below
            k.parent = up.id
        k, d = self.nodes_[keep], self.nodes_[drop]
        M = max(self.nodes_) + 1  # ids 0 .. M-1 before
        labels = k.labels + d.labels
        self.nodes_[d.parent].children.remove(drop)
        for c in d.children:
            self.nodes_[c].parent = keep
            k.children.append(c)
        del self.nodes_[drop]
        self._adopt(k, d.exemplars)
        k.labels = labels
        remap = np.array([i if i < drop else i - 1 for i in range(M)])
        remap[drop] = remap[keep]
        nodes: dict[int, Node] = {}
        for nid, node in self.nodes_.items():
            new_id = ROOT if nid == ROOT else int(remap[nid])
            node.id = new_id
            if node.parent is not None and node.parent != ROOT:
                node.parent = int(remap[node.parent])
            node.children = [int(remap[c]) for c in node.children]
            nodes[new_id] = node
            for e in node.exemplars:  # distances cached by child id
                e.__dict__.pop("_child_cache", None)
        self.nodes_ = dict(sorted(nodes.items()))
        self.__dict__.pop("_exemplar_banks", None)
        self._bank = None
        return remap

    def _adopt(self, node: Node, exemplars: list[Exemplar]) -> None:
        """Add ``exemplars`` to ``node`` (cross likelihoods filled in), keep the newest, retrain."""
        for ex in exemplars:
            node.add(ex, self._under_members(ex, node), self._exemplar_scores(ex, node.exemplars), 0.0)
            if ex.label is not None:
                node.labels[ex.label] += 1
        order = np.argsort([e.index for e in node.exemplars], kind="stable")
        if np.any(order != np.arange(len(order))):  # keep observation order: the oldest go first
            node.exemplars = [node.exemplars[i] for i in order]
            node.cross = node.cross[np.ix_(order, order)]
            node.member_ll = node.member_ll[order]
        while len(node.exemplars) > self.config.max_exemplars:
            keep = np.ones(len(node.exemplars), dtype=bool)
            keep[0] = False
            node.remove(keep)
        self._train(node)

    def _rerecognise(self, pid: int) -> list[int]:
        """Give primitive ``pid`` the root's unknown segments it now recognises.

        The root keeps the segments no primitive accepted when they came;
        once a primitive forms (or grows by a merge) some of them are its
        earlier repetitions. Each one that would be recognised as ``pid`` if
        it arrived now (:meth:`_pick`) moves to ``pid`` as an
        exemplar (the primitive is retrained once). One pass: the retrained
        model is not applied again.

        Returns
        -------
        list of int
            The observation indices of the segments taken in.
        """
        root = self.nodes_[ROOT]
        if not root.exemplars or pid not in self.nodes_:
            return []
        X, offsets = self._stacked(root.exemplars)
        per = self._bank_scores(X, offsets)  # (n, M) per frame
        pos = self.primitives.index(pid)
        accept = np.array([self.nodes_[q].accept for q in self.primitives])
        ok = per >= accept[None, :]
        take = ok[:, pos].copy()
        for i in np.flatnonzero(take):  # recognised as pid if it arrived now
            ex = root.exemplars[i]
            take[i] = self._pick(per[i], ok[i], ex.frames, ex) == pos
        room = self.config.max_exemplars - len(self.nodes_[pid].exemplars)
        idx = np.flatnonzero(take)
        if room < len(idx):  # no more than it keeps: the newest (the oldest would go first)
            take[idx[: len(idx) - max(room, 0)]] = False
        if not take.any():
            return []
        moved = root.remove(~take)
        self._adopt(self.nodes_[pid], moved)
        log.info("primitive %s took in %d of the root's unknown segments", self.name(pid), len(moved))
        return [e.index for e in moved]

    def _bank_scores(self, X: np.ndarray, offsets: np.ndarray) -> np.ndarray:
        """Per-frame log-likelihood of stacked segments under every primitive, shape (n, M)."""
        lens = np.diff(offsets)
        out = np.empty((len(lens), self.n_primitives))
        for k, q in enumerate(self.primitives):
            out[:, k] = self.nodes_[q].model.log_likelihood_stacked(X, offsets) / lens
        return out

    # ---------------------------------------------------------------- generation
    def trajectory(self, pid: int, n_frames: int | None = None) -> np.ndarray:
        """The pose-feature path of a primitive: its HMM's smoothed mean trajectory.

        Parameters
        ----------
        pid : int
        n_frames : int, optional
            Default: the mean length of the primitive's exemplars (at least 2).

        Returns
        -------
        ndarray, shape (n_frames, K)
            Pose features (the model's velocity columns, if any, dropped).
        """
        model = self.model(pid)
        if n_frames is None:
            n_frames = max(2, int(round(np.mean([len(e.frames) for e in self.nodes_[pid].exemplars]))))
        return self.pose_frames(model.generate_mean_trajectory(n_frames))

    def generate(self, pid: int, n_frames: int | None = None, duration: float | None = None) -> Motion:
        """A joint-space trajectory that performs a primitive.

        Parameters
        ----------
        pid : int
        n_frames : int, optional
        duration : float, optional
            Seconds (at the library's rate). Default: the mean length of the
            primitive's exemplars.

        Returns
        -------
        Motion
            Through the state means of the primitive's HMM, smoothed
            (:meth:`GaussianHMM.generate_mean_trajectory`), turned into poses
            of the humanoid (starting at the origin, facing the default way,
            feet on the floor kept from sliding: :func:`~hhmm_gym.motion.humanoid.plant_feet`).
        """
        if n_frames is None and duration is not None:
            n_frames = max(2, int(round(duration * self.rate)))
        feats = self.trajectory(pid, n_frames)
        qpos = plant_feet(features_to_qpos(feats))
        name = self.name(pid)
        return Motion(qpos, self.rate, f"primitive:{name}", np.zeros(len(feats), int), [name])
