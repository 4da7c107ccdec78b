"""``hhmm-gym sweep``: grid or random search over learner settings on labelled recordings.

Above the usual 400 lines: the settings grammar, the trial, the Ray Tune driver and the command's
outputs are one job, used only by ``hhmm-gym sweep`` and scripts/eval_cmu.py.

Each trial builds an :class:`~hhmm_gym.learner.IncrementalHHMMLearner` with
some :class:`~hhmm_gym.primitives.LibraryConfig` and
:class:`~hhmm_gym.segmentation.SegmenterConfig` fields changed, streams the
labelled recordings through it and scores the frame labels it gave:

* ``alone``: each recording from an empty learner, figures averaged (and the
  worst recording's strict accuracy kept as ``min_strict_many_to_one_accuracy``);
* ``in-turn``: all recordings streamed one after another into one learner.

Scores (frames with no true label ignored): ``strict_many_to_one_accuracy``
(a frame whose segment no primitive recognised counts as wrong),
``many_to_one_accuracy`` and ``hamming`` (unknown segments a class of their
own), each as recognised online (when the segment arrived) and ``final_*``
(every segment re-recognised by the final library), with ``n_primitives``.
The trials run on this machine's processes by default (one setting per
process, :mod:`agents.commands.processes`), or with Ray Tune (``--runner
ray``) on a local instance (``ray.init()``: nothing to start by hand) or on
an existing cluster (``--address``), whose workers need hhmm-gym installed.
Ray is an optional extra: ``pip install -e '.[sweep]'``.
"""

from __future__ import annotations

import argparse
import itertools
import logging
import math
import time
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from hhmm_gym.evaluation.recognition import online_and_final_labels
from hhmm_gym.learner import IncrementalHHMMLearner
from hhmm_gym.metrics import strict_scores
from hhmm_gym.motion import load_amc, pose_features
from hhmm_gym.runs import csv_header, dumps_json, new_run_dir, output_header

from .options import add_data_option, command_settings
from .processes import SHARED, default_jobs, run_in_processes
from .settings import (
    SettingError,
    add_setting_option,
    learner_config,
    parse_setting,  # noqa: F401  (the scripts and tests take it from here)
    parse_settings,
)

if TYPE_CHECKING:
    from matplotlib.figure import Figure

log = logging.getLogger(__name__)
RATE = 30.0
PROTOCOLS = ("alone", "in-turn")


DESCRIPTION = """\
Runs the incremental learner once per setting (a grid of values, or --random N draws from
ranges) on labelled AMC recordings and ranks the settings by frame-label scores. Each
trial changes LibraryConfig or SegmenterConfig fields (--set library.min_exemplars=4,6).
--protocol alone streams each recording from an empty learner and averages the scores;
in-turn streams them one after another into one learner. Scores: strict many-to-one
accuracy (frames of unrecognised segments count as wrong), many-to-one accuracy and
Hamming distance with unknown segments a class of their own, each online (as recognised
when the segment arrived) and final_* (every segment re-recognised by the final library),
and the number of primitives. Trials run on this machine's processes (one setting each,
--num-cpus of them), or with --runner ray on a local Ray instance (started and stopped by
this command) or an existing cluster (--address; its workers need hhmm-gym installed; Ray
is the optional extra: pip install -c constraints.txt -e '.[sweep]'). Writes results.csv,
results.json and sweep.png (the metric against each setting) to the run folder.
Example: hhmm-gym sweep --set library.min_exemplars=3,4,6 --set library.tightness=0.4,0.5
"""


class SweepError(ValueError):
    """A sweep that cannot run as asked (bad setting name or values, no data, no Ray)."""


# ---------------------------------------------------------------- evaluation
def load_recordings(data: Path, max_seconds: float | None = None) -> list[dict]:
    """The labelled AMC recordings of ``data`` (labels in ``data/labels/NAME.txt``) as pose features.

    Returns
    -------
    list of dict
        ``name``, ``features`` (T, D), ``labels`` (T,) int (-1 for no label), ``label_names``.
    """
    data = Path(data)
    files = sorted(data.glob("*.amc"))
    if not files:
        raise SweepError(f"no AMC files in {data}; give --data a folder of AMC files with labels/")
    out = []
    for f in files:
        lab = data / "labels" / f"{f.stem}.txt"
        if not lab.exists():
            raise SweepError(f"{f.name} has no labels file {lab}; the sweep scores against true labels")
        m = load_amc(f, rate=RATE, labels=lab)
        if max_seconds is not None:
            m = m.slice(0, min(m.n_frames, int(round(max_seconds * RATE))))
        labels = np.asarray(m.labels, dtype=np.int64)
        out.append(
            {
                "name": f.stem,
                "features": pose_features(m).values,
                "labels": labels,
                "label_names": m.label_names,
            }
        )
    return out


