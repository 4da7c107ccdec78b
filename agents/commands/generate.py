"""``hhmm-gym generate``: new motion from a saved learner, a primitive sequence joined smoothly."""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from hhmm_gym.generation import MOTIONS
from hhmm_gym.learner import IncrementalHHMMLearner
from hhmm_gym.runs import dumps_json, new_run_dir, output_header

from .options import JobError, at_least, check_seed, command_settings

NAME = "generate"
HELP = "new motion from a saved learner: a primitive sequence or a whole routine, joined smoothly"
DESCRIPTION = (
    "Loads a learner saved by 'hhmm-gym learn' and generates new motion. The order: a walk of "
    "the upper HMM (--primitives), a whole routine with bouts of one exercise and changes "
    "between exercises as the demonstrator did them (--routine, --seconds), or the sequence "
    "given (--sequence). Before walking, the upper HMM's rows that no partial sequence trained "
    "are trained on the stored segments (--keep-untrained: walks stop at them instead). The "
    "motion: each primitive a new repetition drawn from its HMM (state durations from its "
    "self-transitions, poses from the variation of its repetitions; --motion sampled) or its "
    "mean path (--motion mean), joined without a jump in pose or velocity. Writes "
    "generated.npz (a Motion with per-frame primitive labels), sequence.json and generated.mp4 "
    "to the run folder. Seeded: the same --seed gives the same motion."
)


def add_arguments(p: argparse.ArgumentParser) -> None:
    """The options of ``hhmm-gym generate``: the learner, the order (a walk, a routine or a given
    sequence), the motion and its joins, the output."""
    p.add_argument("learner", help="a learner.npz (or the run folder holding one)")
    p.add_argument("--primitives", type=int, default=10, help="primitives to sample (default 10)")
    p.add_argument(
        "--sequence", help='primitive names or ids instead of sampling, e.g. "AR AL BL BR" or "0 1 2"'
    )
    p.add_argument(
        "--routine",
        action="store_true",
        help="a whole routine: bouts of one exercise with the watched bout lengths, and exercise changes",
    )
    p.add_argument(
        "--seconds", type=float, help="generate at least this long (implies --routine unless --sequence)"
    )
    p.add_argument("--start", help="the first primitive (name or id) of a sampled sequence or routine")
    p.add_argument(
        "--exercise",
        help="the first exercise of a routine: a label (e.g. JumpJack; started with a primitive of it) "
        "or an exercise's name as sequence.json lists them",
    )
    p.add_argument(
        "--motion",
        choices=MOTIONS,
        default="sampled",
        help="sampled: a new repetition of each primitive (default); mean: its HMM's mean path",
    )
    p.add_argument(
        "--keep-untrained",
        action="store_true",
        help="walk the upper HMM as saved: a walk stops at a row no partial sequence trained "
        "(not with --routine or --seconds)",
    )
    p.add_argument("--seed", type=int, default=0, help="random seed")
    p.add_argument("--blend", type=int, default=10, help="frames over which each join is smoothed")
    p.add_argument("--no-video", action="store_true", help="skip the MP4")
    p.add_argument("--out", help="run folder (default runs/generate-<time>)")


def _primitive_id(learner: IncrementalHHMMLearner, token: str) -> int:
    lib = learner.library
    if token.isdigit() and int(token) in lib.nodes_:
        return int(token)
    for p in lib.primitives:
        if token in (lib.name(p), lib.name(p).split(":")[-1], f"P{p}"):
            return p
    known = ", ".join(lib.name(p) for p in lib.primitives)
    raise JobError(f"no primitive {token!r}; known: {known}")


def _exercise_start(learner: IncrementalHHMMLearner, model, token: str) -> tuple[int, int | None]:
    """The exercise ``--exercise`` names, and the primitive to start it with (None: its usual first).

    An exercise's full name ("AR+AL") or ``E<k>`` names it; a label names the exercise in which
    that label is most common, started with a primitive of that label (its most usual first one).
    """
    for k, name in enumerate(model.names):
        if token in (name, f"E{k}"):
            return k, None
    lib = learner.library
    labels = {p: lib.nodes_[p].majority_label() for p in lib.primitives}
    best = None
    for k, members in enumerate(model.groups):
        hits = [p for p in members if labels.get(p) == token]
        if hits and (best is None or len(hits) / len(members) > best[0]):
            best = (len(hits) / len(members), k, max(hits, key=lambda p: model.first[k, p]))
    if best is None:
        raise JobError(f"no exercise {token!r}; known: {', '.join(model.names)}")
    return best[1], best[2]


