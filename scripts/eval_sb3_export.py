"""A policy's SB3 zip against its float32 numpy export, on ``hhmm-gym evaluate``'s held-out draw.

``hhmm-gym evaluate`` runs the export (``NumpyPolicy``); an SB3 user runs the zip (``load_sb3``,
behind the same observation normaliser). The two act alike to float32 rounding; with the root free
that is enough to move where the falls come. This script runs both on the same held-out sequences
(whole sequences, as ``evaluate --whole``) and measures how far their actions differ on the states
the export visits.

Usage::

    python scripts/eval_sb3_export.py policies/tracking_distilled_dynamics_32 \\
        --json results/evaluation_perturbed/sb3_vs_export.json
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

import envs  # noqa: F401  (registers the ids)
from agents.commands.evaluate import policy_learner
from agents.commands.train_tracker import references, seen_in_training
from agents.tracking import NumpyPolicy, env_settings, evaluate, load_sb3
from hhmm_gym.runs import dumps_json


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("policy", help="a policy folder with policy.npz/json and sb3_model.zip")
    p.add_argument("--sequences", type=int, default=8, help="held-out sequences (evaluate's draw)")
    p.add_argument("--length", type=int, default=8, help="primitives per sequence")
    p.add_argument("--seed", type=int, default=1000, help="seed of the held-out sequences")
    p.add_argument("--json", help="write the figures here")
    args = p.parse_args(argv)
    t0 = time.perf_counter()
    pol = NumpyPolicy.load(args.policy)
    learner = policy_learner(args.policy, pol.meta.get("learner"))
    avoid = seen_in_training(learner, [pol], args.length)
    refs, _ = references(learner, args.sequences, args.length, args.seed, avoid=avoid)
    model, _ = load_sb3(args.policy)
    root = pol.meta.get("root", "fixed")
    env = {**env_settings(pol.meta), "fall": "contact", "termination": "fall"}

    def sb3(obs: np.ndarray) -> np.ndarray:
        return model.predict(pol.normalise(obs).astype(np.float32), deterministic=True)[0]

    diffs: list[np.ndarray] = []

    def export_and_compare(obs: np.ndarray) -> np.ndarray:
        a = pol(obs)  # (in [-1, 1])
        diffs.append(np.abs(a - np.clip(sb3(obs), -1.0, 1.0)))
        return a

    runs = {
        "export": evaluate(export_and_compare, refs, root, **env),
        "sb3_zip": evaluate(sb3, refs, root, **env),
    }
    d = np.concatenate(diffs)
    doc = {
        "format": "hhmm-gym/sb3-vs-export",
        "version": 1,
        "policy": Path(args.policy).as_posix(),
        "sequences": args.sequences,
        "length": args.length,
        "seed": args.seed,
        "action_difference": {
            "steps": len(diffs),
            "mean": float(d.mean()),
            "rms": float(np.sqrt(np.mean(d**2))),
            "max": float(d.max()),
        },
    }
    for name, r in runs.items():
        doc[name] = {
            k: r[k] for k in ("normalised_episode_length", "falls", "episode_lengths", "body_error_global_cm")
        }
        print(
            f"{name:8s} reached {r['normalised_episode_length']:.3f}, falls {r['falls']}/{len(refs)}, "
            f"per sequence {[round(float(x), 3) for x in r['episode_lengths']]}"
        )
    a = doc["action_difference"]
    print(
        f"actions differ per entry on the export's {a['steps']} states: mean {a['mean']:.2g}, "
        f"RMS {a['rms']:.2g}, max {a['max']:.2g}"
    )
    doc["seconds"] = time.perf_counter() - t0
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(dumps_json(doc, indent=2))
        print(f"wrote {args.json}")


if __name__ == "__main__":
    main()