def frame_labels(
    learner: IncrementalHHMMLearner, start: int, n: int, F: np.ndarray
) -> tuple[np.ndarray, ...]:
    """Per-frame primitive ids (-1 unknown or idle) for frames ``start .. start + n``: online and final.

    :func:`hhmm_gym.evaluation.recognition.online_and_final_labels` on ``F[:n]``.
    """
    return online_and_final_labels(learner, F[:n], start)


def _scores(prim: np.ndarray, labels: np.ndarray, prefix: str) -> dict[str, float]:
    """Strict and lenient many-to-one accuracy, lenient Hamming (:func:`hhmm_gym.metrics.strict_scores`)."""
    sc = strict_scores(prim, labels)
    return {prefix + k: sc[k] for k in ("strict_many_to_one_accuracy", "many_to_one_accuracy", "hamming")}


def stream_recording(learner: IncrementalHHMMLearner, rec: dict) -> int:
    """Stream one recording (from :func:`load_recordings`) frame by frame; return its first frame."""
    start = learner.n_frames
    F = rec["features"]
    names = rec["label_names"]
    for t in range(len(F)):
        lab = rec["labels"][t]
        learner.observe(F[t], names[lab] if lab >= 0 else None)
    return start


def evaluate(recordings: list[dict], settings: dict, protocol: str = "alone") -> dict[str, float]:
    """Score one setting on labelled recordings.

    Parameters
    ----------
    recordings : list of dict
        From :func:`load_recordings`.
    settings : dict
        ``{"library.min_exemplars": 4, "segmenter.switch_cost_scale": 0.3}``.
    protocol : {"alone", "in-turn"}

    Returns
    -------
    dict of str to float
        The scores named in the module notes, plus ``learn_seconds``.
    """
    if protocol not in PROTOCOLS:
        raise SweepError(f"protocol must be one of {', '.join(PROTOCOLS)}, got {protocol!r}")
    cfg = learner_config(settings)
    t0 = time.perf_counter()
    rows = []
    if protocol == "alone":
        for rec in recordings:
            lr = IncrementalHHMMLearner(cfg)
            stream_recording(lr, rec)
            lr.flush()
            online, final = frame_labels(lr, 0, len(rec["features"]), rec["features"])
            rows.append(
                {
                    "n_primitives": lr.library.n_primitives,
                    **_scores(online, rec["labels"], ""),
                    **_scores(final, rec["labels"], "final_"),
                }
            )
    else:
        lr = IncrementalHHMMLearner(cfg)
        starts = [stream_recording(lr, rec) for rec in recordings]
        lr.flush()
        F = np.concatenate([r["features"] for r in recordings])
        # one label space across recordings: names, not per-file indices
        names = sorted({n for r in recordings for n in r["label_names"]})
        parts = []
        for r in recordings:
            lut = np.array([names.index(n) for n in r["label_names"]], dtype=np.int64)
            parts.append(np.where(r["labels"] >= 0, lut[np.maximum(r["labels"], 0)], -1))
        labels = np.concatenate(parts)
        online, final = frame_labels(lr, starts[0], len(F), F)
        rows.append(
            {
                "n_primitives": lr.library.n_primitives,
                **_scores(online, labels, ""),
                **_scores(final, labels, "final_"),
            }
        )
    out = {k: float(np.mean([r[k] for r in rows])) for k in rows[0]}
    out["min_strict_many_to_one_accuracy"] = float(min(r["strict_many_to_one_accuracy"] for r in rows))
    out["learn_seconds"] = time.perf_counter() - t0
    return out


