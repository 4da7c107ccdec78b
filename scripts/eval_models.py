"""Compare the primitive models: ``LibraryConfig.model = "hmm" | "gmm-hmm" | "fhmm"``.

Three measurements for each model, in one run:

1. **Discrimination on true segments** (the model alone, no clustering): the
   online segmenter cuts the streams, each segment takes the label of most of
   its frames (clean segments only, >= 80% one label), and one primitive model
   per label is trained on some of them exactly as the library trains a
   primitive (same observation, state count, variance floor and iterations).
   Held-out segments are classified by the highest log-likelihood.
   - synthetic: segments of Markov scripts over the 12 primitive types;
     training on seed 0's script, testing on seed 1's. Every go/return pair
     (AR/AL, ..., TL/TR) visits the same poses in opposite order; TL/TR, the
     twist pair, is the smallest movement. Also with ``direction_scale=0``
     (poses only, the paper's observation), where only the model's
     state order tells a pair apart.
   - CMU: the shared recordings, leave one recording out (models trained on
     the other two, tested on it): accuracy over all exercises, and
     KneeRaise against Twist.
   For each pair, the pairwise accuracy and the margin: the mean over
   held-out segments of (own model - other model) per-frame log-likelihood,
   in units of its standard deviation (d').
2. **The whole library** on the paper protocol (seeds 0-2) and the Markov
   scripts (``--markov-seeds``): primitives formed, spurious ones, minimum
   purity, recognition accuracy, seconds.
3. **The whole learner on CMU** (``scripts/eval_cmu.py``'s two protocols):
   strict many-to-one accuracy online and final, and the share of KneeRaise
   frames given to a Twist primitive (the confusion issue 16 names).

Usage:
    python scripts/eval_models.py [--models hmm,gmm-hmm,fhmm] [--markov 300] [--markov-seeds 3]
        [--data DIR] [--json results/eval_models.json] [--markdown results/eval_models.md]
"""

from __future__ import annotations

import argparse
import sys
import time
from collections import defaultdict
from pathlib import Path

import numpy as np
from eval_cmu import evaluate as evaluate_cmu
from eval_primitives import PAPER_SIX, RATE, STREAM, primitive_report, run
from tqdm import tqdm

from agents.commands.options import add_data_option
from agents.commands.sweep import load_recordings
from hhmm_gym.evaluation.order_report import segment_motion
from hhmm_gym.motion import paper_protocol, pose_features
from hhmm_gym.motion.amc import default_data_dir
from hhmm_gym.motion.synthetic import PRIMITIVES, markov_script
from hhmm_gym.primitives import LibraryConfig, PrimitiveLibrary
from hhmm_gym.runs import write_report

MODELS = ("hmm", "gmm-hmm", "fhmm")
PAIRS = [(p.name, r.name) for p in PRIMITIVES.values() for r in PRIMITIVES.values() if p.end == r.start]
PAIRS = [(a, b) for a, b in PAIRS if PRIMITIVES[a].start == "neutral"]
MAX_TRAIN = 20  # segments per class model (a primitive keeps up to 30; fewer is the usual case)


def labelled_segments(features: np.ndarray, labels: np.ndarray, names: list[str]) -> list[tuple]:
    """(frames, label) of the clean, moving segments the online segmenter cuts from one stream."""
    out = []
    for s in segment_motion(STREAM, features):
        lab = labels[s.start : s.end]
        if s.idle or len(lab) == 0 or (lab < 0).all():
            continue
        counts = np.bincount(lab[lab >= 0], minlength=len(names))
        if counts.max() >= 0.8 * len(lab):
            out.append((s.frames, names[int(np.argmax(counts))]))
    return out


def class_models(lib: PrimitiveLibrary, train: dict[str, list]) -> tuple[dict, float]:
    """One primitive model per label, trained as the library trains a primitive; and the seconds it took."""
    t0 = time.perf_counter()
    models = {}
    for lab, segs in train.items():
        z = [lib.observation(x) for x in segs[:MAX_TRAIN]]
        if len(z) >= 3:
            models[lab] = lib._primitive_hmm(z).fit(z)
    return models, time.perf_counter() - t0


