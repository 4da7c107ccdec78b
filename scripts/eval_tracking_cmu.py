"""Can real human motion be executed? The shared CMU recordings tracked under Tracking-v1, per exercise.

Each labelled AMC recording (``--data``, default ``../shared/data/cmu``) is
cut into consecutive clips of ``--clip`` seconds; every clip is tracked from
its first frame under Tracking-v1's rules (an episode ends when the pose
error passes ``--max-pose-error``, or on a fall) by: the PD actuators alone
(root fixed and free), PD + the balance reflex (free), the same with the
motors' feedforward (``TrackingEnv(feedforward=True)``), and each policy
given (``--policy``, on the root it was trained for, with its env settings).
Every step's errors are attributed to the exercise of the reference frame
it tracks, so each exercise gets: its mean body error (cm, root-relative and
global), joint error (rad), the share of its frames with every body within
10 cm of the reference ("looks right"), and the share of its frames reached
before the episode ended ("reached": an exercise that makes the humanoid
fail is reached less).

With ``--v3`` the controllers run on Tracking-v3's physics and fall rule
(MuJoCo's implicit-fast integrator; a body other than the feet on the floor
or the torso tilted 0.7 rad from the reference's is a fall): PD +
feedforward with the root fixed and, free, with the reflex; ``--mpc
SAMPLESxHORIZON`` adds the model-predictive tracker (free root), and the
cells give the global body error too. ``--dynamics`` (with ``--v3``) adds PD
+ feedforward + reflex on motors that also apply the reference's inverse
dynamics, the feet carrying the body (``TrackingEnv(dynamics=True)``), and
runs the tracker of ``--mpc`` on them.

Usage:
    python scripts/eval_tracking_cmu.py [--clip 2] [--policy policies/tracking_fixed ...]
        [--json results/eval_tracking_cmu.json] [--markdown results/eval_tracking_cmu.md]
    python scripts/eval_tracking_cmu.py --v3 --mpc 32x12 --json results/eval_tracking_cmu_v3.json \
        --markdown results/eval_tracking_cmu_v3.md
    python scripts/eval_tracking_cmu.py --v3 --dynamics --mpc 16x24 \
        --json results/eval_tracking_cmu_dynamics.json --markdown results/eval_tracking_cmu_dynamics.md
"""

from __future__ import annotations

import argparse
import sys
import time
from collections import defaultdict
from pathlib import Path

import numpy as np

from agents.commands.options import add_data_option, add_dynamics_option
from agents.tracking import MPCConfig, NumpyPolicy, SamplingMPC, ZeroPolicy, env_settings, evaluate
from hhmm_gym.motion import load_amc
from hhmm_gym.motion.amc import default_data_dir
from hhmm_gym.runs import write_report

RATE = 30.0
REFLEX = [45.0, 8.0, 30.0, 3.0]
KEYS = ("body_error_cm", "body_error_global_cm", "mean_joint_error", "looks_right")


