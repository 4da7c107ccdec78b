"""Evaluate the online segmenter against ruptures' KernelCPD.

For the synthetic paper protocol (several seeds): boundary precision, recall
and F1 within +/- --tolerance seconds of the true primitive boundaries. For
every labelled AMC file in --data (default ``../shared/data/cmu``): recall of
the exercise changes within +/- --change-tolerance seconds and the number of
segments per exercise bout. The baseline is ruptures' ``KernelCPD(kernel="rbf")``
told the true number of change points, run on the pose features and on the
same velocity signal the segmenter uses; it sees the whole recording at once.

Usage:
    python scripts/eval_segmentation.py [--seeds 3] [--data DIR] [--json PATH] [--plot DIR]
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np
import ruptures as rpt

from agents.commands.options import add_data_option
from hhmm_gym.metrics import boundary_scores, change_recall, label_changes
from hhmm_gym.motion import load_amc, paper_protocol, pose_features
from hhmm_gym.motion.amc import default_data_dir
from hhmm_gym.runs import write_results
from hhmm_gym.segmentation import OnlineSegmenter
from hhmm_gym.segmentation.plot import plot_segmentation
from hhmm_gym.segmentation.signal import velocity

RATE = 30.0


def run_online(frames: np.ndarray) -> tuple[list, OnlineSegmenter, float]:
    """Segments, the segmenter, seconds; each segment's ``latency``: frames from its end to its emission."""
    seg = OnlineSegmenter(rate=RATE)
    out = []
    t0 = time.perf_counter()
    for t, x in enumerate(frames):
        new = seg.push(x)
        for s in new:
            s.latency = t + 1 - s.end
        out += new
    rest = seg.flush()
    for s in rest:
        s.latency = len(frames) - s.end
    out += rest
    return out, seg, time.perf_counter() - t0


def latency(segs: list) -> dict[str, float]:
    """Seconds from a segment's last frame to the frame that emitted it (the end of stream excluded)."""
    lat = np.array([s.latency for s in segs if s.cut != "end"], dtype=float) / RATE
    if len(lat) == 0:
        return {"median_s": 0.0, "p90_s": 0.0, "max_s": 0.0}
    return {
        "median_s": float(np.median(lat)),
        "p90_s": float(np.percentile(lat, 90)),
        "max_s": float(lat.max()),
    }


def ruptures_boundaries(signal: np.ndarray, n_bkps: int) -> list[int]:
    return [int(b) for b in rpt.KernelCPD(kernel="rbf").fit(signal).predict(n_bkps=n_bkps)[:-1]]


def estimates(F: np.ndarray, n_true: int, baseline: bool) -> tuple[list, OnlineSegmenter, dict]:
    """Our online segments and segmenter, and {method: (boundaries, seconds)} for ours and ruptures."""
    segs, seg, dt = run_online(F)
    est = {"ours (online)": ([s.start for s in segs[1:]], dt)}
    if baseline:
        vel = velocity(F, seg.fs.velocity_lag, RATE)
        for name, sig in (("ruptures rbf, pose", F), ("ruptures rbf, velocity", vel)):
            t0 = time.perf_counter()
            est[name] = (ruptures_boundaries(sig, n_true), time.perf_counter() - t0)
    return segs, seg, est


def bouts(labels: np.ndarray) -> list[tuple[int, int, int]]:
    ch = label_changes(labels)
    starts, ends = np.r_[0, ch], np.r_[ch, len(labels)]
    return [(int(a), int(b), int(labels[a])) for a, b in zip(starts, ends, strict=True)]


