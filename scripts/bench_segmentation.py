"""Benchmark the online segmenter: real-time factor, and ruptures on the same data.

One core (BLAS threads pinned to 1), learner rate 30 Hz, 59 pose features.
Prints, per CMU trial, seconds of motion processed per second of wall time
(``realtime_factor``) streaming frame by frame, the offline segmenter's time,
and ruptures' ``KernelCPD(kernel="rbf")`` time on the same frames
(``speed_ratio`` = ruptures time / our online time; it sees the whole
recording and is told the number of change points). Then the per-frame
cost on a 1-minute and a 30-minute stream (the CMU trials looped), which
should not grow.

Usage:
    python scripts/bench_segmentation.py [--data DIR] [--long-minutes 30] [--json PATH]
"""

from __future__ import annotations

import os

for _v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_v] = "1"

import argparse  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402
import ruptures as rpt  # noqa: E402

from agents.commands.options import add_data_option  # noqa: E402
from hhmm_gym import backend  # noqa: E402
from hhmm_gym.metrics import label_changes  # noqa: E402
from hhmm_gym.motion import load_cmu_trial, pose_features  # noqa: E402
from hhmm_gym.runs import write_results  # noqa: E402
from hhmm_gym.segmentation import OnlineSegmenter, segment_offline  # noqa: E402

RATE = 30.0


def stream_time(frames: np.ndarray) -> tuple[float, int]:
    seg = OnlineSegmenter(rate=RATE)
    n = 0
    t0 = time.perf_counter()
    for x in frames:
        n += len(seg.push(x))
    n += len(seg.flush())
    return time.perf_counter() - t0, n


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    add_data_option(ap, "CMU folder")
    ap.add_argument("--long-minutes", type=float, default=30.0, help="length of the long stream (default 30)")
    ap.add_argument("--json", type=Path)
    args = ap.parse_args()
    backend.warm_up()  # compile (or load the cached) kernels outside the timing
    out: dict = {"trials": {}}
    feats = []
    print(
        f"{'trial':>7} {'frames':>7} {'online s':>9} {'realtime x':>11} "
        f"{'offline s':>10} {'ruptures s':>11} {'ratio':>7}"
    )
    for name in ("13_29", "13_30", "14_14"):
        m = load_cmu_trial(name, rate=RATE, data_dir=args.data)
        F = pose_features(m).values
        feats.append(F)
        t_on, _ = stream_time(F)
        t0 = time.perf_counter()
        segment_offline(F, RATE)
        t_off = time.perf_counter() - t0
        t0 = time.perf_counter()
        rpt.KernelCPD(kernel="rbf").fit(F).predict(n_bkps=len(label_changes(m.labels)))
        t_rpt = time.perf_counter() - t0
        rtf = len(F) / RATE / t_on
        out["trials"][name] = {
            "frames": len(F),
            "online_seconds": t_on,
            "realtime_factor": rtf,
            "offline_seconds": t_off,
            "ruptures_seconds": t_rpt,
            "speed_ratio": t_rpt / t_on,
        }
        print(
            f"{name:>7} {len(F):7d} {t_on:9.3f} {rtf:11.0f} {t_off:10.3f} {t_rpt:11.3f} {t_rpt / t_on:7.2f}"
        )
    loop = np.concatenate(feats)
    print("\nper-frame cost as the stream grows (CMU trials looped)")
    for minutes in (1.0, args.long_minutes):
        n = int(minutes * 60 * RATE)
        reps = int(np.ceil(n / len(loop)))
        F = np.concatenate([loop] * reps)[:n]
        t, n_seg = stream_time(F)
        us = t / n * 1e6
        out[f"stream_{minutes:g}_min"] = {
            "frames": n,
            "us_per_frame": us,
            "realtime_factor": n / RATE / t,
            "segments": n_seg,
        }
        print(
            f"  {minutes:5g} min: {n:7d} frames, {us:6.1f} us/frame, "
            f"{n / RATE / t:5.0f}x real time, {n_seg} segments"
        )
    if args.json:
        print(f"wrote {write_results(args.json, out, 2)}")


if __name__ == "__main__":
    main()
