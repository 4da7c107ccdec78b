"""The online Viterbi recursion of Kohlmorgen and Lemm over window states.

At time t the candidate states are the windows s ending at ``t - H .. t``;
the cost of the best path that is in state s at time t is

    c_s(t) = d(s, t) + min(c_s(t-1), o(t-1) + C),    o(t) = min_s c_s(t),

with switching cost C (a new state t enters at ``o(t-1) + C``). A path that
is in state s at time t is therefore the best path at the time ``tau_s`` it
switched into s, followed by s. Writing ``parent(t)`` for the switch time of
the best state at t, those paths form a tree over times, and a boundary is
*settled* once it lies on every live state's path: it is on the chain of
parents from the deepest common ancestor of the ``tau_s`` of the states that
can still stay (cost within C of the best; the others switch onto the best
path at the next step, so their own paths have no future). The delay
between a change and its settlement is what the optimal path needs to
commit; it is measured (``settle_delays``), and never exceeds
``max_pending`` frames: a boundary still unsettled by then is decided by the
best path (a fixed-lag decision, counted in ``forced``).
"""

from __future__ import annotations

import heapq
import logging

import numpy as np

from .. import backend, state_checks
from ..saving import Saved
from .compiled import kernels

log = logging.getLogger(__name__)
_I8 = np.dtype(np.int64)  # `a.dtype is _I8`: the quick test of the compiled path (else the reference)


class _Links:
    """The parent links of a :class:`SwitchViterbi` as an array, for its compiled walks.

    ``links[k - base]`` is ``parent[k]`` for the nodes ``root < k <= t``; the
    array is the dict's twin, written by the same steps. A cache: it is not
    saved with the learner (``_link_array`` is in
    :data:`hhmm_gym.persistence.SKIP`) and is built again from the dict when
    it is missing or out of step with it.

    Attributes
    ----------
    parent : dict
        The dict it mirrors (a step that starts a new dict makes the cache stale).
    links : ndarray of int64, shape (capacity,)
    base, t : int
        The node held at ``links[0]``; the newest node written.
    earliest : int or None
        ``earliest_open()`` at ``t`` for the costs ``cost`` and the root ``root``, if known.
    cost : ndarray or None
    root : int
    scratch : ndarray
        Room for the distances of a step the segmenter takes in one call with the window
        distances (:func:`~hhmm_gym.segmentation.kernels.window_viterbi_step`).
    """

    def __init__(self, parent: dict[int, int], links: np.ndarray, base: int, t: int) -> None:
        self.parent, self.links, self.base, self.t = parent, links, base, t
        self.earliest: int | None = None
        self.cost: np.ndarray | None = None
        self.root = 0
        self.scratch = np.empty(0)  # the distances of a step taken with the window step, never read

    @classmethod
    def of(cls, parent: dict[int, int], root: int, t: int) -> _Links | None:
        """The links of the nodes ``root < k <= t``, or None if ``parent`` does not hold exactly those,
        each with an earlier parent (the compiled walks rely on both; the reference handles the rest).
        """
        if len(parent) != t - root:
            return None
        links = np.empty(max(64, 2 * (t - root + 1)), dtype=np.int64)
        for k in range(root + 1, t + 1):
            p = parent.get(k)
            if type(p) is not int or not -1 <= p < k:
                return None
            links[k - root - 1] = p
        return cls(parent, links, root + 1, t)

    def make_room(self, node: int, root: int) -> None:
        """Room for ``node``: the nodes up to the root are dropped, and the array grows if need be."""
        keep = self.links[root + 1 - self.base : self.t + 1 - self.base]
        size = max(len(self.links), 2 * (node - root + 1))
        self.links = np.empty(size, dtype=np.int64)
        self.links[: len(keep)] = keep
        self.base = root + 1


