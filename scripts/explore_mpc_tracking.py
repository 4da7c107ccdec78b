"""How the model-predictive tracker's figures change with its rollouts and horizon (issue 33).

Runs :class:`agents.tracking.SamplingMPC` (predictive sampling planned with
``mujoco.rollout`` on Tracking-v3's own model, around PD + feedforward +
the balance reflex) for every ``SAMPLESxHORIZON`` of ``--grid`` on the same
held-out generated sequences, root free, under Tracking-v3's rules with
whole sequences (only a fall ends an episode), beside the nominal alone
(zero offsets) and the do-nothing baseline (the first pose held). For each:
the fraction of each sequence reached, and over the frames reached the
global and root-relative body error and looks right; looks right over the
whole sequence; falls and why; and the controller's speed as a real-time
factor (simulated seconds per wall-clock second, on the threads given).
With ``--dynamics`` the motors also apply the reference's inverse dynamics,
the feet carrying the body (``TrackingEnv(dynamics=True)``,
:mod:`envs.inverse_dynamics`), in the nominal and in every plan.
Prints a table, writes --json.

Usage:
    python scripts/explore_mpc_tracking.py --learner policies/tracking_fixed --sequences 8 \
        --grid 16x8 32x12 32x16 [--json results/explore_mpc.json]
    python scripts/explore_mpc_tracking.py --sequences 8 --grid 16x24 --dynamics \
        --json results/explore_mpc_dynamics.json
"""

from __future__ import annotations

import argparse
import sys
import time

from agents.commands.evaluate import summary_line
from agents.commands.options import add_dynamics_option
from agents.commands.train_tracker import references
from agents.tracking import MPCConfig, SamplingMPC, ZeroPolicy, evaluate, frozen_pose
from hhmm_gym.runs import write_results


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--learner", default="policies/tracking_fixed", help="a learn run folder or learner.npz")
    ap.add_argument("--sequences", type=int, default=4, help="held-out generated sequences (distinct)")
    ap.add_argument("--length", type=int, default=8, help="primitives per sequence")
    ap.add_argument("--seed", type=int, default=1000, help="seed of the sequences (evaluate's default)")
    ap.add_argument("--grid", nargs="+", default=["32x12"], metavar="SAMPLESxHORIZON", help="settings to run")
    ap.add_argument("--sigma", type=float, default=MPCConfig.sigma, help="noise, action units (x 0.3 rad)")
    ap.add_argument(
        "--substeps", type=int, default=MPCConfig.substeps, help="planning physics steps per frame"
    )
    ap.add_argument("--w-tilt", type=float, default=MPCConfig.w_tilt, help="weight of the tilt cost")
    ap.add_argument(
        "--w-capture", type=float, default=MPCConfig.w_capture, help="weight of the capture point"
    )
    ap.add_argument("--w-effort", type=float, default=MPCConfig.w_effort, help="weight of the offsets' size")
    add_dynamics_option(ap, "for every controller")
    ap.add_argument("--json", help="write the figures here")
    args = ap.parse_args()
    refs, _ = references(args.learner, args.sequences, args.length, args.seed, avoid=[])  # distinct
    rules = {"termination": "fall", "fall": "contact", "integrator": "implicitfast", "feedforward": True}
    if args.dynamics:
        rules["dynamics"] = True
    reflex = MPCConfig().reflex
    out = {"command": " ".join(sys.argv), "rules": rules, "results": {}}
    runs = [("nominal (PD + feedforward + reflex)", ZeroPolicy())]
    for cell in args.grid:
        samples, horizon = (int(v) for v in cell.split("x"))
        cfg = MPCConfig(samples=samples, horizon=horizon, sigma=args.sigma, substeps=args.substeps,
                        w_tilt=args.w_tilt, w_capture=args.w_capture, w_effort=args.w_effort,
                        dynamics=args.dynamics)  # fmt: skip
        runs.append((f"sampling {samples} x {horizon} frames", SamplingMPC(cfg)))
    for name, policy in runs:
        t0 = time.perf_counter()
        res = evaluate(policy, refs, "free", balance=reflex, **rules)
        wall = time.perf_counter() - t0
        res["real_time_factor"] = sum(res["episode_steps"]) / 30.0 / wall
        if isinstance(policy, SamplingMPC):
            res["mpc"] = policy.config.to_dict()
        out["results"][name] = res
        print(
            f"{name:36s} {summary_line(res)}, {res['fall_reasons']}, {res['real_time_factor']:.2f}x real time"
        )
    res = frozen_pose(refs, "free", **rules)
    out["results"]["frozen_pose"] = res
    print(f"{'frozen first pose':36s} {summary_line(res)}")
    if write_results(args.json, out):
        print(f"wrote {args.json}")


if __name__ == "__main__":
    main()