# --------------------------------------------------------------------- sweep
def grid_points(grid: dict[str, list]) -> list[dict]:
    """Every combination of a grid, in order."""
    keys = list(grid)
    return [dict(zip(keys, combo, strict=True)) for combo in itertools.product(*(grid[k] for k in keys))]


def _trial(config: dict, recordings: list[dict], protocol: str) -> None:  # runs in a Ray worker
    from ray import tune

    tune.report(evaluate(recordings, config, protocol))


def _local_trial(item: tuple[dict, str]) -> dict:  # runs in a worker process (run_in_processes)
    point, protocol = item
    return evaluate(SHARED["recordings"], point, protocol)


RUNNERS = ("processes", "ray")


def run_sweep(
    recordings: list[dict],
    space: dict,
    random: bool,
    samples: int,
    protocol: str,
    metric: str,
    out: Path,
    address: str | None = None,
    num_cpus: int | None = None,
    seed: int = 0,
    runner: str = "ray",
) -> list[dict]:
    """Run the trials and return one row per trial (settings and scores).

    Parameters
    ----------
    space : dict
        Grid values (lists) or random ranges ((lo, hi) tuples) per ``section.field``.
    random : bool
        Random search (``samples`` draws, uniform in each range, or uniform over a list) instead of the grid.
    runner : {"ray", "processes"}
        Ray Tune (a local instance, or the cluster at ``address``), or this machine's processes
        (``num_cpus`` of them; no Ray): the same rows.
    """
    if runner not in RUNNERS:
        raise SweepError(f"runner must be one of {', '.join(RUNNERS)}, got {runner!r}")
    rng = np.random.default_rng(seed)
    if random:  # drawn here with the seeded generator, so a sweep is reproducible
        points = []
        for _ in range(samples):
            p = {}
            for k, v in space.items():
                p[k] = v[int(rng.integers(len(v)))] if isinstance(v, list) else float(rng.uniform(*v))
            points.append(p)
    else:
        points = grid_points(space)
    for p in points:
        learner_config(p)  # refuse a bad value (a drawn one too) before Ray starts
    keys = list(space)
    if runner == "processes":
        jobs = default_jobs(len(points), num_cpus)
        items = [(p, protocol) for p in points]
        scores = run_in_processes(_local_trial, items, {"recordings": recordings}, jobs, desc="trials")
        rows = [{**{k: p[k] for k in keys}, **s} for p, s in zip(points, scores, strict=True)]
        return _ranked(rows, keys)
    try:
        import ray
        from ray import tune
    except ImportError:
        raise SweepError(
            "hhmm-gym sweep --runner ray needs Ray Tune, an optional extra: "
            "pip install -c constraints.txt -e '.[sweep]'"
        ) from None
    param_space = {"point": tune.grid_search(list(range(len(points))))}

    def trial(config: dict, recordings: list[dict]) -> None:
        _trial(points[config["point"]], recordings, protocol)

    started_here = not ray.is_initialized()
    if started_here:
        ray.init(address=address, num_cpus=num_cpus, include_dashboard=False, logging_level=logging.WARNING)
    try:
        tuner = tune.Tuner(
            tune.with_parameters(trial, recordings=recordings),
            param_space=param_space,
            tune_config=tune.TuneConfig(metric=metric, mode="min" if "hamming" in metric else "max"),
            run_config=tune.RunConfig(name="sweep", storage_path=str((out / "ray").resolve()), verbose=0),
        )
        grid = tuner.fit()
    finally:
        if started_here:
            ray.shutdown()
    rows = []
    for res in grid:
        if res.error is not None:
            raise SweepError(f"a trial failed: {res.error}")
        p = points[res.config["point"]]
        rows.append({**{k: p[k] for k in keys}, **{k: v for k, v in res.metrics.items() if k in _SCORE_KEYS}})
    return _ranked(rows, keys)


def _ranked(rows: list[dict], keys: list[str]) -> list[dict]:
    """The rows in the order of their settings."""
    return sorted(rows, key=lambda r: [r[k] if r[k] is not None else -math.inf for k in keys])


_SCORE_KEYS = {
    "n_primitives",
    "strict_many_to_one_accuracy",
    "many_to_one_accuracy",
    "hamming",
    "final_strict_many_to_one_accuracy",
    "final_many_to_one_accuracy",
    "final_hamming",
    "min_strict_many_to_one_accuracy",
    "learn_seconds",
}


