"""Evaluate segmenter + primitive library.

* Synthetic paper protocol (several seeds) and a long Markov-chain script
  over the 12 synthetic primitive types: which primitives formed, after how
  many repetitions of their movement, their purity against the true labels,
  recognition accuracy on segments after formation, spurious primitives.
* Labelled AMC recordings (--data, default ../shared/data/cmu) streamed one
  after another: number of primitives, many-to-one frame accuracy (online:
  each segment's frames get the primitive it was recognised as when it
  arrived, unknown segments a class of their own; final: every segment
  re-recognised by the final library; nearest: every segment given its most
  likely primitive, accepted or not), and the same for k-means on the same
  frames with k = primitives + 1 (the unknown class counts as a cluster)
  and k = primitives (for nearest).

A segment's true label is the label of most of its frames; "clean"
segments (>= 80% one label) are the ones recognition accuracy counts.

Usage:
    python scripts/eval_primitives.py [--seeds 3] [--markov 300] [--data DIR] [--json PATH] [--plot DIR]
"""

from __future__ import annotations

import argparse
import time
from collections import Counter
from pathlib import Path

import numpy as np
from sklearn.cluster import KMeans

from agents.commands.options import add_data_option
from agents.commands.settings import SettingError, add_setting_option, config_overrides
from hhmm_gym.evaluation.order_report import segment_motion
from hhmm_gym.learner import LearnerConfig
from hhmm_gym.metrics import many_to_one_accuracy
from hhmm_gym.motion import load_amc, paper_protocol, pose_features
from hhmm_gym.motion.amc import default_data_dir
from hhmm_gym.motion.synthetic import markov_script
from hhmm_gym.primitives import LibraryConfig, PrimitiveLibrary
from hhmm_gym.primitives.plot import plot_tree
from hhmm_gym.runs import write_results

RATE = 30.0
STREAM = LearnerConfig(rate=RATE)  # the segmenter's settings: the defaults
PAPER_SIX = ["AR", "AL", "BL", "BR", "SL", "SR"]


def run(motions: list, lib: PrimitiveLibrary) -> list[dict]:
    """Stream motions through segmenter and library; one record per segment."""
    records = []
    for m in motions:
        F = pose_features(m).values
        for s in segment_motion(STREAM, F):
            lab = m.labels[s.start : s.end]
            counts = np.bincount(lab[lab >= 0], minlength=len(m.label_names))
            true = m.label_names[int(np.argmax(counts))]
            clean = counts.max() >= 0.8 * len(lab)
            r = lib.observe(s, label=None if s.idle else true)
            if r.renumbered is not None:  # two primitives merged: the records (this one too) follow
                keep, drop = r.renumbered
                for old in records + [{"rec": r}]:
                    for name in ("primitive", "formed"):
                        i = getattr(old["rec"], name)
                        if i is not None and i >= drop:
                            setattr(old["rec"], name, keep if i == drop else i - 1)
            records.append({"segment": s, "true": true, "clean": bool(clean), "rec": r, "motion": m})
    return records


