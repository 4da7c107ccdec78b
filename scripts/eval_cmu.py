"""Evaluate the whole learner on labelled real motion.

For a folder of labelled AMC recordings (``--data DIR``, labels in
``DIR/labels/NAME.txt``, as in ``../shared/data/cmu``), two protocols:

1. **alone**: each recording streamed on its own, from an empty learner;
2. **in turn** (leave one recording out): every other recording streamed,
   then the remaining one, scored on that last recording only; every
   recording takes its turn as the last.

Each case reports the primitives (and the exercise each mostly covers), and
frame labels three ways: **online** (each segment's primitive as recognised
when it arrived), **per-frame** (the movement in progress, labelled at each
frame as it arrived, ``learner.online``; with its latency from each
repetition's start, until it names the primitive the repetition's segment
is recognised as when it closes, and from each exercise bout's start) and
**final** (every segment re-recognised by the final library). Scores per
frame: many-to-one accuracy **strict** (unknown and idle frames count as
wrong) and **lenient** (unknown a class of its own), and
Hungarian Hamming distance, strict (unknown frames wrong) and lenient. Two
baselines in the same run, on the same frames, with the same k (the number
of primitives the learner ended with): k-means on the pose features, and
ruptures ``KernelCPD`` (rbf) given the true number of change points, each of
its segments labelled by its majority k-means cluster. Per-exercise
confusion: for each exercise, where its frames went.

Several settings (``--grid NAME=V1,V2``, repeatable; ``--set NAME=V`` for
fixed ones; keys as in ``hhmm-gym sweep``: ``library.min_exemplars``) give
the spread over settings; the JSON keeps every one (the primitives and
confusions of the first only).

Usage:
    python scripts/eval_cmu.py [--data DIR] [--json PATH] [--grid library.tightness=0.8,0.9] [--plots DIR]
"""

from __future__ import annotations

import argparse
import copy
import itertools
import time
from collections import Counter
from pathlib import Path

import numpy as np
import ruptures as rpt
from sklearn.cluster import KMeans

from agents.commands.options import add_data_option
from agents.commands.processes import SHARED, default_jobs, run_in_processes
from agents.commands.settings import SettingError, add_setting_option
from agents.commands.sweep import (
    SweepError,
    frame_labels,
    learner_config,
    load_recordings,
    parse_setting,
    stream_recording,
)
from hhmm_gym.evaluation.label_plot import plot_label_strips
from hhmm_gym.evaluation.recognition import per_frame_report
from hhmm_gym.learner import IncrementalHHMMLearner
from hhmm_gym.metrics import label_changes, strict_scores
from hhmm_gym.motion.amc import default_data_dir
from hhmm_gym.primitives.online import OnlineRecognizer
from hhmm_gym.runs import write_results


