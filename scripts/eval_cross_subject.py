"""Why a primitive learned on one person does not recognise another: margins and body parts.

For every ordered pair of labelled recordings (learned, then tested): a
learner streams the learned recording alone; the tested recording is cut by
a fresh segmenter (the same cuts the learner would make) and each of its
segments is scored by the learned library without learning from it. For
each segment of an exercise that the library has a primitive of (the
primitive's exemplars mostly that exercise: labels used for the report
only), it gives:

- the **margin**: the best same-exercise primitive's per-frame
  log-likelihood less that primitive's acceptance threshold (the library
  accepts at margin >= 0);
- what the library **recognises** it as: the right exercise, another, or
  unknown;
- the **body parts** that lose the likelihood: the segment's per-part
  expected log-likelihood under that primitive, less the mean over the
  primitive's own segments (:mod:`hhmm_gym.evaluation.body_parts`).

Beside them, each recording's **first-sight ceiling**: the online strict
accuracy of a learner that recognises none of an exercise's first
``min_exemplars`` segments (it has no primitive of it yet, or none that
accepts this person) and every later one: what a library that does not
recognise a new person can score online at most.

Pairs of recordings of one subject (same CMU subject number, the part of
the name before ``_``) are the control; pairs across subjects are the
cross-subject case that ``scripts/eval_cmu.py``'s in-turn 14_14 measures.

``--grid NAME=V1,V2`` (repeatable) runs each value on its own beside the
defaults and adds a table of the spread.

Usage:
    python scripts/eval_cross_subject.py [--data DIR] [--json PATH] [--markdown PATH] [--plot PATH]
        [--grid library.tightness=0.8,1.0]
"""

from __future__ import annotations

import argparse
import time
from collections import Counter
from pathlib import Path

import numpy as np
from tqdm import tqdm

from agents.commands.settings import SettingError, add_setting_option
from agents.commands.sweep import learner_config, load_recordings, parse_setting, stream_recording
from hhmm_gym.evaluation.body_parts import PARTS, part_log_likelihood
from hhmm_gym.evaluation.order_report import segment_motion
from hhmm_gym.learner import IncrementalHHMMLearner
from hhmm_gym.motion.amc import default_data_dir
from hhmm_gym.runs import write_results


def segments_of(rec: dict, cfg) -> list[dict]:
    """The recording's non-idle segments as the learner's segmenter cuts them.

    Each: ``frames`` (T, D), ``exercise`` (the majority label's name), ``start``, ``end``.
    """
    out = []
    for s in segment_motion(cfg, rec["features"]):
        lab = rec["labels"][s.start : s.end]
        lab = lab[lab >= 0]
        if s.idle or len(lab) == 0 or s.end - s.start < cfg.library.min_frames:
            continue
        name = rec["label_names"][Counter(lab.tolist()).most_common(1)[0][0]]
        out.append({"frames": s.frames, "exercise": name, "start": s.start, "end": s.end})
    return out


def first_sight_ceiling(rec: dict, segments: list[dict], k: int) -> float:
    """Online strict accuracy of a learner that recognises no repetition before it has seen ``k``.

    Each exercise's first ``k`` segments are wrong (no primitive of it yet, as for a
    person whose movements no primitive accepts), every later one right: the most a
    library that does not recognise a new person's movements can score online.
    """
    labels = rec["labels"]
    right = np.zeros(len(labels), dtype=bool)
    seen: Counter = Counter()
    for s in segments:
        seen[s["exercise"]] += 1
        if seen[s["exercise"]] > k:
            idx = rec["label_names"].index(s["exercise"])
            right[s["start"] : s["end"]] = labels[s["start"] : s["end"]] == idx
    return float(right[labels >= 0].mean())


