"""Evaluate trained tracking policies on held-out generated sequences.

Held-out references: ``--sequences`` sequences of ``--length`` primitives
sampled from the learner's upper HMM with a seed not used in training
(each at least 5 s). For each policy folder given (and the PD-only
baselines, zero offsets, with and without the motors' feedforward and the
policies' reflex, and the do-nothing baseline, the first pose held) and its
root, under Tracking-v1's termination (the pose error, ``--max-pose-error``;
``--termination joint`` for v0's, ``fall`` for whole sequences) and
Tracking-v3's fall rule (``--fall height`` for v0-v2's): the fraction of
each sequence reached and, over the frames reached, the mean
per-body position error (cm, root-relative and global), root position (cm)
and orientation (deg) error, joint error (rad), the share of frames with
every body within 10 cm of the reference ("looks right"), normalised
episode length, normalised return, falls, and the sequence accuracy of the
executed motion re-recognised by the learner's library. Train the
policies first with ``hhmm-gym train-tracker`` (the budget is in each
folder's policy.json). Writes the figures (and the command) to --json.

Usage:
    python scripts/bench_tracking.py --learner runs/bench/learn \
        --policy runs/bench/fixed --policy runs/bench/free [--sequences 4] [--length 8] [--json PATH]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from agents.commands.evaluate import summary_line
from agents.commands.options import add_fall_option
from agents.commands.train_tracker import references, seen_in_training
from agents.tracking import NumpyPolicy, ZeroPolicy, env_settings, evaluate, frozen_pose, sequence_accuracy
from hhmm_gym.runs import write_results


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--learner", required=True, help="a learn run folder")
    ap.add_argument("--policy", action="append", default=[], help="a train-tracker run folder (repeatable)")
    ap.add_argument("--sequences", type=int, default=4)
    ap.add_argument("--length", type=int, default=8)
    ap.add_argument("--seed", type=int, default=1000)
    ap.add_argument(
        "--termination",
        choices=["pose", "joint", "fall"],
        default="pose",
        help="v1 (pose), v0 (joint) or whole sequences (fall: only a fall ends an episode)",
    )
    add_fall_option(ap)
    ap.add_argument(
        "--integrator",
        choices=["euler", "implicitfast"],
        default="euler",
        help="the PD baselines' integrator (v0-v2: euler, v3: implicitfast); policies keep theirs",
    )
    ap.add_argument("--max-pose-error", type=float, default=0.05, help="v1's termination threshold")
    ap.add_argument("--json")
    args = ap.parse_args()
    runs = [(Path(p), NumpyPolicy.load(p)) for p in args.policy]
    # held out: none of the sequences any of the policies was trained or validated on
    avoid = seen_in_training(args.learner, [p for _, p in runs], args.length)
    refs, lr = references(args.learner, args.sequences, args.length, args.seed, avoid=avoid)
    print(
        f"{len(refs)} held-out sequences, "
        f"{min(m.duration for m in refs):.1f}-{max(m.duration for m in refs):.1f} s"
    )
    out = {"command": " ".join(sys.argv), "held_out_seconds": [m.duration for m in refs], "results": {}}
    roots = sorted({p.meta["root"] for _, p in runs}) or ["fixed", "free"]
    ends = {"termination": args.termination, "max_pose_error": args.max_pose_error, "fall": args.fall}
    for root in roots:
        # (name, training steps, policy, env settings): the policies given, PD alone with each of
        # their gains, and PD + reflex with each reflex they were trained on
        mine = [
            (str(d), p.meta.get("steps"), p, env_settings(p.meta)) for d, p in runs if p.meta["root"] == root
        ]
        kinds = {(st["kp_scale"], tuple(st["balance"] or ())) for *_, st in mine} or {(4.0, ())}

        def pd(kp: float, ff: bool, balance: tuple = ()) -> tuple:
            name = "pd_and_reflex_" + "_".join(f"{g:g}" for g in balance) if balance else "pd_only"
            name += f"_kp{kp:g}" + ("_feedforward" if ff else "")
            env = {
                "kp_scale": kp,
                "balance": list(balance) or None,
                "action_filter": 0.0,
                "feedforward": ff,
                "integrator": args.integrator,
            }
            return (name, None, ZeroPolicy(), env)

        # PD with and without the motors' feedforward, with each gain and reflex the policies used
        gains = sorted({kp for kp, _ in kinds})
        reflexes = sorted((kp, b) for kp, b in kinds if b)
        cands = [pd(kp, ff) for kp in gains for ff in (False, True)]
        cands += [pd(kp, ff, b) for kp, b in reflexes for ff in (False, True)]
        for name, steps, pol, env in cands + mine:
            t0 = time.perf_counter()
            res = evaluate(pol, refs, root, record=True, **env, **ends)
            executed = res.pop("executed")
            res.pop("step_errors"), res.pop("tracked_references")
            res["sequence_accuracy"] = sequence_accuracy(lr.library, refs, executed)
            res["seconds"] = time.perf_counter() - t0
            res.update(env)
            if steps is not None:
                res["training_steps"] = steps
            out["results"][f"{root}:{name}"] = res
            print(f"root={root:5s} {name:32s} {summary_line(res)}")
        res = frozen_pose(refs, root, **ends)  # the do-nothing baseline, under the same rules
        out["results"][f"{root}:frozen_pose"] = res
        print(f"root={root:5s} {'frozen_pose':32s} {summary_line(res)}")
    if write_results(args.json, out):
        print(f"wrote {args.json}")


if __name__ == "__main__":
    main()