def primitive_report(lib: PrimitiveLibrary, records: list[dict], types: list[str]) -> dict:
    """Formation, purity, recognition and spurious primitives against true labels."""
    members: dict[int, Counter] = {p: Counter() for p in lib.primitives}
    formed_at = {p: lib.nodes_[p].formed_at for p in lib.primitives}
    for p in lib.primitives:  # the founding segments
        for e in lib.nodes_[p].exemplars:
            if e.index <= formed_at[p] and e.label is not None:
                members[p][e.label] += 1
    for i, r in enumerate(records):
        if r["rec"].primitive is not None:
            members[r["rec"].primitive][r["true"]] += 1
        r["index"] = i
    name = {p: members[p].most_common(1)[0][0] if members[p] else None for p in lib.primitives}
    total = {p: sum(members[p].values()) for p in lib.primitives}
    purity = {p: members[p][name[p]] / total[p] if total[p] else 0.0 for p in lib.primitives}
    # a type's primitive is the one that explains most of its segments; others of that type are spurious
    first: dict[str, int] = {}
    for p in lib.primitives:
        lab = name[p]
        if lab in types and purity[p] >= 0.5:
            if lab not in first or members[p][lab] > members[first[lab]][lab]:
                first[lab] = p
    spurious = []
    prims = []
    for p in sorted(lib.primitives, key=lambda q: formed_at[q]):
        lab = name[p]
        reps = sum(1 for r in records[: formed_at[p] + 1] if r["true"] == lab and not r["segment"].idle)
        is_spurious = first.get(lab) != p
        if is_spurious:
            spurious.append(p)
        prims.append(
            {
                "id": p,
                "label": lab,
                "purity": purity[p],
                "formed_at_segment": formed_at[p],
                "repetitions_seen": reps,
                "spurious": is_spurious,
                "n_segments": total[p],
            }
        )
    # recognition accuracy on clean segments whose type had a (non-spurious) primitive when they came
    hits = n = 0
    for r in records:
        t = r["true"]
        if r["segment"].idle or not r["clean"] or t not in first or r["index"] <= formed_at[first[t]]:
            continue
        n += 1
        got = r["rec"].primitive
        hits += got is not None and name[got] == t
    return {
        "primitives": prims,
        "formed": sorted(first),
        "missing": [t for t in types if t not in first],
        "spurious": len(spurious),
        "recognition_accuracy": hits / n if n else float("nan"),
        "recognition_segments": n,
        "n_primitives": lib.n_primitives,
    }


def frame_labels(records: list[dict], lib: PrimitiveLibrary, mode: str) -> tuple[np.ndarray, np.ndarray]:
    """Per-frame primitive ids (-1 unknown): recognised online, by the final library, or nearest."""
    est, true = [], []
    for r in records:
        s, m = r["segment"], r["motion"]
        if mode == "online" or r["rec"].skipped:
            pid = r["rec"].primitive
        elif mode == "final":
            pid = lib.recognise(s.frames).primitive
        else:  # nearest: the most likely primitive, accepted or not
            pid = int(np.argmax(lib.score(s.frames))) if lib.n_primitives else None
        est.append(np.full(s.n_frames, -1 if pid is None else pid))
        true.append(m.labels[s.start : s.end])
    return np.concatenate(est), np.concatenate(true)


