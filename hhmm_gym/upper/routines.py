"""Whole routines: bouts of one exercise, and changes between exercises, as the demonstrator did them.

A first-order upper HMM over primitives has no notion of an exercise or of
how long a person keeps at one: its walks either stay in a pair of
primitives forever (the paper protocol: a pair's return is followed by the
same exercise in 83-100% of cases) or wander between exercises at every
step. A routine has two levels:

- **Exercises** are groups of primitives that follow one another: the
  connected components of the graph linking primitives a and b when
  ``S_ab = C_ab + C_ba`` (C the observed bigram counts) is both
  ``>= link * sqrt(n_a n_b)`` (n the occurrences) and ``>= relative`` times the
  strongest link of a or of b, whichever is weaker. The half-cycles of a
  jumping jack follow each other every repetition and are linked; two
  exercises meet once per change and are not, even when every change
  goes from the same primitive to the same one.
- **Bouts.** The watched stream of recognised segments is cut where the
  exercise changes (an idle span or unknown segment between two segments of
  one exercise does not end its bout). Each exercise keeps its observed bout
  lengths (primitives per bout) and first primitives; the order of bouts
  gives the exercise-to-exercise changes and the first exercise.

A routine is drawn as a semi-Markov walk: an exercise (the first one from
the observed bout frequencies, later ones from the observed changes, add-half
smoothed over the other exercises), a bout length drawn from that
exercise's observed ones, its first primitive from the observed first
primitives, then the upper HMM's transitions restricted to the exercise's
primitives, and so on until the routine is long enough.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np

#: Link strength (bigram counts over the geometric mean of occurrences) at which primitives share an exercise.
LINK = 0.2
#: ... and the share of the weaker one's strongest link it must reach.
RELATIVE = 0.25


def exercise_groups(
    runs: Sequence[Sequence[int]], n_states: int, link: float = LINK, relative: float = RELATIVE
) -> list[list[int]]:
    """Primitives grouped into exercises by how often they follow each other.

    Parameters
    ----------
    runs : list of list of int
        Observed primitive runs (ids ``0 .. n_states - 1``).
    n_states : int
    link : float
        Threshold on ``(C_ab + C_ba) / sqrt(n_a n_b)``.
    relative : float
        Threshold on ``S_ab / min(max_c S_ac, max_c S_bc)`` (``S = C + C^T``, the diagonal left out).

    Returns
    -------
    list of list of int
        Groups covering every primitive (one never seen is a group of its own), sorted by first id.
    """
    C = np.zeros((n_states, n_states))
    occ = np.zeros(n_states)
    for r in runs:
        r = [int(i) for i in r]
        for i in r:
            occ[i] += 1
        for a, b in zip(r[:-1], r[1:], strict=False):
            C[a, b] += 1
    S = C + C.T
    np.fill_diagonal(S, 0.0)
    strength = S / np.sqrt(np.maximum(np.outer(occ, occ), 1.0))
    best = S.max(axis=1)
    share = S / np.maximum(np.minimum(best[:, None], best[None, :]), 1e-12)
    parent = list(range(n_states))

    def root(i: int) -> int:
        while parent[i] != i:
            parent[i] = parent[parent[i]]
            i = parent[i]
        return i

    for a in range(n_states):
        for b in range(a + 1, n_states):
            if strength[a, b] >= link and share[a, b] >= relative:
                parent[root(a)] = root(b)
    groups: dict[int, list[int]] = {}
    for i in range(n_states):
        groups.setdefault(root(i), []).append(i)
    return sorted(groups.values(), key=lambda g: g[0])


def runs_of(ids: Sequence[int | None]) -> list[list[int]]:
    """Runs of consecutive recognised ids (None ends a run)."""
    runs: list[list[int]] = []
    cur: list[int] = []
    for i in ids:
        if i is None:
            if cur:
                runs.append(cur)
            cur = []
        else:
            cur.append(int(i))
    if cur:
        runs.append(cur)
    return runs


def bouts_of(ids: Sequence[int | None], group_of: np.ndarray) -> list[tuple[int, list[int]]]:
    """(exercise, its primitives) for each bout of a stream of recognised segments (None: idle or unknown)."""
    bouts: list[tuple[int, list[int]]] = []
    for i in ids:
        if i is None:
            continue
        g = int(group_of[int(i)])
        if bouts and bouts[-1][0] == g:
            bouts[-1][1].append(int(i))
        else:
            bouts.append((g, [int(i)]))
    return bouts


@dataclass
class RoutineModel:
    """Exercises, their bout lengths and first primitives, and the changes between them.

    Attributes
    ----------
    groups : list of list of int
        Each exercise's primitives.
    transmat : ndarray, shape (N, N)
        The primitive transitions within a bout (the upper HMM's), restricted to an exercise when walked.
    bout_lengths : list of list of int
        Observed primitives per bout, per exercise (empty: never seen as a bout).
    first : ndarray, shape (G, N)
        Each exercise's distribution of first primitives.
    start : ndarray, shape (G,)
        The first exercise's distribution (zero for an exercise never watched as a bout).
    changes : ndarray, shape (G, G)
        Exercise-to-exercise change probabilities, add-half smoothed over the other exercises
        watched as a bout (zero diagonal where another exists).
    names : list of str
        Each exercise's name: its primitives' labels, most common first, joined by "+"
        (``"AR+AL"``), or ``"E<k>"`` when they have none.
    """

    groups: list[list[int]]
    transmat: np.ndarray
    bout_lengths: list[list[int]]
    first: np.ndarray
    start: np.ndarray
    changes: np.ndarray
    names: list[str] = field(default_factory=list)

    @property
    def n_states(self) -> int:
        return int(self.transmat.shape[0])

    @property
    def group_of(self) -> np.ndarray:
        out = np.zeros(self.n_states, dtype=int)
        for g, members in enumerate(self.groups):
            out[members] = g
        return out

    @classmethod
    def fit(
        cls,
        stream: Sequence[int | None],
        transmat: np.ndarray,
        labels: Sequence[str | None] | None = None,
        link: float = LINK,
    ) -> RoutineModel:
        """Learn the routine structure from a watched stream of recognised segments.

        Parameters
        ----------
        stream : list of int or None
            Each watched segment's primitive, in order (None: idle, skipped or unknown).
        transmat : ndarray, shape (N, N)
            Primitive transitions (the upper HMM's; a row it never trained is walked as it stands).
        labels : list of str or None, optional
            Each primitive's label, to name the exercises (they play no part in the grouping).
        link : float
            See :func:`exercise_groups`.
        """
        A = np.asarray(transmat, dtype=float)
        N = A.shape[0]
        if A.ndim != 2 or A.shape != (N, N) or N == 0:
            raise ValueError(f"transmat must be a square (N, N) matrix with N >= 1, got {A.shape}")
        for i in stream:
            if i is not None and not 0 <= int(i) < N:
                raise ValueError(f"primitive {i} is not one of the {N} states")
        runs = runs_of(stream)
        if not runs:
            raise ValueError("no recognised segment: a routine needs at least one bout to learn from")
        groups = exercise_groups(runs, N, link)
        group_of = np.zeros(N, dtype=int)
        for g, members in enumerate(groups):
            group_of[members] = g
        G = len(groups)
        bouts = bouts_of(stream, group_of)
        lengths: list[list[int]] = [[] for _ in range(G)]
        first = np.zeros((G, N))
        for g, ids in bouts:
            lengths[g].append(len(ids))
            first[g, ids[0]] += 1
        for g, members in enumerate(groups):
            if first[g].sum() == 0:
                first[g, members] = 1.0
        first /= first.sum(axis=1, keepdims=True)
        seen = np.array([len(x) > 0 for x in lengths])  # exercises watched as a bout
        start = np.bincount([g for g, _ in bouts], minlength=G).astype(float) + 0.5 * seen
        change = np.zeros((G, G))
        for (g, _), (h, _) in zip(bouts[:-1], bouts[1:], strict=False):
            change[g, h] += 1
        change += 0.5 * (seen[None, :] & ~np.eye(G, dtype=bool))  # add-half over the other watched ones
        for g in np.flatnonzero(change.sum(axis=1) == 0):  # nowhere else to go: the watched exercises
            change[g] = seen if seen.sum() > 1 or not seen[g] else np.eye(G)[g]
        names = []
        for k, members in enumerate(groups):
            labs = [labels[m] for m in members if labels is not None and labels[m]]
            distinct = sorted(dict.fromkeys(labs), key=lambda lab: -labs.count(lab))  # ties: first seen
            names.append("+".join(distinct) if distinct else f"E{k}")
        return cls(
            groups, A, lengths, first, start / start.sum(), change / change.sum(1, keepdims=True), names
        )

    # -------------------------------------------------------------------- use
    def _bout(self, g: int, rng: np.random.Generator, first: int | None, prev: int | None) -> list[int]:
        """One bout of exercise ``g``: its first primitive given, drawn from its first ones, or, when
        the exercise goes on from ``prev`` (an exercise with nowhere else to go), the walk's next."""
        lens = self.bout_lengths[g]
        n = int(rng.choice(lens)) if lens else max(1, len(self.groups[g]))
        members = np.array(self.groups[g])

        def step(s: int) -> int:
            row = self.transmat[s, members]
            return int(members[rng.choice(len(members), p=row / row.sum())]) if row.sum() > 0 else s

        if first is not None:
            s = int(first)
        elif prev is not None and self.group_of[prev] == g:
            s = step(prev)
        else:
            s = int(rng.choice(self.n_states, p=self.first[g]))
        out = [s]
        while len(out) < n:
            s = step(s)
            out.append(s)
        return out

    def sample(
        self,
        n: int,
        random_state: int | np.random.Generator | None = None,
        start: int | None = None,
        exercise: int | None = None,
        frames: Callable[[int], float] | None = None,
        n_frames: float | None = None,
    ) -> list[int]:
        """A routine of ``n`` primitives (or, with ``n_frames``, at least that many frames).

        Parameters
        ----------
        n : int
            Primitives (ignored when ``n_frames`` is given).
        random_state : int, Generator or None
        start : int, optional
            The first primitive (its exercise is the first).
        exercise : int, optional
            The first exercise (index into ``groups``).
        frames : callable, optional
            Frames of one primitive (e.g. its mean exemplar length), with ``n_frames``.
        n_frames : float, optional
            Stop once the primitives' frames add up to at least this.

        Returns
        -------
        list of int
            Never shorter than asked: every exercise has somewhere to go.
        """
        rng = np.random.default_rng(random_state)
        if n_frames is not None and frames is None:
            raise ValueError("n_frames needs frames, the length of each primitive")
        if start is not None and not 0 <= int(start) < self.n_states:
            raise ValueError(f"start {start} is not one of the {self.n_states} primitives")
        if exercise is not None and not 0 <= int(exercise) < len(self.groups):
            raise ValueError(f"exercise {exercise} is not one of the {len(self.groups)} exercises")
        G = len(self.groups)
        if start is not None:
            g = int(self.group_of[int(start)])
        elif exercise is not None:
            g = int(exercise)
        else:
            g = int(rng.choice(G, p=self.start))
        out: list[int] = []
        total = 0.0

        def enough() -> bool:
            return total >= n_frames if n_frames is not None else len(out) >= n

        while not enough():
            bout = self._bout(g, rng, start if not out else None, out[-1] if out else None)
            for p in bout:
                if enough():
                    break
                out.append(p)
                total += frames(p) if frames is not None else 1.0
            g = int(rng.choice(G, p=self.changes[g]))
        return out

    def bout_summary(self, ids: Sequence[int]) -> dict:
        """Bouts of a primitive sequence under these exercises: count, mean length, changes per primitive."""
        bouts = bouts_of(list(ids), self.group_of)
        lens = [len(b) for _, b in bouts]
        return {
            "bouts": len(bouts),
            "mean_bout_length": float(np.mean(lens)) if lens else 0.0,
            "exercises_visited": len({g for g, _ in bouts}),
        }