def clips(folder: Path, seconds: float) -> list:
    """Every labelled recording of ``folder`` in clips of ``seconds`` (the last joins the one before)."""
    out = []
    for f in sorted(folder.glob("*.amc")):
        lab = folder / "labels" / f"{f.stem}.txt"
        if not lab.exists():
            continue
        m = load_amc(f, rate=RATE, labels=lab)
        n = int(round(seconds * RATE))
        starts = list(range(0, m.n_frames - n // 2, n)) or [0]
        for k, a in enumerate(starts):
            b = m.n_frames if k == len(starts) - 1 else a + n
            c = m.slice(a, b)
            c.source = f"{f.stem}[{a}:{b}]"
            out.append(c)
    return out


def per_exercise(refs: list, res: dict) -> dict:
    """Each exercise's mean of every per-step error, and the share of its frames reached."""
    acc: dict[str, dict[str, list]] = defaultdict(lambda: defaultdict(list))
    total: dict[str, int] = defaultdict(int)
    for ref, steps in zip(refs, res["step_errors"], strict=True):
        names = ref.label_names
        lab = np.asarray(ref.labels)
        for t in range(1, ref.n_frames - 3):  # frames an episode can reach (lookahead 3)
            if lab[t] >= 0:
                total[names[lab[t]]] += 1
        for j in range(len(steps["body_error_cm"])):
            t = j + 1  # step j tracks reference frame j + 1
            if lab[t] < 0:
                continue
            for k in KEYS:
                acc[names[lab[t]]][k].append(steps[k][j])
    out = {}
    for ex in sorted(total):
        vals = acc.get(ex, {})
        n = len(vals.get("body_error_cm", []))
        out[ex] = {k: (float(np.mean(vals[k])) if n else None) for k in KEYS}
        out[ex]["reached"] = n / total[ex]
        out[ex]["frames"] = total[ex]
    return out


def markdown(doc: dict) -> str:
    v3 = doc.get("v3", False)
    unit = "root-relative / global" if v3 else "root-relative"
    lines = [
        f"# Tracking the CMU recordings (Tracking-{'v3' if v3 else 'v1'})",
        "",
        f"`{doc['command']}`: {doc['clips']} clips of {doc['clip_seconds']:g} s, {doc['seconds']:.0f} s.",
        "",
        f"Per exercise: body error, cm ({unit}) / looks right (share of frames with every body",
        "within 10 cm) / reached (share of the exercise's frames tracked before the episode ended).",
        "",
    ]
    ctrls = list(doc["controllers"])
    lines += ["| exercise | " + " | ".join(ctrls) + " |", "| --- |" + " --- |" * len(ctrls)]
    exercises = sorted({e for c in doc["controllers"].values() for e in c["per_exercise"]})
    for ex in exercises:
        cells = []
        for c in ctrls:
            d = doc["controllers"][c]["per_exercise"].get(ex)
            if d is None or d["body_error_cm"] is None:
                cells.append("- / - / 0.00")
            elif v3:
                cells.append(
                    f"{d['body_error_cm']:.1f} / {d['body_error_global_cm']:.1f} / {d['looks_right']:.2f} / "
                    f"{d['reached']:.2f}"
                )
            else:
                cells.append(f"{d['body_error_cm']:.1f} / {d['looks_right']:.2f} / {d['reached']:.2f}")
        lines.append(f"| {ex} | " + " | ".join(cells) + " |")
    cells = []
    for c in ctrls:
        d = doc["controllers"][c]
        glob = f" / {d['body_error_global_cm']:.1f}" if v3 else ""
        cells.append(
            f"{d['body_error_cm']:.1f}{glob} / {d['looks_right']:.2f} / {d['normalised_episode_length']:.2f}"
        )
    lines.append("| all clips | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    add_data_option(ap, "labelled AMC folder")
    ap.add_argument(
        "--clip", type=float, default=2.0, help="seconds per clip, each tracked from its start (default 2)"
    )
    ap.add_argument("--policy", action="append", default=[], help="a policy folder (repeatable)")
    ap.add_argument("--max-pose-error", type=float, default=0.05, help="Tracking-v1's termination threshold")
    ap.add_argument("--v3", action="store_true", help="Tracking-v3's physics and fall rule (above)")
    ap.add_argument("--mpc", metavar="SAMPLESxHORIZON", help="with --v3: also the model-predictive tracker")
    add_dynamics_option(ap, "with --v3: adds a reflex row on these motors, and --mpc's tracker runs on them")
    ap.add_argument("--json", type=Path)
    ap.add_argument("--markdown", type=Path)
    args = ap.parse_args(argv)
    if (args.mpc or args.dynamics) and not args.v3:
        ap.error("--mpc and --dynamics run on Tracking-v3: add --v3")
    folder = args.data or default_data_dir()
    refs = clips(folder, args.clip)
    if not refs:
        ap.error(f"no labelled AMC recordings in {folder} (labels/NAME.txt beside them)")
    cands = [
        ("pd_fixed", "fixed", ZeroPolicy(), {"kp_scale": 4.0}),
        ("pd_free", "free", ZeroPolicy(), {"kp_scale": 4.0}),
        ("pd_reflex_free", "free", ZeroPolicy(), {"kp_scale": 4.0, "balance": REFLEX}),
        ("pd_feedforward_fixed", "fixed", ZeroPolicy(), {"kp_scale": 4.0, "feedforward": True}),
        (
            "pd_feedforward_reflex_free",
            "free",
            ZeroPolicy(),
            {"kp_scale": 4.0, "balance": REFLEX, "feedforward": True},
        ),
    ]
    if args.v3:
        v3 = {"kp_scale": 4.0, "feedforward": True, "integrator": "implicitfast", "fall": "contact"}
        cands = [
            ("pd_feedforward_fixed", "fixed", ZeroPolicy(), v3),
            ("pd_feedforward_reflex_free", "free", ZeroPolicy(), {**v3, "balance": REFLEX}),
        ]
        dyn = {**v3, "balance": REFLEX, "dynamics": True}
        if args.dynamics:
            cands.append(("pd_feedforward_reflex_dynamics_free", "free", ZeroPolicy(), dyn))
        if args.mpc:
            samples, horizon = (int(v) for v in args.mpc.split("x"))
            mpc = SamplingMPC(MPCConfig(samples=samples, horizon=horizon, dynamics=args.dynamics))
            name = f"mpc_{args.mpc}" + ("_dynamics" if args.dynamics else "") + "_free"
            cands.append((name, "free", mpc, dyn if args.dynamics else {**v3, "balance": REFLEX}))
    for p in args.policy:
        pol = NumpyPolicy.load(p)
        cands.append((p, pol.meta["root"], pol, env_settings(pol.meta)))
    t0 = time.perf_counter()
    doc: dict = {
        "command": " ".join(
            ["python scripts/eval_tracking_cmu.py", *(sys.argv[1:] if argv is None else argv)]
        ),
        "clip_seconds": args.clip,
        "clips": len(refs),
        "v3": args.v3,
        "controllers": {},
    }
    for name, root, pol, env in cands:
        res = evaluate(pol, refs, root, record=True, **env, max_pose_error=args.max_pose_error, progress=name)
        res.pop("executed"), res.pop("tracked_references")
        ex = per_exercise(refs, res)
        res.pop("step_errors")
        doc["controllers"][name] = {"root": root, **env, **res, "per_exercise": ex}
        print(
            f"{name:28s} root={root:5s} body error {res['body_error_cm']:.1f} cm, looks right "
            f"{res['looks_right']:.2f}, episode length {res['normalised_episode_length']:.3f}, "
            f"falls {res['falls']}/{res['episodes']}"
        )
    doc["seconds"] = time.perf_counter() - t0
    print("\n" + write_report(args.json, args.markdown, doc, markdown))


if __name__ == "__main__":
    main()
