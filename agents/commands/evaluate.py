"""``hhmm-gym evaluate``: run a tracking policy on held-out generated sequences, report how it tracks."""

from __future__ import annotations

import argparse
import logging
from dataclasses import replace
from pathlib import Path

import numpy as np

from hhmm_gym.runs import dumps_json, new_run_dir, output_header

from ..tracking import (
    MPCConfig,
    NumpyPolicy,
    SamplingMPC,
    ZeroPolicy,
    env_settings,
    evaluate,
    frozen_pose,
    perturbed_spread,
    sequence_accuracy,
)
from .options import JobError, add_dynamics_option, add_fall_option, at_least, check_seed, command_settings
from .train_tracker import learner_file, references, seen_in_training

log = logging.getLogger("hhmm_gym")


NAME = "evaluate"
HELP = "run a tracking policy on held-out generated sequences and report how well it follows them"
DESCRIPTION = (
    "Runs a trained policy (a train-tracker run folder), the PD-only baseline and the do-nothing "
    "baseline (the first pose held) on N generated sequences it was not trained on, from their first "
    "frame, with Tracking-v1's termination (the pose error of body positions and joints past 0.05 "
    "ends an episode; --whole: only a fall does) and Tracking-v3's fall rule (--fall), and reports "
    "the fraction of each sequence reached and, over the frames reached, the mean "
    "per-body position error (cm, root-relative and global), root position and orientation error, "
    "joint error (rad), the share of frames with every body within 10 cm of the reference (looks "
    "right), normalised episode length and return, and falls; then streams the executed motion back "
    "through the learner's primitive library and compares the recognised primitive sequence with "
    "the intended one (sequence accuracy = 1 - edit distance / length). Writes evaluation.json and, "
    "with --video, evaluation.mp4 (reference on the left, executed humanoid on the right)."
)


def add_arguments(p: argparse.ArgumentParser) -> None:
    """The options of ``hhmm-gym evaluate``: the policy, the held-out sequences and their rules, the
    planner (``--mpc``), the output."""
    p.add_argument("policy", help="a train-tracker run folder (policy.npz + policy.json)")
    p.add_argument(
        "--learner", help="the learner whose sequences to generate (default: the one in policy.json)"
    )
    p.add_argument("--root", choices=["fixed", "free"], help="default: the root the policy was trained with")
    p.add_argument("--sequences", type=int, default=4, help="held-out sequences")
    p.add_argument("--length", type=int, default=8, help="primitives per sequence")
    p.add_argument("--seed", type=int, default=1000, help="seed of the held-out sequences")
    add_fall_option(p)
    p.add_argument(
        "--whole",
        action="store_true",
        help="run whole sequences: only a fall ends an episode (default: also the pose error past 0.05)",
    )
    p.add_argument(
        "--mpc",
        action="store_true",
        help="also run the model-predictive tracker (SamplingMPC, the teacher of distill-tracker; with the "
        "root free only, on Tracking-v3's physics; slow: about a quarter of real time); with --video it "
        "writes evaluation_mpc.mp4 too",
    )
    add_dynamics_option(
        p,
        "with --mpc, for the planner; adds the baseline 'reflex_dynamics' (PD + feedforward + reflex + "
        "inverse dynamics, zero offsets)",
    )
    p.add_argument(
        "--repeats",
        type=int,
        default=0,
        help="also run the policy and the PD and reflex baselines (not the planner or the frozen pose) "
        "N more times with 1e-6 noise on every action (the float32 export and its SB3 model differ by "
        "about 1e-7), and report the spread of their figures: with the root free a run is one draw of "
        "where the falls come",
    )
    p.add_argument("--video", action="store_true", help="write evaluation.mp4")
    p.add_argument("--out", help="run folder (default runs/eval-<time>; the policy folder is never written)")


