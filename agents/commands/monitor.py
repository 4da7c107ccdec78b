"""``hhmm-gym monitor RUN_DIR``: watch a new performance and flag what the learner finds unusual."""

from __future__ import annotations

import argparse
import logging
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from envs.sources import load_source, motion_source_args
from hhmm_gym.learner import IncrementalHHMMLearner
from hhmm_gym.monitor import FORMAT, FORMAT_VERSION, ActivityMonitor, MonitorConfig, MonitorReport
from hhmm_gym.motion import pose_features
from hhmm_gym.runs import RunFolder, dumps_json, output_header, refuse_taken

from .evaluate_generation import load_run_learner
from .options import JobError, at_least, check_seed, command_settings, existing_file, in_range

if TYPE_CHECKING:
    from matplotlib.figure import Figure

log = logging.getLogger(__name__)

DESCRIPTION = """\
Streams a performance through the learner saved by 'hhmm-gym learn' (which learns nothing more) and
scores every segment against what it learned: the primitive's likelihood against its held-out
scores, the segment's duration, range of motion and roughness against the primitive's exemplars,
and the transition from the previous primitive under the upper HMM, each in standard deviations
of what the learner watched. A segment no primitive accepts is an "unknown movement"; a signal past
its threshold flags "unusual execution" (slower, faster, smaller, larger, shaky, unlikely) or
"unusual order". Every threshold is --threshold standard deviations, or, with --calibrate, set per
signal from a normal performance the learner did not watch, for a --false-alarm share of normal
segments flagged: the synthetic script with the watched seed + 2 (the monitored one is + 1), or
--calibrate-files for AMC.

By default the performance is the watched source performed again with the next seed (for the
synthetic demonstrator), or the watched AMC files; give --source and its options for another.

Writes monitor.json (every segment's z values, score, level and flags, the calibration and the
thresholds) and monitor.png (each segment's level, its largest z over that signal's threshold, over
time, and the flags) to the run folder.
"""


NAME = "monitor"
HELP = "flag unknown movements, unusual executions and unusual orders in a new performance"


def add_arguments(p: argparse.ArgumentParser) -> None:
    """The options of ``hhmm-gym monitor``."""
    p.add_argument("run", help="a learn run folder (or its learner.npz)")
    p.add_argument("--source", choices=["synthetic", "amc"], help="what to monitor (default: as watched)")
    p.add_argument("--script", choices=["paper", "markov"], help="synthetic script (default: as watched)")
    p.add_argument("--seed", type=int, help="synthetic seed (default: the watched seed + 1)")
    p.add_argument("--n-primitives", type=int, help="length of a Markov script (default: as watched)")
    p.add_argument("--files", nargs="+", metavar="AMC", help="AMC files for --source amc")
    p.add_argument(
        "--threshold",
        type=float,
        default=MonitorConfig().threshold,
        help="every signal's flag threshold, z (with --calibrate: only for a signal the calibration "
        "stream gives fewer than 5 values of)",
    )
    p.add_argument(
        "--calibrate", action="store_true", help="set each signal's threshold from a normal performance"
    )
    p.add_argument(
        "--false-alarm",
        type=float,
        help="target share of flagged normal segments, for --calibrate (default 0.01)",
    )
    p.add_argument(
        "--calibrate-files", nargs="+", metavar="AMC", help="normal AMC performance to calibrate on"
    )
    p.add_argument("--out", help="run folder (default runs/monitor-<time>)")


def source_args(run_dir: str | Path, args: argparse.Namespace) -> tuple[IncrementalHHMMLearner, dict, dict]:
    """The run's learner, the source to monitor (the watched one, changed by the options), and
    the watched source itself. A run that watched markers is monitored on its motion's pose
    features (the motion itself, not the online IK's reading of its markers)."""
    learner, extra = load_run_learner(run_dir)
    watched = dict(extra.get("source_args") or {})
    src = dict(watched)
    if args.source is not None and args.source != src.get("source"):
        src = {"source": args.source}
    elif src.get("source") == "synthetic" and args.seed is None:
        src["seed"] = int(src.get("seed", 0)) + 1  # a new performance, not the one it learned from
    for key in ("script", "seed", "n_primitives", "files"):
        if getattr(args, key) is not None:
            src[key] = getattr(args, key)
    kind = src.get("source")
    if args.files is not None and kind != "amc":
        raise JobError(f"--files are read only with --source amc (the source to monitor is {kind!r})")
    dropped = [
        f"--{k.replace('_', '-')}" for k in ("script", "seed", "n_primitives") if getattr(args, k) is not None
    ]
    if dropped and kind != "synthetic":
        raise JobError(f"{', '.join(dropped)}: only for the synthetic demonstrator (the source is {kind!r})")
    if src.get("source") == "amc":
        files = src.get("files") or []
        if not files:
            raise JobError("--source amc needs --files")
        for f in files:
            existing_file(f, "AMC file")
    if not src:
        raise JobError(f"{run_dir} does not say what it watched; give --source")
    return learner, src, watched


