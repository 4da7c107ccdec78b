"""The generation report: what a learner generates against what it watched, with baselines.

:func:`generation_report` takes a learner that has watched a motion (any
object with the attributes of :class:`agents.IncrementalHHMMLearner`:
``library``, ``upper``, ``segments``, ``tables``, ``config`` and
``offline_upper()``) and that motion, optionally a second performance
held out from learning, and returns a JSON-able dict and the arrays the
pictures need (:class:`GenerationResult`).

**Observed sequence.** Each segment the learner cut is recognised by the
final library; runs of consecutive recognised segments (split at idle spans
and unknown segments) are the observed primitive sequences.

**Generators compared on order:** the incremental upper HMM, the offline
Baum-Welch upper HMM on the same segments, the deterministic transition
graph counted from the same partial sequences the upper HMM learned from,
and two baselines, primitives in uniform random order and drawn
independently with their observed frequencies (unigram).

**Generators compared on motion** (per primitive): the HMM's mean
trajectory (what ``hhmm-gym generate`` plays), replaying the stored
exemplar nearest all the others (the medoid), key poses (start, middle,
end of the mean exemplar) linearly interpolated, and the mean trajectory
played backwards (a deliberately wrong generator). Their distances to real
executions of the primitive are set against the distance between two real
executions (the floor) and to real executions of the other primitives (the
ceiling). Real executions are the held-out performance's segments
recognised as the primitive when one is given (segmented by a fresh
segmenter of the learner's settings, recognised without learning), else
the watched segments (``in_sample``: those were also the training data).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field

import numpy as np

from ..generation import join, sequence_motion
from ..motion import Motion, feature_names, features_to_qpos, pose_features
from ..motion.humanoid import N_HINGES, plant_feet
from ..segmentation import OnlineSegmenter
from ..upper import TransitionGraph
from . import motion as mm
from . import sequences as sq

FORMAT = "hhmm-gym/generation-report"
FORMAT_VERSION = 1
#: Frames (Gaussian std) the angles are smoothed over for the second jerk figure.
JERK_SMOOTH = 2.0
#: Pose-feature columns that are angles (rad): all but the root height (m).
ANGLES = np.array([i for i, n in enumerate(feature_names()) if n != "root_height"])


@dataclass
class GenerationSettings:
    """How much to generate.

    Attributes
    ----------
    repeats : int
        Generated runs per observed run (each as long as the observed one).
    walks, walk_length : int
        Walks asked for ``walk_length`` primitives, for the length distribution.
    sequences, sequence_length : int
        Generated motions (sampled primitive sequences) for the whole-motion measures.
    blend : int
        Frames over which each join is smoothed.
    frames : int
        Frames executions are resampled to before a distance.
    seed : int
    """

    repeats: int = 20
    walks: int = 500
    walk_length: int = 20
    sequences: int = 3
    sequence_length: int = 10
    blend: int = 10
    frames: int = 64
    seed: int = 0

    def __post_init__(self) -> None:
        for k in ("repeats", "walks", "walk_length", "sequences", "sequence_length"):
            if int(getattr(self, k)) < 1:
                raise ValueError(f"GenerationSettings.{k} must be >= 1, got {getattr(self, k)}")
        if self.blend < 2 or self.frames < 4:
            raise ValueError("GenerationSettings.blend must be >= 2 and frames >= 4")


@dataclass
class GenerationResult:
    """The report (JSON-able) and what the pictures are drawn from."""

    report: dict
    bigrams: dict[str, np.ndarray] = field(default_factory=dict)  # generator -> joint bigram distribution
    names: list[str] = field(default_factory=list)  # primitive names, id order
    trajectories: dict[int, dict] = field(default_factory=dict)  # pid -> generated / replay / key / real
    motions: list[Motion] = field(default_factory=list)  # the generated sequences
    real_from: str = "held_out"  # where the real executions come from ("held_out" or in sample)


def recognise_segments(library, segments, features: np.ndarray) -> list[int | None]:
    """The final library's primitive for each segment (None: idle, skipped, too short or unknown).

    Parameters
    ----------
    segments : list of dict or Segment
        With ``start``, ``end`` (frames of ``features``) and ``idle``.
    features : ndarray, shape (T, K)
    """
    out: list[int | None] = []
    for s in segments:
        get = s.get if isinstance(s, dict) else lambda k, d=None, s=s: getattr(s, k, d)
        a, b = int(get("start")), int(get("end"))
        if get("idle") or get("skipped") or b - a < 2 or library.n_primitives == 0:
            out.append(None)
            continue
        out.append(library.recognise(features[a:b])[0])
    return out


def runs_of(ids: list[int | None]) -> list[list[int]]:
    """Runs of consecutive recognised ids (None ends a run)."""
    runs, cur = [], []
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


def segment_motion(learner, features: np.ndarray) -> list:
    """A fresh segmenter with the learner's settings, run over ``features`` (T, K): its segments."""
    seg = OnlineSegmenter(rate=learner.config.rate, config=learner.config.segmenter)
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
    labels = [library.nodes[p].majority_label() or "" for p in range(n)]
    if not set(labels) & set(names):
        raise ValueError(
            f"no primitive is labelled with a state of the true chain ({', '.join(names)}): "
            "the learner must have watched the labelled script"
        )
    return rows, w, names, labels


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
    bigrams = {"observed": obs_bi}
    chain = _true_chain(true_chain, learner.library, n) if true_chain is not None else None
    if chain is not None:
        rows, w, names, labels = chain
        section["true_chain"] = {
            "states": names,
            "observed": sq.row_distance_to_chain(sq.transitions_by_label(runs, labels, names), rows, w),
        }
    for name, model in models.items():
        walks = sq.matched_walks(model, runs, rng, s.repeats)
        entry = {
            **sq.ngram_distances(walks, runs, n),
            "log_likelihood": sq.log_likelihood_per_symbol(model.startprob_, model.transmat_, runs),
            "lengths": sq.walk_lengths(model, s.walk_length, s.walks, rng),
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


def _executions(library, segments, features: np.ndarray) -> dict[int, list[np.ndarray]]:
    ids = recognise_segments(library, segments, features)
    out: dict[int, list[np.ndarray]] = {}
    for s, i in zip(segments, ids, strict=True):
        if i is not None:
            a, b = (s["start"], s["end"]) if isinstance(s, dict) else (s.start, s.end)
            out.setdefault(i, []).append(features[a:b])
    return out


def _mean_distance(f, x: np.ndarray, others: list[np.ndarray]) -> float:
    return float(np.mean([f(x, o) for o in others]))


def _floor(f, execs: list[np.ndarray]) -> float | None:
    if len(execs) < 2:
        return None
    return float(np.mean([f(a, b) for k, a in enumerate(execs) for b in execs[k + 1 :]]))


def primitive_paths(library, pid: int) -> dict[str, np.ndarray]:
    """Pose-feature paths (T, K) of one primitive by each motion generator."""
    gen = library.trajectory(pid)
    K = gen.shape[1]
    ex = [e.frames[:, :K] for e in library.nodes[pid].exemplars]
    return {
        "hmm_mean": gen,
        "replay_medoid": ex[mm.medoid(ex)],
        "key_poses": mm.key_pose_path(ex, len(gen)),
        "time_reversed": gen[::-1].copy(),
    }


def motion_section(library, real: dict[int, list[np.ndarray]], s: GenerationSettings):
    """Per-primitive distances of every motion generator to real executions, floor and ceiling."""
    metrics = {
        "normalised_rms": lambda a, b: mm.normalised_distance(a[:, ANGLES], b[:, ANGLES], s.frames),
        "dtw": lambda a, b: mm.dtw_distance(a[:, ANGLES], b[:, ANGLES], s.frames),
    }
    per, paths_out = {}, {}
    for pid in library.primitives:
        paths = primitive_paths(library, pid)
        paths_out[pid] = {**paths, "real": real.get(pid, [])}
        execs = real.get(pid, [])
        others = [e for q, es in real.items() if q != pid for e in es]
        entry: dict = {"name": library.name(pid), "real_executions": len(execs)}
        if not execs:
            per[pid] = entry
            continue
        for mname, f in metrics.items():
            m = {g: _mean_distance(f, p, execs) for g, p in paths.items()}
            m["floor"] = _floor(f, execs)
            m["ceiling"] = _mean_distance(f, paths["hmm_mean"], others) if others else None
            entry[mname] = m
        # how much of the real movement's range each generator keeps (1: as much; << 1: averaged away)
        real_range = np.mean([mm.range_of_motion(e[:, ANGLES]) for e in execs])
        entry["range_ratio"] = {
            g: mm.range_of_motion(p[:, ANGLES]) / max(real_range, 1e-12)
            for g, p in paths.items()
            if g != "time_reversed"
        }
        per[pid] = entry
    summary = {}
    ranged = [e["range_ratio"] for e in per.values() if "range_ratio" in e]
    summary["range_ratio"] = {
        g: float(np.mean([r[g] for r in ranged])) if ranged else None
        for g in ("hmm_mean", "replay_medoid", "key_poses")
    }
    for mname in metrics:
        rows = [e[mname] for e in per.values() if mname in e]
        gens = ["hmm_mean", "replay_medoid", "key_poses", "time_reversed"]
        # scored: a floor (two executions) and a ceiling farther than it; every mean is over these
        full = [
            r
            for r in rows
            if r["floor"] is not None and r["ceiling"] is not None and r["ceiling"] > r["floor"]
        ]
        summary[mname] = {g: float(np.mean([r[g] for r in full])) if full else None for g in gens}
        summary[mname]["all_primitives"] = {
            g: float(np.mean([r[g] for r in rows])) if rows else None for g in gens
        }
        summary[mname]["floor"] = float(np.mean([r["floor"] for r in full])) if full else None
        summary[mname]["ceiling"] = float(np.mean([r["ceiling"] for r in full])) if full else None
        # 0 at the floor (as close as two real executions), 1 at the ceiling (as far as another primitive)
        summary[mname]["normalised"] = {
            g: float(np.mean([(r[g] - r["floor"]) / (r["ceiling"] - r["floor"]) for r in full]))
            if full
            else None
            for g in gens
        }
        summary[mname]["primitives_scored"] = len(full)
        summary[mname]["primitives_with_executions"] = len(rows)
    return {"per_primitive": {str(k): v for k, v in per.items()}, "summary": summary}, paths_out


def _whole_motion(qpos: np.ndarray, hinges: np.ndarray, feats: np.ndarray, joins, rate: float) -> dict:
    return {
        "jerk_rad_s3": mm.jerk(qpos, rate),
        "jerk_smoothed_rad_s3": mm.jerk(qpos, rate, smooth=JERK_SMOOTH),
        "joint_limits": mm.limit_violations(hinges),
        "foot_sliding": mm.foot_sliding(qpos, rate),
        "joins": mm.join_continuity(feats[:, ANGLES], joins, rate),
    }


def sequence_motions(library, upper, s: GenerationSettings, rng, rate: float):
    """Sampled primitive sequences played by each generator, and their whole-motion measures."""
    seqs = [upper.sample(s.sequence_length, random_state=rng) for _ in range(s.sequences)]
    sampled = [q for q in seqs if len(q) >= 2]
    seqs = sampled or [list(library.primitives)[: s.sequence_length]]  # no walk of 2: the ids in order
    out: dict[str, list[dict]] = {}
    motions = []
    paths = {p: primitive_paths(library, p) for p in {p for q in seqs for p in q}}
    for ids in seqs:
        trajs = [paths[p]["hmm_mean"] for p in ids]
        starts = np.cumsum([0] + [len(t) for t in trajs[:-1]])
        m = sequence_motion(library, ids, rate, blend=s.blend)
        motions.append(m)
        played = {"hmm_mean": (m.qpos, join(trajs, s.blend), pose_features(m).values)}
        for g, f in (
            ("hard_cut", np.concatenate(trajs)),
            ("replay_medoid", join([paths[p]["replay_medoid"] for p in ids], s.blend)),
            ("key_poses", join([paths[p]["key_poses"] for p in ids], s.blend)),
        ):
            q = plant_feet(features_to_qpos(f))
            played[g] = (q, f, pose_features(Motion(q, rate)).values)
        for g, (q, f, feats) in played.items():
            js = starts[1:] if g in ("hmm_mean", "hard_cut") else _starts(ids, paths, g)[1:]
            out.setdefault(g, []).append(_whole_motion(q, f[:, :N_HINGES], feats, js, rate))
    return {
        "sequences": [list(map(int, q)) for q in seqs],
        "sampled_from_upper_hmm": bool(sampled),
        "generators": _average(out),
    }, motions


def _starts(ids, paths, g) -> np.ndarray:
    return np.cumsum([0] + [len(paths[p][g]) for p in ids[:-1]])


def _average(per: dict[str, list[dict]]) -> dict:
    """Mean of each number over the sequences (nested dicts of floats)."""

    def avg(items):
        if isinstance(items[0], dict):
            return {k: avg([it[k] for it in items]) for k in items[0]}
        v = np.array(items, dtype=float)
        return float(np.nanmean(v)) if np.isfinite(v).any() else None

    return {g: avg(items) for g, items in per.items()}


def generation_report(
    learner,
    watched: Motion,
    held_out: Motion | None = None,
    true_chain: tuple[np.ndarray, list[str]] | None = None,
    settings: GenerationSettings | None = None,
) -> GenerationResult:
    """Compare what ``learner`` generates with what it watched.

    Parameters
    ----------
    learner : IncrementalHHMMLearner
        After watching ``watched`` from its first frame (and flushed).
    watched : Motion
        The motion it watched, at the learner's rate.
    held_out : Motion, optional
        Another performance of the same behaviour, not watched: its
        executions are the real ones generated motion is compared with.
    true_chain : (transmat, names), optional
        The chain a Markov script was drawn from (``names`` may include ``"idle"``).
    settings : GenerationSettings, optional

    Returns
    -------
    GenerationResult

    Raises
    ------
    ValueError
        If the learner has no primitive, did not watch this motion (frame
        counts differ), observed no recognised segment, or a motion is at
        another rate.
    """
    s = settings or GenerationSettings()
    rng = np.random.default_rng(s.seed)
    lib = learner.library
    n = lib.n_primitives
    rate = float(learner.config.rate)
    if n == 0:
        raise ValueError("the learner has no primitive yet: there is nothing to generate")
    if list(lib.primitives) != list(range(n)):
        raise ValueError(f"primitive ids must be 0..{n - 1}, got {lib.primitives}")
    for nm, m in (("watched", watched), ("held_out", held_out)):
        if m is not None and abs(m.rate - rate) > 1e-9:
            raise ValueError(f"the {nm} motion is at {m.rate} Hz, the learner at {rate} Hz; resample it")
    if watched.n_frames != learner.n_frames:
        raise ValueError(
            f"the learner watched {learner.n_frames} frames, the motion has {watched.n_frames}: "
            "give the motion it watched (a run with skipped bad frames cannot be evaluated)"
        )
    F = pose_features(watched).values
    runs = runs_of(recognise_segments(lib, learner.segments, F))
    if not runs:
        raise ValueError("no watched segment is recognised by the final library: no observed sequence")
    held_runs = None
    if held_out is not None:
        Fh = pose_features(held_out).values
        held_segments = segment_motion(learner, Fh)
        held_runs = runs_of(recognise_segments(lib, held_segments, Fh))
    seq, bigrams = sequence_section(learner, runs, n, s, rng, true_chain, held_runs)
    if held_out is not None:
        real = _executions(lib, held_segments, Fh)
    else:
        real = _executions(lib, learner.segments, F)
    mot, paths = motion_section(lib, real, s)
    mot["real_executions_from"] = "held_out" if held_out is not None else "watched (in_sample)"
    whole, motions = sequence_motions(lib, learner.upper, s, rng, rate)
    demo_joins = [int(r["start"]) for r in learner.segments[1:]]
    whole["demonstrator"] = _whole_motion(watched.qpos, watched.qpos[:, 7:], F, demo_joins, rate)
    report = {
        "format": FORMAT,
        "version": FORMAT_VERSION,
        "settings": asdict(s),
        "watched": {"source": watched.source, "frames": watched.n_frames, "seconds": watched.duration},
        "held_out": None
        if held_out is None
        else {"source": held_out.source, "frames": held_out.n_frames, "seconds": held_out.duration},
        "primitives": [lib.name(p) for p in lib.primitives],
        "sequences": seq,
        "motion": {**mot, "whole": whole},
    }
    result = GenerationResult(report, bigrams, [lib.name(p) for p in lib.primitives], paths, motions)
    result.real_from = mot["real_executions_from"]
    return result
