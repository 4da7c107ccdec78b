"""Growing the tree: a segment's own HMM, the search from the root, placement, training, clustering.

A placed segment is kept at the node it reached; a primitive is trained with its held-out
acceptance threshold; a node's exemplars are clustered by average linkage into a new child.

A part of :class:`~hhmm_gym.primitives.PrimitiveLibrary`, which combines one class per job;
the methods read and change the library's tree, settings and caches.

Above the usual 400 lines: the search, placement, training and clustering are the four steps
of one segment's way into the tree, each reading what the step before left at the node.
"""

from __future__ import annotations

from collections import OrderedDict
from collections.abc import Callable
from typing import Any

import numpy as np
from scipy.cluster.hierarchy import linkage
from scipy.spatial.distance import squareform

from ..hmm import GaussianHMM, ModelBank
from ..hmm.base import PRIMITIVE_MODELS
from ..hmm.validation import stacked
from .common import ROOT, PrimitiveModel, _whole, log
from .tree import Exemplar, Node


class _Growth:
    """The growth part of :class:`~hhmm_gym.primitives.PrimitiveLibrary`."""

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

    def _kept(self, name: str, members: tuple, make: Callable[[], Any]) -> Any:
        """``make()``, kept in the cache ``name`` for the objects ``members`` (a list of exemplars).

        The cache keeps the lists used most recently, two per node (a node's
        contents before and after a change): what the nodes hold now comes back
        at once, and a long stream's old contents do not pile up in memory. An
        entry is used only for the very objects it was made for.
        """
        cache = self.__dict__.setdefault(name, OrderedDict())
        key = tuple(map(id, members))
        hit = cache.get(key)
        if hit is None or any(a is not b for a, b in zip(hit[0], members, strict=True)):
            hit = cache[key] = (members, make())
            while len(cache) > 2 * len(self.nodes_) + 8:
                cache.popitem(last=False)
        else:
            cache.move_to_end(key)
        return hit[1]

    def _stacked(self, exemplars: list[Exemplar]) -> tuple[np.ndarray, np.ndarray]:
        """The exemplars' frames one after another, and where each starts; cached per list of
        exemplars (:meth:`_kept`)."""
        return self._kept("_stack_cache", tuple(exemplars), lambda: stacked([e.frames for e in exemplars]))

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
        node.model, held_out = self._trained(node.exemplars)
        node.member_ll = self._under(node.model, node.exemplars)
        spread = node.member_ll if held_out is None else held_out
        sd = float(np.std(spread, ddof=1)) if len(spread) > 1 else 0.0
        node.accept = float(np.mean(spread)) - cfg.accept_sigmas * max(sd, cfg.accept_floor)
        s = np.array([e.self_ll for e in node.exemplars])
        d = 0.5 * ((s - node.member_ll) + np.mean(node.member_ll[:, None] - node.cross, axis=0))
        node.radius = cfg.radius_scale * float(np.max(d))
        node.added_since_training = 0
        node.version += 1
        self._bank = None

    def _trained(self, exemplars: list[Exemplar]) -> tuple[PrimitiveModel, np.ndarray | None]:
        """A primitive model trained on ``exemplars`` and their held-out scores (None: too few
        segments or folds for them); cached by the list of exemplars.

        Training is a function of the exemplars' frames alone (Baum-Welch from the even split,
        the folds by position), so a list trained before gives the same model again. That
        happens whenever a cluster forms from a primitive and :meth:`_merge_new` gives it back:
        the primitive is then retrained on the very list it had (on the CMU trials 26 of 115
        trainings, on a 10-minute Markov stream 113 of 549). Kept as :meth:`_kept` keeps them,
        with the settings among the objects it is for.
        """
        cfg = self.config

        def train() -> tuple[PrimitiveModel, np.ndarray | None]:
            seqs = [e.frames for e in exemplars]
            model = self._primitive_hmm(seqs).fit(seqs)
            held_out = self._held_out(seqs, model) if cfg.held_out_folds >= 2 and len(seqs) >= 3 else None
            return model, held_out

        return self._kept("_train_cache", (cfg, *exemplars), train)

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

    def held_out_scores(self, frames: list[np.ndarray]) -> np.ndarray:
        """Per-frame log-likelihood of each segment's observation (``exemplar.frames``) under a
        primitive model trained on the others, as the acceptance thresholds are set, shape (S,)."""
        return self._held_out(frames)

    def _held_out(self, seqs: list[np.ndarray], model: PrimitiveModel | None = None) -> np.ndarray:
        """Per-frame log-likelihood of each training segment under a model trained without it.

        ``held_out_folds``-fold cross-validation (every segment held out once):
        a model scores its own training segments far higher than new
        repetitions of the same movement, so an acceptance rule set on
        in-sample scores rejects nearly everything new. With ``held_out =
        "downdate"`` and a Gaussian primitive ``model`` trained on all of
        ``seqs``, each fold's model is ``model`` re-estimated without the fold
        (:meth:`~hhmm_gym.hmm.GaussianHMM.held_out_log_likelihood`, one E-step
        in all); otherwise (``"refit"``) one is trained per fold
        (:meth:`~hhmm_gym.hmm.BaseHMM.cross_validated_log_likelihood`; a
        Gaussian primitive's all in one compiled call on the compiled backend,
        the same numbers as fitting them one by one).

        The folds are trained one after another. In Python threads (the
        compiled Baum-Welch releases the GIL) they were slower on 2 cores: a
        fit takes about a millisecond, much of it Python that holds the GIL,
        and the threads took 10-20% more time on the CMU trials and a third
        more CPU. numba's ``prange`` over the folds of the one compiled call
        was not faster either (CMU trials, three alternating runs of seven).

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
        return self._primitive_hmm(seqs).cross_validated_log_likelihood(seqs, folds) / lengths

    def _child_key(self, cid: int) -> tuple:
        """What :meth:`_child_distance`'s cache is keyed by: child ``cid`` as it is now."""
        c = self.nodes_[cid]
        return (cid, c.version, tuple(e.index for e in c.exemplars))

    def _child_distance(self, ex: Exemplar, cid: int, key: tuple | None = None) -> float:
        """Mean exemplar-to-exemplar distance from ``ex`` to the exemplars of child ``cid``.

        Like with like: a primitive's model, trained on many segments, is
        broader than any one segment's, so distances to it are not
        comparable with the distances between exemplars a cluster is judged by.
        Cached on the exemplar until the child changes (one entry per child: the
        child as it is now). ``key``: :meth:`_child_key` of ``cid``, from a caller
        that asks about one unchanged child for many exemplars (building it is
        most of a cached call's cost: at 200 primitives, 70% of an ``observe``).
        """
        c = self.nodes_[cid]
        if key is None:
            key = self._child_key(cid)
        cache = ex.__dict__.setdefault("_child_cache", {})
        hit = cache.get(cid)
        if hit is None or hit[0] != key:
            mine = self._exemplar_scores(ex, c.exemplars)  # theirs under ex's model
            theirs = self._exemplar_bank(cid, key).log_likelihood(ex.frames) / len(ex.frames)
            selfs = np.array([e.self_ll for e in c.exemplars])
            hit = cache[cid] = (key, float(np.mean(0.5 * ((ex.self_ll - theirs) + (selfs - mine)))))
        return hit[1]

    def _child_stamps(self, keys: dict[int, tuple]) -> np.ndarray:
        """A number per child (in the order of ``keys``) that changes exactly when its
        :meth:`_child_key` does: what :meth:`_child_row` compares, shape (C,)."""
        known = self.__dict__.setdefault("_stamps", {})  # child id -> (key, stamp); a cache
        out = np.empty(len(keys), dtype=np.int64)
        for j, (cid, key) in enumerate(keys.items()):
            hit = known.get(cid)
            if hit is None or hit[0] != key:
                self._stamp_count = self.__dict__.get("_stamp_count", 0) + 1
                hit = known[cid] = (key, self._stamp_count)
            out[j] = hit[1]
        return out

    def _child_row(self, ex: Exemplar, keys: dict[int, tuple], stamps: np.ndarray) -> tuple[np.ndarray, ...]:
        """``ex``'s distances to the children of ``keys`` (in their order), kept on the exemplar.

        A distance counts as known once it is asked for (:meth:`_fill_row`), until the child's
        stamp (:meth:`_child_stamps`) changes. The order to ask them in: children formed since
        ``ex`` was recognised, then the primitives that scored it highest (``ex._likely``, from
        :meth:`observe`), then the others; the nearest child is nearly always among the first few.

        Returns
        -------
        distances : ndarray, shape (C,)
        order : ndarray of int, shape (C,)
        known : ndarray of bool, shape (C,)
        """
        children = tuple(keys)
        near = ex.__dict__.get("_near_cache")
        if near is None or near[0] != children:
            top, formed = ex.__dict__.get("_likely", ((), 0))  # ids from `formed` on are newer than ex
            rank = {pid: r for r, pid in enumerate(top)}
            first = [j for j, c in enumerate(children) if c >= formed]
            likely = sorted((j for j, c in enumerate(children) if c in rank), key=lambda j: rank[children[j]])
            taken = set(first) | set(likely)
            order = np.array(
                first + likely + [j for j in range(len(children)) if j not in taken], dtype=np.intp
            )
            C = len(children)
            near = ex._near_cache = (children, stamps.copy(), np.zeros(C), order, np.zeros(C, dtype=bool))
        _, seen, d, order, known = near
        changed = seen != stamps
        if changed.any():
            known[changed] = False
            seen[changed] = stamps[changed]
        return d, order, known

    def _fill_row(self, ex: Exemplar, keys: dict[int, tuple], row: tuple, until: float) -> None:
        """Ask ``ex``'s unknown distances in ``row`` (:meth:`_child_row`) in its order, until one
        is at most ``until`` or none is left unknown (``until=-inf``: all of them)."""
        children = tuple(keys)
        d, order, known = row
        for j in order:
            if not known[j]:
                c = children[j]
                d[j] = self._child_distance(ex, c, keys[c])
                known[j] = True
                if d[j] <= until:
                    return

    def _separated(self, idx: np.ndarray, rest: np.ndarray | None, h: float, rows: _Rows) -> bool:
        """Whether ``h < tightness x`` the cluster's mean separation, asking no more child distances
        than the answer needs.

        A member's separation is the smaller of its mean distance to the rest of the node
        (``rest``, shape (len(idx),), or None) and its distance to the nearest child. The known
        distances of a member bound it from above, so a cluster that fails the test on them fails
        it on all (the mean of smaller numbers is not larger, in floating point too); while it
        passes, more are asked, the nearest-looking first (:meth:`_child_row`), and it is passed
        only on every distance. So the answer is the one all distances give, and a cluster near a
        child (the usual failure at the root) costs a distance or two per member, not one per
        child. ``idx``: the members (indices into the node's exemplars); ``rows``: the node's
        rows in this clustering.
        """
        limit = self.config.tightness
        rows.prepare(idx)
        while True:
            near = rows.bound[idx]
            seps = near if rest is None else np.minimum(rest, near)
            if not h < limit * float(np.mean(seps)):
                return False
            unknown = np.flatnonzero(rows.open[idx])
            if not len(unknown):
                return True
            k = int(unknown[0])
            # a distance at most this would make the cluster fail (checked again above)
            until = h / limit * len(seps) - (float(seps.sum()) - seps[k])
            rows.fill(int(idx[k]), until)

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
        rows = _Rows(self, node)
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
            rest = D[np.ix_(idx, np.flatnonzero(~inside))].mean(axis=1) if (~inside).any() else None
            if node.children:
                apart = self._separated(idx, rest, float(h), rows)
            elif rest is not None:
                apart = h < cfg.tightness * float(np.mean(rest))
            else:
                continue
            if apart:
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


