"""Evaluate the marker front end: online IK accuracy, speed, robustness, and learning from markers.

1. **IK accuracy.** For the synthetic paper protocol and each CMU trial,
   markers are computed from the motion, with or without faults, and solved
   back frame by frame with :class:`~hhmm_gym.motion.ik.MarkerIK`. Reported:
   hinge RMS error (rad) over the 54 hinges the marker set determines (all
   but the two finger joints, which carry no marker and are held at rest),
   and over all 56; marker residual (mm); the largest frame-to-frame change
   of any hinge beyond the true one (rad, a "jump"); frames/s.

   CMU recordings exceed the humanoid's joint limits (a wrist 1 rad past
   its range, say) and the IK stays within them, so each CMU trial is
   solved twice: from markers of the recording as it is ("raw"; error
   against the recording clipped to the limits, the nearest pose the body
   can take) and from markers of the clipped recording ("reachable").
2. **Learning from markers.** The paper protocol streamed as markers,
   through the IK, into segmenter and primitive library: primitives
   formed, their purity, against the same run on joint angles.

Usage:
    python scripts/eval_markers.py [--frames 1800] [--json results/eval_markers.json]
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np
from eval_primitives import PAPER_SIX, primitive_report, run

from hhmm_gym.motion import Motion, load_amc, paper_protocol
from hhmm_gym.motion.amc import default_data_dir
from hhmm_gym.motion.humanoid import hinge_names, hinge_ranges
from hhmm_gym.motion.ik import IKConfig, MarkerIK
from hhmm_gym.motion.markers import markers_from_motion
from hhmm_gym.primitives import LibraryConfig, PrimitiveLibrary
from hhmm_gym.runs import write_results

CONDITIONS = {
    "clean": {},
    "5 mm noise + 10% dropouts": {"noise_mm": 5.0, "dropout": 0.1},
    "5 mm + 10% + 5 swaps": {"noise_mm": 5.0, "dropout": 0.1, "swaps": 5},
}


def clip_to_limits(m: Motion) -> Motion:
    lo, hi = hinge_ranges().T
    q = m.qpos.copy()
    q[:, 7:] = np.clip(q[:, 7:], lo, hi)
    return Motion(q, m.rate, m.source, m.labels, list(m.label_names), m.boundaries)


def ik_case(markers_of: Motion, truth: Motion, faults: dict, seed: int) -> dict:
    """Solve markers of ``markers_of`` with faults; score against ``truth`` (within limits)."""
    mk = markers_from_motion(markers_of, seed=seed, **faults)
    cfg = IKConfig(noise_mm=max(0.5, faults.get("noise_mm", 0.0)))
    ik = MarkerIK(config=cfg)
    t0 = time.perf_counter()
    est, frames = ik.solve_stream(mk)
    fps = len(frames) / (time.perf_counter() - t0)
    err = est.qpos[:, 7:] - truth.qpos[:, 7:]
    keep = [i for i, n in enumerate(hinge_names()) if "fingers" not in n]
    jump = np.abs(np.diff(est.qpos[:, 7:], axis=0)) - np.abs(np.diff(truth.qpos[:, 7:], axis=0))
    per_joint = np.sqrt(np.mean(err**2, axis=0))
    worst = np.argsort(-per_joint)[:5]
    res = np.array([f.residual_mm for f in frames])
    return {
        "rms_determined_rad": float(np.sqrt(np.mean(err[:, keep] ** 2))),
        "rms_all_rad": float(np.sqrt(np.mean(err**2))),
        "residual_mm_median": float(np.nanmedian(res)),
        "max_jump_rad": float(jump.max()),
        "held_frames": int(sum(f.held for f in frames)),
        "nan": bool(np.isnan(est.qpos).any()),
        "frames_per_s": float(fps),
        "worst_joints": {hinge_names()[i]: float(per_joint[i]) for i in worst},
        "dropped_fraction": float(1.0 - mk.visible.mean()),
    }


def learn_case(m: Motion, markers: bool, faults: dict) -> dict:
    if markers:
        mk = markers_from_motion(m, seed=0, **faults)
        m, _ = MarkerIK(config=IKConfig(noise_mm=max(0.5, faults.get("noise_mm", 0.0)))).solve_stream(mk)
    lib = PrimitiveLibrary(rate=m.rate, config=LibraryConfig())
    rep = primitive_report(lib, run([m], lib), PAPER_SIX)
    pur = [p["purity"] for p in rep["primitives"] if not p["spurious"]]
    return {
        "formed": rep["formed"],
        "missing": rep["missing"],
        "spurious": rep["spurious"],
        "min_purity": float(min(pur)) if pur else float("nan"),
        "recognition_accuracy": rep["recognition_accuracy"],
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--frames", type=int, default=1800, help="frames of each motion the IK solves (30 fps)")
    ap.add_argument("--data", default=str(default_data_dir()), help="folder of CMU AMC files")
    ap.add_argument("--json", help="write the figures here")
    args = ap.parse_args()

    motions = {"paper (synthetic)": paper_protocol(0)}
    for f in sorted(Path(args.data).glob("*.amc")):
        motions[f"CMU {f.stem}"] = load_amc(f, rate=30.0)
    out: dict = {"ik": {}, "learning": {}}
    print(f"IK, first {args.frames} frames of each motion; hinge RMS (rad): determined 54 / all 56")
    for name, m in motions.items():
        m = m.slice(0, min(args.frames, m.n_frames))
        reach = clip_to_limits(m)
        variants = {"": m} if name.startswith("paper") else {" raw": m, " reachable": reach}
        for vname, src in variants.items():
            for cname, faults in CONDITIONS.items():
                r = ik_case(src, reach, faults, seed=1)
                out["ik"][f"{name}{vname} / {cname}"] = r
                print(
                    f"  {name + vname:26s} {cname:26s} "
                    f"{r['rms_determined_rad']:.4f} / {r['rms_all_rad']:.4f}  "
                    f"residual {r['residual_mm_median']:5.2f} mm  jump {r['max_jump_rad']:.3f}  "
                    f"held {r['held_frames']}  {r['frames_per_s']:.0f} frames/s"
                )
    print("\nthe paper protocol, learned from joint angles and from markers")
    m = paper_protocol(0)
    for label, markers, faults in (
        ("joint angles", False, {}),
        ("markers, clean", True, {}),
        ("markers, 5 mm + 10% dropouts", True, CONDITIONS["5 mm noise + 10% dropouts"]),
    ):
        r = learn_case(m, markers, faults)
        out["learning"][label] = r
        print(
            f"  {label:30s} formed {' '.join(r['formed'])} (missing {r['missing'] or 'none'}), "
            f"spurious {r['spurious']}, min purity {r['min_purity']:.3f}, "
            f"recognition {r['recognition_accuracy']:.3f}"
        )
    if write_results(args.json, out):
        print(f"\nwrote {args.json}")


if __name__ == "__main__":
    main()