def calibration_source(src: dict, watched: dict, args: argparse.Namespace) -> dict:
    """The normal performance ``--calibrate`` uses: not the watched one, not the monitored one."""
    if args.calibrate_files:
        for f in args.calibrate_files:
            existing_file(f, "AMC file")
        return {"source": "amc", "files": list(args.calibrate_files)}
    if src.get("source") != "synthetic":
        raise JobError(
            "--calibrate on AMC needs --calibrate-files: a normal performance the learner did not watch"
        )
    seen = int(watched.get("seed", 0))
    seed = max(seen, int(src.get("seed", seen))) + 1
    return {**src, "seed": seed}


def level_ticks(top: float) -> list[float]:
    """Ticks for the monitor's level axis (symlog, linear below 1) up to ``top``.

    Parameters
    ----------
    top : float
        The axis's upper limit.

    Returns
    -------
    list of float
        Quarter steps (halves once the axis spans a decade above 1) from 0 to
        1, then 1.5, 2, 3, 5 x each power of ten up to ``top`` (fewer steps a
        decade as the axis spans more decades).
    """
    decades = float(np.log10(top)) if top > 1 else 0.0
    lin = [0.0, 0.25, 0.5, 0.75, 1.0] if decades < 1 else [0.0, 0.5, 1.0]
    steps = (1.5, 2.0, 3.0, 5.0) if decades < 1 else (2.0, 5.0) if decades < 3 else ()
    above = sorted({m * 10.0**k for k in range(int(decades) + 1) for m in (*steps, 10.0)})
    return lin + [v for v in above if v <= top * (1 + 1e-9)]


def scores_figure(
    reports: list[MonitorReport],
    rate: float,
    spans: Sequence[tuple[str, int, int]] = (),
) -> Figure:
    """The figure of :func:`plot_scores`, laid out, as a Figure (not saved, not closed).

    Parameters
    ----------
    reports : list of MonitorReport
        The watched segments (idle ones are not drawn).
    rate : float
        Frames per second.
    spans : sequence of (name, start, end)
        Frame spans shaded and named, e.g. injected anomalies.

    Returns
    -------
    matplotlib.figure.Figure
        The level axis is symlog (linear below the threshold at 1) with the
        ticks of :func:`level_ticks`, labelled as plain numbers.
    """
    from matplotlib.ticker import FixedLocator, FuncFormatter, NullLocator

    from hhmm_gym.figures import plt

    fig, ax = plt.subplots(figsize=(12, 3.5))
    for name, a, b in spans:
        ax.axvspan(a / rate, b / rate, color="tab:blue", alpha=0.12, lw=0)
        ax.text(
            (a + b) / 2 / rate,
            0.98,
            name,
            transform=ax.get_xaxis_transform(),
            ha="center",
            va="top",
            fontsize=7,
        )
    moving = [r for r in reports if not r.idle]
    for k, r in enumerate(moving):
        lab = "segment (its level)" if k == 0 else None
        ax.plot([r.start / rate, r.end / rate], [r.level, r.level], color="0.3", lw=2, label=lab)
    colours = {
        "unknown movement": "tab:red",
        "unusual order": "tab:purple",
        "unusual execution": "tab:orange",
    }
    seen = set()
    for r in moving:
        for f in r.flags:
            kind = f.split(":")[0]
            lab = kind if kind not in seen else None
            seen.add(kind)
            ax.scatter(
                [(r.start + r.end) / 2 / rate], [r.level], color=colours[kind], s=30, zorder=3, label=lab
            )
    ax.axhline(1.0, color="tab:red", ls="--", lw=1, label="threshold")
    ax.set_xlabel("time (s)")
    ax.set_ylabel("level (largest z / its threshold)")
    ax.set_yscale("symlog", linthresh=1.0)
    levels = [r.level for r in moving if np.isfinite(r.level)]
    top = max([1.0, *levels])
    top = top * 1.15 if top > 1 else 1.15
    ax.set_ylim(0, top)
    ax.yaxis.set_major_locator(FixedLocator(level_ticks(top)))
    ax.yaxis.set_major_formatter(FuncFormatter(lambda v, _pos: f"{v:g}"))
    ax.yaxis.set_minor_locator(NullLocator())
    ax.grid(axis="y", alpha=0.25)
    ax.set_title(
        "activity monitor: each segment's level (its largest z over that signal's threshold) and flags"
    )
    ax.legend(loc="upper left", bbox_to_anchor=(1.005, 1.0), fontsize=8, frameon=False)  # off the data
    fig.tight_layout()
    return fig