def _plot(feats, segs: list, m, path: Path, title: str) -> None:
    """The segmentation PNG of one motion: its features, the online segments and its labels as bands."""
    plot_segmentation(feats.values, feats.names, RATE, segs, path, m.labels, m.label_names, title=title)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seeds", type=int, default=3, help="synthetic paper-protocol seeds (default 3)")
    add_data_option(ap, "folder of AMC files with labels/")
    ap.add_argument("--tolerance", type=float, default=0.2, help="boundary tolerance, seconds (default 0.2)")
    ap.add_argument(
        "--change-tolerance", type=float, default=1.0, help="exercise-change tolerance, s (default 1)"
    )
    ap.add_argument("--no-baseline", action="store_true", help="skip ruptures")
    ap.add_argument("--json", type=Path, help="write the figures here")
    ap.add_argument("--plot", type=Path, help="write a segmentation PNG per recording into this folder")
    args = ap.parse_args()
    result: dict = {
        "synthetic": {},
        "recordings": {},
        "settings": {"rate": RATE, "tolerance_s": args.tolerance},
    }

    print(f"synthetic paper protocol, boundaries within +/-{args.tolerance} s")
    print(f"{'seed':>6} {'method':<22} {'P':>6} {'R':>6} {'F1':>6} {'found':>6} {'true':>5} {'time s':>7}")
    rows: dict[str, list] = {}
    for seed in range(args.seeds):
        m = paper_protocol(seed)
        feats = pose_features(m)
        F = feats.values
        true = m.boundaries[1:]
        segs, seg, est = estimates(F, len(true), not args.no_baseline)
        entry = {}
        for name, (b, secs) in est.items():
            sc = boundary_scores(b, true, args.tolerance * RATE)
            sc["seconds"] = secs
            entry[name] = sc
            rows.setdefault(name, []).append(sc)
            print(
                f"{seed:>6} {name:<22} {sc['boundary_precision']:6.3f} {sc['boundary_recall']:6.3f} "
                f"{sc['boundary_f1']:6.3f} {sc['n_estimated']:6d} {sc['n_true']:5d} {secs:7.2f}"
            )
        entry["ours (online)"]["n_segments"] = len(segs)
        entry["ours (online)"]["latency"] = latency(segs)
        entry["ours (online)"]["settle_delay_frames"] = {
            "median": float(np.median(seg.settle_delays)),
            "max": int(max(seg.settle_delays)),
        }
        result["synthetic"][f"seed_{seed}"] = entry
        if args.plot:
            _plot(
                feats,
                segs,
                m,
                args.plot / f"segmentation_synthetic_{seed}.png",
                f"synthetic paper protocol, seed {seed}",
            )
    mean = {
        n: {
            k: float(np.mean([r[k] for r in v]))
            for k in ("boundary_precision", "boundary_recall", "boundary_f1")
        }
        for n, v in rows.items()
    }
    result["synthetic"]["mean"] = mean
    for n, v in mean.items():
        print(
            f"{'mean':>6} {n:<22} {v['boundary_precision']:6.3f} "
            f"{v['boundary_recall']:6.3f} {v['boundary_f1']:6.3f}"
        )

    folder = args.data or default_data_dir()
    files = sorted(
        p for p in Path(folder).glob("*.amc") if (Path(folder) / "labels" / f"{p.stem}.txt").exists()
    )
    if not files:
        print(f"\nno labelled AMC files in {folder} (need NAME.amc and labels/NAME.txt); skipping recordings")
    else:
        print(f"\nrecordings in {folder}: exercise changes within +/-{args.change_tolerance} s")
        print(
            f"{'trial':>8} {'method':<22} {'changes':>7} {'recall':>7} "
            f"{'segments':>8} {'per bout':>8} {'time s':>7}"
        )
    hits: dict[str, list] = {}
    for path in files:
        m = load_amc(path, rate=RATE, labels=Path(folder) / "labels" / f"{path.stem}.txt")
        feats = pose_features(m)
        F = feats.values
        changes = label_changes(m.labels)
        segs, seg, est = estimates(F, len(changes), not args.no_baseline)
        entry = {}
        for name, (b, secs) in est.items():
            rec = change_recall(b, changes, args.change_tolerance * RATE)
            starts = np.asarray(b)
            per_bout = [int(np.sum((starts > a) & (starts < z))) + 1 for a, z, _ in bouts(m.labels)]
            entry[name] = {
                "exercise_change_recall": rec,
                "n_changes": len(changes),
                "n_segments": len(b) + 1,
                "segments_per_bout": per_bout,
                "seconds": secs,
            }
            if name == "ours (online)":
                entry[name]["latency"] = latency(segs)
                entry[name]["cycle_cuts"] = sum(s.cut == "cycle" for s in segs)
            hits.setdefault(name, []).append((rec * len(changes), len(changes)))
            print(
                f"{path.stem:>8} {name:<22} {len(changes):7d} {rec:7.3f} {len(b) + 1:8d} "
                f"{np.mean(per_bout):8.1f} {secs:7.2f}"
            )
        result["recordings"][path.stem] = entry
        if args.plot:
            title = f"CMU {path.stem}: online segmentation, exercise labels as bands"
            _plot(feats, segs, m, args.plot / f"segmentation_{path.stem}.png", title)
    if files:
        print("\nours (online): seconds from a segment's end to its emission (median / p90 / max)")
        for tag, entry in [*result["synthetic"].items(), *result["recordings"].items()]:
            lat = entry.get("ours (online)", {}).get("latency")
            if lat:
                print(f"{tag:>8} {lat['median_s']:5.2f} / {lat['p90_s']:5.2f} / {lat['max_s']:5.2f}")
    if hits:
        pooled = {n: sum(h for h, _ in v) / sum(c for _, c in v) for n, v in hits.items()}
        result["recordings"]["pooled"] = {n: {"exercise_change_recall": r} for n, r in pooled.items()}
        for n, r in pooled.items():
            print(f"{'pooled':>8} {n:<22} {'':>7} {r:7.3f}")
    if args.json:
        print(f"\nwrote {write_results(args.json, result, 2)}")


if __name__ == "__main__":
    main()
