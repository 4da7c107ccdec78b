"""The motion half of the generation report: per-primitive distances and whole generated sequences."""

from __future__ import annotations

import numpy as np

from ..generation import PrimitiveSampler, can_sample, join, place_feet, sampled_qpos, sequence_motion
from ..motion import Motion, features_to_qpos, pose_features
from ..motion.humanoid import N_HINGES
from . import motion as mm
from .recognition import recognise_segments
from .settings import ANGLES, JERK_SMOOTH, GenerationSettings


def _executions(library, segments, features: np.ndarray) -> dict[int, list[np.ndarray]]:
    ids = recognise_segments(library, segments, features)
    out: dict[int, list[np.ndarray]] = {}
    for s, i in zip(segments, ids, strict=True):
        if i is not None:
            a, b = (s["start"], s["end"]) if isinstance(s, dict) else (s.start, s.end)
            out.setdefault(i, []).append(features[a:b])
    return out


def _mean_distance(f, x: np.ndarray, others: list[np.ndarray]) -> float:
    return float(np.mean([f(x, o) for o in others]))


def _floor(f, execs: list[np.ndarray]) -> float | None:
    if len(execs) < 2:
        return None
    return float(np.mean([f(a, b) for k, a in enumerate(execs) for b in execs[k + 1 :]]))


def primitive_paths(library, pid: int) -> dict[str, np.ndarray]:
    """Pose-feature paths (T, K) of one primitive by each motion generator."""
    gen = library.trajectory(pid)
    ex = [library.pose_frames(e.frames) for e in library.nodes_[pid].exemplars]
    return {
        "hmm_mean": gen,
        "replay_medoid": ex[mm.medoid(ex)],
        "key_poses": mm.key_pose_path(ex, len(gen)),
        "time_reversed": gen[::-1].copy(),
    }


def _avg(values: list, reduce=np.mean) -> float | None:
    """``reduce`` of the values that are not None (None when there are none: a generator not run)."""
    v = [x for x in values if x is not None]
    return float(reduce(v)) if v else None


def _pairwise(f, paths: list[np.ndarray]) -> list[float]:
    return [f(a, b) for k, a in enumerate(paths) for b in paths[k + 1 :]]


def _variability(f, samples: list[np.ndarray], execs: list[np.ndarray], exemplars: list[np.ndarray]) -> dict:
    """DTW between two generated repetitions against DTW between two real ones (held out, and watched)."""
    gen = _pairwise(f, samples)
    real = _pairwise(f, execs)
    watched = _pairwise(f, exemplars)
    out = {"generated": float(np.mean(gen)) if gen else None}
    for name, d in (("real", real), ("watched", watched)):
        out[name] = float(np.mean(d)) if d else None
        out[f"{name}_p10"] = float(np.percentile(d, 10)) if d else None
        out[f"{name}_p90"] = float(np.percentile(d, 90)) if d else None
    if real and gen:
        out["ratio"] = out["generated"] / max(out["real"], 1e-12)
        out["within_spread"] = bool(out["real_p10"] <= out["generated"] <= out["real_p90"])
    return out


#: How far ``flattened_real`` shrinks a real execution towards its mean pose (its range kept).
FLAT = 0.3


def _shrunk(x: np.ndarray, keep: float) -> np.ndarray:
    mu = x.mean(axis=0)
    return mu + keep * (x - mu)