class SwitchViterbi:
    """Incremental Viterbi over window states with settlement of boundaries.

    Parameters
    ----------
    switch_cost : float
        C.
    horizon : int
        H; the caller passes distances for states ``t - H .. t``.
    max_pending : int
        Frames after which an unsettled boundary is forced (default 10 H).
    """

    # what a learner file holds of it (hhmm_gym.saving)
    _saved = Saved(
        attributes={
            "_cost", "_first", "_parent", "_root", "_tau", "forced", "horizon", "max_pending",
            "settle_delays", "settled", "switch_cost", "t"
        },
        caches={"_link_array"},
        check=state_checks.viterbi_state,
    )  # fmt: skip

    def __init__(self, switch_cost: float, horizon: int, max_pending: int | None = None) -> None:
        self.switch_cost = float(switch_cost)
        self.horizon = horizon
        self.max_pending = 10 * horizon if max_pending is None else max_pending
        self._first = 0  # absolute index of the oldest live state
        self._cost = np.empty(0)  # cost of live states first .. t, normalised to min 0
        self._tau = np.empty(0, dtype=np.int64)  # switch time of each live state
        self._parent: dict[int, int] = {}  # node t -> switch time of the best state at t
        self._root = -1
        self.t = -1
        self.settled: list[int] = []  # window ends at which a new state starts, in order
        self.settle_delays: list[int] = []
        self.forced = 0

    def step(self, first: int, d: np.ndarray) -> list[int]:
        """Advance one time step.

        Parameters
        ----------
        first : int
            Oldest live state.
        d : ndarray, shape (t - first + 1,)
            Distances ``d(s, t)`` for ``s = first .. t``.

        Returns
        -------
        list of int
            Newly settled state starts (window-end times), in increasing order.
        """
        t = first + len(d) - 1
        if self.t >= 0 and backend.compiled():
            new = self._step_compiled(first, d, t)
            if new is not None:
                return new
        return self._step_reference(first, d, t)

    def _step_reference(self, first: int, d: np.ndarray, t: int) -> list[int]:
        """:meth:`step` in numpy and Python: the reference of :func:`~.kernels.viterbi_step`."""
        if self.t < 0:
            self._root = t - 1
            self._first = t
            self._cost = np.zeros(1)
            self._tau = np.array([t - 1])
            self._parent = {}
        else:
            if t != self.t + 1:
                raise ValueError(f"expected time {self.t + 1}, got {t}")
            drop = first - self._first
            cost, tau = self._cost[drop:], self._tau[drop:]
            switch = self.switch_cost < cost  # o(t-1) = 0 after normalisation; ties stay
            cost = np.where(switch, self.switch_cost, cost)
            tau = np.where(switch, t - 1, tau)
            self._cost = np.append(cost, self.switch_cost) + d
            self._tau = np.append(tau, t - 1)
            self._first = first
        self.t = t
        b = int(np.argmin(self._cost))
        self._cost -= self._cost[b]
        self._parent[t] = int(self._tau[b])
        return self._settle()

    def _step_compiled(self, first: int, d: np.ndarray, t: int) -> list[int] | None:
        """:meth:`step` by :func:`~.kernels.viterbi_step`; None (nothing changed) where the inputs
        are not what it handles, for the reference to handle (or refuse) as it always has."""
        if type(d) is not np.ndarray:
            return None
        ready = self._compiled_inputs(first, len(d), t)
        if ready is None:
            return None
        drop, links, c_new, t_new = ready
        parent, lca, earliest = kernels().viterbi_step(
            self._cost,
            self._tau,
            drop,
            d,
            self.switch_cost,
            t,
            links.links,
            links.base,
            self._root,
            c_new,
            t_new,
        )
        return self._compiled_result(first, t, links, c_new, t_new, parent, lca, earliest)

    def _compiled_inputs(
        self, first: int, n: int, t: int
    ) -> tuple[int, _Links, np.ndarray, np.ndarray] | None:
        """What the compiled step to time ``t`` over ``n`` live states from ``first`` takes besides the
        state: ``(drop, links, cost, tau)``, the last two to be written; None where the reference
        must take the step (the first one, or a state the kernel's unchecked indexing cannot take)."""
        drop = first - self._first
        cost, tau = self._cost, self._tau
        if (
            self.t < 0
            or t != self.t + 1
            or drop < 0
            or len(tau) != len(cost)
            or len(cost) - drop + 1 != n
            or tau.dtype is not _I8
        ):
            return None
        links = self.__dict__.get("_link_array")  # the parent links as an array (a cache)
        if links is None or links.parent is not self._parent or links.t != self.t:
            links = self._link_array = _Links.of(self._parent, self._root, self.t)
            if links is None:
                return None
        if t - links.base >= len(links.links):
            links.make_room(t, self._root)
        return drop, links, np.empty(n), np.empty(n, _I8)

    def _compiled_result(
        self,
        first: int,
        t: int,
        links: _Links,
        c_new: np.ndarray,
        t_new: np.ndarray,
        parent: int,
        lca: int,
        earliest: int,
    ) -> list[int]:
        """Take the compiled step's results into the state; the boundaries it settles."""
        self._cost, self._tau, self._first, self.t = c_new, t_new, first, t
        self._parent[t] = parent
        links.t, links.earliest = t, None
        if lca == -2:  # a path that leaves the nodes kept: the reference walk says what happens
            return self._settle()
        if lca == self._root and t - lca <= self.max_pending:  # nothing settles: the common case
            links.earliest, links.cost, links.root = earliest, c_new, lca
            return []
        return self._settle_at(lca)

    def _chain(self, node: int) -> list[int]:
        out = []
        while node != self._root:
            out.append(node)
            node = self._parent[node]
        return out[::-1]

    def _commit(self, node: int, forced: bool) -> list[int]:
        new = [n + 1 for n in self._chain(node)]
        for n in new:
            self.settle_delays.append(self.t - n)
        self.settled.extend(new)
        self._root = node
        for key in [k for k in self._parent if k <= node]:
            del self._parent[key]
        if forced:
            # States whose path disagrees with the committed prefix leave the race; they may
            # re-enter by switching, which puts the committed prefix under them.
            ok = np.array([self._descends(int(x), node) for x in self._tau])
            self._cost = np.where(ok, self._cost, np.inf)
            if not np.isfinite(self._cost).any():  # cannot happen: the best state agrees
                self._cost[:] = 0.0
        return new

    def _descends(self, node: int, ancestor: int) -> bool:
        while node > ancestor:
            node = self._parent[node]
        return node == ancestor

    def _leaves(self) -> set[int]:
        """Switch times of the states that can still stay (cost within C of the best)."""
        return set(self._tau[self._cost <= self.switch_cost].tolist())

    def _settle(self) -> list[int]:
        # A state whose cost exceeds C switches at the next step, onto the best path: its
        # own path has no future, so only states within C of the best constrain what is settled.
        leaves = self._leaves()
        heap = [-x for x in leaves]
        heapq.heapify(heap)
        members = set(leaves)
        while len(members) > 1:
            m = -heapq.heappop(heap)
            members.discard(m)
            p = self._parent[m] if m != self._root else self._root
            if p not in members:
                members.add(p)
                heapq.heappush(heap, -p)
        return self._settle_at(members.pop())

    def _settle_at(self, lca: int) -> list[int]:
        """Commit the paths' common prefix up to ``lca``, then force a boundary pending too long."""
        new = self._commit(lca, forced=False) if lca != self._root else []
        oldest = self._root
        if self.t - oldest > self.max_pending:
            best = int(self._tau[int(np.argmin(self._cost))])
            chain = self._chain(best)
            old = [n for n in chain if self.t - n >= self.horizon]
            if old:
                self.forced += 1
                log.debug("forcing boundaries %s at t=%d", old, self.t)
                new = new + self._commit(old[-1], forced=True)
        return new

    def earliest_open(self) -> int:
        """The earliest node at which a boundary can still be settled (every earlier one is known).

        Each path that can still continue has its first unsettled switch
        somewhere on its chain after the root; any path yet to come branches
        off one of them or switches from now on.
        """
        if self.t < 0:
            return 0
        links = self.__dict__.get("_link_array")
        if links is not None and links.parent is self._parent and links.t == self.t:
            if links.earliest is not None and links.cost is self._cost and links.root == self._root:
                return links.earliest  # found by the step's own walk
            if backend.compiled() and self._tau.dtype is _I8 and len(self._tau) == len(self._cost):
                out = kernels().viterbi_earliest(
                    self._cost, self._tau, self.switch_cost, links.links, links.base, self._root, self.t
                )
                if out != -2:
                    return out
        out = self.t - 1
        root, parent = self._root, self._parent
        seen: set[int] = set()  # chains merge: walk each node once
        for leaf in self._leaves():
            node = leaf
            while node > root and node not in seen:
                p = parent.get(node, root)
                if p <= root:
                    out = min(out, node)
                    break
                seen.add(node)
                node = p
        return out

    def finish(self) -> list[int]:
        """Settle the rest along the best path at the end of the stream."""
        if self.t < 0:
            return []
        best = int(self._tau[int(np.argmin(self._cost))])
        return self._commit(best, forced=False) if best != self._root else []


