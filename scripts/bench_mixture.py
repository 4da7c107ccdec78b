"""Mixture and factorial primitives against single Gaussians: discrimination, and cost beside hmmlearn.

1. **Discrimination.** Segments cut at the true boundaries are classified by
   the class model that gives them the highest likelihood, one left-right
   HMM per class trained on the first 60% of each class's segments (4 states;
   single Gaussians, ``GaussianHMM``, against 2 Gaussians per state,
   ``GMMHMM``, and a factorial HMM of 2 chains of 2 states, ``FactorialHMM``
   (4 joint states, ergodic), all diagonal with the library's variance floor 0.06^2):
   - the synthetic Markov script (12 primitives; the twist pair TL/TR and the
     knee pair are the similar ones), segments after the first 60%;
   - CMU, the exercises cut by the segmenter and labelled by their majority
     label: same subject (trained on 13_29, tested on 13_30) and cross-subject
     (trained on subject 13's 13_29 and 13_30, tested on subject 14's 14_14).
2. **Cost.** The log-likelihood of 40 sequences of 60 frames (59 features)
   under a 4-state, 2-mixture diagonal model, ours against hmmlearn's
   ``GMMHMM.score`` on the same parameters, in this process.

Usage:
    python scripts/bench_mixture.py [--json results/bench_mixture.json]
"""

from __future__ import annotations

import argparse
import time
from collections import defaultdict
from pathlib import Path

import numpy as np
from hmmlearn.hmm import GMMHMM as HmmlearnGMMHMM

from hhmm_gym.hmm import FactorialHMM, GaussianHMM
from hhmm_gym.hmm.mixture import GMMHMM
from hhmm_gym.motion import load_amc, markov_script, pose_features
from hhmm_gym.motion.amc import default_data_dir
from hhmm_gym.runs import dumps_json
from hhmm_gym.segmentation import segment_offline

FLOOR = 0.06**2


def make(kind: str):
    if kind == "gaussian":
        return GaussianHMM(4, min_covar=FLOOR, n_iter=15, random_state=0)
    if kind == "factorial":
        return FactorialHMM(2, 2, min_covar=FLOOR, n_iter=15, random_state=0)
    return GMMHMM(4, 2, min_covar=FLOOR, n_iter=15, topology="left-right", random_state=0)


def classify(train: dict[str, list[np.ndarray]], test: list[tuple[str, np.ndarray]], kind: str) -> dict:
    t0 = time.perf_counter()
    models = {c: make(kind).fit(xs) for c, xs in train.items() if len(xs) >= 2}
    fit_s = time.perf_counter() - t0
    names = sorted(models)
    t0 = time.perf_counter()
    pred = [names[int(np.argmax([models[c].log_likelihood([x])[0] for c in names]))] for _, x in test]
    score_s = time.perf_counter() - t0
    true = [c for c, _ in test]
    conf: dict[str, dict[str, int]] = defaultdict(lambda: defaultdict(int))
    for t, p in zip(true, pred, strict=True):
        conf[t][p] += 1
    ok = [t == p for t, p in zip(true, pred, strict=True) if t in models]
    return {
        "accuracy": float(np.mean(ok)),
        "segments": len(ok),
        "fit_seconds": fit_s,
        "score_seconds": score_s,
        "confusion": {t: dict(v) for t, v in conf.items()},
    }


def markov_data():
    m = markov_script(300, random_state=0)
    F = pose_features(m).values
    b = list(m.boundaries) + [len(F)]
    segs = [(m.label_names[m.labels[a]], F[a:z]) for a, z in zip(b[:-1], b[1:], strict=True)]
    segs = [(c, x) for c, x in segs if c != "idle" and len(x) >= 8]
    by = defaultdict(list)
    for c, x in segs:
        by[c].append(x)
    train = {c: xs[: int(0.6 * len(xs))] for c, xs in by.items()}
    test = [(c, x) for c, xs in by.items() for x in xs[int(0.6 * len(xs)) :]]
    return train, test


