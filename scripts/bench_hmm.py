"""Benchmark the HMM core against hmmlearn in the same process.

Cases:
  (a) batch scoring: 100 sequences x 200 frames, 62 features, 10 states, diag
  (b) recognition-style scoring: one 60-frame sequence against each of 30 models, repeated
  (c) one Baum-Welch iteration on the data of (a)

Prints the time of each side and speed_ratio = hmmlearn time / hhmm-gym time
(> 1 means hhmm-gym is faster), for each backend of hhmm-gym in turn: the
numpy reference loops and the compiled (numba) ones. Usage:

    python scripts/bench_hmm.py [--repeats 5] [--backends numpy,numba] [--json results.json]
"""

from __future__ import annotations

import argparse
import time
import warnings

import numpy as np
from hmmlearn import hmm as hl

from hhmm_gym import backend
from hhmm_gym.hmm import GaussianHMM, ModelBank
from hhmm_gym.runs import dumps_json


def make_model(rng: np.random.Generator, n_states: int = 10, n_features: int = 62) -> GaussianHMM:
    m = GaussianHMM(n_states, topology="left-right", max_jump=2)
    A = (rng.random((n_states, n_states)) + 0.1) * m.transition_mask
    A[np.arange(n_states), np.arange(n_states)] += 4.0
    m.transmat_ = A / A.sum(1, keepdims=True)
    m.startprob_ = np.eye(n_states)[0]
    m.means_ = rng.normal(size=(n_states, n_features))
    m.covars_ = rng.uniform(0.2, 1.0, size=(n_states, n_features))
    return m


def to_hmmlearn(m: GaussianHMM, params: str = "") -> hl.GaussianHMM:
    ref = hl.GaussianHMM(m.n_states, covariance_type="diag", init_params="", params=params, n_iter=1)
    ref.n_features = m.n_features_
    ref.startprob_, ref.transmat_ = m.startprob_.copy(), m.transmat_.copy()
    ref.means_, ref.covars_ = m.means_.copy(), m.covars_.copy()
    return ref


def best_time(fn, repeats: int) -> float:
    fn()  # warm-up
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--repeats", type=int, default=5, help="timed repetitions; the best is kept")
    ap.add_argument("--backends", default="numpy,numba", help="hhmm-gym backends to time, in order")
    ap.add_argument("--json", help="write the figures to this JSON file")
    args = ap.parse_args()
    warnings.filterwarnings("ignore")  # hmmlearn warns about non-converged single iterations
    out = {}
    for name in args.backends.split(","):
        if name not in backend.BACKENDS:
            ap.error(f"unknown backend {name!r}; choose from {', '.join(backend.BACKENDS)}")
        print(f"backend: {name}")
        with backend.use_backend(name):
            out[name] = run_cases(args.repeats)
    if args.json:
        with open(args.json, "w") as f:
            f.write(dumps_json(out, indent=2))


def run_cases(repeats: int) -> dict[str, dict[str, float]]:
    """Time the three cases against hmmlearn with the current backend."""
    rng = np.random.default_rng(0)

    model = make_model(rng)
    seqs = [model.sample(200, random_state=rng)[0] for _ in range(100)]
    X, lengths = np.concatenate(seqs), [len(s) for s in seqs]
    ref = to_hmmlearn(model)
    results: dict[str, dict[str, float]] = {}

    # (a) batch scoring
    ours = best_time(lambda: model.log_likelihood(seqs), repeats)
    peer = best_time(lambda: ref.score(X, lengths), repeats)
    results["batch_scoring"] = {"hhmm_gym_s": ours, "hmmlearn_s": peer, "speed_ratio": peer / ours}
    assert np.isclose(model.log_likelihood(seqs).sum(), ref.score(X, lengths), rtol=1e-8)

    # (b) recognition-style: one 60-frame segment against 30 models
    models = [make_model(rng) for _ in range(30)]
    refs = [to_hmmlearn(m) for m in models]
    bank = ModelBank(models)
    x = models[0].sample(60, random_state=rng)[0]
    reps = 20

    def ours_b() -> None:
        for _ in range(reps):
            bank.log_likelihood(x)

    def ours_loop() -> None:
        for _ in range(reps):
            for m in models:
                m.score(x)

    def peer_b() -> None:
        for _ in range(reps):
            for r in refs:
                r.score(x)

    t_bank = best_time(ours_b, repeats) / (reps * 30)
    t_loop = best_time(ours_loop, repeats) / (reps * 30)
    t_peer = best_time(peer_b, repeats) / (reps * 30)
    np.testing.assert_allclose(bank.log_likelihood(x), [r.score(x) for r in refs], rtol=1e-8)
    results["recognition_scoring_per_model"] = {
        "hhmm_gym_bank_s": t_bank,
        "hhmm_gym_loop_s": t_loop,
        "hmmlearn_s": t_peer,
        "speed_ratio": t_peer / t_bank,
        "speed_ratio_loop": t_peer / t_loop,
    }

    # (c) one Baum-Welch iteration
    def ours_c() -> None:
        m = make_model(np.random.default_rng(1))
        m.init_params, m.n_iter = "", 1
        m.fit(seqs)

    def peer_c() -> None:
        r = to_hmmlearn(make_model(np.random.default_rng(1)), params="stmc")
        r.fit(X, lengths)

    ours = best_time(ours_c, repeats)
    peer = best_time(peer_c, repeats)
    results["baum_welch_iteration"] = {"hhmm_gym_s": ours, "hmmlearn_s": peer, "speed_ratio": peer / ours}

    a = results["batch_scoring"]
    b = results["recognition_scoring_per_model"]
    c = results["baum_welch_iteration"]
    rows = [
        ("(a) score 100x200x62, N=10", a["hhmm_gym_s"], a["hmmlearn_s"], "ms"),
        ("(b) 60 frames vs 30 models, bank", b["hhmm_gym_bank_s"], b["hmmlearn_s"], "us"),
        ("(b) same, one model at a time", b["hhmm_gym_loop_s"], b["hmmlearn_s"], "us"),
        ("(c) one Baum-Welch iteration", c["hhmm_gym_s"], c["hmmlearn_s"], "ms"),
    ]
    print(f"{'case':34s} {'hhmm-gym':>12s} {'hmmlearn':>12s} {'speed_ratio':>12s}")
    for name, ours_s, peer_s, unit in rows:
        k = 1e3 if unit == "ms" else 1e6
        print(f"{name:34s} {ours_s * k:10.2f}{unit} {peer_s * k:10.2f}{unit} {peer_s / ours_s:11.2f}x")
    print("(b) times are per (segment, model) pair; speed_ratio = hmmlearn time / hhmm-gym time")
    return results


if __name__ == "__main__":
    main()
