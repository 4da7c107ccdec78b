"""Benchmark one incremental update of the upper HMM.

Partial sequences of 20 segments that visit 4 primitives, as a demonstrator
alternating two movement pairs gives, with segment log-likelihoods like the
library's (the true primitive ahead of the others by tens of nats or more).
For N_h = 6, 20, 100 and 1000 states it times ``UpperHMM.update`` (affected
states found first, the E-step on them only), the same update on the full
state space (``prune`` = infinity), and hmmlearn's Baum-Welch iteration on
the same precomputed log-likelihoods (a ``BaseHMM`` subclass, one
iteration, transitions and start only) in the same process. The paper
reports 1.5 s per training cycle (unoptimised, 6 states).

Usage:
    python scripts/bench_upper.py [--repeats 20] [--json PATH]
"""

from __future__ import annotations

import argparse
import time
import warnings

import numpy as np
from hmmlearn.base import BaseHMM

from hhmm_gym.runs import dumps_json
from hhmm_gym.upper import UpperHMM


class PrecomputedHMM(BaseHMM):
    """hmmlearn HMM whose emission log-likelihoods are a given matrix (X holds row indices)."""

    def __init__(self, L: np.ndarray, **kw) -> None:
        super().__init__(n_components=L.shape[1], **kw)
        self.L = L

    def _compute_log_likelihood(self, X: np.ndarray) -> np.ndarray:
        return self.L[X[:, 0].astype(int)]

    def _get_n_fit_scalars_per_param(self) -> dict:
        n = self.n_components
        return {"s": n - 1, "t": n * (n - 1)}

    def _init(self, X, lengths=None) -> None:  # keep the given start and transitions
        pass

    def _check(self) -> None:
        pass


def sequence(N: int, rng: np.random.Generator, T: int = 20) -> np.ndarray:
    states = rng.choice(N, 4, replace=False)
    ids = np.array([states[(t % 2) + 2 * (t >= T // 2)] for t in range(T)])
    L = -rng.uniform(30, 400, (T, N))
    L[np.arange(T), ids] = -rng.uniform(0, 5, T)
    return L


def best_time(fn, repeats: int) -> float:
    best = np.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--repeats", type=int, default=20)
    ap.add_argument("--json")
    args = ap.parse_args()
    rng = np.random.default_rng(0)
    out = {}
    print(f"{'N_h':>6} {'ours ms':>9} {'full ms':>9} {'hmmlearn ms':>12} {'vs full':>8} {'vs hmmlearn':>12}")
    for N in (6, 20, 100, 1000):
        L = sequence(N, rng)
        base = UpperHMM(N)
        for _ in range(3):  # a model that has seen some sequences
            base.update(sequence(N, rng))

        def ours(model=base, prune=30.0, N=N, L=L):
            m = UpperHMM(N, prune=prune)
            m.transmat_, m.startprob_ = model.transmat_.copy(), model.startprob_.copy()
            m.trained_, m.row_counts_ = model.trained_.copy(), model.row_counts_.copy()
            t0 = time.perf_counter()
            m.update(L)
            return time.perf_counter() - t0

        t_ours = min(ours() for _ in range(args.repeats))
        reps_full = max(2, args.repeats // (1 if N <= 100 else 10))
        t_full = min(ours(prune=1e12) for _ in range(reps_full))
        ref = PrecomputedHMM(L, n_iter=1, params="st", init_params="", implementation="log")
        ref.startprob_, ref.transmat_ = base.startprob_.copy(), base.transmat_.copy()
        X = np.arange(len(L))[:, None]
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            t_ref = best_time(lambda ref=ref, X=X: ref.fit(X), reps_full)
        out[f"n_states_{N}"] = {
            "ours_ms": t_ours * 1e3,
            "full_ms": t_full * 1e3,
            "hmmlearn_ms": t_ref * 1e3,
            "speed_ratio_full": t_full / t_ours,
            "speed_ratio": t_ref / t_ours,
        }
        print(
            f"{N:6d} {t_ours * 1e3:9.3f} {t_full * 1e3:9.3f} {t_ref * 1e3:12.3f} "
            f"{t_full / t_ours:7.1f}x {t_ref / t_ours:11.1f}x"
        )
    print(
        "speed_ratio = hmmlearn time / ours (one Baum-Welch iteration on the same sequence); "
        "the paper: 1500 ms per cycle"
    )
    if args.json:
        with open(args.json, "w") as f:
            f.write(dumps_json(out, indent=2))


if __name__ == "__main__":
    main()