def policy_learner(policy_dir: str | Path, recorded: str | None) -> str | None:
    """The learner a policy was trained with, from its ``policy.json`` ``learner`` entry.

    Policies keep a copy (``learner.npz``) and name it relative to their folder, so a
    committed or copied policy finds it anywhere. A policy trained before that names an
    absolute path on the machine that trained it; where that path is gone the caller is
    told what to pass instead of failing deep inside the loader.
    """
    if recorded is None:
        return None
    p = Path(recorded)
    if not p.is_absolute():
        p = Path(policy_dir) / p
    if not p.exists():
        raise JobError(
            f"{policy_dir}/policy.json names the learner it was trained with as {recorded}, which is not "
            "here; pass --learner RUN (the learn run folder the policy was trained with, e.g. the output "
            "of 'hhmm-gym learn --no-video')"
        )
    return str(p)


def run(args: argparse.Namespace) -> int:
    at_least("--sequences", args.sequences, 1, "held-out sequences")
    at_least("--length", args.length, 1, "primitives per sequence")
    at_least("--repeats", args.repeats, 0, "runs")
    check_seed("--seed", args.seed)
    if args.learner:
        learner_file(args.learner)
    policy = NumpyPolicy.load(args.policy)
    root = args.root or policy.meta.get("root", "fixed")
    learner_dir = args.learner or policy_learner(args.policy, policy.meta.get("learner"))
    avoid = seen_in_training(learner_dir, [policy], args.length)  # held out: not trained on
    refs, lr = references(learner_dir, args.sequences, args.length, args.seed, avoid=avoid)
    out = new_run_dir(args.out, "eval")
    env = env_settings(policy.meta)
    rules = {"fall": args.fall, "termination": "fall" if args.whole else "pose"}
    report = {
        **output_header("hhmm-gym/tracking-evaluation", 1, command_settings(args)),
        "root": root,
        "sequences": args.sequences,
        **env,
        **rules,
    }
    runs = [
        ("policy", policy, env),
        ("pd_only", ZeroPolicy(), {**env, "balance": None, "action_filter": 0.0}),
    ]
    if env["balance"]:
        runs.append(("reflex_only", ZeroPolicy(), env))
    if args.mpc:
        if root != "free":
            raise JobError("--mpc plans for the free root (--root free)")
        teacher = MPCConfig(**{k: v for k, v in policy.meta.get("teacher", {}).items() if k != "kind"})
        if args.dynamics:
            teacher = replace(teacher, dynamics=True)
        v3 = {**env, "balance": teacher.reflex, "feedforward": True, "integrator": "implicitfast"}
        v3["dynamics"] = teacher.dynamics
        if teacher.dynamics and not env.get("dynamics"):  # (reflex_only has them for a student that does)
            runs.append(("reflex_dynamics", ZeroPolicy(), {**v3, "action_filter": 0.0}))
        runs.append(("mpc", SamplingMPC(teacher), v3))
    elif args.dynamics:
        raise JobError("--dynamics applies to the planner: give --mpc too (and --root free)")
    for name, pol, settings in runs:
        res = evaluate(pol, refs, root, record=True, **settings, **rules, progress=name)
        executed, tracked = res.pop("executed"), res.pop("tracked_references")
        step_errors = [e["body_error_cm"] for e in res.pop("step_errors")]
        if lr is not None:
            res["sequence_accuracy"] = sequence_accuracy(lr.library, refs, executed)
        report[name] = res
        print(f"{name:11s} root={root}: {summary_line(res)}")
        if args.repeats and name != "mpc":  # (the planner: a quarter of real time a run)
            res["perturbed"] = perturbed_spread(pol, refs, root, args.repeats, **settings, **rules)
            print(f"{'':11s} {spread_line(res['perturbed'])}")
        if name in ("policy", "mpc") and args.video:
            video = "evaluation.mp4" if name == "policy" else "evaluation_mpc.mp4"
            _video(refs, executed, step_errors, out / video, tracked=tracked)
    # the do-nothing baseline: the first pose held, under the same rules (much of a sequence is standing)
    report["frozen_pose"] = frozen_pose(refs, root, **rules)
    print(f"{'frozen_pose':11s} root={root}: {summary_line(report['frozen_pose'])}")
    (out / "evaluation.json").write_text(dumps_json(report, indent=2))
    videos = " and evaluation.mp4" + (" and evaluation_mpc.mp4" if args.mpc else "") if args.video else ""
    print(f"wrote {out}/evaluation.json{videos}")
    return 0


