"""The order half of the generation report: observed runs, generators, and their n-gram measures."""

from __future__ import annotations

import numpy as np

from ..generation import generation_upper, routine
from ..segmentation import OnlineSegmenter
from ..upper import RoutineModel, TransitionGraph
from ..upper.routines import bouts_of
from . import sequences as sq
from .settings import GenerationSettings


def segment_motion(learner, features: np.ndarray) -> list:
    """A fresh segmenter with the learner's settings, run over ``features`` (T, K): its segments.

    ``learner``: an :class:`~hhmm_gym.learner.IncrementalHHMMLearner` or its ``LearnerConfig``.
    """
    cfg = getattr(learner, "config", learner)
    seg = OnlineSegmenter(rate=cfg.rate, config=cfg.segmenter)
    out = []
    for f in features:
        out += seg.push(f)
    return out + seg.flush()


def _graph(learner, n: int) -> TransitionGraph:
    g = TransitionGraph(n)
    for t in learner.tables:
        ids = [i for i in t["sequence"] if i is not None and 0 <= i < n]
        if ids:
            g.add_sequence(ids)
    return g


def _order_models(learner, runs: list[list[int]], n: int) -> tuple[dict, dict]:
    models: dict[str, sq.Generator] = {"upper_hmm": learner.upper}
    notes = {}
    trained, rows = generation_upper(learner)
    models["upper_hmm_trained"] = trained  # what `hhmm-gym generate` walks: every row it can train trained
    notes["upper_hmm_trained"] = f"rows trained on the stored segments: {rows.tolist()}"
    try:
        models["routine"] = routine(learner, trained)
    except ValueError as exc:  # no stored frames to find bouts in
        notes["routine"] = str(exc)
    try:
        models["offline_hmm"] = learner.offline_upper()
    except ValueError as exc:
        notes["offline_hmm"] = str(exc)
    if learner.tables:
        models["graph"] = _graph(learner, n)
    else:
        notes["graph"] = "no partial sequence was learned from"
    models["unigram"] = sq.UnigramOrder(sq.ngram_counts(runs, n)[0])
    models["uniform"] = sq.UniformOrder(n)
    return models, notes


def true_chain_rows(transmat, names) -> tuple[np.ndarray, np.ndarray, list[str]]:
    """A true chain as transitions *within runs*: idle left out, rows renormalised.

    Returns
    -------
    rows : ndarray, shape (S, S)
        ``P(b | a, not idle next)`` over the S non-idle states.
    weights : ndarray, shape (S,)
        How often a transition out of each state is seen within a run:
        ``pi_a (1 - P[a, idle])``, normalised (pi the stationary distribution).
    names : list of str
    """
    P = np.asarray(transmat, dtype=float)
    if P.ndim != 2 or P.shape != (len(names), len(names)):
        raise ValueError(f"the true chain's matrix {P.shape} does not match its {len(names)} names")
    if (P < 0).any() or not np.allclose(P.sum(1), 1.0):
        raise ValueError("the true chain's rows must be non-negative and sum to 1")
    keep = [i for i, nm in enumerate(names) if nm != "idle"]
    sub = P[np.ix_(keep, keep)]
    stay = sub.sum(1)  # 1 - P[a, idle]
    rows = sub / np.maximum(stay[:, None], 1e-300)
    w = sq.stationary(P)[keep] * stay
    return rows, w / w.sum(), [names[i] for i in keep]


def _true_chain(true_chain, library, n: int) -> tuple[np.ndarray, np.ndarray, list[str], list[str]]:
    rows, w, names = true_chain_rows(*true_chain)
    labels = [library.nodes_[p].majority_label() or "" for p in range(n)]
    if not set(labels) & set(names):
        raise ValueError(
            f"no primitive is labelled with a state of the true chain ({', '.join(names)}): "
            "the learner must have watched the labelled script"
        )
    return rows, w, names, labels