def _setting_axis(ax, values: list) -> list:
    """Positions to plot a setting's values at, with ticks that show only values it can take.

    Integers get integer ticks (each value, when there are few), booleans False/True, and
    text or None one tick per value; floats keep matplotlib's ticks.
    """
    from matplotlib.ticker import MaxNLocator

    if all(isinstance(v, bool) for v in values):
        ax.set_xticks([0, 1], ["False", "True"])
        ax.set_xlim(-0.5, 1.5)
        return [int(v) for v in values]
    if all(isinstance(v, (int, np.integer)) and not isinstance(v, bool) for v in values):
        distinct = sorted(set(values))
        if len(distinct) <= 8:
            ax.set_xticks(distinct)
        else:
            ax.xaxis.set_major_locator(MaxNLocator(integer=True))
        return values
    if all(isinstance(v, (int, float, np.number)) and not isinstance(v, bool) for v in values):
        return values
    labels = sorted({str(v) for v in values})
    ax.set_xticks(range(len(labels)), labels)
    return [labels.index(str(v)) for v in values]


def sweep_figure(rows: list[dict], keys: list[str], metric: str) -> Figure:
    """The picture of ``sweep.png``: the metric against each swept setting, laid out, as a Figure.

    Parameters
    ----------
    rows : list of dict
        One trial each: the settings in ``keys``, ``metric`` and ``n_primitives``.
    keys : list of str
        The swept settings, one panel each.
    metric : str

    Returns
    -------
    matplotlib.figure.Figure
        Not saved, not closed. An integer setting has integer ticks only (its
        values, when few); points are coloured by the number of primitives
        (integer colour-bar ticks when every count is whole).
    """
    from matplotlib.ticker import MaxNLocator

    from hhmm_gym.figures import plt

    vals = [r[metric] for r in rows]
    prims = [r["n_primitives"] for r in rows]
    fig, axes = plt.subplots(1, len(keys), figsize=(4 * len(keys) + 0.8, 3.4), squeeze=False)
    for ax, k in zip(axes[0], keys, strict=True):
        xs = _setting_axis(ax, [r[k] for r in rows])
        pts = ax.scatter(xs, vals, c=prims, cmap="viridis")
        ax.set_xlabel(k)
        ax.set_ylabel(metric)
        ax.yaxis.set_major_locator(MaxNLocator(nbins=6))
        ax.grid(alpha=0.3)
    bar = fig.colorbar(pts, ax=axes[0][-1], label="primitives")
    if all(float(p).is_integer() for p in prims):
        bar.locator = MaxNLocator(integer=True)
        bar.update_ticks()
    axes[0][0].set_title(f"{len(rows)} trials", fontsize=9)
    fig.tight_layout()
    return fig


def write_results(rows: list[dict], keys: list[str], metric: str, out: Path, meta: dict) -> list[Path]:
    """results.csv, results.json and sweep.png (the metric against each swept setting)."""
    import csv

    from hhmm_gym.figures import save_figure

    cols = keys + sorted(_SCORE_KEYS)
    with open(out / "results.csv", "w", newline="") as f:
        f.write(csv_header("results.csv"))
        w = csv.DictWriter(f, fieldnames=cols)
        w.writeheader()
        for r in rows:
            w.writerow({c: r.get(c) for c in cols})
    vals = [r[metric] for r in rows]
    best = rows[int(np.argmin(vals) if "hamming" in metric else np.argmax(vals))]
    doc = {**meta, "metric": metric, "swept": keys, "trials": rows, "best": best}
    (out / "results.json").write_text(dumps_json(doc, indent=2))
    save_figure(sweep_figure(rows, keys, metric), out / "sweep.png")
    return [out / "results.csv", out / "results.json", out / "sweep.png"]


# ----------------------------------------------------------------------- CLI
NAME = "sweep"
HELP = "grid or random search over learner settings on labelled recordings (local processes or Ray Tune)"