def pair(learned: dict, tested: list[dict], cfg) -> dict:
    """Score the tested segments under a library learned on one recording alone."""
    lr = IncrementalHHMMLearner(cfg)
    stream_recording(lr, learned)
    lr.flush()
    lib = lr.library
    exercise = {p: lib.nodes_[p].majority_label() for p in lib.primitives}
    accept = np.array([lib.nodes_[p].accept for p in lib.primitives])
    own: dict[int, dict[str, float]] = {}  # per primitive: the mean per-part score of its own segments
    rows = []
    for t in tested:
        x, ex = t["frames"], t["exercise"]
        same = [k for k, p in enumerate(lib.primitives) if exercise[p] == ex]
        if not same:
            continue  # nothing of this exercise was learned
        got, ll, _ = lib.recognise(x)
        margin = ll / len(x) - accept
        best = same[int(np.argmax(margin[same]))]
        pid = lib.primitives[best]
        node = lib.nodes_[pid]
        if pid not in own:
            scores = [part_log_likelihood(node.model, e.frames) for e in node.exemplars]  # as observed
            own[pid] = {p: float(np.mean([sc[p] for sc in scores])) for p in PARTS}
        mine = part_log_likelihood(node.model, lib.observation(x))
        rows.append(
            {
                "exercise": ex,
                "margin": float(margin[best]),
                "recognised": "unknown" if got is None else ("right" if exercise[got] == ex else "other"),
                "part_deficit": {p: mine[p] - own[pid][p] for p in PARTS},
            }
        )
    return {"learned": learned["name"], "n_primitives": lib.n_primitives, "segments": rows}


def summarise(pairs: list[dict], same_subject: bool) -> dict:
    rows = [r for p in pairs if p["same_subject"] == same_subject for r in p["segments"]]
    if not rows:
        return {"n_segments": 0}
    out = {
        "n_segments": len(rows),
        "recognised_right": float(np.mean([r["recognised"] == "right" for r in rows])),
        "recognised_other": float(np.mean([r["recognised"] == "other" for r in rows])),
        "unknown": float(np.mean([r["recognised"] == "unknown" for r in rows])),
        "accepted_by_same_exercise": float(np.mean([r["margin"] >= 0 for r in rows])),
        "margin_median": float(np.median([r["margin"] for r in rows])),
        "part_deficit_median": {p: float(np.median([r["part_deficit"][p] for r in rows])) for p in PARTS},
        "per_exercise": {},
    }
    for ex in sorted({r["exercise"] for r in rows}):
        sub = [r for r in rows if r["exercise"] == ex]
        out["per_exercise"][ex] = {
            "n_segments": len(sub),
            "recognised_right": float(np.mean([r["recognised"] == "right" for r in sub])),
            "margin_median": float(np.median([r["margin"] for r in sub])),
            "part_deficit_median": {p: float(np.median([r["part_deficit"][p] for r in sub])) for p in PARTS},
        }
    return out


def markdown(doc: dict) -> str:
    lines = [
        f"Recordings: {', '.join(doc['recordings'])}; each library learned on one recording alone, "
        f"then another recording's segments scored without learning ({doc['seconds']:.0f} s).",
        "",
        "Margin: the best same-exercise primitive's per-frame log-likelihood less its acceptance "
        "threshold (accepted at >= 0). Part deficit: the segment's per-part expected log-likelihood "
        "under that primitive less the mean over the primitive's own segments (nats per frame; medians).",
        "",
        "| pairs | segments | recognised right / other / unknown | accepted by its exercise | margin "
        "| " + " | ".join(PARTS) + " |",
        "| --- | --- | --- | --- | --- | " + " | ".join("---" for _ in PARTS) + " |",
    ]
    for key, title in (("same_subject", "same subject"), ("cross_subject", "other subject")):
        s = doc["summary"][key]
        if not s["n_segments"]:
            lines.append(f"| {title} | 0 | | | | " + " | ".join("" for _ in PARTS) + " |")
            continue
        lines.append(
            f"| {title} | {s['n_segments']} | {s['recognised_right']:.2f} / {s['recognised_other']:.2f} / "
            f"{s['unknown']:.2f} | {s['accepted_by_same_exercise']:.2f} | {s['margin_median']:.0f} | "
            + " | ".join(f"{s['part_deficit_median'][p]:.0f}" for p in PARTS)
            + " |"
        )
    ceil = ", ".join(f"{n} {v:.2f}" for n, v in doc["first_sight_ceiling"].items())
    lines += [
        "",
        "First-sight ceiling (online strict accuracy if each exercise's first "
        f"min_exemplars segments are wrong and every later one right): {ceil}.",
    ]
    lines += ["", "Per exercise (other subject):", ""]
    lines += ["| exercise | segments | recognised right | margin | " + " | ".join(PARTS) + " |"]
    lines += ["| --- | --- | --- | --- | " + " | ".join("---" for _ in PARTS) + " |"]
    for ex, e in doc["summary"]["cross_subject"].get("per_exercise", {}).items():
        lines.append(
            f"| {ex} | {e['n_segments']} | {e['recognised_right']:.2f} | {e['margin_median']:.0f} | "
            + " | ".join(f"{e['part_deficit_median'][p]:.0f}" for p in PARTS)
            + " |"
        )
    return "\n".join(lines) + "\n"


