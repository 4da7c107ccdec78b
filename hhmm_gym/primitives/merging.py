"""One primitive per movement: the same-movement test, merging two primitives, re-recognition.

A new primitive is tested against the others (the symmetric model distance), two primitives
of one movement are merged, and a merged primitive's segments are recognised again.

A part of :class:`~hhmm_gym.primitives.PrimitiveLibrary`, which combines one class per job;
the methods read and change the library's tree, settings and caches.
"""

from __future__ import annotations

import numpy as np

from ..hmm.validation import stacked
from .common import ROOT, log
from .tree import Exemplar, Node


class _Merging:
    """The merging part of :class:`~hhmm_gym.primitives.PrimitiveLibrary`."""

    def _between(self, a: Node, b: Node) -> float:
        """Mean exemplar-to-exemplar distance between two primitives' segments (like with like)."""
        key = self._child_key(b.id)
        return float(np.mean([self._child_distance(e, b.id, key) for e in a.exemplars]))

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
                e.__dict__.pop("_near_cache", None)
                if "_likely" in e.__dict__:  # the ids it names, renumbered
                    top, formed = e._likely
                    e._likely = (tuple(int(remap[p]) for p in top if p < M), formed - (drop < formed))
        self.nodes_ = dict(sorted(nodes.items()))
        self.__dict__.pop("_exemplar_banks", None)
        self.__dict__.pop("_stamps", None)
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
        # only a segment that pid accepts can go to it: the others need no other primitive's score
        take = self._accepted(pid, root.exemplars)
        if not take.any():
            return []
        candidates = np.flatnonzero(take)
        X, offsets = stacked([root.exemplars[i].frames for i in candidates])
        per = self._bank_scores(X, offsets)  # (n, M) per frame
        pos = self.primitives.index(pid)
        accept = np.array([self.nodes_[q].accept for q in self.primitives])
        ok = per >= accept[None, :]
        for r, i in enumerate(candidates):  # recognised as pid if it arrived now
            ex = root.exemplars[i]
            take[i] = bool(ok[r, pos]) and self._pick(per[r], ok[r], ex.frames, ex) == pos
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