def switch_viterbi_offline(band: np.ndarray, switch_cost: float) -> list[int]:
    """The textbook Viterbi over window states with backtracking, for a whole array.

    Parameters
    ----------
    band : ndarray, shape (T, H + 1)
        ``band[t, k] = d(t - k, t)``, NaN for invalid states (from
        :func:`~hhmm_gym.segmentation.windows.window_distance_band`).
    switch_cost : float

    Returns
    -------
    list of int
        Window-end times at which the optimal state sequence changes.
    """
    T, H1 = band.shape
    H = H1 - 1
    valid = np.where(~np.isnan(band[:, 0]))[0]
    if len(valid) == 0:
        return []
    t0 = int(valid[0])
    n = T - t0
    cost = np.full(n, np.inf)  # indexed by state s - t0
    stay = np.zeros((n, H + 1), dtype=bool)  # stay[t, k]: state t - k at t came from itself
    best = np.zeros(n, dtype=np.int64)
    cost[0] = 0.0
    best[0] = 0
    for i in range(1, n):
        lo = max(0, i - H)
        c_prev = cost[lo:i]
        o = cost[best[i - 1]]
        keep = c_prev - o <= switch_cost
        new = np.where(keep, c_prev, o + switch_cost)
        ks = i - np.arange(lo, i)
        stay[i, ks] = keep
        d = band[t0 + i, ks]
        cost[lo:i] = new + d
        cost[:lo] = np.inf
        cost[i] = o + switch_cost
        best[i] = lo + int(np.argmin(cost[lo : i + 1]))
        cost[lo : i + 1] -= cost[best[i]]
    s = int(best[n - 1])
    states = np.empty(n, dtype=np.int64)
    for i in range(n - 1, -1, -1):
        states[i] = s
        if i > 0 and not (i - s <= H and s < i and stay[i, i - s]):
            s = int(best[i - 1])
    return [int(t0 + i) for i in range(1, n) if states[i] != states[i - 1]]
