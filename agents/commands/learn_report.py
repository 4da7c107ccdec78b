"""The report of ``hhmm-gym learn``: computed as a dict (:func:`learn_report`), printed
(:func:`print_report`) and written as files (:func:`write_report_files`), each on its own."""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np

from hhmm_gym.evaluation.recognition import (
    paint_frames,
    per_frame_report,
    recognise_segments,
    recognise_watched,
)
from hhmm_gym.figures import plt
from hhmm_gym.learner import IncrementalHHMMLearner
from hhmm_gym.metrics import hamming, many_to_one_accuracy, strict_scores
from hhmm_gym.motion import Motion, pose_features
from hhmm_gym.primitives.plot import plot_tree
from hhmm_gym.runs import csv_header
from hhmm_gym.segmentation import Segment
from hhmm_gym.segmentation.plot import plot_segmentation
from hhmm_gym.upper import format_table, plot_table


def _final_labels(learner: IncrementalHHMMLearner, n: int, features: np.ndarray | None = None) -> np.ndarray:
    """Primitive per learner frame (-1 unknown or idle), every segment re-recognised by the final library.

    From ``features`` (the learner's frames, shape (n, K)) where given; else from the frames the
    learner keeps (``LearnerConfig.max_history`` segments: an older one is -1).
    """
    if features is None:
        return paint_frames(learner.segments, recognise_watched(learner), n)
    return paint_frames(learner.segments, recognise_segments(learner.library, learner.segments, features), n)


def _kmeans(X: np.ndarray, k: int) -> np.ndarray:
    """scikit-learn's k-means labels (10 seeded restarts), the baseline anyone could run.

    The same baseline as ``scripts/eval_cmu.py``.
    """
    from sklearn.cluster import KMeans

    return KMeans(n_clusters=k, n_init=10, random_state=0).fit_predict(X)


def learn_report(
    learner: IncrementalHHMMLearner,
    motion: Motion,
    rate: float,
    wall: float,
    frame_count: int,
    index: np.ndarray | None = None,
    pose_observed: bool = False,
) -> dict:
    """What a learn run found, as the JSON-able dict of ``report.json`` (no printing, no files).

    Parameters
    ----------
    learner : IncrementalHHMMLearner
        After the stream.
    motion : Motion
        The source motion (labels, where it has them, score the frames).
    rate : float
    wall : float
        Seconds the stream took.
    frame_count : int
        Frames streamed in this run (fewer than ``learner.n_frames`` after a resume).
    index : ndarray of int, optional
        Source frame of each learner frame (they differ after skipped frames).
    pose_observed : bool
        The learner observed the source's pose features (not markers through IK): the final
        labels then re-recognise every segment from them, not only the newest ``max_history``
        whose frames the learner keeps.
    """
    lib = learner.library
    names = [lib.name(p) for p in lib.primitives]
    short = [n.split(":")[-1] for n in names]
    rep: dict = {
        "source": motion.source,
        "frames": learner.n_frames,
        "seconds_of_motion": learner.n_frames / rate,
        "wall_seconds": wall,
        "realtime_factor": (frame_count / rate) / wall if wall > 0 else None,
        "frames_this_run": frame_count,
        "n_primitives": len(names),
        "primitives": names,
        "segments": len(learner.segments),
        "tables": [],
    }
    for t in learner.tables:
        ids = t.get("ids", list(range(len(t["trained"]))))  # after merges: which primitive each row is now
        rep["tables"].append(
            {
                "sequence": [short[i] for i in t["sequence"]],
                "states": [short[i] for i in ids],
                "time_s": t["frame"] / rate,
                "transmat": t["transmat"].tolist(),
                "trained": t["trained"].tolist(),
            }
        )
    if lib.n_primitives and sum(len(f) >= 2 for f in learner.history) >= 2:
        off = learner.offline_upper()
        rep["offline"] = {
            "segments": len(learner.history),  # those kept: the newest max_history
            "states": short,
            "transmat": off.transmat_.tolist(),
            "trained": off.trained_.tolist(),
        }
    p = learner.prediction
    if p["n"]:
        n_p = p["n"]
        rep["prediction"] = {
            "frames": n_p,
            "mse": p["sse"] / n_p,
            "copy_mse": p["copy_sse"] / n_p,
            "velocity_mse": p["velocity_sse"] / n_p,
            "reward": -p["sse"] / n_p,
            "copy_reward": -p["copy_sse"] / n_p,
        }
    fr = frame_assignments(learner, motion, index)
    labels, prim = fr["labels"], fr["primitive"]
    if labels is not None and (labels >= 0).any():
        k = max(len(names), 1)
        F = pose_features(motion).values[fr["source_frame"]]  # the learner's frames, if it saw poses
        km = _kmeans(F, k)
        keep = labels >= 0
        rep["many_to_one_accuracy"] = many_to_one_accuracy(prim[keep], labels[keep])
        rep["hamming"] = hamming(prim[keep], labels[keep])
        rep["online"] = strict_scores(prim, labels)
        rep["per_frame"] = per_frame_report(learner, labels)
        final = _final_labels(learner, learner.n_frames, F if pose_observed else None)
        rep["final"] = strict_scores(final, labels)
        rep["kmeans"] = {"k": k, **strict_scores(km, labels)}
    return rep