def plot(doc: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(8, 3.5))
    w = 0.38
    xs = np.arange(len(PARTS))
    for i, (key, title) in enumerate((("same_subject", "same subject"), ("cross_subject", "other subject"))):
        s = doc["summary"][key]
        if s["n_segments"]:
            ax.bar(xs + (i - 0.5) * w, [s["part_deficit_median"][p] for p in PARTS], w, label=title)
    ax.set_xticks(xs, [p.replace("_", " ") for p in PARTS])
    ax.set_ylabel("nats per frame below\nthe primitive's own segments")
    ax.set_title("Where a primitive loses a new segment of its own exercise (medians)")
    ax.axhline(0, color="k", lw=0.5)
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def run(recs: list[dict], settings: dict) -> dict:
    """Every ordered pair of recordings under one setting."""
    cfg = learner_config(settings)
    t0 = time.perf_counter()
    cut = {r["name"]: segments_of(r, cfg) for r in recs}
    pairs = []
    for learned, tested in [(a, b) for a in recs for b in recs if a is not b]:
        p = pair(learned, cut[tested["name"]], cfg)
        p["tested"] = tested["name"]
        p["same_subject"] = learned["name"].split("_")[0] == tested["name"].split("_")[0]
        pairs.append(p)
    k = cfg.library.min_exemplars
    return {
        "settings": settings,
        "seconds": time.perf_counter() - t0,
        "first_sight_ceiling": {r["name"]: first_sight_ceiling(r, cut[r["name"]], k) for r in recs},
        "summary": {"same_subject": summarise(pairs, True), "cross_subject": summarise(pairs, False)},
        "pairs": pairs,
    }


def spread(results: list[dict]) -> str:
    """One row per setting: recognised right and median margin, same subject against other subject."""
    lines = [
        "| setting | same subject: recognised right, margin | other subject: recognised right, margin |",
        "| --- | --- | --- |",
    ]
    for r in results:
        name = ", ".join(f"{k}={v}" for k, v in r["settings"].items()) or "defaults"
        a, b = r["summary"]["same_subject"], r["summary"]["cross_subject"]
        cells = [
            f"{s['recognised_right']:.2f}, {s['margin_median']:.0f}" if s["n_segments"] else "none"
            for s in (a, b)
        ]
        lines.append(f"| {name} | {cells[0]} | {cells[1]} |")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", type=Path, default=None, help="AMC folder with labels/")
    add_setting_option(ap, "NAME=VALUE", "a fixed setting")
    add_setting_option(ap, "NAME=V1,V2", "settings tried one at a time", flag="--grid")
    ap.add_argument("--json", type=Path, default=None, help="write every result here")
    ap.add_argument("--markdown", type=Path, default=None, help="write the tables here")
    ap.add_argument("--plot", type=Path, default=None, help="a PNG of the first setting's per-part deficits")
    args = ap.parse_args(argv)
    data = args.data or default_data_dir()
    try:  # every setting checked before any recording is streamed
        fixed = {}
        for spec in args.set:
            name, vals = parse_setting(spec, random=False)
            if len(vals) != 1:
                ap.error(f"--set takes one value: {spec}")
            fixed[name] = vals[0]
        # the fixed setting first, then each grid value on its own (not their product)
        points = [fixed] + [
            {**fixed, name: v}
            for name, vals in (parse_setting(g, random=False) for g in args.grid)
            for v in vals
        ]
        for pt in points:
            learner_config(pt)
    except SettingError as exc:
        ap.error(str(exc))
    recs = load_recordings(data)
    if len(recs) < 2:
        ap.error(f"{data} holds {len(recs)} labelled recording; the pairs need two or more")
    results = [run(recs, pt) for pt in tqdm(points, desc="settings", disable=len(points) == 1)]
    doc = {"recordings": [r["name"] for r in recs], "results": results}
    md = markdown({"recordings": doc["recordings"], **results[0]})
    if len(results) > 1:
        md += "\nOver the settings (each alone):\n\n" + spread(results)
    print(md)
    write_results(args.json, doc, 1)
    write_results(args.markdown, md)
    if args.plot:
        plot(results[0], args.plot)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
