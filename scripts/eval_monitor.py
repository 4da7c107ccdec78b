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
alarm rate: the share of negative segments flagged. Twice: with every
signal's threshold at ``--threshold`` standard deviations, and with
thresholds calibrated per signal (:meth:`ActivityMonitor.calibrate`) on
another normal performance of ``--test`` primitives, for ``--false-alarm``.

Usage:
    python scripts/eval_monitor.py [--seeds 3] [--json results/eval_monitor.json] [--markdown PATH]
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np
from sklearn.metrics import roc_auc_score
from tqdm import tqdm

from hhmm_gym.learner import IncrementalHHMMLearner
from hhmm_gym.monitor import ActivityMonitor, MonitorConfig
from hhmm_gym.motion.anomalies import KINDS, anomalous_stream, normal_features
from hhmm_gym.runs import dumps_json, output_header

RATE = 30.0
RIGHT_FLAG = {
    "unseen": ("unknown movement",),
    "order": ("unusual order",),
    "slow": ("unusual execution: slower",),
    "small": ("unusual execution: smaller",),
    "tremor": ("unusual execution: shaky",),
}


def one_seed(
    seed: int,
    n_train: int,
    n_test: int,
    per_kind: int,
    config: MonitorConfig,
    plot: Path | None = None,
    false_alarm: float = 0.01,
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
    label = segment_kinds(reps, anomalies + ignored)
    out: dict = {
        "seed": seed,
        "primitives": learner.library.n_primitives,
        "segments": len(reps),
        "negatives": int(sum(k is None for k in label)),
        "monitor_seconds": seconds,
        "stream_seconds": len(F) / RATE,
        **scores(reps, label, anomalies),
    }
    # per-signal thresholds from another normal performance (its own generator: the streams above stay)
    normal = normal_features(n_test, np.random.default_rng([seed, 1]), RATE)
    cal = mon.calibrate(normal, false_alarm=false_alarm)
    reps_cal = [r for r in mon.watch(F) if not r.idle]
    out["calibrated"] = {
        "thresholds": cal["thresholds"],
        "calibration_segments": cal["segments"],
        **scores(reps_cal, segment_kinds(reps_cal, anomalies + ignored), anomalies),
    }
    if plot is not None:
        from agents.commands.monitor import plot_scores

        spans = [(a.kind, a.start, a.end) for a in anomalies]
        plot_scores(mon.reports, RATE, plot, spans)
    return out


def segment_kinds(reps: list, anomalies: list) -> list[str | None]:
    """What each segment covers: the anomaly kind of at least half its frames, "touch", or None (normal)."""
    label = []
    for r in reps:
        cover: dict[str, int] = {}
        for a in anomalies:
            cover[a.kind] = cover.get(a.kind, 0) + max(0, min(r.end, a.end) - max(r.start, a.start))
        kind = max(cover, key=cover.get) if cover and max(cover.values()) > 0 else None
        if kind is not None and cover[kind] < 0.5 * (r.end - r.start):
            kind = "touch"
        label.append(kind)
    return label


def scores(reps: list, label: list, anomalies: list) -> dict:
    """False-alarm rate, and per kind ROC AUC, share flagged (any flag, its own flag) and delay."""
    score = np.array([r.score for r in reps])
    neg = np.array([k is None for k in label])
    out: dict = {
        "false_alarm_rate": float(np.mean([bool(r.flags) for r, n in zip(reps, neg, strict=True) if n])),
        "kinds": {},
    }
    for kind in KINDS:
        pos = np.array([k == kind for k in label])
        auc = (
            float(
                roc_auc_score(np.r_[np.ones(pos.sum()), np.zeros(neg.sum())], np.r_[score[pos], score[neg]])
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

    def part(rs: list[dict]) -> dict:
        return {
            "false_alarm_rate": agg([r["false_alarm_rate"] for r in rs]),
            "kinds": {
                k: {
                    m: agg([r["kinds"][k][m] for r in rs]) for m in ("roc_auc", "flagged", "named", "delay_s")
                }
                for k in KINDS
            },
        }

    cal = [r["calibrated"] for r in runs]
    return {
        **part(runs),
        "calibrated": {
            **part(cal),
            "thresholds": {k: agg([c["thresholds"][k] for c in cal]) for k in cal[0]["thresholds"]},
        },
        "realtime_factor": agg([r["stream_seconds"] / r["monitor_seconds"] for r in runs]),
    }


def markdown(summary: dict, runs: list[dict], cmd: str, threshold: float, false_alarm: float) -> str:
    def f(d, p=2):
        return "-" if d is None else f"{d['mean']:.{p}f} ({d['min']:.{p}f}-{d['max']:.{p}f})"

    lines = [f"`{cmd}`: {len(runs)} seeds. Mean (min-max) over seeds.", ""]
    for title, part in (
        (f"Every signal at {threshold:g} standard deviations", summary),
        (
            f"Thresholds calibrated per signal on another normal performance (target {false_alarm:g} "
            "false alarms)",
            summary["calibrated"],
        ),
    ):
        lines += [
            f"**{title}.**",
            "",
            "| kind | ROC AUC | flagged | flagged with its own flag | delay (s) |",
            "| --- | --- | --- | --- | --- |",
        ]
        for k, v in part["kinds"].items():
            lines.append(
                f"| {k} | {f(v['roc_auc'])} | {f(v['flagged'])} | {f(v['named'])} | {f(v['delay_s'], 1)} |"
            )
        lines += ["", f"False alarms (normal segments flagged): {f(part['false_alarm_rate'], 3)}.", ""]
    th = summary["calibrated"]["thresholds"]
    lines += [
        "Calibrated thresholds (z): " + ", ".join(f"{k} {f(v, 1)}" for k, v in th.items()) + ".",
        "",
        f"Monitoring at {f(summary['realtime_factor'], 0)}x real time.",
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
    ap.add_argument(
        "--false-alarm", type=float, default=0.01, help="calibration target: share of normal segments flagged"
    )
    ap.add_argument("--json", type=Path, help="write the figures here")
    ap.add_argument("--markdown", type=Path, help="write a Markdown table here")
    ap.add_argument("--plot", type=Path, help="write the first seed's scores over time (PNG) here")
    args = ap.parse_args()
    cfg = MonitorConfig(threshold=args.threshold)
    runs = []
    for s in tqdm(range(args.seeds), desc="seeds"):
        runs.append(
            one_seed(
                s, args.train, args.test, args.per_kind, cfg, args.plot if s == 0 else None, args.false_alarm
            )
        )
    summary = summarise(runs)
    cmd = "python scripts/eval_monitor.py" + (f" --seeds {args.seeds}" if args.seeds != 3 else "")
    if args.threshold != MonitorConfig().threshold:
        cmd += f" --threshold {args.threshold:g}"
    md = markdown(summary, runs, cmd, args.threshold, args.false_alarm)
    print(md)
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        head = output_header("hhmm-gym/eval-monitor", 1, vars(args))
        args.json.write_text(dumps_json({**head, "summary": summary, "runs": runs}, indent=1))
        print(f"wrote {args.json}")
    if args.markdown:
        args.markdown.write_text(md)
        print(f"wrote {args.markdown}")


if __name__ == "__main__":
    main()
