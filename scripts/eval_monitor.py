"""Evaluate activity monitoring on synthetic streams with known anomalies.

For each seed: a learner watches a normal stream of ``--train`` primitives
(:func:`hhmm_gym.motion.anomalies.normal_features`: four exercises in a
fixed order, each repeated a few times); then :class:`hhmm_gym.monitor.ActivityMonitor`
watches a new stream of ``--test`` primitives with ``--per-kind`` anomalies
of each kind injected (:func:`~hhmm_gym.motion.anomalies.anomalous_stream`:
an unseen exercise, a jump in the order, half speed, half amplitude, a 6 Hz
tremor). Each monitored segment is matched to what it covers: a segment
with at least half its frames in an anomaly is a positive of that kind; a
segment that touches no anomaly is a negative.

Per kind: ROC AUC of the segment score (positives of the kind against all
negatives), the share of anomalies flagged (any flag, and the flag that
names the kind), and the detection delay (seconds from the anomaly's first
frame to the frame that let out its first flagged segment). Also the false
alarm rate: the share of negative segments flagged.

Usage:
    python scripts/eval_monitor.py [--seeds 3] [--json results/eval_monitor.json] [--markdown PATH]
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
from sklearn.metrics import roc_auc_score
from tqdm import tqdm

from hhmm_gym.learner import IncrementalHHMMLearner
from hhmm_gym.monitor import ActivityMonitor, MonitorConfig
from hhmm_gym.motion.anomalies import KINDS, anomalous_stream, normal_features
from hhmm_gym.runs import output_header

RATE = 30.0
RIGHT_FLAG = {
    "unseen": ("unknown movement",),
    "order": ("unusual order",),
    "slow": ("unusual execution: slower",),
    "small": ("unusual execution: smaller",),
    "tremor": ("unusual execution: shaky",),
}


def one_seed(
    seed: int, n_train: int, n_test: int, per_kind: int, config: MonitorConfig, plot: Path | None = None
) -> dict:
    rng = np.random.default_rng(seed)
    learner = IncrementalHHMMLearner()
    for f in normal_features(n_train, rng, RATE):
        learner.observe(f)
    learner.flush()
    F, anomalies, ignored = anomalous_stream(n_test, rng, per_kind=per_kind)
    mon = ActivityMonitor(learner, config)
    t0 = time.perf_counter()
    reps = [r for r in mon.watch(F) if not r.idle]
    seconds = time.perf_counter() - t0
    if plot is not None:
        from agents.monitor_job import plot_scores

        spans = [(a.kind, a.start, a.end) for a in anomalies]
        plot_scores(mon.reports, RATE, config.threshold, plot, spans)
    label = []
    for r in reps:
        cover: dict[str, int] = {}
        for a in anomalies + ignored:
            cover[a.kind] = cover.get(a.kind, 0) + max(0, min(r.end, a.end) - max(r.start, a.start))
        kind = max(cover, key=cover.get) if cover and max(cover.values()) > 0 else None
        if kind is not None and cover[kind] < 0.5 * (r.end - r.start):
            kind = "touch"
        label.append(kind)
    scores = np.array([r.score for r in reps])
    neg = np.array([k is None for k in label])
    out: dict = {
        "seed": seed,
        "primitives": learner.library.n_primitives,
        "segments": len(reps),
        "negatives": int(neg.sum()),
        "false_alarm_rate": float(np.mean([bool(r.flags) for r, n in zip(reps, neg, strict=True) if n])),
        "monitor_seconds": seconds,
        "stream_seconds": len(F) / RATE,
        "kinds": {},
    }
    for kind in KINDS:
        pos = np.array([k == kind for k in label])
        auc = (
            float(
                roc_auc_score(np.r_[np.ones(pos.sum()), np.zeros(neg.sum())], np.r_[scores[pos], scores[neg]])
            )
            if pos.any()
            else None
        )
        found, right, delay = 0, 0, []
        mine = [a for a in anomalies if a.kind == kind]
        for a in mine:
            hit = [r for r in reps if min(r.end, a.end) > max(r.start, a.start) and r.flags]
            if hit:
                found += 1
                delay.append((hit[0].frame - a.start) / RATE)
                right += any(f in RIGHT_FLAG[kind] for r in hit for f in r.flags)
        out["kinds"][kind] = {
            "anomalies": len(mine),
            "positive_segments": int(pos.sum()),
            "roc_auc": auc,
            "flagged": found / len(mine) if mine else None,
            "named": right / len(mine) if mine else None,
            "delay_s": float(np.median(delay)) if delay else None,
        }
    return out


def summarise(runs: list[dict]) -> dict:
    def agg(vals):
        v = [x for x in vals if x is not None]
        return {"mean": float(np.mean(v)), "min": float(np.min(v)), "max": float(np.max(v))} if v else None

    return {
        "false_alarm_rate": agg([r["false_alarm_rate"] for r in runs]),
        "kinds": {
            k: {m: agg([r["kinds"][k][m] for r in runs]) for m in ("roc_auc", "flagged", "named", "delay_s")}
            for k in KINDS
        },
        "realtime_factor": agg([r["stream_seconds"] / r["monitor_seconds"] for r in runs]),
    }


def markdown(summary: dict, runs: list[dict], cmd: str) -> str:
    def f(d, p=2):
        return "-" if d is None else f"{d['mean']:.{p}f} ({d['min']:.{p}f}-{d['max']:.{p}f})"

    lines = [
        f"`{cmd}`: {len(runs)} seeds. Mean (min-max) over seeds.",
        "",
        "| kind | ROC AUC | flagged | flagged with its own flag | delay (s) |",
        "| --- | --- | --- | --- | --- |",
    ]
    for k, v in summary["kinds"].items():
        lines.append(
            f"| {k} | {f(v['roc_auc'])} | {f(v['flagged'])} | {f(v['named'])} | {f(v['delay_s'], 1)} |"
        )
    lines += [
        "",
        f"False alarms (normal segments flagged): {f(summary['false_alarm_rate'], 3)}; "
        f"monitoring at {f(summary['realtime_factor'], 0)}x real time.",
        "",
    ]
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seeds", type=int, default=3, help="seeds (default 3)")
    ap.add_argument("--train", type=int, default=160, help="primitives the learner watches (default 160)")
    ap.add_argument("--test", type=int, default=160, help="primitives of the monitored stream (default 160)")
    ap.add_argument("--per-kind", type=int, default=3, help="anomalies of each kind per stream (default 3)")
    ap.add_argument("--threshold", type=float, default=MonitorConfig().threshold, help="flag threshold, z")
    ap.add_argument("--json", type=Path, help="write the figures here")
    ap.add_argument("--markdown", type=Path, help="write a Markdown table here")
    ap.add_argument("--plot", type=Path, help="write the first seed's scores over time (PNG) here")
    args = ap.parse_args()
    cfg = MonitorConfig(threshold=args.threshold)
    runs = []
    for s in tqdm(range(args.seeds), desc="seeds"):
        runs.append(one_seed(s, args.train, args.test, args.per_kind, cfg, args.plot if s == 0 else None))
    summary = summarise(runs)
    cmd = "python scripts/eval_monitor.py" + (f" --seeds {args.seeds}" if args.seeds != 3 else "")
    if args.threshold != MonitorConfig().threshold:
        cmd += f" --threshold {args.threshold:g}"
    md = markdown(summary, runs, cmd)
    print(md)
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        head = output_header("hhmm-gym/eval-monitor", 1, vars(args))
        args.json.write_text(json.dumps({**head, "summary": summary, "runs": runs}, indent=1, default=str))
        print(f"wrote {args.json}")
    if args.markdown:
        args.markdown.write_text(md)
        print(f"wrote {args.markdown}")


if __name__ == "__main__":
    main()