def spread_line(spread: dict) -> str:
    """One line of a :func:`~agents.tracking.evaluation.perturbed_spread` result."""

    def span(key: str, fmt: str) -> str:
        d = spread[key]
        return f"{d['mean']:{fmt}} ({d['min']:{fmt}}-{d['max']:{fmt}})"

    return (
        f"{spread['repeats']} runs with {spread['scale']:g} action noise: reached "
        f"{span('normalised_episode_length', '.3f')}, looks right of the whole sequence "
        f"{span('looks_right_of_sequence', '.2f')}, global body error "
        f"{span('body_error_global_cm', '.1f')} cm, falls {span('falls', '.1f')}"
    )


def summary_line(res: dict) -> str:
    """One line of an :func:`~agents.tracking.evaluation.evaluate` (or ``frozen_pose``) result's figures.

    The fraction of the sequence reached comes first: the errors after it are over the frames reached.
    """
    line = (
        f"reached {res['normalised_episode_length']:.3f}; over the frames reached: "
        f"body error {res['body_error_cm']:.1f} cm (global {res['body_error_global_cm']:.1f}), "
        f"root {res['root_position_error_cm']:.1f} cm / {res['root_orientation_error_deg']:.1f} deg, "
        f"joints {res['mean_joint_error']:.3f} rad, looks right {res['looks_right']:.2f}; "
        f"looks right of the whole sequence {res.get('looks_right_of_sequence', float('nan')):.2f}, "
    )
    if "normalised_return" in res:
        line += f"return {res['normalised_return']:.3f}, "
    line += f"falls {res['falls']}/{res['episodes']}"
    if "sequence_accuracy" in res:
        line += f", sequence accuracy {res['sequence_accuracy']:.3f}"
    return line


def _video(
    references: list,
    executed: list[np.ndarray],
    errors: list,
    path: Path,
    size: int = 240,
    tracked: list[np.ndarray] | None = None,
) -> Path:
    """Every evaluated sequence in turn: the reference (left) and the executed humanoid (right).

    Each panel is labelled: "reference" with the primitive it is performing, "executed" with its
    mean body error (cm, root-relative) at that frame, and the sequence's number. ``tracked``: the
    references as the env tracked them (``evaluate``'s ``tracked_references``: on the floor, clipped
    to the joint ranges), drawn instead of the raw ones.
    """
    import imageio
    from PIL import Image, ImageDraw

    from hhmm_gym.motion.render import MotionRenderer

    def label(img: np.ndarray, lines: list[str]) -> np.ndarray:
        im = Image.fromarray(img)
        draw = ImageDraw.Draw(im)
        for k, text in enumerate(lines):
            draw.text((6, 4 + 12 * k), text, fill=(255, 255, 255))
        return np.asarray(im)

    with (
        MotionRenderer(size, size) as r,
        imageio.get_writer(path, fps=references[0].rate, macro_block_size=16) as w,
    ):
        for i, (ref, exe, err) in enumerate(zip(references, executed, errors, strict=True)):
            shown = ref.qpos if tracked is None else tracked[i]
            for t in range(len(exe)):
                k = min(t, ref.n_frames - 1)
                lab = int(ref.labels[k]) if ref.labels is not None else -1
                prim = ref.label_names[lab] if 0 <= lab < len(ref.label_names) else "-"
                e = err[t - 1] if t > 0 else 0.0  # the error after step t (frame 0 is the reference's pose)
                left = label(r.render(shown[k]), [f"reference  {i + 1}/{len(references)}", prim])
                right = label(r.render(exe[t]), ["executed", f"body error {e:.1f} cm"])
                w.append_data(np.concatenate([left, right], axis=1))
    return path