def plot_scores(
    reports: list[MonitorReport],
    rate: float,
    path: Path,
    spans: list[tuple[str, int, int]] = (),
) -> Path:
    """Every segment's level over time (its largest z over that signal's threshold), and each flag.

    A segment above the dashed line at 1 passed a threshold.

    Parameters
    ----------
    reports : list of MonitorReport
    rate : float
        Frames per second.
    path : Path
        The PNG to write.
    spans : list of (name, start, end)
        Frames shaded and named, e.g. injected anomalies.

    Returns
    -------
    Path
    """
    from hhmm_gym.figures import save_figure

    return save_figure(scores_figure(reports, rate, spans), path)


def run(args: argparse.Namespace) -> int:
    refuse_taken(args.out)  # before the monitoring, which takes a while
    check_seed("--seed", args.seed)
    at_least("--n-primitives", args.n_primitives, 1, "primitives")
    at_least("--threshold", args.threshold, 0, "(a z score)")
    in_range("--false-alarm", args.false_alarm, 1e-6, 0.5, "a fraction of segments")
    if args.false_alarm is not None and not args.calibrate:
        raise JobError("--false-alarm is the target of --calibrate: give --calibrate too")
    if args.calibrate_files and not args.calibrate:
        raise JobError("--calibrate-files are the performance --calibrate uses: give --calibrate too")
    if args.calibrate and args.false_alarm is None:
        args.false_alarm = 0.01  # (recorded in monitor.json's settings as used)
    learner, src, watched = source_args(args.run, args)
    cfg = MonitorConfig(threshold=args.threshold)
    mon = ActivityMonitor(learner, cfg)
    motion = load_source(**motion_source_args(src), rate=learner.config.rate)
    F = pose_features(motion).values
    calibration = None
    if args.calibrate:
        cal = calibration_source(src, watched, args)
        try:
            normal = load_source(**motion_source_args(cal), rate=learner.config.rate)
            calibration = mon.calibrate(pose_features(normal).values, args.false_alarm)
        except ValueError as exc:
            hint = (
                " (--n-primitives N for a longer Markov script, or --calibrate-files)"
                if cal.get("source") == "synthetic"
                else ""
            )
            raise JobError(f"--calibrate: {exc}{hint}") from None
        calibration["source"] = cal
    reports = mon.watch(F)
    summary = mon.summary()
    doc = {
        **output_header(FORMAT, FORMAT_VERSION, command_settings(args)),
        "run": str(Path(args.run).resolve()),
        "source": dict(src),
        "calibration": {
            "order": None if mon.order is None else {"mean": mon.order[0], "sd": mon.order[1]},
            "primitives": {learner.library.name(p): vars(s) for p, s in mon.stats.items()},
        },
        "thresholds": dict(mon.thresholds),
        "threshold_calibration": calibration,
        "summary": summary,
        "segments": [r.to_dict() for r in reports],
    }
    with RunFolder(args.out, "monitor") as folder:
        (folder.path / "monitor.json").write_text(dumps_json(doc, indent=1))
        plot_scores(reports, learner.config.rate, folder.path / "monitor.png")
    lib = learner.library
    print(
        f"{summary['segments']} segments, {summary['flagged']} flagged; score median "
        f"{summary['score_median']:.2f}, max {summary['score_max']:.2f}; thresholds "
        + ", ".join(f"{k} {v:.1f}" for k, v in mon.thresholds.items())
        + (f" (calibrated on {calibration['segments']} normal segments)" if calibration else "")
    )
    for r in reports:
        if r.flags:
            who = (
                lib.name(r.primitive)
                if r.primitive is not None
                else f"unknown (nearest {lib.name(r.nearest)})"
            )
            print(
                f"  {r.start / motion.rate:7.1f}-{r.end / motion.rate:6.1f} s  {who:20s} {r.score:6.1f}  "
                + "; ".join(r.flags)
            )
    print(f"wrote {folder.path}/ (monitor.json, monitor.png)")
    return 0