class _Rows:
    """The child-distance rows (:meth:`_Growth._child_row`) of one node's exemplars during one
    clustering, in which the node's children do not change.

    ``bound[i]``: the smallest distance of exemplar ``i`` known so far, an upper bound of its
    distance to the nearest child (NaN if one is NaN: the cluster then fails, as it did when every
    distance was asked); ``open[i]``: whether some are not known yet.
    """

    def __init__(self, lib: _Growth, node: Node) -> None:
        self.lib, self.node = lib, node
        self.keys: dict[int, tuple] = {}  # the children's cache keys and stamps, made when first needed
        self.stamps = np.zeros(0, dtype=np.int64)
        self.rows: dict[int, tuple] = {}
        n = len(node.exemplars)
        self.bound = np.full(n, np.inf)
        self.open = np.ones(n, dtype=bool)
        self.ready = np.zeros(n, dtype=bool)  # has its row

    def prepare(self, idx: np.ndarray) -> None:
        """Make sure each of ``idx`` has a row with at least one distance known (so a bound)."""
        if not self.keys:
            self.keys = {c: self.lib._child_key(c) for c in self.node.children}
            self.stamps = self.lib._child_stamps(self.keys)
        for i in idx[~self.ready[idx]]:
            self.ready[i] = True
            self.rows[i] = row = self.lib._child_row(self.node.exemplars[i], self.keys, self.stamps)
            if row[2].any():
                self._update(int(i))
            else:
                self.fill(int(i), np.inf)

    def fill(self, i: int, until: float) -> None:
        """Ask exemplar ``i``'s distances until one is at most ``until`` (:meth:`_Growth._fill_row`)."""
        self.lib._fill_row(self.node.exemplars[i], self.keys, self.rows[i], until)
        self._update(i)

    def _update(self, i: int) -> None:
        d, _, known = self.rows[i]
        self.bound[i] = d[known].min()
        self.open[i] = not known.all()