def print_report(title: str, rep: dict) -> None:
    print(
        f"\n{title}: {rep['n_primitives']} primitives, spurious {rep['spurious']}, "
        f"missing {rep['missing'] or 'none'}, recognition accuracy {rep['recognition_accuracy']:.3f} "
        f"on {rep['recognition_segments']} segments"
    )
    for p in rep["primitives"]:
        flag = "  (spurious)" if p["spurious"] else ""
        print(
            f"  P{p['id']:<3} {str(p['label']):<6} purity {p['purity']:.3f}  formed at segment "
            f"{p['formed_at_segment']:4d} after {p['repetitions_seen']:2d} repetitions, "
            f"{p['n_segments']} segments{flag}"
        )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seeds", type=int, default=3, help="paper-protocol seeds (default 3)")
    ap.add_argument("--markov", type=int, default=300, help="primitives in the Markov script (default 300)")
    ap.add_argument("--markov-seeds", type=int, default=3, help="Markov scripts, seeds 0, 1, ... (default 3)")
    add_data_option(ap, "AMC folder with labels/")
    ap.add_argument("--json", type=Path)
    ap.add_argument("--plot", type=Path, help="write primitive-tree PNGs into this folder")
    add_setting_option(
        ap, "NAME=VALUE", "override a LibraryConfig setting, e.g. --set tightness=0.6 (repeatable)"
    )
    args = ap.parse_args()
    try:
        config = LibraryConfig(**config_overrides(LibraryConfig, args.set))
    except SettingError as exc:
        ap.error(str(exc))
    result: dict = {}
    for seed in range(args.seeds):
        t0 = time.perf_counter()
        lib = PrimitiveLibrary(rate=RATE, config=config)
        records = run([paper_protocol(seed)], lib)
        rep = primitive_report(lib, records, PAPER_SIX)
        rep["seconds"] = time.perf_counter() - t0
        result[f"paper_seed_{seed}"] = rep
        print_report(f"paper protocol, seed {seed} ({rep['seconds']:.1f} s)", rep)
        if args.plot:
            plot_tree(
                lib, args.plot / f"tree_paper_{seed}.png", title=f"primitive tree, paper protocol seed {seed}"
            )
    for seed in range(args.markov_seeds if args.markov else 0):
        t0 = time.perf_counter()
        m = markov_script(args.markov, seed=seed)
        lib = PrimitiveLibrary(rate=RATE, config=config)
        records = run([m], lib)
        types = sorted({n for n in m.label_names if n != "idle"})
        rep = primitive_report(lib, records, types)
        rep["seconds"] = time.perf_counter() - t0
        rep["duration_s"] = m.duration
        result[f"markov_seed_{seed}"] = rep
        print_report(
            f"Markov script, seed {seed}, {args.markov} primitives over {len(types)} types, "
            f"{m.duration:.0f} s ({rep['seconds']:.1f} s)",
            rep,
        )
        if args.plot:
            plot_tree(
                lib, args.plot / f"tree_markov_{seed}.png", title=f"primitive tree, Markov script seed {seed}"
            )
    folder = Path(args.data) if args.data else default_data_dir()
    files = sorted(p for p in folder.glob("*.amc") if (folder / "labels" / f"{p.stem}.txt").exists())
    if files:
        motions = [load_amc(p, rate=RATE, labels=folder / "labels" / f"{p.stem}.txt") for p in files]
        lib = PrimitiveLibrary(rate=RATE, config=config)
        records = run(motions, lib)
        X = np.concatenate([pose_features(m).values for m in motions])
        true_all = np.concatenate([m.labels for m in motions])
        k = lib.n_primitives + 1
        rec: dict = {"n_primitives": lib.n_primitives}
        for kk in (k - 1, k):
            km = KMeans(n_clusters=max(kk, 1), n_init=10, random_state=0).fit_predict(X)
            rec[f"kmeans_{kk}_many_to_one_accuracy"] = many_to_one_accuracy(km, true_all)
        for mode in ("online", "final", "nearest"):
            est, true = frame_labels(records, lib, mode)
            rec[f"{mode}_many_to_one_accuracy"] = many_to_one_accuracy(est, true)
            rec[f"{mode}_unknown_fraction"] = float(np.mean(est < 0))
        result["recordings"] = rec
        print(
            f"\nrecordings {', '.join(p.stem for p in files)} streamed in turn: {lib.n_primitives} primitives"
        )
        print(
            "  many-to-one frame accuracy, unknown as a class of its own: online "
            f"{rec['online_many_to_one_accuracy']:.3f} (unknown {rec['online_unknown_fraction']:.2f} "
            f"of frames), final library {rec['final_many_to_one_accuracy']:.3f} "
            f"(unknown {rec['final_unknown_fraction']:.2f}); "
            f"k-means k={k}: {rec[f'kmeans_{k}_many_to_one_accuracy']:.3f}"
        )
        print(
            f"  every segment to its most likely primitive: {rec['nearest_many_to_one_accuracy']:.3f}; "
            f"k-means k={k - 1}: {rec[f'kmeans_{k - 1}_many_to_one_accuracy']:.3f}"
        )
        print("  " + lib.describe().replace("\n", "\n  "))
        if args.plot:
            plot_tree(lib, args.plot / "tree_cmu.png", title="primitive tree, CMU trials")
    if args.json:
        print(f"\nwrote {write_results(args.json, result, 2)}")


if __name__ == "__main__":
    main()