def add_arguments(p: argparse.ArgumentParser) -> None:
    """The options of ``hhmm-gym sweep``."""
    add_setting_option(
        p,
        "SECTION.FIELD=VALUES",
        "a swept setting: library.min_exemplars=4,6,8 (grid), or library.tightness=0.3:0.7 with "
        "--random (a uniform range); repeat for more settings",
    )
    p.add_argument("--random", type=int, default=0, metavar="N", help="N random draws instead of the grid")
    p.add_argument("--protocol", choices=PROTOCOLS, default="alone", help="how recordings are streamed")
    p.add_argument(
        "--metric",
        default="final_strict_many_to_one_accuracy",
        choices=sorted(_SCORE_KEYS - {"learn_seconds", "n_primitives"}),
        help="what the sweep ranks by",
    )
    add_data_option(p, "folder of AMC files and labels/")
    p.add_argument(
        "--max-seconds", type=float, default=None, help="use only the first seconds of each recording"
    )
    p.add_argument(
        "--runner",
        choices=RUNNERS,
        default=None,
        help="where the trials run: this machine's processes (the default, no Ray needed) or Ray Tune "
        "(the default with --address)",
    )
    p.add_argument("--address", default=None, help="an existing Ray cluster (implies --runner ray)")
    p.add_argument(
        "--num-cpus",
        type=int,
        default=None,
        help="processes, or CPUs of the local Ray instance (default: all)",
    )
    p.add_argument("--seed", type=int, default=0, help="seed of the random draws")
    p.add_argument("--out", help="run folder (default runs/sweep-<time>)")


def run(args: argparse.Namespace) -> int:
    import sys

    try:
        return _run(args)
    except (SweepError, SettingError) as exc:
        print(f"hhmm-gym sweep: error: {exc}", file=sys.stderr)
        return 2


def _run(args: argparse.Namespace) -> int:
    if not args.set:
        raise SweepError("nothing to sweep: give at least one --set SECTION.FIELD=VALUES")
    if args.random < 0:
        raise SweepError("--random must be >= 0")
    if args.seed < 0:
        raise SweepError(f"--seed must be >= 0 (a random seed), got {args.seed}")
    if args.num_cpus is not None and args.num_cpus < 1:
        raise SweepError(f"--num-cpus must be >= 1, got {args.num_cpus}")
    if args.max_seconds is not None and not args.max_seconds > 0:
        raise SweepError("--max-seconds must be > 0")
    space = parse_settings(args.set, random=args.random > 0)
    keys = list(space)
    if not args.random:
        for k, v in space.items():
            if isinstance(v, tuple):  # pragma: no cover - parse_setting gives lists without --random
                raise SweepError(f"{k}: a range needs --random N")
        for point in grid_points(space):
            learner_config(point)  # refuse bad values before Ray starts
    if args.data is None:
        from hhmm_gym.motion.amc import default_data_dir

        try:
            args.data = default_data_dir()
        except FileNotFoundError as exc:
            raise SweepError(f"{exc} with --data") from None
    recordings = load_recordings(args.data, args.max_seconds)
    out = new_run_dir(args.out, "sweep")
    n = args.random or len(grid_points(space))
    print(f"sweeping {n} settings of {', '.join(keys)} on {len(recordings)} recordings ({args.protocol})")
    t0 = time.perf_counter()
    rows = run_sweep(
        recordings, space, args.random > 0, args.random, args.protocol, args.metric, out,
        address=args.address, num_cpus=args.num_cpus, seed=args.seed,
        runner=args.runner or ("ray" if args.address else "processes"),
    )  # fmt: skip
    meta = {
        **output_header("hhmm-gym/sweep", 2, command_settings(args)),
        "data": str(args.data),
        "recordings": [r["name"] for r in recordings],
        "protocol": args.protocol,
        "max_seconds": args.max_seconds,
        "wall_seconds": time.perf_counter() - t0,
    }
    paths = write_results(rows, keys, args.metric, out, meta)
    width = max(len(k) for k in keys)
    print(f"\n{'  '.join(f'{k:>{width}s}' for k in keys)}  primitives  {args.metric}")
    for r in rows:
        cells = "  ".join(
            f"{r[k]!s:>{width}s}" if not isinstance(r[k], float) else f"{r[k]:>{width}.3g}" for k in keys
        )
        print(f"{cells}  {r['n_primitives']:10.1f}  {r[args.metric]:.3f}")
    print(f"\n{n} trials in {meta['wall_seconds']:.1f} s; wrote {', '.join(str(p) for p in paths)}")
    return 0