def motion_section(library, real: dict[int, list[np.ndarray]], s: GenerationSettings, rng=None):
    """Per-primitive distances of every motion generator to real executions, floor and ceiling.

    ``sampled`` (new repetitions, :class:`~hhmm_gym.generation.PrimitiveSampler`) is scored
    by the mean over ``s.samples`` repetitions, drawn with ``rng``.
    """
    # sampled repetitions need single-chain primitives: a factorial library is scored without them
    sampler = PrimitiveSampler(library, rng if rng is not None else np.random.default_rng(s.seed))
    sampling = can_sample(library)
    metrics = {
        "normalised_rms": lambda a, b: mm.normalised_distance(a[:, ANGLES], b[:, ANGLES], s.frames),
        "dtw": lambda a, b: mm.dtw_distance(a[:, ANGLES], b[:, ANGLES], s.frames),
    }
    per, paths_out = {}, {}
    for pid in library.primitives:
        paths = primitive_paths(library, pid)
        samples = [sampler(pid) for _ in range(s.samples)] if sampling else []
        paths_out[pid] = {**paths, "sampled": samples[0] if samples else None, "real": real.get(pid, [])}
        execs = real.get(pid, [])
        others = [e for q, es in real.items() if q != pid for e in es]
        entry: dict = {"name": library.name(pid), "real_executions": len(execs)}
        # against the primitive's own repetitions (its exemplars), what a generator is made from (and
        # needs no execution): where the final library recognises other segments as it, the two differ
        exemplars = [library.pose_frames(e.frames) for e in library.nodes_[pid].exemplars]
        own_range = np.mean([mm.range_of_motion(e[:, ANGLES]) for e in exemplars])
        entry["range_ratio_own"] = {
            "hmm_mean": mm.range_of_motion(paths["hmm_mean"][:, ANGLES]) / max(own_range, 1e-12),
            "sampled": (
                float(np.mean([mm.range_of_motion(p[:, ANGLES]) for p in samples]) / max(own_range, 1e-12))
                if samples
                else None
            ),
        }
        if not execs:
            per[pid] = entry
            continue
        for mname, f in metrics.items():
            m = {g: _mean_distance(f, p, execs) for g, p in paths.items()}
            m["sampled"] = float(np.mean([_mean_distance(f, p, execs) for p in samples])) if samples else None
            m["floor"] = _floor(f, execs)
            m["ceiling"] = _mean_distance(f, paths["hmm_mean"], others) if others else None
            entry[mname] = m
        # how much of the real movement's range each generator keeps (1: as much; << 1: averaged away)
        real_range = np.mean([mm.range_of_motion(e[:, ANGLES]) for e in execs])
        entry["range_ratio"] = {
            g: mm.range_of_motion(p[:, ANGLES]) / max(real_range, 1e-12)
            for g, p in paths.items()
            if g != "time_reversed"
        }
        entry["range_ratio"]["sampled"] = (
            float(np.mean([mm.range_of_motion(p[:, ANGLES]) for p in samples]) / max(real_range, 1e-12))
            if samples
            else None
        )
        if len(execs) >= 3:  # does the distance reward a flat path? a real execution, flattened
            flat = [_shrunk(e, FLAT) for e in execs]
            for mname, f in metrics.items():
                entry[mname]["flattened_real"] = float(
                    np.mean([_mean_distance(f, x, execs[:k] + execs[k + 1 :]) for k, x in enumerate(flat)])
                )
        if samples:
            entry["variability"] = _variability(metrics["dtw"], samples, execs, exemplars)
        per[pid] = entry
    summary = {}
    ranged = [e["range_ratio"] for e in per.values() if "range_ratio" in e]
    summary["range_ratio"] = {
        g: _avg([r[g] for r in ranged]) for g in ("hmm_mean", "sampled", "replay_medoid", "key_poses")
    }
    summary["range_ratio_min"] = {g: _avg([r[g] for r in ranged], np.min) for g in ("hmm_mean", "sampled")}
    own = [e["range_ratio_own"] for e in per.values() if "range_ratio_own" in e]
    summary["range_ratio_own_min"] = {g: _avg([r[g] for r in own], np.min) for g in ("hmm_mean", "sampled")}
    var = [e["variability"] for e in per.values() if e.get("variability", {}).get("ratio") is not None]
    summary["variability"] = {
        "primitives": len(var),
        "generated": float(np.mean([v["generated"] for v in var])) if var else None,
        "real": float(np.mean([v["real"] for v in var])) if var else None,
        "ratio": float(np.mean([v["ratio"] for v in var])) if var else None,
        "within_spread": float(np.mean([v["within_spread"] for v in var])) if var else None,
    }
    for mname in metrics:
        rows = [e[mname] for e in per.values() if mname in e]
        gens = ["hmm_mean", "sampled", "replay_medoid", "key_poses", "time_reversed"]
        # scored: a floor (two executions) and a ceiling farther than it; every mean is over these
        full = [
            r
            for r in rows
            if r["floor"] is not None and r["ceiling"] is not None and r["ceiling"] > r["floor"]
        ]
        summary[mname] = {g: _avg([r[g] for r in full]) for g in gens}
        summary[mname]["all_primitives"] = {g: _avg([r[g] for r in rows]) for g in gens}
        summary[mname]["floor"] = float(np.mean([r["floor"] for r in full])) if full else None
        summary[mname]["ceiling"] = float(np.mean([r["ceiling"] for r in full])) if full else None
        # 0 at the floor (as close as two real executions), 1 at the ceiling (as far as another primitive)
        summary[mname]["normalised"] = {
            g: _avg(
                [None if r[g] is None else (r[g] - r["floor"]) / (r["ceiling"] - r["floor"]) for r in full]
            )
            for g in gens
        }
        flat = [r for r in full if "flattened_real" in r]
        summary[mname]["flattened_real"] = {
            "primitives": len(flat),
            "normalised": float(
                np.mean([(r["flattened_real"] - r["floor"]) / (r["ceiling"] - r["floor"]) for r in flat])
            )
            if flat
            else None,
        }
        summary[mname]["primitives_scored"] = len(full)
        summary[mname]["primitives_with_executions"] = len(rows)
    return {"per_primitive": {str(k): v for k, v in per.items()}, "summary": summary}, paths_out


