"""Sequence-level measures of generation: do generated primitive orders follow the demonstrator's?

Everything here works on primitive ids (ints in ``0 .. n - 1``) and on
*runs*: lists of ids with no idle span or unknown segment inside them, the
unit the upper HMM learns from (its partial sequences).

- n-gram distributions of a set of runs (:func:`ngram_distributions`) and the
  total-variation distance ``TV(p, q) = 1/2 sum |p - q|`` between two of them;
- the log-likelihood per symbol of observed runs under a model
  (:func:`log_likelihood_per_symbol`);
- generated runs matched in number and length to the observed ones
  (:func:`matched_walks`), and a sampling floor: the distance to the observed
  runs of runs drawn from the chain they define (:func:`bootstrap_floor`), about
  what a perfect generator scores: below it no generator can be told apart
  from the demonstrator with this much data;
- the distance of generated transitions to a known true chain
  (:func:`row_distance_to_chain`), for Markov scripts;
- simple generators to compare against: :class:`UniformOrder` and
  :class:`UnigramOrder`, with the same ``sample`` signature as
  :class:`~hhmm_gym.upper.UpperHMM`.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Protocol

import numpy as np

from ..upper import UpperHMM

#: Probabilities are floored here before taking logs, so a model that gives a seen transition
#: probability zero scores a finite (very low) log-likelihood; the count of such transitions is reported.
LOG_FLOOR = 1e-6


class Generator(Protocol):
    """What a sequence generator offers (``UpperHMM``, ``TransitionGraph`` and the baselines here)."""

    def sample(
        self, n: int, random_state: int | np.random.Generator | None = None, start: int | None = None
    ) -> list[int]: ...


def check_runs(runs: Sequence[Sequence[int]], n_states: int) -> list[np.ndarray]:
    """Runs as int arrays, every id in range and no run empty.

    Raises
    ------
    ValueError
        For an empty run, a non-integer id or an id outside ``0 .. n_states - 1``.
    """
    out = []
    for k, r in enumerate(runs):
        a = np.asarray(r)
        if a.ndim != 1 or len(a) == 0:
            raise ValueError(f"run {k} is empty or not 1-D (shape {a.shape}); give lists of primitive ids")
        if not np.issubdtype(a.dtype, np.integer):
            raise ValueError(f"run {k} holds {a.dtype} values; primitive ids are integers")
        if a.min() < 0 or a.max() >= n_states:
            raise ValueError(f"run {k} has an id outside 0..{n_states - 1}: {a.tolist()}")
        out.append(a.astype(int))
    return out


def ngram_counts(runs: Sequence[Sequence[int]], n_states: int) -> tuple[np.ndarray, np.ndarray]:
    """Unigram and bigram counts (bigrams within runs only).

    Returns
    -------
    unigram : ndarray, shape (n_states,)
    bigram : ndarray, shape (n_states, n_states)
        ``bigram[a, b]`` counts ``a`` followed by ``b``.
    """
    uni = np.zeros(n_states)
    bi = np.zeros((n_states, n_states))
    for r in check_runs(runs, n_states):
        np.add.at(uni, r, 1.0)
        np.add.at(bi, (r[:-1], r[1:]), 1.0)
    return uni, bi


def _normalise(c: np.ndarray) -> np.ndarray:
    s = c.sum()
    return c / s if s > 0 else c


def ngram_distributions(runs: Sequence[Sequence[int]], n_states: int) -> tuple[np.ndarray, np.ndarray]:
    """Unigram (n_states,) and joint bigram (n_states, n_states) distributions of a set of runs.

    A set with no bigram (every run of length 1) gives an all-zero bigram array.
    """
    uni, bi = ngram_counts(runs, n_states)
    return _normalise(uni), _normalise(bi)


def total_variation(p: np.ndarray, q: np.ndarray) -> float:
    """``1/2 sum |p - q|`` of two distributions of the same shape (0 equal, 1 disjoint).

    An all-zero array stands for an empty distribution (no bigram in a set
    of runs of length 1): it is 0 from another empty one and 1 from any other.

    Raises
    ------
    ValueError
        Different shapes, negative or non-finite entries, or a sum other than 1 (or 0).
    """
    p, q = np.asarray(p, dtype=float), np.asarray(q, dtype=float)
    if p.shape != q.shape:
        raise ValueError(f"distributions of shapes {p.shape} and {q.shape} cannot be compared")
    for name, d in (("p", p), ("q", q)):
        s = d.sum()
        if not np.isfinite(d).all() or (d < 0).any() or not (abs(s - 1) < 1e-6 or s == 0):
            raise ValueError(f"{name} is not a distribution (non-negative, summing to 1): sum {s}")
    if (p.sum() == 0) != (q.sum() == 0):
        return 1.0
    return float(0.5 * np.abs(p - q).sum())


def ngram_distances(
    generated: Sequence[Sequence[int]], observed: Sequence[Sequence[int]], n_states: int
) -> dict[str, float]:
    """Unigram and bigram total-variation distances of generated runs to observed runs."""
    gu, gb = ngram_distributions(generated, n_states)
    ou, ob = ngram_distributions(observed, n_states)
    return {"unigram_tv": total_variation(gu, ou), "bigram_tv": total_variation(gb, ob)}


def matched_walks(
    model: Generator, observed: Sequence[Sequence[int]], rng: np.random.Generator, repeats: int = 20
) -> list[list[int]]:
    """``repeats`` walks per observed run, each asked for that run's length.

    A walk starts from the model's own start distribution and may stop
    early (an upper HMM stops at a row no sequence has trained).
    """
    return [model.sample(len(r), random_state=rng) for _ in range(repeats) for r in observed]


def bootstrap_floor(
    observed: Sequence[Sequence[int]], n_states: int, rng: np.random.Generator, draws: int = 50
) -> dict[str, float]:
    """The sampling floor: how far a sample as large as the observed one is from what it was drawn from.

    A perfect generator -- one drawing from the process that made the
    observed runs -- is, with many generated runs, about as far from the
    observed runs as they are from that process, since they are only a
    sample of it. That distance is estimated by a parametric bootstrap:
    runs as many and as long as the observed ones are drawn from the
    first-order chain the observed runs define (their first primitives and
    their transition counts), and the mean TV of their n-grams to the
    observed ones over ``draws`` resamples is the floor. Below it no
    generator can be told from the demonstrator with this much data.
    """
    obs = check_runs(observed, n_states)
    if not obs:
        raise ValueError("no observed run: the floor needs at least one")
    chain = empirical_chain(obs, n_states)
    out = {"unigram_tv": [], "bigram_tv": []}
    for _ in range(draws):
        d = ngram_distances(matched_walks(chain, obs, rng, repeats=1), obs, n_states)
        for k in out:
            out[k].append(d[k])
    return {k: float(np.mean(v)) for k, v in out.items()}


def empirical_chain(runs: Sequence[Sequence[int]], n_states: int) -> UpperHMM:
    """The first-order chain runs define: their first primitives and transition counts, every row trained.

    A row never left in the runs is uniform, so its walks never stop early.
    """
    obs = check_runs(runs, n_states)
    if not obs:
        raise ValueError("no run to count a chain from")
    _, bi = ngram_counts(obs, n_states)
    first = np.bincount([r[0] for r in obs], minlength=n_states).astype(float)
    rows = bi.sum(1, keepdims=True)
    chain = UpperHMM(n_states)
    chain.startprob_ = first / first.sum()
    chain.transmat_ = np.where(rows > 0, bi / np.maximum(rows, 1), 1.0 / n_states)
    chain.trained_ = np.ones(n_states, dtype=bool)
    return chain


def log_likelihood_per_symbol(
    startprob: np.ndarray, transmat: np.ndarray, observed: Sequence[Sequence[int]]
) -> dict[str, float]:
    """Log-likelihood of observed runs under a first-order chain, per symbol (nats).

    Probabilities are floored at :data:`LOG_FLOOR` first.

    Returns
    -------
    dict
        ``per_symbol`` (mean over every id of every run), ``per_transition``
        (the transitions only, start terms left out; nan with no transition)
        and ``impossible`` (seen transitions or starts the model gives
        probability below the floor).
    """
    pi = np.asarray(startprob, dtype=float)
    A = np.asarray(transmat, dtype=float)
    if pi.ndim != 1 or A.shape != (len(pi), len(pi)):
        raise ValueError(f"startprob {pi.shape} and transmat {A.shape} do not make a chain")
    if not (np.isfinite(pi).all() and np.isfinite(A).all()):
        raise ValueError("startprob and transmat must be finite")
    runs = check_runs(observed, len(pi))
    if not runs:
        raise ValueError("no observed run to score")
    lp, la = np.log(np.maximum(pi, LOG_FLOOR)), np.log(np.maximum(A, LOG_FLOOR))
    start = np.array([lp[r[0]] for r in runs])
    trans = np.concatenate([la[r[:-1], r[1:]] for r in runs]) if runs else np.zeros(0)
    impossible = int(
        sum(pi[r[0]] < LOG_FLOOR for r in runs) + sum(int((A[r[:-1], r[1:]] < LOG_FLOOR).sum()) for r in runs)
    )
    n = len(start) + len(trans)
    return {
        "per_symbol": float((start.sum() + trans.sum()) / n),
        "per_transition": float(trans.mean()) if len(trans) else float("nan"),
        "impossible": impossible,
    }


def walk_lengths(model: Generator, n: int, walks: int, rng: np.random.Generator) -> dict:
    """How long walks asked for ``n`` primitives are, and how often they stop early (at an NT row).

    Returns
    -------
    dict
        ``asked``, ``mean``, ``median``, ``stopped_early`` (fraction shorter
        than asked) and ``histogram`` (count of each length 1 .. n).
    """
    lens = np.array([len(model.sample(n, random_state=rng)) for _ in range(walks)])
    return {
        "asked": int(n),
        "mean": float(lens.mean()),
        "median": float(np.median(lens)),
        "stopped_early": float(np.mean(lens < n)),
        "histogram": np.bincount(lens, minlength=n + 1)[1:].astype(int).tolist(),
    }


def transitions_by_label(
    runs: Sequence[Sequence[int]], labels: Sequence[str], names: Sequence[str]
) -> np.ndarray:
    """Bigram counts over true labels: primitive id -> its label -> index in ``names``.

    Ids whose label is not in ``names`` (no majority label, or idle) are left out
    with the transitions that touch them.

    Returns
    -------
    ndarray, shape (len(names), len(names))
    """
    index = {n: i for i, n in enumerate(names)}
    out = np.zeros((len(names), len(names)))
    for r in check_runs(runs, len(labels)):
        lab = [index.get(labels[i], -1) for i in r]
        for a, b in zip(lab[:-1], lab[1:], strict=True):
            if a >= 0 and b >= 0:
                out[a, b] += 1
    return out


def row_distance_to_chain(counts: np.ndarray, true_transmat: np.ndarray, weights: np.ndarray) -> dict:
    """Weighted TV between the empirical rows of ``counts`` and a true chain's rows.

    Parameters
    ----------
    counts : ndarray, shape (S, S)
        Generated bigram counts over the true states (:func:`transitions_by_label`).
    true_transmat : ndarray, shape (S, S)
        The true chain restricted to these states, rows renormalised.
    weights : ndarray, shape (S,)
        How much each row counts (the chain's stationary distribution).

    Returns
    -------
    dict
        ``weighted_row_tv`` (a state with no generated transition out of it
        counts as TV 1: the generator never shows what follows it),
        ``rows_missing`` and ``per_row`` (list).
    """
    C = np.asarray(counts, dtype=float)
    P = np.asarray(true_transmat, dtype=float)
    w = np.asarray(weights, dtype=float)
    S = len(P)
    if P.shape != (S, S) or C.shape != (S, S) or w.shape != (S,):
        raise ValueError(f"counts {C.shape}, true_transmat {P.shape} and weights {w.shape} do not agree")
    if (C < 0).any() or (w < 0).any() or w.sum() <= 0:
        raise ValueError("counts and weights must be non-negative, with some weight")
    tv = np.ones(len(C))
    have = C.sum(1) > 0
    tv[have] = 0.5 * np.abs(C[have] / C[have].sum(1, keepdims=True) - P[have]).sum(1)
    return {
        "weighted_row_tv": float((w * tv).sum() / w.sum()),
        "rows_missing": int((~have).sum()),
        "per_row": tv.round(4).tolist(),
    }


def stationary(transmat: np.ndarray) -> np.ndarray:
    """Stationary distribution of an irreducible chain (the left eigenvector of eigenvalue 1)."""
    P = np.asarray(transmat, dtype=float)
    w, v = np.linalg.eig(P.T)
    p = np.abs(np.real(v[:, np.argmin(np.abs(w - 1))]))
    return p / p.sum()


class UniformOrder:
    """Baseline generator: every primitive equally likely at every step (no learned order)."""

    def __init__(self, n_states: int) -> None:
        if n_states < 1:
            raise ValueError(f"need at least one primitive, got {n_states}")
        self.n_states = int(n_states)

    @property
    def startprob_(self) -> np.ndarray:
        return np.full(self.n_states, 1.0 / self.n_states)

    @property
    def transmat_(self) -> np.ndarray:
        return np.full((self.n_states, self.n_states), 1.0 / self.n_states)

    def sample(
        self, n: int, random_state: int | np.random.Generator | None = None, start: int | None = None
    ) -> list[int]:
        rng = np.random.default_rng(random_state)
        out = rng.choice(self.n_states, size=max(int(n), 0), p=self.startprob_).tolist()
        if start is not None and out:
            out[0] = int(start)
        return out


class UnigramOrder(UniformOrder):
    """Baseline generator: primitives drawn independently with their observed frequencies.

    Parameters
    ----------
    frequencies : ndarray, shape (n_states,)
        Non-negative, not all zero (e.g. :func:`ngram_counts`' unigram counts);
        add-half smoothing keeps every primitive possible.
    """

    def __init__(self, frequencies: np.ndarray) -> None:
        f = np.asarray(frequencies, dtype=float)
        if f.ndim != 1 or len(f) == 0 or np.any(f < 0) or not np.isfinite(f).all():
            raise ValueError("frequencies must be a 1-D array of finite non-negative counts")
        super().__init__(len(f))
        self._p = (f + 0.5) / (f + 0.5).sum()

    @property
    def startprob_(self) -> np.ndarray:
        return self._p.copy()

    @property
    def transmat_(self) -> np.ndarray:
        return np.tile(self._p, (self.n_states, 1))
