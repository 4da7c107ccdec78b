"""``hhmm-gym generate``: new motion from a saved learner, a primitive sequence joined smoothly."""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from hhmm_gym.learner import IncrementalHHMMLearner
from hhmm_gym.runs import JobError, command_settings, dumps_json, new_run_dir, output_header

from .options import at_least, check_seed


def add_generate_parser(sub) -> None:
    """Add ``generate`` to the ``hhmm-gym`` subcommands."""
    p = sub.add_parser(
        "generate",
        help="new motion from a saved learner: a primitive sequence from its upper HMM, joined smoothly",
        description=(
            "Loads a learner saved by 'hhmm-gym learn', samples a sequence of primitives from its upper "
            "HMM (or takes --sequence), generates each primitive's trajectory from its HMM and joins "
            "them without a jump in pose or velocity (a cubic Hermite correction at each join). "
            "Writes generated.npz (a Motion with per-frame primitive labels), sequence.json and "
            "generated.mp4 to the run folder. Seeded: the same --seed gives the same motion."
        ),
    )
    p.add_argument("learner", help="a learner.npz (or the run folder holding one)")
    p.add_argument("--primitives", type=int, default=10, help="primitives to sample")
    p.add_argument(
        "--sequence", help='primitive names or ids instead of sampling, e.g. "AR AL BL BR" or "0 1 2"'
    )
    p.add_argument("--start", help="the first primitive (name or id) of a sampled sequence")
    p.add_argument("--seed", type=int, default=0, help="random seed")
    p.add_argument("--blend", type=int, default=10, help="frames over which each join is smoothed")
    p.add_argument("--no-video", action="store_true", help="skip the MP4")
    p.add_argument("--out", help="run folder (default runs/generate-<time>)")
    p.set_defaults(func=run_generate)


def _primitive_id(learner: IncrementalHHMMLearner, token: str) -> int:
    lib = learner.library
    if token.isdigit() and int(token) in lib.nodes_:
        return int(token)
    for p in lib.primitives:
        if token in (lib.name(p), lib.name(p).split(":")[-1], f"P{p}"):
            return p
    known = ", ".join(lib.name(p) for p in lib.primitives)
    raise JobError(f"no primitive {token!r}; known: {known}")


def run_generate(args: argparse.Namespace) -> int:
    from hhmm_gym.generation import sample_sequence, sequence_motion

    at_least("--primitives", args.primitives, 1, "primitives")
    at_least("--blend", args.blend, 0, "frames")
    check_seed("--seed", args.seed)
    path = Path(args.learner)
    learner = IncrementalHHMMLearner.load(path)
    if learner.library.n_primitives == 0:
        raise JobError("the learner has no primitives yet")
    out = new_run_dir(args.out, "generate")
    if args.sequence:
        ids = [_primitive_id(learner, t) for t in args.sequence.replace(",", " ").split()]
    else:
        if not learner.upper.trained_.any():
            raise JobError("the upper HMM has no trained row yet; give --sequence")
        start = _primitive_id(learner, args.start) if args.start else None
        ids = sample_sequence(learner.upper, args.primitives, np.random.default_rng(args.seed), start=start)
    m = sequence_motion(learner.library, ids, learner.config.rate, blend=args.blend)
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
