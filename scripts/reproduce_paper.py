"""Reproduce the paper's experiment: Tables I-IV (Kulić et al., Section IV).

The synthetic demonstrator performs the paper's protocol (arm raise/lower,
bows, a pause, arm raises again, squats); the online segmenter cuts it, the
primitive library learns primitives, partial sequences of recognised
primitives train the upper HMM incrementally, and the whole segmented
stream trains an upper HMM offline for comparison. Prints the transition
table after each incremental training sequence (states named by the
majority true label of their primitive, NT for rows not yet trained) and
the offline table, and writes each as a PNG heatmap.

By default a primitive forms from 8 similar segments, as the paper's system
extracted AR and AL after 8 repetitions; with the library's default of 6
they form two repetitions earlier and the arm raises give an extra first
training sequence.

Usage:
    python scripts/reproduce_paper.py [--seed 0] [--min-exemplars 8] [--out DIR] [--json PATH]
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from hhmm_gym.motion import paper_protocol, pose_features
from hhmm_gym.primitives import LibraryConfig, PrimitiveLibrary
from hhmm_gym.runs import write_results
from hhmm_gym.segmentation import OnlineSegmenter
from hhmm_gym.upper import PartialSequences, UpperHMM, format_table, plot_table

ROMAN = ["I", "II", "III", "IV", "V", "VI", "VII", "VIII", "IX", "X"]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seed", type=int, default=0, help="seed of the synthetic demonstrator (default 0)")
    ap.add_argument(
        "--out", type=Path, default=Path("runs/reproduce_paper"), help="folder for the PNG tables"
    )
    ap.add_argument("--json", type=Path, help="write the tables here")
    ap.add_argument(
        "--min-exemplars",
        type=int,
        default=8,
        help="segments that form a primitive (default 8, the repetitions after which the paper's "
        "system extracted its first primitives; the library's own default is 6)",
    )
    args = ap.parse_args()
    m = paper_protocol(args.seed)
    F = pose_features(m).values
    seg = OnlineSegmenter(rate=m.rate)
    lib = PrimitiveLibrary(rate=m.rate, config=LibraryConfig(min_exemplars=args.min_exemplars))
    upper = UpperHMM()
    seqs = PartialSequences()
    segments, tables, update_ms = [], [], []

    def name(p: int) -> str:
        return lib.nodes_[p].majority_label() or f"P{p}"

    def handle(s) -> None:
        segments.append(s)
        lab = m.labels[s.start : s.end]
        true = m.label_names[int(np.bincount(lab).argmax())]
        rec = lib.observe(s, label=None if s.idle else true)
        done = seqs.feed(rec)
        while upper.n_states < lib.n_primitives:
            upper.add_state()
        if done is not None:
            t0 = time.perf_counter()
            upper.update(done)
            update_ms.append((time.perf_counter() - t0) * 1e3)
            ids = seqs.last_ids
            tables.append(
                {
                    "after_segment": len(segments) - 1,
                    "time_s": s.end / m.rate,
                    "length": len(ids),
                    "sequence": [name(i) for i in ids],
                    "transmat": upper.transmat_.copy(),
                    "trained": upper.trained_.copy(),
                    "n_states": upper.n_states,
                }
            )

    for x in F:
        for s in seg.push(x):
            handle(s)
    for s in seg.flush():
        handle(s)
    done = seqs.flush()
    if done is not None:
        upper.update(done)

    names = [name(p) for p in lib.primitives]
    args.out.mkdir(parents=True, exist_ok=True)
    result: dict = {"primitives": names, "incremental": [], "update_ms": update_ms}
    print(f"paper protocol, seed {args.seed}: {len(segments)} segments, primitives {', '.join(names)}")
    for k, t in enumerate(tables):
        n = t["n_states"]
        label = ROMAN[k] if k < len(ROMAN) else str(k + 1)
        short = " ".join(t["sequence"][:8]) + (" ..." if t["length"] > 8 else "")
        print(
            f"\nTable {label}: after incremental training sequence {k + 1} "
            f"({t['length']} primitives at {t['time_s']:.1f} s: {short})"
        )
        print(format_table(t["transmat"], names[:n], t["trained"]))
        plot_table(
            t["transmat"],
            names[:n],
            args.out / f"table_{k + 1}.png",
            t["trained"],
            title=f"after incremental sequence {k + 1}",
        )
        result["incremental"].append(
            {**t, "transmat": t["transmat"].tolist(), "trained": t["trained"].tolist()}
        )
    # offline: every segment, recognised or not, idle included, scored by the final primitives
    L = np.stack([lib.score(s.frames) for s in segments if s.n_frames >= 2])
    off = UpperHMM(lib.n_primitives).fit_offline(L)
    print(
        f"\nTable {ROMAN[len(tables)] if len(tables) < len(ROMAN) else ''}: offline Baum-Welch on all "
        f"{len(L)} segments"
    )
    print(format_table(off.transmat_, names, off.trained_))
    plot_table(off.transmat_, names, args.out / "table_offline.png", off.trained_, title="offline Baum-Welch")
    inc = upper.transmat_
    both = upper.trained_ & off.trained_
    mad = float(np.abs(inc[both] - off.transmat_[both]).mean()) if both.any() else float("nan")
    print(
        f"\nmean |incremental - offline| over rows trained by both: {mad:.3f}; "
        f"incremental update: {np.mean(update_ms):.2f} ms on average ({len(update_ms)} updates)"
    )
    print(f"tables written to {args.out}/")
    result["offline"] = {"transmat": off.transmat_.tolist(), "trained": off.trained_.tolist()}
    result["incremental_vs_offline_mae"] = mad
    write_results(args.json, result, 2)


if __name__ == "__main__":
    main()
