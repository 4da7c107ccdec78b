"""The generation report: what a learner generates against what it watched, with baselines.

:func:`generation_report` takes a learner that has watched a motion (any
object with the attributes of :class:`hhmm_gym.learner.IncrementalHHMMLearner`:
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

from ..motion import Motion, pose_features
from ..upper.routines import runs_of
from .motion_report import _executions, _whole_motion, motion_section, primitive_paths, sequence_motions
from .order_report import (
    segment_motion,
    sequence_section,
    true_chain_rows,
)
from .recognition import recognise_segments
from .settings import ANGLES, JERK_SMOOTH, GenerationSettings

__all__ = [
    "ANGLES",
    "FORMAT",
    "FORMAT_VERSION",
    "JERK_SMOOTH",
    "GenerationResult",
    "GenerationSettings",
    "generation_report",
    "motion_section",
    "primitive_paths",
    "recognise_segments",
    "runs_of",
    "segment_motion",
    "sequence_section",
    "true_chain_rows",
]

FORMAT = "hhmm-gym/generation-report"
FORMAT_VERSION = 1


@dataclass
class GenerationResult:
    """The report (JSON-able) and what the pictures are drawn from."""

    report: dict
    bigrams: dict[str, np.ndarray] = field(default_factory=dict)  # generator -> joint bigram distribution
    names: list[str] = field(default_factory=list)  # primitive names, id order
    trajectories: dict[int, dict] = field(default_factory=dict)  # pid -> generated / replay / key / real
    motions: list[Motion] = field(default_factory=list)  # the generated sequences
    real_from: str = "held_out"  # where the real executions come from ("held_out" or in sample)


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
    mot, paths = motion_section(lib, real, s, rng)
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
