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

log = logging.getLogger(__name__)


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
        lca = members.pop()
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
