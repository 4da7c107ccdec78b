"""Benchmark the environments against the bare MuJoCo loops they wrap.

* DemoStream-v0: steps per second of ``env.step`` (a copy-the-frame action)
  beside a bare loop that sets the same qpos and calls ``mj_forward``
  (and ``mj_kinematics``, which is what the env calls) per frame.
* Tracking-v0 (fixed and free root, zero action): steps per second beside a
  bare loop of the same model with the same number of ``mj_step`` substeps
  per control step.

One process, best of --repeats; ratios = env / bare (1 = no overhead).

Usage:
    python scripts/bench_envs.py [--steps 3000] [--repeats 3] [--json PATH]
"""

from __future__ import annotations

import argparse
import time

import mujoco
import numpy as np

import envs  # noqa: F401
from envs import DemoStreamEnv, TrackingEnv
from hhmm_gym.runs import dumps_json


def rate(fn, n: int, repeats: int) -> float:
    best = np.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn(n)
        best = min(best, time.perf_counter() - t0)
    return n / best


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--steps", type=int, default=3000)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--json")
    args = ap.parse_args()
    out = {}
    demo = DemoStreamEnv()
    n = min(args.steps, demo.n_steps)

    def run_demo(k: int) -> None:
        obs, _ = demo.reset()
        for _ in range(k):
            obs, *_ = demo.step(obs)

    q = demo.motion.qpos
    m, d = demo.model, mujoco.MjData(demo.model)

    def bare(fn):
        def loop(k: int) -> None:
            for t in range(k):
                d.qpos[:] = q[t]
                fn(m, d)

        return loop

    r_env = rate(run_demo, n, args.repeats)
    r_fwd = rate(bare(mujoco.mj_forward), n, args.repeats)
    r_kin = rate(bare(mujoco.mj_kinematics), n, args.repeats)
    out["DemoStream-v0"] = {
        "steps_per_second": r_env,
        "bare_mj_forward": r_fwd,
        "bare_mj_kinematics": r_kin,
        "speed_ratio_forward": r_env / r_fwd,
        "speed_ratio_kinematics": r_env / r_kin,
    }
    print(
        f"DemoStream-v0: {r_env:8.0f} steps/s; bare mj_forward {r_fwd:8.0f}/s (ratio {r_env / r_fwd:.2f}), "
        f"bare mj_kinematics {r_kin:8.0f}/s (ratio {r_env / r_kin:.2f})"
    )
    for root in ("fixed", "free"):
        env = TrackingEnv.at_version("v0", root=root)  # the figures of results/bench_envs.json
        zero = np.zeros(56, np.float32)

        def run_env(k: int, env=env, zero=zero) -> None:
            env.reset(seed=0, options={"start": 100})
            for _ in range(k):
                _, _, term, trunc, _ = env.step(zero)
                if term or trunc:
                    env.reset(seed=0, options={"start": 100})

        md = mujoco.MjData(env.model)

        def run_bare(k: int, env=env, md=md) -> None:
            md.qpos[:] = env._ref_q[100]
            for _ in range(k):
                md.ctrl[:] = env._ref_q[101, 7:][env._hinge]
                for _ in range(env.substeps):
                    mujoco.mj_step(env.model, md)

        k = max(200, args.steps // 5)
        r_e, r_b = rate(run_env, k, args.repeats), rate(run_bare, k, args.repeats)
        out[f"Tracking-v0 root={root}"] = {
            "steps_per_second": r_e,
            "bare_steps_per_second": r_b,
            "speed_ratio": r_e / r_b,
            "substeps": env.substeps,
        }
        print(
            f"Tracking-v0 root={root}: {r_e:6.0f} steps/s; bare loop ({env.substeps} mj_step per step) "
            f"{r_b:6.0f}/s; ratio {r_e / r_b:.2f}"
        )
    if args.json:
        with open(args.json, "w") as f:
            f.write(dumps_json(out, indent=2))


if __name__ == "__main__":
    main()