def baselines(F: np.ndarray, true: np.ndarray, k: int, seed: int = 0) -> dict[str, dict]:
    """k-means (k clusters) and ruptures KernelCPD (true change-point count) + k-means, scored alike."""
    k = max(int(k), 1)
    km = KMeans(n_clusters=k, n_init=10, random_state=seed).fit_predict(F)
    step, min_size = 3, 3  # KernelCPD is quadratic in frames: every third frame (10 Hz at 30 Hz)
    # every change of label, unlabelled spans (-1) included, at most what the frames can hold
    n_bkps = min(len(label_changes(true)), len(F[::step]) // min_size - 1)
    algo = rpt.KernelCPD(kernel="rbf", min_size=min_size).fit(F[::step])
    bkps = [min(b * step, len(F)) for b in algo.predict(n_bkps=n_bkps)] if n_bkps else [len(F)]
    rp = np.empty(len(F), dtype=np.int64)
    a = 0
    for b in bkps:
        rp[a:b] = np.bincount(km[a:b], minlength=k).argmax()
        a = b
    return {"kmeans": strict_scores(km, true), "ruptures_kmeans": strict_scores(rp, true)}


def confusion(pred: np.ndarray, true: np.ndarray, names: list[str], lr) -> dict[str, dict[str, float]]:
    """For each exercise, the fraction of its frames per primitive name (``unknown`` for -1)."""
    out = {}
    for j in np.unique(true[true >= 0]):
        c = Counter(pred[true == j].tolist())
        tot = sum(c.values())
        out[names[j]] = {
            ("unknown" if p < 0 else lr.library.name(p)): round(v / tot, 4) for p, v in c.most_common()
        }
    return out


def primitives(lr: IncrementalHHMMLearner) -> list[dict]:
    lib = lr.library
    return [
        {
            "id": p,
            "exercise": lib.nodes_[p].majority_label(),
            "purity": (
                lib.nodes_[p].labels.most_common(1)[0][1] / sum(lib.nodes_[p].labels.values())
                if lib.nodes_[p].labels
                else None
            ),
            "segments": int(sum(lib.nodes_[p].labels.values())),
            "parent": lib.nodes_[p].parent,
        }
        for p in lib.primitives
    ]


def filtered(lr: IncrementalHHMMLearner, F: np.ndarray) -> np.ndarray:
    """Per-frame labels of frames ``F`` by a fresh filter over the final library (what the per-frame
    labels would be if every primitive had existed from the start), shape (T,)."""
    rec = OnlineRecognizer(lr.config.online_restart)
    return np.array([rec.step(lr.library, x) for x in F], dtype=np.int64)


def exercises(recordings: list[dict]) -> list[str]:
    """The exercises (label names with frames) of the recordings, sorted."""
    return sorted({r["label_names"][i] for r in recordings for i in np.unique(r["labels"]) if i >= 0})


def case(
    lr: IncrementalHHMMLearner,
    rec: dict,
    start: int,
    seed: int,
    watched: list[dict],
    plot: Path | None = None,
) -> dict:
    """Scores of the frames of ``rec`` (streamed from frame ``start``) after the learner was flushed.

    ``watched``: every recording the learner streamed (``rec`` among them), whose exercises the
    primitive count is set against (one movement, two half-cycles: at most 2 primitives each).
    ``plot``: a PNG of the recording's labels (segment online, per-frame, final) to write.
    """
    F, true = rec["features"], rec["labels"]
    online, final = frame_labels(lr, start, len(F), F)
    if plot is not None:
        per_frame = lr.online.labels[start : start + len(F)]
        strips = {"segments, online": online, "per-frame, online": per_frame, "final library": final}
        plot_label_strips(strips, true, rec["label_names"], lr.config.rate, plot, title=plot.stem)
    k = lr.library.n_primitives
    seen = exercises(watched)
    return {
        "recording": rec["name"],
        "n_primitives": k,
        "exercises_watched": len(seen),
        "primitives_per_exercise": k / max(len(seen), 1),
        "primitives": primitives(lr),
        "online": strict_scores(online, true),
        "per_frame": per_frame_report(lr, true, start),
        "per_frame_final_library": strict_scores(filtered(lr, F), true),
        "final": strict_scores(final, true),
        **baselines(F, true, k, seed),
        "online_confusion": confusion(online, true, rec["label_names"], lr),
        "final_confusion": confusion(final, true, rec["label_names"], lr),
    }


class _Prefixes:
    """Learners that streamed recordings in a given order from an empty one, each order streamed once.

    The protocols share beginnings: a recording alone is how the in-turn runs that start with it
    begin, so the learner (deterministic) is copied where it left off rather than streamed again.
    """

    def __init__(self, recordings: list[dict], cfg) -> None:
        self.recordings, self.cfg = recordings, cfg
        self.kept: dict[tuple[int, ...], tuple[IncrementalHHMMLearner, int]] = {}

    def learner(self, order: list[int]) -> tuple[IncrementalHHMMLearner, int]:
        """A learner that streamed ``recordings[order]`` (not flushed; the caller's own) and the frame
        the last one started at."""
        n = max((k for k in range(len(order)) if tuple(order[:k]) in self.kept), default=0)
        lr, start = (
            (copy.deepcopy(self.kept[tuple(order[:n])][0]), self.kept[tuple(order[:n])][1])
            if n
            else (IncrementalHHMMLearner(self.cfg), 0)
        )
        for k in range(n, len(order)):
            start = stream_recording(lr, self.recordings[order[k]])
            if k + 1 < len(order) or len(order) == 1:  # a beginning another order may share
                self.kept[tuple(order[: k + 1])] = (copy.deepcopy(lr), start)
        return lr, start


def evaluate(recordings: list[dict], settings: dict, seed: int = 0, plots: Path | None = None) -> dict:
    """Both protocols for one setting (``plots``: a folder for each case's label strips)."""
    cfg = learner_config(settings)
    nested: dict[str, dict] = {}
    for key, value in settings.items():  # {"library": {"tightness": 0.9}}: snake_case keys throughout
        section, _, name = key.partition(".")
        nested.setdefault(section, {})[name] = value
    out: dict = {"settings": nested, "alone": [], "in_turn": []}
    t0 = time.perf_counter()
    streamed = _Prefixes(recordings, cfg)
    for i, rec in enumerate(recordings):
        lr, _ = streamed.learner([i])
        lr.flush()
        plot = None if plots is None else plots / f"labels_alone_{rec['name']}.png"
        out["alone"].append(case(lr, rec, 0, seed, [rec], plot))
    for i, rec in enumerate(recordings):
        others = [j for j in range(len(recordings)) if j != i]
        lr, start = streamed.learner(others + [i])
        lr.flush()
        plot = None if plots is None else plots / f"labels_in_turn_{rec['name']}.png"
        c = case(lr, rec, start, seed, recordings, plot)
        c["streamed_before"] = [recordings[j]["name"] for j in others]
        out["in_turn"].append(c)
    out["seconds"] = time.perf_counter() - t0
    return out


def _point(item: tuple[dict, int, Path | None]) -> dict:
    """One setting in a worker (:func:`~agents.commands.processes.run_in_processes`)."""
    settings, seed, plots = item
    res = evaluate(SHARED["recordings"], settings, seed, plots)
    res["summary"] = summary(res)
    return res


def run_points(
    recordings: list[dict], points: list[dict], seed: int = 0, plots: Path | None = None, jobs: int = 1
) -> list[dict]:
    """:func:`evaluate` (with its :func:`summary`) for every setting, in order, on ``jobs`` processes.

    Each setting is run whole in one process, so the results are those of running them one after
    another; ``plots`` are drawn for the first setting.
    """
    items = [(pt, seed, plots if i == 0 else None) for i, pt in enumerate(points)]
    return run_in_processes(_point, items, {"recordings": recordings}, jobs, desc="settings")


def summary(result: dict) -> dict:
    """Means and minima over the recordings of each protocol."""
    s = {}
    for proto in ("alone", "in_turn"):
        rows = result[proto]
        for part in ("online", "final", "kmeans", "ruptures_kmeans"):
            for key in ("strict_many_to_one_accuracy", "many_to_one_accuracy", "strict_hamming"):
                vals = [r[part][key] for r in rows]
                s[f"{proto}_{part}_{key}_mean"] = float(np.mean(vals))
                s[f"{proto}_{part}_{key}_min"] = float(np.min(vals))
                s[f"{proto}_{part}_{key}_max"] = float(np.max(vals))
        for part in ("per_frame", "per_frame_final_library"):  # online, and afresh over the final library
            pf = [r[part]["strict_many_to_one_accuracy"] for r in rows]
            s[f"{proto}_{part}_strict_many_to_one_accuracy_mean"] = float(np.mean(pf))
            s[f"{proto}_{part}_strict_many_to_one_accuracy_min"] = float(np.min(pf))
        lat = [r["per_frame"]["repetition_latency"]["median_s"] for r in rows]
        s[f"{proto}_per_frame_latency_median_s_max"] = None if None in lat else float(np.max(lat))
        ratio = [r["primitives_per_exercise"] for r in rows]
        s[f"{proto}_primitives_per_exercise_mean"] = float(np.mean(ratio))
        s[f"{proto}_primitives_per_exercise_max"] = float(np.max(ratio))
    return s


def print_result(result: dict) -> None:
    print(f"\nsettings {result['settings'] or 'defaults'} ({result['seconds']:.1f} s)")
    head = f"  {'case':<22} {'k/ex':>5}  {'online s/l':>11}  {'frame s/lat':>11}  {'final s/l':>11}"
    head += f"  {'kmeans':>6}  {'rpt+km':>6}"
    head += f"  {'hamming final/km/rpt':>21}"
    print(head)
    for proto in ("alone", "in_turn"):
        for r in result[proto]:
            o, f, km, rp = r["online"], r["final"], r["kmeans"], r["ruptures_kmeans"]
            print(
                f"  {proto + ' ' + r['recording']:<22} {r['n_primitives']:>2}/{r['exercises_watched']:<2}  "
                f"{o['strict_many_to_one_accuracy']:.2f}/{o['many_to_one_accuracy']:.2f}    "
                f"{r['per_frame']['strict_many_to_one_accuracy']:.2f}/{_latency(r)}    "
                f"{f['strict_many_to_one_accuracy']:.2f}/{f['many_to_one_accuracy']:.2f}    "
                f"{km['strict_many_to_one_accuracy']:.2f}    {rp['strict_many_to_one_accuracy']:.2f}  "
                f"  {f['strict_hamming']:.2f}/{km['strict_hamming']:.2f}/{rp['strict_hamming']:.2f}"
            )


def _latency(r: dict) -> str:
    """The per-frame labels' median latency from a repetition's start, in seconds ("never": half or
    more of the repetitions were never named right before they ended)."""
    v = r["per_frame"]["repetition_latency"]["median_s"]
    return "never" if v is None else f"{v:.2f}s"


def _latencies(pf: dict) -> str:
    def s(v):
        return "never" if v is None else f"{v:.2f} s"

    rep, bout = pf["repetition_latency"], pf["bout_latency"]
    reached = "-" if rep["reached"] is None else f"{rep['reached']:.2f}"
    return f"{s(rep['median_s'])} ({reached}) / {s(bout['median_s'])}"


def markdown(doc: dict) -> str:
    """The results as Markdown: every case of the first setting, then the spread over all settings."""
    first = doc["results"][0]
    lines = [
        f"Recordings: {', '.join(doc['recordings'])}. Setting: {first['settings'] or 'defaults'} "
        f"({first['seconds']:.0f} s for both protocols).",
        "",
        "Strict = unknown and idle frames wrong; lenient = unknown a class of its own. Baselines with the "
        "same k (the learner's primitives): k-means, and ruptures KernelCPD (true number of change "
        "points) + majority k-means cluster per segment. Exercises: those of the recordings the learner "
        "watched (two primitives each, the half-cycles of a movement, would be one primitive per movement).",
        "",
        "Per-frame: the movement in progress as labelled at each frame (strict many-to-one accuracy); "
        "latency: median from a repetition's start (a segment) until the label is the primitive the "
        "segment is recognised as when it closes (reached: the fraction of repetitions where it is "
        "before they end), and from an exercise bout's start until the label's exercise is right. "
        "Final per frame: the same per-frame filter run afresh over the final library (what it "
        "labels the recording's frames as, watched again), beside the final segment labels.",
        "",
        "| case | k / exercises | online strict / lenient | per-frame strict | per-frame latency "
        "repetition (reached) / bout | final strict / lenient | final per frame strict | k-means strict "
        "| rpt+km strict | Hamming final / online / k-means / rpt+km |",
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for proto in ("alone", "in_turn"):
        for r in first[proto]:
            o, f, km, rp = r["online"], r["final"], r["kmeans"], r["ruptures_kmeans"]
            lines.append(
                f"| {proto.replace('_', ' ')} {r['recording']} "
                f"| {r['n_primitives']} / {r['exercises_watched']} "
                f"| {o['strict_many_to_one_accuracy']:.2f} / {o['many_to_one_accuracy']:.2f} "
                f"| {r['per_frame']['strict_many_to_one_accuracy']:.2f} | {_latencies(r['per_frame'])} "
                f"| {f['strict_many_to_one_accuracy']:.2f} / {f['many_to_one_accuracy']:.2f} "
                f"| {r['per_frame_final_library']['strict_many_to_one_accuracy']:.2f} "
                f"| {km['strict_many_to_one_accuracy']:.2f} | {rp['strict_many_to_one_accuracy']:.2f} "
                f"| {f['strict_hamming']:.2f} / {o['strict_hamming']:.2f} / {km['strict_hamming']:.2f} / "
                f"{rp['strict_hamming']:.2f} |"
            )
    if len(doc["results"]) > 1:
        lines += [
            "",
            "Spread over settings (strict many-to-one accuracy; mean and lowest over the recordings):",
            "",
            "| setting | alone final | alone k-means | in turn online | in turn per-frame "
            "| in turn final | in turn final per frame | in turn k-means "
            "| in turn Hamming final / k-means / rpt+km | in turn primitives per exercise (max) |",
            "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |",
        ]
        for res in doc["results"]:
            s = res["summary"]

            def mm(key: str, s: dict = s) -> str:
                return f"{s[key + '_mean']:.2f} ({s[key + '_min']:.2f})"

            acc = "strict_many_to_one_accuracy"
            name = ", ".join(f"{k}={v}" for sec in res["settings"].values() for k, v in sec.items())
            name = name or "defaults"
            ham = [
                s[f"in_turn_{part}_strict_hamming_mean"] for part in ("final", "kmeans", "ruptures_kmeans")
            ]
            lines.append(
                f"| {name} "
                f"| {mm('alone_final_' + acc)} | {mm('alone_kmeans_' + acc)} | {mm('in_turn_online_' + acc)} "
                f"| {mm('in_turn_per_frame_' + acc)} "
                f"| {mm('in_turn_final_' + acc)} | {mm('in_turn_per_frame_final_library_' + acc)} "
                f"| {mm('in_turn_kmeans_' + acc)} "
                f"| {ham[0]:.2f} / {ham[1]:.2f} / {ham[2]:.2f} "
                f"| {s['in_turn_primitives_per_exercise_mean']:.1f} "
                f"({s['in_turn_primitives_per_exercise_max']:.1f}) |"
            )
    return "\n".join(lines) + "\n"


def _rounded(d: dict) -> dict:
    """``d`` with its floats to 4 places, nested records too (None and integers kept)."""
    return {
        k: _rounded(v) if isinstance(v, dict) else round(v, 4) if isinstance(v, float) else v
        for k, v in d.items()
    }


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    add_data_option(ap, "AMC folder with labels/")
    ap.add_argument("--json", type=Path, help="write every result here")
    add_setting_option(ap, "NAME=VALUE", "a fixed setting")
    add_setting_option(ap, "NAME=V1,V2", "settings tried in turn (repeatable)", flag="--grid")
    ap.add_argument("--seed", type=int, default=0, help="k-means seed (the learner is deterministic)")
    ap.add_argument(
        "--jobs",
        type=int,
        default=0,
        help="settings run at once, each in a process of its own (default: one per CPU core; the "
        "results are those of one at a time)",
    )
    ap.add_argument("--max-seconds", type=float, help="use only the first seconds of each recording")
    ap.add_argument("--markdown", type=Path, help="write the tables as Markdown here too")
    ap.add_argument(
        "--plots",
        type=Path,
        help="write each case's frame labels (true, segments online, per-frame online, final) as PNG "
        "strips to this folder (the first setting's)",
    )
    args = ap.parse_args(argv)
    try:
        recordings = load_recordings(args.data or default_data_dir(), args.max_seconds)
    except SweepError as exc:
        raise SystemExit(f"eval_cmu: {exc}") from None
    if len(recordings) < 2:
        raise SystemExit("eval_cmu: the in-turn protocol needs at least two labelled recordings")
    try:  # every setting checked before any recording is streamed
        fixed = {}
        for spec in args.set:
            name, vals = parse_setting(spec, random=False)
            fixed[name] = vals[0]
        grid = dict(parse_setting(spec, random=False) for spec in args.grid)
        combos = itertools.product(*grid.values())
        points = [{**fixed, **dict(zip(grid, combo, strict=True))} for combo in combos]  # one with no grid
        for pt in points:
            learner_config(pt)
    except SettingError as exc:
        ap.error(str(exc))
    jobs = default_jobs(len(points), args.jobs)
    results = run_points(recordings, points, args.seed, args.plots, jobs)
    for res in results:
        print_result(res)
    if len(results) > 1:
        print("\nspread over settings (alone final strict min / in-turn online, final strict min):")
        for res in results:
            s = res["summary"]
            print(
                f"  {res['settings']}: {s['alone_final_strict_many_to_one_accuracy_min']:.2f} / "
                f"{s['in_turn_online_strict_many_to_one_accuracy_min']:.2f}, "
                f"{s['in_turn_final_strict_many_to_one_accuracy_min']:.2f}"
            )
    for res in results[1:]:  # the other settings: their scores (the first keeps every detail)
        for case in res["alone"] + res["in_turn"]:
            for key in ("primitives", "online_confusion", "final_confusion"):
                case.pop(key)
            for part in ("online", "final", "kmeans", "ruptures_kmeans"):
                case[part] = {k: round(v, 4) for k, v in case[part].items()}
            case["per_frame"] = _rounded(case["per_frame"])
            case["per_frame_final_library"] = _rounded(case["per_frame_final_library"])
        res["summary"] = _rounded(res["summary"])
    doc = {"recordings": [r["name"] for r in recordings], "results": results}
    indent = 2 if len(results) == 1 else None  # a grid: one line, it is read by programs
    for path in (write_results(args.json, doc, indent), write_results(args.markdown, markdown(doc))):
        if path is not None:
            print(f"wrote {path}")


if __name__ == "__main__":
    main()