def cmu_segments(name: str):
    d = default_data_dir()
    m = load_amc(d / f"{name}.amc", rate=30.0, labels=d / "labels" / f"{name}.txt")
    F = pose_features(m).values
    out = []
    for s in segment_offline(F, 30.0)[0]:
        lab = np.asarray(m.labels[s.start : s.end])
        lab = lab[lab >= 0]
        if s.idle or len(lab) == 0 or s.n_frames < 10:
            continue
        out.append((m.label_names[int(np.bincount(lab).argmax())], s.frames))
    return out


def cmu_data(train_on: tuple[str, ...] = ("13_29", "13_30"), test_on: str = "14_14"):
    train = defaultdict(list)
    for n in train_on:
        for c, x in cmu_segments(n):
            train[c].append(x)
    return dict(train), cmu_segments(test_on)


def cost() -> dict:
    rng = np.random.default_rng(0)
    N, M, K = 4, 2, 59
    ours = GMMHMM(N, M, min_covar=1e-6)
    ours.startprob_ = np.eye(N)[0]
    ours.transmat_ = np.eye(N) * 0.8 + np.eye(N, k=1) * 0.2
    ours.transmat_[-1, -1] = 1.0
    ours.weights_ = np.full((N, M), 0.5)
    ours.means_ = rng.normal(0, 1, (N, M, K))
    ours.covars_ = rng.uniform(0.5, 1.5, (N, M, K))
    peer = HmmlearnGMMHMM(N, M, init_params="", covariance_type="diag")
    peer.n_features = K
    peer.startprob_, peer.transmat_ = ours.startprob_, ours.transmat_
    peer.weights_, peer.means_, peer.covars_ = ours.weights_, ours.means_, ours.covars_
    seqs = [rng.normal(0, 1, (60, K)) for _ in range(40)]
    out = {}
    for name, f in (
        ("ours", lambda: ours.log_likelihood(seqs)),
        ("hmmlearn", lambda: [peer.score(x) for x in seqs]),
    ):
        f()
        t0 = time.perf_counter()
        for _ in range(5):
            f()
        out[name] = (time.perf_counter() - t0) / 5
    out["ratio_hmmlearn_over_ours"] = out["hmmlearn"] / out["ours"]
    assert np.allclose(ours.log_likelihood(seqs), [peer.score(x) for x in seqs])
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--json", type=Path, help="write the figures here")
    args = ap.parse_args()
    result: dict = {}
    cases = (
        ("markov", markov_data()),
        ("cmu_same_subject", cmu_data(("13_29",), "13_30")),
        ("cmu_cross_subject", cmu_data()),
    )
    for data_name, (train, test) in cases:
        result[data_name] = {k: classify(train, test, k) for k in ("gaussian", "mixture", "factorial")}
        for k, r in result[data_name].items():
            print(
                f"{data_name:18s} {k:9s} accuracy {r['accuracy']:.3f} on {r['segments']} segments; "
                f"fit {r['fit_seconds']:.1f} s, score {r['score_seconds']:.1f} s"
            )
    pairs = {"TL": "TR", "TR": "TL", "KR": "KL", "KL": "KR"}
    for k, r in result["markov"].items():
        mix = sum(
            v for t, row in r["confusion"].items() if t in pairs for p, v in row.items() if p == pairs[t]
        )
        print(f"markov {k}: twist/knee pair segments taken for their partner: {mix}")
    result["cost"] = cost()
    c = result["cost"]
    print(
        f"log-likelihood of 40 x 60 frames: ours {c['ours'] * 1e3:.1f} ms, "
        f"hmmlearn {c['hmmlearn'] * 1e3:.1f} ms (hmmlearn / ours = {c['ratio_hmmlearn_over_ours']:.2f})"
    )
    if args.json:
        args.json.write_text(dumps_json(result, indent=1))
        print(f"wrote {args.json}")


if __name__ == "__main__":
    main()
