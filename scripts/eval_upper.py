"""Test the paper's claims about the upper HMM against a known Markov chain.

A long Markov-chain script (the synthetic demonstrator's default chain over
its 12 primitives) runs through the whole pipeline: segmenter, primitive
library (online recognition), partial sequences. The learned transition
matrices are compared with the true chain (restricted to primitives, rows
renormalised: the upper HMM never sees idle transitions; each primitive is
named by the majority true label of its segments, and only the first
primitive of each label is compared) for three models:

* incremental: ``UpperHMM.update`` on each partial sequence (eq. 5-12);
* offline: ``UpperHMM.fit_offline`` on every non-idle segment up to the end
  of the same partial sequence, scored by the final primitives;
* graph: the deterministic motion-primitive graph on the same sequences.

Printed: ``transition_mae`` over trained rows as the number of partial
sequences grows; the same after injecting recognition errors (a recognised
segment's likelihoods of its primitive and of the most similar other one,
its runner-up, are swapped) at 0-40%; and next-primitive prediction
accuracy on a held-out script recognised by the final library.

Usage:
    python scripts/eval_upper.py [--primitives 400] [--heldout 150] [--error-seeds 3] [--json PATH]
"""

from __future__ import annotations

import argparse
import copy
import time

import numpy as np

from hhmm_gym.motion import pose_features
from hhmm_gym.motion.synthetic import IDLE, default_markov_chain, markov_script
from hhmm_gym.primitives import PrimitiveLibrary, Recognition
from hhmm_gym.runs import dumps_json
from hhmm_gym.segmentation import segment_offline
from hhmm_gym.upper import PartialSequences, TransitionGraph, UpperHMM

RATES = [0.0, 0.1, 0.2, 0.3, 0.4]


def stream(m, lib: PrimitiveLibrary, learn: bool) -> list[dict]:
    segs, _ = segment_offline(pose_features(m).values, m.rate)
    out = []
    for s in segs:
        lab = m.labels[s.start : s.end]
        true = m.label_names[int(np.bincount(lab).argmax())]
        if learn:
            rec = lib.observe(s, label=None if s.idle else true)
        elif s.idle:
            rec = Recognition(
                None, np.zeros(lib.n_primitives), s.n_frames, np.zeros(lib.n_primitives, bool), skipped="idle"
            )
        else:
            pid, ll, acc = lib.recognise(s.frames)
            rec = Recognition(pid, ll, s.n_frames, acc)
        out.append({"seg": s, "true": true, "rec": rec})
    return out


def corrupt(L: np.ndarray, rate: float, rng: np.random.Generator) -> np.ndarray:
    """Swap, with probability ``rate`` per segment, the best primitive's likelihood with the runner-up's."""
    L = L.copy()
    if L.shape[1] < 2:
        return L
    for t in np.flatnonzero(rng.random(len(L)) < rate):
        order = np.argsort(L[t])
        a, b = order[-1], order[-2]
        L[t, [a, b]] = L[t, [b, a]]
    return L


def grow(model, n: int) -> None:
    while model.n_states < n:
        model.add_state()