def run(args: argparse.Namespace) -> int:
    from hhmm_gym.generation import (
        can_sample,
        generation_upper,
        primitive_frames,
        routine,
        sample_sequence,
        sequence_motion,
    )

    at_least("--primitives", args.primitives, 1, "primitives")
    at_least("--blend", args.blend, 0, "frames")
    check_seed("--seed", args.seed)
    if args.seconds is not None and not (np.isfinite(args.seconds) and 0 < args.seconds <= 3600):
        raise JobError(f"--seconds must be a number of seconds in (0, 3600], got {args.seconds}")
    given = args.sequence is not None
    if given and (args.routine or args.start or args.exercise or args.seconds is not None):
        raise JobError("--sequence gives the order itself: drop --routine, --seconds, --start and --exercise")
    tokens = args.sequence.replace(",", " ").split() if given else []
    if given and not tokens:
        raise JobError('--sequence names no primitive; give names or ids, e.g. --sequence "AR AL"')
    if args.keep_untrained and (args.routine or args.seconds is not None):
        raise JobError(
            "--keep-untrained walks the saved upper HMM, which a routine cannot (its bouts go on through "
            "untrained rows): drop one of them"
        )
    if args.exercise and not (args.routine or args.seconds):
        raise JobError("--exercise starts a routine: add --routine (or --seconds)")
    path = Path(args.learner)
    learner = IncrementalHHMMLearner.load(path)
    if learner.library.n_primitives == 0:
        raise JobError("the learner has no primitives yet")
    if args.motion == "sampled" and not can_sample(learner.library):
        raise JobError(
            "sampled motion needs single-chain primitives (model 'hmm' or 'gmm-hmm'); "
            "this learner's are factorial: add --motion mean"
        )
    rng = np.random.default_rng(args.seed)
    rate = learner.config.rate
    extra: dict = {}
    if given:
        ids = [_primitive_id(learner, t) for t in tokens]
    else:
        upper, trained = (learner.upper, []) if args.keep_untrained else generation_upper(learner)
        extra["rows_trained_for_generation"] = [int(i) for i in trained]
        if not upper.trained_.any():
            raise JobError("the upper HMM has no trained row yet; give --sequence")
        start = _primitive_id(learner, args.start) if args.start else None
        if args.routine or args.seconds is not None:
            try:
                model = routine(learner, upper)
            except ValueError as exc:
                raise JobError(f"{exc}; walk the upper HMM instead (drop --routine and --seconds)") from None
            ex = None
            if args.exercise:
                ex, first = _exercise_start(learner, model, args.exercise)
                if start is not None and int(model.group_of[start]) != ex:
                    raise JobError(
                        f"--start {args.start} is not in the exercise {model.names[ex]!r} that --exercise "
                        f"{args.exercise} names: drop one of them"
                    )
                start = start if start is not None else first
            frames = primitive_frames(learner.library)
            n_frames = None if args.seconds is None else args.seconds * rate
            ids = model.sample(
                args.primitives, rng, start=start, exercise=ex, frames=frames.get, n_frames=n_frames
            )
            extra["exercises"] = {
                name: [learner.library.name(p) for p in g]
                for name, g in zip(model.names, model.groups, strict=True)
            }
        else:
            ids = sample_sequence(upper, args.primitives, rng, start=start)
    out = new_run_dir(args.out, "generate")
    m = sequence_motion(learner.library, ids, rate, blend=args.blend, motion=args.motion, rng=rng)
    m.save(out / "generated.npz")
    names = [learner.library.name(i) for i in ids]
    (out / "sequence.json").write_text(
        dumps_json(
            {
                **output_header("hhmm-gym/generated-sequence", 1, command_settings(args)),
                "ids": ids,
                "names": names,
                "frames": m.n_frames,
                "starts": m.boundaries.tolist(),
                "seed": args.seed,
                "motion": args.motion,
                **extra,
            },
            indent=2,
        )
    )
    print(f"{len(ids)} primitives, {m.n_frames} frames ({m.duration:.1f} s): {' '.join(names)}")
    if not args.no_video:
        from hhmm_gym.motion.render import save_video

        save_video(m, out / "generated.mp4", size=240)
    print(f"wrote {out}/ (generated.npz, sequence.json{', generated.mp4' if not args.no_video else ''})")
    return 0
