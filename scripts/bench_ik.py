"""Online marker IK: hhmm-gym's MarkerIK (Levenberg-Marquardt on mj_jacSite) against mink, same process.

mink (differential IK on MuJoCo, a QP per step; ``pip install mink daqp``) is
the field's standard for this; it is the peer here. Both solve the same
marker streams frame by frame, warm-started from their own last solution,
within the joint limits:

* **MarkerIK**: :class:`hhmm_gym.motion.ik.MarkerIK` with its defaults
  (6 LM iterations per frame after the first, Huber weights, a smoothness
  prior, swap relabelling);
* **mink**: one position-only ``FrameTask`` per marker site (cost 1; a
  missing marker's cost is 0 for that frame), a ``PostureTask`` towards
  the last solution (cost 1e-3) and a ``ConfigurationLimit``; ``--mink-iterations``
  QP steps per frame (solver daqp, damping 1e-3, dt 1). Its first frame
  starts from MarkerIK's first solution (mink has no cold start of its own).

Motions: the first ``--frames`` frames of the synthetic paper protocol and of
each CMU trial clipped to the joint limits (reachable), with clean markers
and with 5 mm noise + 10% dropouts. Reported: hinge RMS error (rad) over the
54 hinges the markers determine, marker residual (mm) and frames/s.

Usage:
    python scripts/bench_ik.py [--frames 600] [--mink-iterations 6] [--json results/bench_ik.json]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
from eval_markers import clip_to_limits

from agents.commands.options import add_data_option
from hhmm_gym.motion import load_amc, paper_protocol
from hhmm_gym.motion.amc import default_data_dir
from hhmm_gym.motion.humanoid import hinge_names
from hhmm_gym.motion.ik import IKConfig, MarkerIK
from hhmm_gym.motion.markers import marker_model, marker_names, markers_from_motion
from hhmm_gym.runs import write_results

CONDITIONS = {"clean": {}, "5 mm noise + 10% dropouts": {"noise_mm": 5.0, "dropout": 0.1}}


def mink_stream(markers, q0: np.ndarray, iterations: int) -> tuple[np.ndarray, np.ndarray]:
    """mink's differential IK over a marker stream; poses (T, nq) and marker residuals (T,) in mm."""
    import mink

    model = marker_model()
    cfg = mink.Configuration(model, q0.copy())
    names = marker_names()
    tasks = [mink.FrameTask(f"marker_{n}", "site", position_cost=1.0, orientation_cost=0.0) for n in names]
    posture = mink.PostureTask(model, cost=1e-3)
    limits = [mink.ConfigurationLimit(model)]
    sites = [model.site(f"marker_{n}").id for n in names]
    out = np.empty((markers.n_frames, model.nq))
    res = np.empty(markers.n_frames)
    for t in range(markers.n_frames):
        pos = markers.positions[t]
        seen = np.isfinite(pos).all(axis=1)
        for task, p, ok in zip(tasks, pos, seen, strict=True):
            task.set_position_cost(1.0 if ok else 0.0)
            task.set_target(mink.SE3.from_translation(p if ok else np.zeros(3)))
        posture.set_target(cfg.q.copy())
        for _ in range(iterations):
            vel = mink.solve_ik(cfg, [*tasks, posture], 1.0, "daqp", damping=1e-3, limits=limits)
            cfg.integrate_inplace(vel, 1.0)
        out[t] = cfg.q
        got = cfg.data.site_xpos[sites]
        res[t] = 1000 * float(np.sqrt(np.mean(np.sum((got[seen] - pos[seen]) ** 2, axis=1))))
    return out, res


def score(q: np.ndarray, truth: np.ndarray) -> float:
    keep = [i for i, n in enumerate(hinge_names()) if "fingers" not in n]
    return float(np.sqrt(np.mean((q[:, 7:] - truth[:, 7:])[:, keep] ** 2)))


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--frames", type=int, default=600, help="frames of each motion (30 fps, default 600)")
    ap.add_argument("--mink-iterations", type=int, default=6, help="mink QP steps per frame (default 6)")
    add_data_option(ap, "CMU AMC folder")
    ap.add_argument("--json", type=Path)
    args = ap.parse_args(argv)
    try:
        import mink  # noqa: F401
    except ImportError:
        ap.error("mink is the peer of this benchmark: pip install -c constraints.txt mink daqp")
    motions = {"paper (synthetic)": paper_protocol(0)}
    for f in sorted((args.data or default_data_dir()).glob("*.amc")):
        motions[f"CMU {f.stem} reachable"] = clip_to_limits(load_amc(f, rate=30.0))
    doc: dict = {
        "command": " ".join(["python scripts/bench_ik.py", *(sys.argv[1:] if argv is None else argv)]),
        "cases": {},
    }
    print(f"{'motion / markers':52s} {'MarkerIK rad / mm / fps':>26s} {'mink rad / mm / fps':>24s}  speed")
    for name, m in motions.items():
        m = m.slice(0, min(args.frames, m.n_frames))
        for cname, faults in CONDITIONS.items():
            mk = markers_from_motion(m, seed=1, **faults)
            ik = MarkerIK(config=IKConfig(noise_mm=max(0.5, faults.get("noise_mm", 0.0))))
            t0 = time.perf_counter()
            ours, frames = ik.solve_stream(mk)
            t_ours = time.perf_counter() - t0
            q0 = ours.qpos[0]
            t0 = time.perf_counter()
            theirs, res = mink_stream(mk, q0, args.mink_iterations)
            t_mink = time.perf_counter() - t0
            n = mk.n_frames
            case = {
                "marker_ik": {
                    "rms_determined_rad": score(ours.qpos, m.qpos),
                    "residual_mm_median": float(np.nanmedian([f.residual_mm for f in frames])),
                    "frames_per_s": n / t_ours,
                },
                "mink": {
                    "rms_determined_rad": score(theirs, m.qpos),
                    "residual_mm_median": float(np.nanmedian(res)),
                    "frames_per_s": n / t_mink,
                    "iterations_per_frame": args.mink_iterations,
                },
            }
            case["speed_ratio"] = case["marker_ik"]["frames_per_s"] / case["mink"]["frames_per_s"]
            doc["cases"][f"{name} / {cname}"] = case
            a, b = case["marker_ik"], case["mink"]
            cells = [
                f"{d['rms_determined_rad']:.4f} / {d['residual_mm_median']:5.2f} / {d['frames_per_s']:4.0f}"
                for d in (a, b)
            ]
            print(f"{name + ' / ' + cname:52s} {cells[0]}   {cells[1]}  {case['speed_ratio']:.1f}x")
    write_results(args.json, doc, 1)


if __name__ == "__main__":
    main()