def discrimination(
    config: LibraryConfig, train: list[tuple], test: list[tuple], pairs: list[tuple[str, str]]
) -> dict:
    """Held-out classification by likelihood among all labels, and per pair (accuracy, d')."""
    lib = PrimitiveLibrary(rate=RATE, config=config)
    by = defaultdict(list)
    for x, lab in train:
        by[lab].append(x)
    models, fit_s = class_models(lib, by)
    labs = sorted(models)
    t0 = time.perf_counter()
    scores, truth = [], []
    for x, lab in test:
        if lab not in models:
            continue
        z = lib.observation(x)
        scores.append([float(models[m].log_likelihood([z])[0]) / len(z) for m in labs])
        truth.append(lab)
    score_s = (time.perf_counter() - t0) / max(len(truth), 1)
    S = np.array(scores)
    truth = np.array(truth)
    out = {
        "labels": labs,
        "n_test": len(truth),
        "accuracy": float(np.mean(np.array(labs)[S.argmax(1)] == truth)) if len(truth) else None,
        "fit_seconds": fit_s,
        "score_ms_per_segment": 1000 * score_s,
        "pairs": {},
    }
    for a, b in pairs:
        if a not in models or b not in models:
            continue
        ia, ib = labs.index(a), labs.index(b)
        rows = np.isin(truth, [a, b])
        if not rows.any():
            continue
        own = np.where(truth[rows] == a, S[rows, ia], S[rows, ib])
        other = np.where(truth[rows] == a, S[rows, ib], S[rows, ia])
        m = own - other
        out["pairs"][f"{a}_{b}"] = {
            "n": int(rows.sum()),
            "accuracy": float(np.mean(m > 0)),
            "d_prime": float(np.mean(m) / max(np.std(m, ddof=1), 1e-12)) if len(m) > 1 else None,
        }
    return out


def synthetic_discrimination(model: str, markov: int, direction_scale: float | None) -> dict:
    cfg = (
        LibraryConfig(model=model)
        if direction_scale is None
        else LibraryConfig(model=model, direction_scale=direction_scale)
    )
    sets = []
    for seed in (0, 1):
        m = markov_script(markov, seed=seed)
        sets.append(labelled_segments(pose_features(m).values, np.asarray(m.labels), m.label_names))
    return discrimination(cfg, sets[0], sets[1], PAIRS)


def cmu_discrimination(model: str, recordings: list[dict]) -> dict:
    segs = {r["name"]: labelled_segments(r["features"], r["labels"], r["label_names"]) for r in recordings}
    folds = []
    for name in segs:
        train = [s for k, v in segs.items() if k != name for s in v]
        d = discrimination(LibraryConfig(model=model), train, segs[name], [("KneeRaise", "Twist")])
        d["test_recording"] = name
        folds.append(d)
    acc = [f["accuracy"] for f in folds if f["accuracy"] is not None]
    kt = [f["pairs"]["KneeRaise_Twist"] for f in folds if "KneeRaise_Twist" in f["pairs"]]
    return {
        "folds": folds,
        "accuracy_mean": float(np.mean(acc)) if acc else None,
        "knee_raise_twist_accuracy": (
            float(sum(p["accuracy"] * p["n"] for p in kt) / sum(p["n"] for p in kt)) if kt else None
        ),
        "fit_seconds": float(sum(f["fit_seconds"] for f in folds)),
        "score_ms_per_segment": float(np.mean([f["score_ms_per_segment"] for f in folds])),
    }


def library_runs(model: str, markov: int, markov_seeds: int) -> dict:
    out = {}
    cfg = LibraryConfig(model=model)
    jobs = [("paper", s) for s in range(3)] + [("markov", s) for s in range(markov_seeds)]
    for kind, seed in jobs:
        t0 = time.perf_counter()
        motion = paper_protocol(seed) if kind == "paper" else markov_script(markov, seed=seed)
        lib = PrimitiveLibrary(rate=RATE, config=cfg)
        records = run([motion], lib)
        types = PAPER_SIX if kind == "paper" else sorted(n for n in set(motion.label_names) if n != "idle")
        rep = primitive_report(lib, records, types)
        rep["seconds"] = time.perf_counter() - t0
        rep["min_purity"] = min((p["purity"] for p in rep["primitives"] if not p["spurious"]), default=0.0)
        out[f"{kind}_seed_{seed}"] = {k: rep[k] for k in rep if k != "primitives"}
    return out


def cmu_learner(model: str, recordings: list[dict]) -> dict:
    res = evaluate_cmu(recordings, {"library.model": model})
    out = {"seconds": res["seconds"]}
    for proto in ("alone", "in_turn"):
        rows = res[proto]
        for part in ("online", "final"):
            out[f"{proto}_{part}_strict"] = [round(r[part]["strict_many_to_one_accuracy"], 4) for r in rows]
        out[f"{proto}_kmeans_strict"] = [round(r["kmeans"]["strict_many_to_one_accuracy"], 4) for r in rows]
        out[f"{proto}_n_primitives"] = [r["n_primitives"] for r in rows]
    share = []
    for r in res["in_turn"]:
        conf = r["final_confusion"].get("KneeRaise")
        if conf:
            share.append(sum(v for k, v in conf.items() if k.endswith(":Twist")))
    out["in_turn_knee_raise_to_twist"] = [round(s, 4) for s in share]
    out["recordings"] = [r["recording"] for r in res["in_turn"]]
    return out