def _whole_motion(qpos: np.ndarray, hinges: np.ndarray, feats: np.ndarray, joins, rate: float) -> dict:
    return {
        "jerk_rad_s3": mm.jerk(qpos, rate),
        "jerk_smoothed_rad_s3": mm.jerk(qpos, rate, smooth=JERK_SMOOTH),
        "joint_limits": mm.limit_violations(hinges),
        "foot_sliding": mm.foot_sliding(qpos, rate),
        "joins": mm.join_continuity(feats[:, ANGLES], joins, rate),
    }


def sequence_motions(library, upper, s: GenerationSettings, rng, rate: float):
    """Sampled primitive sequences played by each generator, and their whole-motion measures."""
    seqs = [upper.sample(s.sequence_length, random_state=rng) for _ in range(s.sequences)]
    sampled = [q for q in seqs if len(q) >= 2]
    seqs = sampled or [list(library.primitives)[: s.sequence_length]]  # no walk of 2: the ids in order
    out: dict[str, list[dict]] = {}
    motions = []
    paths = {p: primitive_paths(library, p) for p in {p for q in seqs for p in q}}
    for ids in seqs:
        trajs = [paths[p]["hmm_mean"] for p in ids]
        starts = np.cumsum([0] + [len(t) for t in trajs[:-1]])
        m = sequence_motion(library, ids, rate, blend=s.blend)
        motions.append(m)
        played = {"hmm_mean": (m.qpos, join(trajs, s.blend), pose_features(m).values)}
        sampled_starts = None
        if can_sample(library):
            q, f, sampled_starts = sampled_qpos(library, ids, rate, rng, s.blend)
            played["sampled"] = (q, f, pose_features(Motion(q, rate)).values)
        for g, f in (
            ("hard_cut", np.concatenate(trajs)),
            ("replay_medoid", join([paths[p]["replay_medoid"] for p in ids], s.blend)),
            ("key_poses", join([paths[p]["key_poses"] for p in ids], s.blend)),
        ):
            q = place_feet(features_to_qpos(f), rate)  # every generator's feet held the same way
            played[g] = (q, f, pose_features(Motion(q, rate)).values)
        for g, (q, f, feats) in played.items():
            if g == "sampled":
                js = sampled_starts[1:]
            else:
                js = starts[1:] if g in ("hmm_mean", "hard_cut") else _starts(ids, paths, g)[1:]
            out.setdefault(g, []).append(_whole_motion(q, f[:, :N_HINGES], feats, js, rate))
    return {
        "sequences": [list(map(int, q)) for q in seqs],
        "sampled_from_upper_hmm": bool(sampled),
        "generators": _average(out),
    }, motions


def _starts(ids, paths, g) -> np.ndarray:
    return np.cumsum([0] + [len(paths[p][g]) for p in ids[:-1]])


def _average(per: dict[str, list[dict]]) -> dict:
    """Mean of each number over the sequences (nested dicts of floats)."""

    def avg(items):
        if isinstance(items[0], dict):
            return {k: avg([it[k] for it in items]) for k in items[0]}
        v = np.array(items, dtype=float)
        return float(np.nanmean(v)) if np.isfinite(v).any() else None

    return {g: avg(items) for g, items in per.items()}
