"""Example: primitive HMMs on true segments of the synthetic demonstrator (no online learning).

The synthetic demonstrator performs the paper's protocol; the motion is cut
at its true primitive boundaries, one left-right HMM per primitive is trained
on its first ``--train`` repetitions, and the remaining segments are
recognised by likelihood. A check of the HMM core on real poses of the
humanoid, and the smallest use of ``hhmm_gym.hmm``; the main job, which
learns from the stream itself, is ``hhmm-gym learn``.

    python scripts/example_true_segments.py                 # prints accuracy and the confusion table
    python scripts/example_true_segments.py --json out.json --strip demonstrator.png
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

from hhmm_gym.runs import dumps_json

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from hhmm_gym.hmm import GaussianHMM, ModelBank  # noqa: E402
from hhmm_gym.motion import paper_protocol, pose_features  # noqa: E402


def true_segment_recognition(seed: int = 0, states: int = 6, train: int = 4) -> dict:
    """Train one HMM per primitive on true segments, recognise the rest; the report as a dict."""
    t0 = time.perf_counter()
    motion = paper_protocol(seed=seed)
    feats = pose_features(motion).values
    edges = np.append(motion.boundaries, motion.n_frames)
    segs = [
        (motion.label_names[motion.labels[a]], feats[a:b])
        for a, b in zip(edges[:-1], edges[1:], strict=True)
        if motion.label_names[motion.labels[a]] != "idle"
    ]
    names = sorted({n for n, _ in segs})
    training: dict[str, list[np.ndarray]] = {n: [] for n in names}
    test: list[tuple[str, np.ndarray]] = []
    for n, x in segs:
        if len(training[n]) < train:
            training[n].append(x)
        else:
            test.append((n, x))
    bank = ModelBank([GaussianHMM(states, random_state=seed).fit(training[n]) for n in names])
    pred = [names[int(np.argmax(bank.log_likelihood(x)))] for _, x in test]
    confusion = {n: {m: 0 for m in names} for n in names}
    for p, (n, _) in zip(pred, test, strict=True):
        confusion[n][p] += 1
    return {
        "source": motion.source,
        "frames": motion.n_frames,
        "primitives": names,
        "train_repetitions_per_primitive": train,
        "test_segments": len(test),
        "recognition_accuracy": float(np.mean([p == n for p, (n, _) in zip(pred, test, strict=True)])),
        "confusion": confusion,
        "seconds": time.perf_counter() - t0,
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--states", type=int, default=6, help="states per primitive HMM (default 6)")
    ap.add_argument("--train", type=int, default=4, help="training repetitions per primitive (default 4)")
    ap.add_argument("--seed", type=int, default=0, help="demonstrator seed (default 0)")
    ap.add_argument("--json", type=Path, help="write the report here")
    ap.add_argument("--strip", type=Path, help="write a PNG strip of the demonstrator here")
    args = ap.parse_args(argv)
    r = true_segment_recognition(args.seed, args.states, args.train)
    print(
        f"{r['source']}: {r['frames']} frames; trained {len(r['primitives'])} left-right HMMs on the first "
    )
    print(f"{args.train} repetitions of each, recognised the other {r['test_segments']} segments: ")
    print(f"accuracy {r['recognition_accuracy']:.3f} ({r['seconds']:.1f} s)")
    print("confusion (rows: true, columns: recognised):")
    print("      " + " ".join(f"{m:>4s}" for m in r["primitives"]))
    for n in r["primitives"]:
        print(f"{n:>5s} " + " ".join(f"{r['confusion'][n][m]:4d}" for m in r["primitives"]))
    if args.json:
        args.json.write_text(dumps_json(r, indent=2))
    if args.strip:
        from hhmm_gym.motion.render import save_strip

        save_strip(paper_protocol(seed=args.seed), args.strip)
    return 0


if __name__ == "__main__":
    sys.exit(main())