def frame_assignments(
    learner: IncrementalHHMMLearner, motion: Motion, index: np.ndarray | None = None
) -> dict:
    """Per learner frame: its source frame, segment, online primitive (-1 none) and true label (-1 none).

    Returns
    -------
    dict of ndarray, each shape (n_frames,)
        ``source_frame``, ``segment``, ``primitive``, and ``labels`` (None when the motion has none).
    """
    n = learner.n_frames
    seg_id = np.full(n, -1)
    prim = np.full(n, -1)
    for i, s in enumerate(learner.segments):
        seg_id[s["start"] : s["end"]] = i
        if s["primitive"] is not None:
            prim[s["start"] : s["end"]] = s["primitive"]
    index = np.arange(n) if index is None else np.asarray(index)
    labels = motion.labels[index] if motion.labels is not None else None
    return {"source_frame": index, "segment": seg_id, "primitive": prim, "labels": labels}


def print_report(rep: dict) -> None:
    """The report of :func:`learn_report` as the job prints it."""
    print(f"\n{rep['n_primitives']} primitives: {', '.join(rep['primitives']) or 'none'}")
    for k, t in enumerate(rep["tables"], start=1):
        print(
            f"\nupper HMM after incremental training sequence {k} (at {t['time_s']:.1f} s: "
            f"{' '.join(t['sequence'])})"
        )
        print(format_table(np.array(t["transmat"]), t["states"], np.array(t["trained"])))
    if "offline" in rep:
        off = rep["offline"]
        which = "all" if off["segments"] >= rep["segments"] else "the last"  # older ones not kept
        print(f"\noffline Baum-Welch on {which} {off['segments']} segments (the paper's Table IV)")
        print(format_table(np.array(off["transmat"]), off["states"], np.array(off["trained"])))
    if "prediction" in rep:
        p = rep["prediction"]
        print(
            f"\nnext-pose prediction, mean DemoStream-v0 reward over {p['frames']} frames: learner "
            f"{-p['mse']:.3e}; copy the current frame {-p['copy_mse']:.3e}; "
            f"the last observed step alone {-p['velocity_mse']:.3e}"
        )
    if "online" in rep:
        on, fi, kms = rep["online"], rep["final"], rep["kmeans"]
        print(
            "frames, many-to-one accuracy strict (unknown and idle frames wrong) / lenient (unknown a "
            f"class of its own), Hamming strict: online {on['strict_many_to_one_accuracy']:.3f} / "
            f"{on['many_to_one_accuracy']:.3f}, {on['strict_hamming']:.3f}; final library "
            f"{fi['strict_many_to_one_accuracy']:.3f} / {fi['many_to_one_accuracy']:.3f}, "
            f"{fi['strict_hamming']:.3f}; k-means (k={kms['k']}) {kms['strict_many_to_one_accuracy']:.3f}, "
            f"{kms['strict_hamming']:.3f}"
        )
        pf = rep["per_frame"]
        rl, bl = pf["repetition_latency"], pf["bout_latency"]

        def secs(v):
            return "never (half or more not reached)" if v is None else f"{v:.2f} s"

        print(
            "per-frame online labels (the movement in progress, labelled at each frame): strict "
            f"{pf['strict_many_to_one_accuracy']:.3f}; latency from a repetition's start until it names "
            f"the primitive the segment is recognised as, median {secs(rl['median_s'])} "
            f"(reached in {rl['reached'] or 0:.0%} of {rl['n']}), from an exercise's start "
            f"{secs(bl['median_s'])}"
        )
    if rep["realtime_factor"]:
        print(
            f"{rep['frames_this_run']} frames in {rep['wall_seconds']:.1f} s: "
            f"{rep['realtime_factor']:.0f}x real time"
        )


def write_report_files(
    learner: IncrementalHHMMLearner,
    motion: Motion,
    rep: dict,
    out: Path,
    video: bool,
    index: np.ndarray | None = None,
) -> None:
    """assignments.csv, the table PNGs, segmentation.png, tree.png and (``video``) an MP4 per primitive."""
    lib, rate = learner.library, motion.rate
    names = rep["primitives"]
    for k, t in enumerate(rep["tables"], start=1):
        plot_table(
            np.array(t["transmat"]), t["states"], out / f"table_{k}.png", np.array(t["trained"]),
            title=f"after sequence {k}", ids=learner.tables[k - 1].get("ids"),
        )  # fmt: skip
    if "offline" in rep:
        off = rep["offline"]
        plot_table(
            np.array(off["transmat"]), off["states"], out / "table_offline.png", np.array(off["trained"]),
            title="offline Baum-Welch",
        )  # fmt: skip
    fr = frame_assignments(learner, motion, index)
    labels = fr["labels"]
    with open(out / "assignments.csv", "w", newline="") as f:
        f.write(csv_header("assignments.csv"))
        w = csv.writer(f)
        w.writerow(["frame", "source_frame", "time_s", "segment", "primitive", "frame_primitive", "label"])
        per_frame = learner.online.labels
        for t in range(
            learner.n_frames
        ):  # frame: as the learner counted; source_frame, time_s: in the recording
            src = fr["source_frame"][t]
            lab = motion.label_names[labels[t]] if labels is not None and labels[t] >= 0 else ""
            w.writerow([t, src, f"{src / rate:.4f}", fr["segment"][t], fr["primitive"][t], per_frame[t], lab])
    if labels is not None and (labels >= 0).any():
        feats = pose_features(motion)
        segs = [Segment(s["start"], s["end"], None, s["idle"]) for s in learner.segments]
        plot_segmentation(
            feats.values[fr["source_frame"]], feats.names, rate, segs, out / "segmentation.png", labels,
            motion.label_names, title=f"{motion.source}: online segments, true labels as bands",
        )  # fmt: skip
    plot_tree(lib, out / "tree.png", title=f"{len(names)} primitives")
    if video and lib.n_primitives:
        from hhmm_gym.motion.render import save_video

        for pid, name in zip(lib.primitives, names, strict=True):
            save_video(lib.generate(pid), out / f"primitive_{name.replace(':', '_')}.mp4", size=240)
    plt.close("all")