def _exercise_summary(model: RoutineModel, runs: list[list[int]]) -> dict:
    """Bouts (stretches of one exercise) in runs: mean length, and how often a transition changes exercise."""
    g = model.group_of
    trans = [(a, b) for r in runs for a, b in zip(r[:-1], r[1:], strict=False)]
    lens = [len(b) for r in runs for _, b in bouts_of(r, g)]
    return {
        "exercises": [list(map(int, x)) for x in model.groups],
        "names": model.names,
        "mean_bout_length": float(np.mean(lens)) if lens else None,
        "cross_exercise": float(np.mean([g[a] != g[b] for a, b in trans])) if trans else None,
    }


def _runs_summary(runs: list[list[int]], n: int) -> dict:
    lens = np.array([len(r) for r in runs])
    return {
        "runs": len(runs),
        "primitives": int(lens.sum()),
        "transitions": int((lens - 1).sum()),
        "mean_run_length": float(lens.mean()),
        "run_length_histogram": np.bincount(lens)[1:].astype(int).tolist(),
        "bigram_counts": sq.ngram_counts(runs, n)[1].astype(int).tolist(),  # [a][b]: a followed by b
    }


def sequence_section(
    learner,
    runs: list[list[int]],
    n: int,
    s: GenerationSettings,
    rng,
    true_chain=None,
    held_runs: list[list[int]] | None = None,
):
    """Order measures for every generator; returns (section dict, joint bigrams per generator).

    With ``held_runs`` (a held-out performance's runs, recognised by the final
    library) each generator is also scored against them: out of sample,
    which in-sample fits cannot game.
    """
    models, notes = _order_models(learner, runs, n)
    obs_bi = sq.ngram_distributions(runs, n)[1]
    section: dict = {
        "observed": _runs_summary(runs, n),
        "floor": sq.bootstrap_floor(runs, n, rng),
        "generators": {},
        "notes": notes,
    }
    if held_runs:
        section["held_out"] = {**_runs_summary(held_runs, n), "floor": sq.bootstrap_floor(held_runs, n, rng)}
        # the watched runs' own chain against the held-out runs: what a perfect model of what was
        # watched scores out of sample (above the floor when the held-out recording is another routine)
        section["held_out"]["watched_chain"] = sq.ngram_distances(
            sq.matched_walks(
                sq.empirical_chain(runs, n), held_runs, np.random.default_rng([s.seed, 1]), s.repeats
            ),
            held_runs,
            n,
        )  # its own generator: adding it shifts no other figure's draws
    bigrams = {"observed": obs_bi}
    chain = _true_chain(true_chain, learner.library, n) if true_chain is not None else None
    if chain is not None:
        rows, w, names, labels = chain
        section["true_chain"] = {
            "states": names,
            "observed": sq.row_distance_to_chain(sq.transitions_by_label(runs, labels, names), rows, w),
        }
    # exercises from the routine model, or from the observed runs alone when it could not be fitted
    exercises = models.get("routine") or RoutineModel.fit(
        [i for r in runs for i in [*r, None]], np.eye(n) if n else np.ones((1, 1))
    )
    section["observed"]["exercises"] = _exercise_summary(exercises, runs)
    for name, model in models.items():
        walks = sq.matched_walks(model, runs, rng, s.repeats)
        first_order = hasattr(model, "transmat_") and hasattr(model, "startprob_")
        entry = {
            **sq.ngram_distances(walks, runs, n),
            "log_likelihood": sq.log_likelihood_per_symbol(model.startprob_, model.transmat_, runs)
            if first_order
            else {"per_symbol": None, "per_transition": None, "impossible": None},
            "lengths": sq.walk_lengths(model, s.walk_length, s.walks, rng),
            # routines: bouts and exercise changes, in the exercises found from the observed runs
            "exercises": _exercise_summary(exercises, walks),
        }
        if chain is not None:
            entry["true_chain"] = sq.row_distance_to_chain(
                sq.transitions_by_label(walks, labels, names), rows, w
            )
        if held_runs:
            entry["held_out"] = sq.ngram_distances(
                sq.matched_walks(model, held_runs, rng, s.repeats), held_runs, n
            )
        section["generators"][name] = entry
        bigrams[name] = sq.ngram_distributions(walks, n)[1]
    return section, bigrams