def markdown(doc: dict) -> str:
    models = list(doc["models"])
    lines = ["# Primitive models compared", "", f"Command: `{doc['command']}` ({doc['seconds']:.0f} s).", ""]
    lines += ["## Discrimination on true segments (model alone)", ""]
    lines += ["| measure | " + " | ".join(models) + " |", "| --- |" + " --- |" * len(models)]

    def row(name, get):
        vals = []
        for m in models:
            try:
                v = get(doc["models"][m])
                vals.append("-" if v is None else (f"{v:.3f}" if isinstance(v, float) else str(v)))
            except KeyError:
                vals.append("-")
        lines.append(f"| {name} | " + " | ".join(vals) + " |")

    for obs in ("synthetic", "synthetic_poses_only"):
        row(f"{obs}: 12-type accuracy", lambda d, o=obs: d[o]["accuracy"])
        for a, b in PAIRS:
            row(f"{obs}: {a}/{b} accuracy", lambda d, o=obs, k=f"{a}_{b}": d[o]["pairs"][k]["accuracy"])
            row(f"{obs}: {a}/{b} d'", lambda d, o=obs, k=f"{a}_{b}": d[o]["pairs"][k]["d_prime"])
        row(f"{obs}: fit s (12 models)", lambda d, o=obs: d[o]["fit_seconds"])
        row(f"{obs}: ms to score a segment", lambda d, o=obs: d[o]["score_ms_per_segment"])
    row("CMU leave-one-out: exercise accuracy", lambda d: d["cmu"]["accuracy_mean"])
    row("CMU leave-one-out: KneeRaise/Twist accuracy", lambda d: d["cmu"]["knee_raise_twist_accuracy"])
    row("CMU: fit s (3 folds)", lambda d: d["cmu"]["fit_seconds"])
    lines += ["", "## The whole library on synthetic streams", ""]
    lines += ["| run | " + " | ".join(models) + " |", "| --- |" + " --- |" * len(models)]
    for run_name in doc["models"][models[0]]["library"]:

        def cell(d, r=run_name):
            x = d["library"][r]
            return (
                f"{x['n_primitives']} prim., {x['spurious']} spurious, missing {len(x['missing'])}, "
                f"purity {x['min_purity']:.3f}, recog. {x['recognition_accuracy']:.3f}, {x['seconds']:.0f} s"
            )

        lines.append(f"| {run_name} | " + " | ".join(cell(doc["models"][m]) for m in models) + " |")
    if "cmu_learner" in doc["models"][models[0]]:
        lines += ["", "## The whole learner on CMU (strict many-to-one accuracy per recording)", ""]
        lines += ["| measure | " + " | ".join(models) + " |", "| --- |" + " --- |" * len(models)]
        for key in (
            "alone_final_strict",
            "alone_kmeans_strict",
            "in_turn_online_strict",
            "in_turn_final_strict",
            "in_turn_kmeans_strict",
            "in_turn_n_primitives",
            "in_turn_knee_raise_to_twist",
            "seconds",
        ):
            vals = []
            for m in models:
                v = doc["models"][m]["cmu_learner"][key]
                vals.append(
                    " / ".join(f"{x:.2f}" if isinstance(x, float) else str(x) for x in v)
                    if isinstance(v, list)
                    else f"{v:.0f}"
                )
            lines.append(f"| {key} | " + " | ".join(vals) + " |")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--models", default=",".join(MODELS), help="comma-separated (default hmm,gmm-hmm,fhmm)")
    ap.add_argument("--markov", type=int, default=300, help="primitives per Markov script (default 300)")
    ap.add_argument(
        "--markov-seeds", type=int, default=3, help="Markov scripts in the library runs (default 3)"
    )
    add_data_option(ap, "labelled AMC folder")
    ap.add_argument("--no-learner", action="store_true", help="skip the whole-learner CMU runs")
    ap.add_argument("--json", type=Path)
    ap.add_argument("--markdown", type=Path)
    args = ap.parse_args(argv)
    models = [m.strip() for m in args.models.split(",") if m.strip()]
    for m in models:
        LibraryConfig(model=m)  # a clear error for a wrong name, before any work
    folder = args.data or default_data_dir()
    recordings = load_recordings(folder)
    t0 = time.perf_counter()
    given = sys.argv[1:] if argv is None else argv
    doc: dict = {"command": " ".join(["python scripts/eval_models.py", *given]), "models": {}}
    for m in tqdm(models, desc="models"):
        d = {
            "synthetic": synthetic_discrimination(m, args.markov, None),
            "synthetic_poses_only": synthetic_discrimination(m, args.markov, 0.0),
            "cmu": cmu_discrimination(m, recordings),
            "library": library_runs(m, args.markov, args.markov_seeds),
        }
        if not args.no_learner:
            d["cmu_learner"] = cmu_learner(m, recordings)
        doc["models"][m] = d
        print(
            f"\n{m}: synthetic accuracy {d['synthetic']['accuracy']:.3f}, poses only "
            f"{d['synthetic_poses_only']['accuracy']:.3f}, CMU {d['cmu']['accuracy_mean']:.3f}, "
            f"KneeRaise/Twist {d['cmu']['knee_raise_twist_accuracy']}"
        )
    doc["seconds"] = time.perf_counter() - t0
    print("\n" + write_report(args.json, args.markdown, doc, markdown))


if __name__ == "__main__":
    main()
