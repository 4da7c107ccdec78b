"""Foot sliding of generated motion: raw, ``plant_feet`` and ``pin_feet``, against the demonstrator.

A learner watches the CMU trials 13_29 and 13_30 (and, separately, the
synthetic paper protocol); sequences of primitives sampled from its upper
HMM (``--sequences`` distinct walks of up to 10, random states 0, 1, ...)
are joined and rebuilt into poses (:func:`~hhmm_gym.motion.features_to_qpos`),
then fixed up by :func:`~hhmm_gym.motion.humanoid.plant_feet` or
:func:`~hhmm_gym.motion.contacts.pin_feet`. Reported per case (mean and
min-max over the sequences): foot sliding (cm/s), the fraction of hinge
values outside the joint limits, and the RMS jerk of the hinges smoothed
over 2 frames (rad/s^3); then the time ``pin_feet`` takes for a 1000-frame
sequence.

Usage:
    python scripts/bench_contacts.py [--sequences 6] [--learner-dir DIR] [--json out.json]
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from hhmm_gym.evaluation.motion import foot_sliding, jerk, limit_violations
from hhmm_gym.generation import join
from hhmm_gym.learner import IncrementalHHMMLearner, watch
from hhmm_gym.motion import concatenate, features_to_qpos, load_amc, paper_protocol
from hhmm_gym.motion.amc import default_data_dir
from hhmm_gym.motion.contacts import pin_feet
from hhmm_gym.motion.humanoid import plant_feet

RATE = 30.0


def measures(q: np.ndarray) -> dict[str, float]:
    return {
        "sliding_cm_per_s": foot_sliding(q, RATE)["cm_per_s"],
        "limit_fraction": limit_violations(q[:, 7:])["fraction"],
        "jerk_smoothed": jerk(q, RATE, smooth=2.0),
    }


def learner(name: str, cache: Path | None):
    if name == "cmu":
        d = default_data_dir()
        motion = concatenate(
            [
                load_amc(d / f"{t}.amc", rate=RATE, labels=d / "labels" / f"{t}.txt")
                for t in ("13_29", "13_30")
            ]
        )
    else:
        motion = paper_protocol(0)
    path = cache / f"{name}_learner.npz" if cache else None
    if path is not None and path.exists():
        return IncrementalHHMMLearner.load(path), motion
    lr = watch(motion)
    if path is not None:
        lr.save(path)
    return lr, motion


def sequences(lr, n: int) -> list[np.ndarray]:
    seen, out = set(), []
    for rs in range(20 * n):
        ids = lr.upper.sample(10, random_state=rs)
        if len(ids) < 2:
            ids = list(lr.library.primitives)[:10]
        if tuple(ids) in seen:
            continue
        seen.add(tuple(ids))
        out.append(features_to_qpos(join([lr.library.trajectory(p) for p in ids], 10)))
        if len(out) == n:
            break
    return out


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--sequences", type=int, default=6)
    ap.add_argument("--learner-dir", type=Path, default=None, help="keep the learners here between runs")
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args(argv)
    if args.learner_dir:
        args.learner_dir.mkdir(parents=True, exist_ok=True)
    report = {}
    for name in ("cmu", "paper"):
        lr, motion = learner(name, args.learner_dir)
        qs = sequences(lr, args.sequences)
        rows = {"recording": [measures(motion.qpos)], "raw": [], "plant_feet": [], "pin_feet": []}
        for q in qs:
            rows["raw"].append(measures(q))
            rows["plant_feet"].append(measures(plant_feet(q)))
            rows["pin_feet"].append(measures(pin_feet(q, RATE)))
        ids = (list(lr.library.primitives) * 100)[:100]
        long = features_to_qpos(join([lr.library.trajectory(p) for p in ids], 10))[:1000]
        t0 = time.perf_counter()
        pin_feet(long, RATE)
        seconds = time.perf_counter() - t0
        report[name] = {"sequences": len(qs), "frames": [len(q) for q in qs], "pin_feet_s_per_1000": seconds}
        print(
            f"\n{name}: {len(qs)} sequences of {[len(q) for q in qs]} frames; pin_feet {seconds:.2f} s / 1000"
        )
        print(f"{'':12s} {'sliding cm/s':>24s} {'limit fraction':>24s} {'jerk rad/s^3':>24s}")
        for case, rs in rows.items():
            stats = {}
            cells = []
            for k in rs[0]:
                v = np.array([r[k] for r in rs])
                stats[k] = {"mean": float(v.mean()), "min": float(v.min()), "max": float(v.max())}
                cells.append(f"{v.mean():8.3f} [{v.min():6.3f}-{v.max():6.3f}]")
            report[name][case] = stats
            print(f"{case:12s} " + " ".join(f"{c:>24s}" for c in cells))
    if args.json:
        args.json.write_text(json.dumps(report, indent=2))
    return report


if __name__ == "__main__":
    main()
