"""The ``hhmm-gym`` command line: ``learn`` (the main job), ``generate``, ``evaluate-generation``,
``train-tracker``, ``evaluate``, ``sweep``, and the checks ``demo`` and ``hmm-demo``; each says what it
does and what it writes in its ``--help``.
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
import time
from datetime import datetime
from pathlib import Path

import numpy as np

from .hmm import GaussianHMM, ModelBank

logger = logging.getLogger("hhmm_gym")


_created: list[Path] = []  # run folders this process made, removed again if a failed command left them empty


def _run_dir(out: str | None, name: str) -> Path:
    if out is None:
        out = Path("runs") / f"{name}-{datetime.now():%Y%m%d-%H%M%S}"
    path = Path(out)
    if not path.exists():
        _created.append(path)
    path.mkdir(parents=True, exist_ok=True)
    return path


def _drop_empty_run_dirs() -> None:
    while _created:
        path = _created.pop()
        if path.is_dir() and not any(path.iterdir()):
            path.rmdir()


def cmd_hmm_demo(args: argparse.Namespace) -> int:
    """Learn primitive HMMs from sampled sequences, recognise held-out ones."""
    rng = np.random.default_rng(args.seed)
    out = _run_dir(args.out, "hmm-demo")
    n_prim, K, N = args.primitives, args.features, args.states
    # Ground-truth primitives: left-right HMMs whose state means trace a
    # random smooth path through feature space, as joint angles do.
    truths = []
    for _ in range(n_prim):
        m = GaussianHMM(N, topology="left-right")
        m.startprob_ = np.eye(N)[0]
        stay = rng.uniform(0.8, 0.9, N)
        A = np.diag(stay) + np.diag(1 - stay[:-1], 1)
        A[-1, -1] = 1.0
        m.transmat_ = A
        m.means_ = np.cumsum(rng.normal(scale=0.5, size=(N, K)), axis=0)
        m.covars_ = np.full((N, K), args.noise**2)
        truths.append(m)

    def draw(m: GaussianHMM) -> np.ndarray:
        x, s = m.sample(200, random_state=rng)
        return x[: int(np.argmax(s == N - 1)) + 8]

    train = [[draw(m) for _ in range(args.train)] for m in truths]
    test = [(k, draw(m)) for k, m in enumerate(truths) for _ in range(args.test)]
    t0 = time.perf_counter()
    learned = [GaussianHMM(N, random_state=rng).fit(seqs) for seqs in train]
    fit_s = time.perf_counter() - t0
    bank = ModelBank(learned)
    t0 = time.perf_counter()
    pred = [int(np.argmax(bank.log_likelihood(x))) for _, x in test]
    score_s = time.perf_counter() - t0
    accuracy = float(np.mean([p == k for p, (k, _) in zip(pred, test, strict=True)]))
    kl = np.array([[a.kl_distance(b, random_state=rng) for b in learned] for a in learned])
    report = {
        "primitives": n_prim,
        "features": K,
        "states": N,
        "train_sequences_per_primitive": args.train,
        "test_sequences": len(test),
        "recognition_accuracy": accuracy,
        "fit_seconds": fit_s,
        "recognition_ms_per_sequence": 1e3 * score_s / len(test),
        "kl_distance": kl.round(4).tolist(),
    }
    (out / "report.json").write_text(json.dumps(report, indent=2))
    print(f"learned {n_prim} left-right HMMs ({N} states, {K} features) in {fit_s:.2f} s")
    print(
        f"recognised {len(test)} held-out sequences: accuracy {accuracy:.3f}, "
        f"{report['recognition_ms_per_sequence']:.2f} ms each"
    )
    print("symmetrised KL distance between learned models (nats per frame):")
    with np.printoptions(precision=1, suppress=True, linewidth=120):
        print(kl)
    print(f"wrote {out / 'report.json'}")
    return 0


def cmd_demo(args: argparse.Namespace) -> int:
    """Synthetic demonstrator -> true segments -> primitive HMMs -> recognition."""
    from .motion import paper_protocol, pose_features
    from .motion.render import save_strip, save_video

    out = _run_dir(args.out, "demo")
    t0 = time.perf_counter()
    motion = paper_protocol(seed=args.seed)
    feats = pose_features(motion).values
    edges = np.append(motion.boundaries, motion.n_frames)
    segs = [
        (motion.label_names[motion.labels[a]], feats[a:b])
        for a, b in zip(edges[:-1], edges[1:], strict=True)
        if motion.label_names[motion.labels[a]] != "idle"
    ]
    names = sorted({n for n, _ in segs})
    train: dict[str, list[np.ndarray]] = {n: [] for n in names}
    test: list[tuple[str, np.ndarray]] = []
    for n, x in segs:
        if len(train[n]) < args.train:
            train[n].append(x)
        else:
            test.append((n, x))
    models = [GaussianHMM(args.states, random_state=args.seed).fit(train[n]) for n in names]
    bank = ModelBank(models)
    pred = [names[int(np.argmax(bank.log_likelihood(x)))] for _, x in test]
    correct = [p == n for p, (n, _) in zip(pred, test, strict=True)]
    elapsed = time.perf_counter() - t0
    confusion = {n: {m: 0 for m in names} for n in names}
    for p, (n, _) in zip(pred, test, strict=True):
        confusion[n][p] += 1
    report = {
        "source": motion.source,
        "frames": motion.n_frames,
        "seconds_of_motion": motion.duration,
        "primitives": names,
        "train_repetitions_per_primitive": args.train,
        "test_segments": len(test),
        "recognition_accuracy": float(np.mean(correct)),
        "confusion": confusion,
        "seconds": elapsed,
    }
    (out / "report.json").write_text(json.dumps(report, indent=2))
    print(
        f"{motion.source}: {motion.n_frames} frames ({motion.duration:.0f} s at {motion.rate:.0f} Hz), "
        f"{len(segs)} primitive segments"
    )
    print(
        f"trained {len(names)} left-right HMMs ({args.states} states, {feats.shape[1]} pose features) "
        f"on the first {args.train} repetitions of each"
    )
    print(f"recognised the other {len(test)} segments: accuracy {report['recognition_accuracy']:.3f}")
    print("confusion (rows: true, columns: recognised):")
    print("      " + " ".join(f"{m:>4s}" for m in names))
    for n in names:
        print(f"{n:>5s} " + " ".join(f"{confusion[n][m]:4d}" for m in names))
    if not args.no_video:
        strip = save_strip(
            motion,
            out / "demonstrator.png",
            frames=[int(e) + int(0.9 * (b - e)) for e, b in zip(edges[:6], edges[1:7], strict=True)],
        )
        video = save_video(motion, out / "demonstrator.mp4", size=256, max_seconds=args.video_seconds)
        print(f"wrote {strip} and {video}")
    print(f"wrote {out / 'report.json'} ({elapsed:.1f} s)")
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="hhmm-gym",
        description=(
            "hhmm-gym: learn human motion primitives and their sequencing online with "
            "incremental hierarchical HMMs (Kulic, Nakamura et al.)."
        ),
    )
    parser.add_argument("-v", "--verbose", action="store_true", help="log debug messages")
    sub = parser.add_subparsers(dest="command", required=True)
    d = sub.add_parser(
        "demo",
        help="primitive HMMs on the synthetic demonstrator (true segments)",
        description=(
            "Performs the paper's protocol with the synthetic demonstrator on the CMU humanoid, cuts "
            "it at the true primitive boundaries, trains one left-right HMM per primitive on its first "
            "repetitions, recognises the remaining segments, and prints accuracy and a confusion "
            "table. Writes report.json, demonstrator.png and demonstrator.mp4 to the run folder. "
            "A check of the primitive HMMs on true segments; the main job, which learns from the "
            "stream itself, is 'hhmm-gym learn'."
        ),
    )
    d.add_argument("--states", type=int, default=6, help="states per primitive HMM (default 6)")
    d.add_argument("--train", type=int, default=4, help="training repetitions per primitive (default 4)")
    d.add_argument("--seed", type=int, default=0, help="demonstrator seed (default 0)")
    d.add_argument("--video-seconds", type=float, default=20.0, help="length of the MP4 (default 20)")
    d.add_argument("--no-video", action="store_true", help="skip the PNG and MP4")
    d.add_argument("--out", help="run folder (default runs/demo-<time>)")
    d.set_defaults(func=cmd_demo)
    demo = sub.add_parser(
        "hmm-demo",
        help="check the HMM core end to end on sampled primitives",
        description=(
            "Samples sequences from known left-right primitive HMMs, learns one HMM per "
            "primitive with Baum-Welch, recognises held-out sequences by likelihood and "
            "prints accuracy, timing and the KL distances between the learned models. "
            "Writes report.json to the run folder."
        ),
    )
    demo.add_argument("--primitives", type=int, default=6, help="number of primitives (default 6)")
    demo.add_argument("--features", type=int, default=62, help="features per frame (default 62)")
    demo.add_argument("--states", type=int, default=8, help="states per primitive HMM (default 8)")
    demo.add_argument("--noise", type=float, default=0.3, help="observation noise std (default 0.3)")
    demo.add_argument("--train", type=int, default=8, help="training sequences per primitive (default 8)")
    demo.add_argument("--test", type=int, default=20, help="held-out sequences per primitive (default 20)")
    demo.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    demo.add_argument("--out", help="run folder (default runs/hmm-demo-<time>)")
    demo.set_defaults(func=cmd_hmm_demo)
    # The main job drives the Gymnasium environment and the learner agent, which live above
    # this package; the command line is the one place that reaches up to them.
    from agents.job import add_generate_parser
    from agents.job import add_parser as add_learn

    add_learn(sub)
    add_generate_parser(sub)
    from agents.tracker_job import add_parsers as add_tracking

    add_tracking(sub)
    from agents.generation_job import add_parser as add_generation

    add_generation(sub)
    from agents.sweep import add_parser as add_sweep

    add_sweep(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Run one subcommand; a bad input or setting is one line on stderr and exit status 2."""
    from .runs import RunFolderError

    parser = build_parser()
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.WARNING, format="%(message)s")
    logger.setLevel(logging.DEBUG if args.verbose else logging.INFO)
    try:
        return int(args.func(args))
    except (ValueError, FileNotFoundError, RunFolderError) as exc:  # AMCError, FormatError, JobError...
        if args.verbose:
            raise
        print(f"hhmm-gym {args.command}: error: {exc}", file=sys.stderr)
        return 2
    finally:
        _drop_empty_run_dirs()


if __name__ == "__main__":
    sys.exit(main())