def mae(A: np.ndarray, trained: np.ndarray, truth: np.ndarray, ids: list[int], tidx: list[int]) -> float:
    """Mean |A - truth| over trained rows, on the primitives that stand for the true types."""
    sub = A[np.ix_(ids, ids)]
    mass = sub.sum(axis=1)
    sub = sub / np.where(mass > 0, mass, 1.0)[:, None]
    T = truth[np.ix_(tidx, tidx)]
    has = T.sum(axis=1) > 0  # a type whose successors were all missed has no comparable row
    T = T / np.where(has, T.sum(axis=1), 1.0)[:, None]
    rows = trained[ids] & has & (mass > 0)
    return float(np.abs(sub[rows] - T[rows]).mean()) if rows.any() else float("nan")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument(
        "--primitives", type=int, default=400, help="primitives in the training script (default 400)"
    )
    ap.add_argument(
        "--heldout", type=int, default=150, help="primitives in the held-out script (default 150)"
    )
    ap.add_argument("--error-seeds", type=int, default=3, help="corruption draws per error rate (default 3)")
    ap.add_argument("--json")
    args = ap.parse_args()
    t0 = time.perf_counter()
    P, names = default_markov_chain()
    m = markov_script(args.primitives, seed=0)
    lib = PrimitiveLibrary(rate=m.rate)
    recs = stream(m, lib, learn=True)
    # which primitive stands for which true type (first formed wins; the rest are spurious)
    label = {p: lib.nodes_[p].majority_label() for p in lib.primitives}
    rep: dict[str, int] = {}
    for p in sorted(lib.primitives, key=lambda q: lib.nodes_[q].formed_at):
        if label[p] and label[p] != IDLE and label[p] not in rep:
            rep[label[p]] = p
    types = sorted(rep, key=names.index)
    ids = [rep[t] for t in types]
    tidx = [names.index(t) for t in types]
    print(
        f"training script: {args.primitives} primitives, {m.duration:.0f} s, {len(recs)} segments, "
        f"{lib.n_primitives} primitives learned, standing for {len(types)} of 12 types "
        f"({time.perf_counter() - t0:.0f} s)"
    )
    # partial sequences from the online recognitions, with their positions in the stream
    builder, seqs = PartialSequences(), []
    for i, r in enumerate(recs):
        done = builder.feed(r["rec"])
        if done is not None:
            seqs.append((i, done))
    done = builder.flush()
    if done is not None:
        seqs.append((len(recs), done))
    final_L = [lib.score(r["seg"].frames) if not r["seg"].idle else None for r in recs]
    N = lib.n_primitives
    result: dict = {"types": types, "n_primitives": N, "n_sequences": len(seqs)}

    def run(rate: float, rng: np.random.Generator, curve: bool) -> dict:
        inc, graph = UpperHMM(), TransitionGraph()
        errs = {"incremental": [], "offline": [], "graph": []}
        checkpoints = (
            set(np.unique(np.linspace(1, len(seqs), min(len(seqs), 8)).astype(int))) if curve else {len(seqs)}
        )
        corrupted_final = [corrupt(L[None], rate, rng)[0] if L is not None else None for L in final_L]
        for k, (end, L) in enumerate(seqs, start=1):
            Lc = corrupt(L, rate, rng)
            grow(inc, L.shape[1])
            grow(graph, L.shape[1])
            inc.update(Lc)
            graph.update(Lc)
            if k in checkpoints:
                inc_n, graph_n = copy.deepcopy(inc), copy.deepcopy(graph)
                grow(inc_n, N)
                grow(graph_n, N)
                stream_L = np.stack([x for x in corrupted_final[:end] if x is not None])
                off = UpperHMM(N).fit_offline(stream_L)
                errs["incremental"].append((k, mae(inc_n.transmat_, inc_n.trained_, P, ids, tidx)))
                errs["graph"].append((k, mae(graph_n.transmat_, graph_n.trained_, P, ids, tidx)))
                errs["offline"].append((k, mae(off.transmat_, off.trained_, P, ids, tidx)))
        return {"errors": errs, "models": (inc_n, graph_n, off)}

    base = run(0.0, np.random.default_rng(0), curve=True)
    print("\ntransition_mae against the true chain as partial sequences accumulate (no injected errors)")
    print(f"{'sequences':>10} {'incremental':>12} {'offline':>9} {'graph':>7}")
    for (k, a), (_, b), (_, c) in zip(*base["errors"].values(), strict=True):
        print(f"{k:10d} {a:12.3f} {b:9.3f} {c:7.3f}")
    result["curve"] = {name: v for name, v in base["errors"].items()}
    print(
        "\ninjected recognition errors (runner-up swapped in), final transition_mae, mean of "
        f"{args.error_seeds} draws"
    )
    print(f"{'error rate':>10} {'incremental':>12} {'offline':>9} {'graph':>7}")
    result["errors"] = {}
    for rate in RATES:
        vals = {"incremental": [], "offline": [], "graph": []}
        for s in range(args.error_seeds):
            r = run(rate, np.random.default_rng(100 + s), curve=False)
            for name, v in r["errors"].items():
                vals[name].append(v[-1][1])
        means = {k: float(np.mean(v)) for k, v in vals.items()}
        result["errors"][f"{rate:.1f}"] = means
        print(f"{rate:10.1f} {means['incremental']:12.3f} {means['offline']:9.3f} {means['graph']:7.3f}")
    # held-out prediction
    inc, graph, off = base["models"]
    h = markov_script(args.heldout, seed=1)
    held = stream(h, lib, learn=False)
    hits = {"incremental": 0, "offline": 0, "graph": 0}
    n = 0
    run_L: list[np.ndarray] = []
    run_true: list[str] = []
    for r in held + [None]:
        known = r is not None and r["rec"].primitive is not None
        if known:
            run_L.append(r["rec"].loglik)
            run_true.append(r["true"])
            continue
        for t in range(1, len(run_L)):
            hist = np.stack(run_L[:t])
            truth = run_true[t]
            n += 1
            for name, model in (("incremental", inc), ("offline", off), ("graph", graph)):
                p = model.predict_next(hist)
                hits[name] += label.get(int(np.argmax(p))) == truth
        run_L, run_true = [], []
    acc = {k: v / n if n else float("nan") for k, v in hits.items()}
    result["prediction_accuracy"] = acc
    result["prediction_cases"] = n
    print(
        f"\nnext-primitive prediction on a held-out script ({args.heldout} primitives, {n} predictions "
        "within recognised runs):"
    )
    print("  " + ", ".join(f"{k} {v:.3f}" for k, v in acc.items()))
    rows = P[np.ix_(tidx, tidx)]
    rows = rows[rows.sum(1) > 0]
    rows = rows / rows.sum(1, keepdims=True)
    print(
        f"  (the true chain's most likely successor has probability {np.mean(rows.max(1)):.3f} on "
        "average over rows: the ceiling of any predictor)"
    )
    print(f"\ntotal {time.perf_counter() - t0:.0f} s")
    if args.json:
        with open(args.json, "w") as f:
            f.write(dumps_json(result, indent=2))


if __name__ == "__main__":
    main()
