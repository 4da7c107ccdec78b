"""Evaluate sequence generation: what the learner generates against what it watched.

Three cases, each over a spread of seeds or folds:

* ``paper``: the synthetic demonstrator performs the paper's protocol (seed s
  watched, seed s + 1 held out);
* ``markov``: a Markov-chain script of ``--markov`` primitives (seed s
  watched, s + 1 held out), where the true chain is known;
* ``cmu``: the shared CMU trials, two watched one after another and the
  third held out (each of the three folds).

For each it runs :func:`hhmm_gym.evaluation.generation_report` (both levels,
all baselines) and writes ``results/eval_generation.json`` (every run),
``results/eval_generation.md`` (the tables) and, for the first seed or
fold of each case, the pictures in ``results/generation/<case>/``.

    python scripts/eval_generation.py                 # all cases, ~5 min on 2 cores
    python scripts/eval_generation.py --cases paper --seeds 1
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

from hhmm_gym.runs import dumps_json

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from agents import watch  # noqa: E402
from agents.commands.evaluate_generation import summary_lines, write_outputs  # noqa: E402
from agents.commands.options import add_data_option  # noqa: E402
from hhmm_gym.evaluation import GenerationSettings, generation_report  # noqa: E402
from hhmm_gym.motion import concatenate, load_amc, markov_script, paper_protocol  # noqa: E402
from hhmm_gym.motion.amc import default_data_dir  # noqa: E402
from hhmm_gym.motion.synthetic import default_markov_chain  # noqa: E402

CASES = ("paper", "markov", "cmu", "cmu_all")
TRIALS = ("13_29", "13_30", "14_14")
ORDER = ("upper_hmm", "upper_hmm_trained", "routine", "offline_hmm", "graph", "unigram", "uniform")
MOTION = ("hmm_mean", "sampled", "replay_medoid", "key_poses", "time_reversed")
WHOLE = ("hmm_mean", "sampled", "hard_cut", "replay_medoid", "key_poses", "demonstrator")


def cmu(name: str, data: Path):
    f = data / f"{name}.amc"
    return load_amc(f, rate=30.0, labels=data / "labels" / f"{name}.txt")


def runs_for(case: str, seeds: int, markov: int, data: Path):
    """(label, watched, held_out, true_chain) for each seed or fold of a case."""
    if case == "paper":
        for s in range(seeds):
            yield f"seed {s}", paper_protocol(s), paper_protocol(s + 1), None
    elif case == "markov":
        for s in range(seeds):
            yield f"seed {s}", markov_script(markov, s), markov_script(markov, s + 1), default_markov_chain()
    elif case == "cmu_all":  # the main job's learner: all three trials watched, in sample
        yield "watch 13_29+13_30+14_14 (in sample)", concatenate([cmu(t, data) for t in TRIALS]), None, None
    else:
        for held in TRIALS:
            rest = [t for t in TRIALS if t != held]
            yield (
                f"watch {'+'.join(rest)}, hold out {held}",
                concatenate([cmu(t, data) for t in rest]),
                cmu(held, data),
                None,
            )


def squat_arm_circle(learner, folder: Path, video: bool) -> dict:
    """Play squat, arm circles, squat... with the learner's first Squat and ArmCircle primitives."""
    from hhmm_gym.generation import sequence_motion
    from hhmm_gym.motion.render import save_strip, save_video

    lib = learner.library
    by = {}
    for p in lib.primitives:
        by.setdefault(lib.name(p).split(":")[-1], p)
    if "Squat" not in by or "ArmCircle" not in by:
        return {"skipped": "no Squat or no ArmCircle primitive"}
    s, a = by["Squat"], by["ArmCircle"]
    ids = [s, a, a, s, a, s]
    m = sequence_motion(lib, ids, learner.config.rate)
    starts = np.append(m.boundaries, m.n_frames)
    frames = [int(x + f * (y - x)) for x, y in zip(starts[:-1], starts[1:], strict=True) for f in (0.3, 0.8)]
    save_strip(m, folder / "squat_armcircle.png", frames=frames, size=180)
    if video:
        save_video(m, folder / "squat_armcircle.mp4", size=240)
    return {"ids": ids, "names": [lib.name(i) for i in ids], "frames": m.n_frames}


def cmu_routine(learner, folder: Path, video: bool, seconds: float = 40.0, seed: int = 0) -> dict:
    """A sampled routine of ``seconds`` from the learner's routine structure, as a strip and an MP4."""
    from hhmm_gym.generation import primitive_frames, routine, sequence_motion
    from hhmm_gym.motion.render import save_strip, save_video

    lib, rng = learner.library, np.random.default_rng(seed)
    model = routine(learner)
    frames = primitive_frames(lib)
    ids = model.sample(0, rng, frames=frames.get, n_frames=seconds * learner.config.rate)
    m = sequence_motion(lib, ids, learner.config.rate, motion="sampled", rng=rng)
    starts = np.append(m.boundaries, m.n_frames)
    picks = [int(x + 0.8 * (y - x)) for x, y in zip(starts[:-1], starts[1:], strict=True)]
    save_strip(m, folder / "routine.png", frames=picks[:: max(1, len(picks) // 10)][:10], size=160)
    if video:
        save_video(m, folder / "routine.mp4", size=240)
    return {
        "ids": ids,
        "names": [lib.name(i) for i in ids],
        "frames": m.n_frames,
        "exercises": model.names,
        "bouts": model.bout_summary(ids),
    }


def table_rows(case: str, label: str, r: dict) -> dict:
    seq, mot = r["sequences"], r["motion"]
    row = {"case": case, "run": label, "primitives": len(r["primitives"]), "floor": seq["floor"]}
    row["order"] = {
        g: {
            "unigram_tv": e["unigram_tv"],
            "bigram_tv": e["bigram_tv"],
            "loglik": e["log_likelihood"]["per_symbol"],
            "stopped_early": e["lengths"]["stopped_early"],
            "bout": e["exercises"]["mean_bout_length"],
            "cross": e["exercises"]["cross_exercise"],
            **({"true_chain_tv": e["true_chain"]["weighted_row_tv"]} if "true_chain" in e else {}),
        }
        for g, e in seq["generators"].items()
    }
    if "true_chain" in seq:
        row["observed_true_chain_tv"] = seq["true_chain"]["observed"]["weighted_row_tv"]
    row["held_out"] = {g: e["held_out"]["bigram_tv"] for g, e in seq["generators"].items() if "held_out" in e}
    if "held_out" in seq:
        row["held_out"]["floor"] = seq["held_out"]["floor"]["bigram_tv"]
        row["held_out"]["watched_chain"] = seq["held_out"]["watched_chain"]["bigram_tv"]
    row["observed_bouts"] = seq["observed"]["exercises"]
    row["per_primitive"] = {
        p["name"]: (
            p["real_executions"],
            p.get("range_ratio", {}).get("hmm_mean"),
            p.get("range_ratio", {}).get("sampled"),
            p.get("range_ratio_own", {}).get("sampled"),
        )
        for p in mot["per_primitive"].values()
    }
    row["range_ratio_min"] = mot["summary"]["range_ratio_min"]
    row["range_ratio_own_min"] = mot["summary"]["range_ratio_own_min"]
    row["variability"] = mot["summary"]["variability"]
    row["dtw"] = mot["summary"]["dtw"]
    row["range_ratio"] = mot["summary"]["range_ratio"]
    row["whole"] = {**mot["whole"]["generators"], "demonstrator": mot["whole"]["demonstrator"]}
    return row


def _f(x, fmt=".3f") -> str:
    return "-" if x is None else format(x, fmt)


def _spread(vals: list[float], fmt: str = ".3f") -> str:
    """Mean (min to max), or the one value when they agree."""
    v = [x for x in vals if x is not None]
    if not v:
        return "-"
    lo, mean, hi = (format(x, fmt) for x in (min(v), np.mean(v), max(v)))
    return mean if lo == hi else f"{mean} ({lo} to {hi})"


def markdown(rows: list[dict], meta: dict) -> str:
    out = [
        "# Sequence generation against the demonstrator",
        "",
        f"`{meta['command']}` ({meta['seconds']:.0f} s). Mean (min-max) over the runs of each case: "
        "seeds for the synthetic demonstrator (seed s watched, s + 1 held out), folds for CMU "
        "(two trials watched, the third held out).",
        "",
        "## Order: generated primitive sequences against the observed ones",
        "",
        "Total-variation distance of unigram and bigram distributions of generated runs (as many "
        "and as long as the observed runs, x20) to the observed runs; the floor is the distance of "
        "runs drawn from the first-order chain the observed runs define (as many as observed) to them: "
        "the sampling noise of the measure for a Markov demonstrator (a scripted one, like the paper "
        "protocol, is more regular than a chain, and the floor then overstates the noise). "
        "Log-likelihood per primitive of the observed runs (nats, in sample). Markov: weighted TV "
        "of each generator's transitions to the true chain's.",
        "",
    ]
    for case in dict.fromkeys(r["case"] for r in rows):
        rs = [r for r in rows if r["case"] == case]
        markov = "true_chain_tv" in rs[0]["order"]["upper_hmm"]
        out += [
            f"### {case} ({len(rs)} runs, {_spread([r['primitives'] for r in rs], '.1f')} primitives, "
            f"{_spread([r['dtw']['primitives_scored'] for r in rs], '.1f')} with real executions "
            "to score)",
            "",
            "| generator | unigram TV | bigram TV | bigram TV to held-out runs | log-lik / primitive "
            "| stops early | mean bout | exercise changes |" + (" true-chain TV |" if markov else ""),
            "| --- | --- | --- | --- | --- | --- | --- | --- |" + (" --- |" if markov else ""),
        ]
        for g in ORDER:
            have = [r for r in rs if g in r["order"]]
            if not have:
                continue
            line = (
                f"| {g} | {_spread([r['order'][g]['unigram_tv'] for r in have])} | "
                f"{_spread([r['order'][g]['bigram_tv'] for r in have])} | "
                f"{_spread([r['held_out'].get(g) for r in have])} | "
                f"{_spread([r['order'][g]['loglik'] for r in have])} | "
                f"{_spread([r['order'][g]['stopped_early'] for r in have])} | "
                f"{_spread([r['order'][g]['bout'] for r in have], '.1f')} | "
                f"{_spread([r['order'][g]['cross'] for r in have])} |"
            )
            if markov:
                line += f" {_spread([r['order'][g]['true_chain_tv'] for r in have])} |"
            out.append(line)
        out.append(
            "| floor (runs drawn from the observed runs' chain) | "
            f"{_spread([r['floor']['unigram_tv'] for r in rs])} | "
            f"{_spread([r['floor']['bigram_tv'] for r in rs])} | "
            f"{_spread([r['held_out'].get('floor') for r in rs])} | | | | |"
            + (f" observed: {_spread([r['observed_true_chain_tv'] for r in rs])} |" if markov else "")
        )
        if any(r["held_out"].get("watched_chain") is not None for r in rs):
            out.append(
                "| the watched runs' own chain (a perfect copy of what was watched) | | | "
                f"{_spread([r['held_out'].get('watched_chain') for r in rs])} | | | | |"
                + (" |" if markov else "")
            )
        out.append(
            "| observed | | | | | | "
            f"{_spread([r['observed_bouts']['mean_bout_length'] for r in rs], '.1f')} | "
            f"{_spread([r['observed_bouts']['cross_exercise'] for r in rs])} |" + (" |" if markov else "")
        )
        out += [
            "",
            "Bouts and exercise changes are counted in the exercises found from the observed runs "
            "(`hhmm_gym.upper.exercise_groups`): mean primitives per bout, and the fraction of "
            "transitions that change exercise.",
        ]
        out += [
            "",
            "Motion, per primitive: DTW distance (rad, per frame) to held-out real executions "
            "recognised as the primitive; floor = between two real executions, ceiling = the "
            "generated path to other primitives' executions; normalised = (d - floor) / (ceiling - floor); "
            "range of motion kept = the path's range (norm over joints of max - min) over the real "
            "executions' mean range; the last column, over the mean range of the primitive's own "
            "repetitions (its exemplars, what the generators are made from).",
            "",
            "| generator | DTW (rad) | normalised | range of motion kept | lowest range kept | "
            "lowest range kept, against its own repetitions |",
            "| --- | --- | --- | --- | --- | --- |",
        ]
        for g in MOTION:
            rng_kept = (
                _spread([r["range_ratio"].get(g) for r in rs]) if g != "time_reversed" else "as hmm_mean"
            )
            lowest = (
                _spread([r["range_ratio_min"].get(g) for r in rs]) if g in ("hmm_mean", "sampled") else ""
            )
            own = (
                _spread([r["range_ratio_own_min"].get(g) for r in rs]) if g in ("hmm_mean", "sampled") else ""
            )
            out.append(
                f"| {g} | {_spread([r['dtw'][g] for r in rs])} | "
                f"{_spread([r['dtw']['normalised'][g] for r in rs])} | {rng_kept} | {lowest} | {own} |"
            )
        flat = [r["dtw"]["flattened_real"]["normalised"] for r in rs]
        if any(x is not None for x in flat):
            out.append(
                "| a real execution flattened to 0.3 of its range, against the others | | "
                f"{_spread(flat)} | 0.3 | | |"
            )
        out.append(
            f"| floor / ceiling | {_spread([r['dtw']['floor'] for r in rs])} / "
            f"{_spread([r['dtw']['ceiling'] for r in rs])} | | | | |"
        )
        v = [r["variability"] for r in rs]
        out += [
            "",
            "Variability: DTW (rad) between two sampled repetitions of a primitive against DTW between "
            "two real executions of it (the held-out ones), over the primitives with both; within = "
            "the share of them whose generated mean lies in the real pairs' 10-90% range.",
            "",
            "| primitives | sampled | real | ratio | within the real spread |",
            "| --- | --- | --- | --- | --- |",
            f"| {_spread([x['primitives'] for x in v], '.1f')} | {_spread([x['generated'] for x in v])} | "
            f"{_spread([x['real'] for x in v])} | {_spread([x['ratio'] for x in v], '.2f')} | "
            f"{_spread([x['within_spread'] for x in v], '.2f')} |",
        ]
        out += [
            "",
            "Whole generated sequences (sampled from the upper HMM), beside the watched demonstration:",
            "",
            "| motion | jerk (rad/s^3) | jerk, smoothed 2 frames | joint-limit violations "
            "| foot sliding (cm/s) | off the floor (frames) | lower sole above the floor, p95 (cm) "
            "| join acceleration ratio |",
            "| --- | --- | --- | --- | --- | --- | --- | --- |",
        ]
        for g in WHOLE:
            w = [r["whole"][g] for r in rs]
            out.append(
                f"| {g} | {_spread([x['jerk_rad_s3'] for x in w])} | "
                f"{_spread([x['jerk_smoothed_rad_s3'] for x in w])} | "
                f"{_spread([x['joint_limits']['fraction'] for x in w])} | "
                f"{_spread([x['foot_sliding']['cm_per_s'] for x in w])} | "
                f"{_spread([x['foot_sliding']['airborne_fraction'] for x in w])} | "
                f"{_spread([x['foot_sliding']['p95_clearance_cm'] for x in w], '.1f')} | "
                f"{_spread([x['joins']['ratio'] for x in w])} |"
            )
        if case == "cmu_all":
            out += [
                "",
                "Per primitive (in sample): real executions and the range of motion the generated "
                "path keeps:",
                "",
                "| primitive | executions | range kept (mean path) | range kept (sampled) "
                "| range kept (sampled), against its own repetitions |",
                "| --- | --- | --- | --- | --- |",
            ]
            out += [
                f"| {nm} | {k} | {_f(v, '.2f')} | {_f(w, '.2f')} | {_f(o, '.2f')} |"
                for nm, (k, v, w, o) in rs[0]["per_primitive"].items()
            ]
        out.append("")
    return "\n".join(out)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--cases", nargs="+", choices=CASES, default=list(CASES))
    p.add_argument("--seeds", type=int, default=3, help="seeds per synthetic case (default 3)")
    p.add_argument("--markov", type=int, default=200, help="primitives in the Markov script (default 200)")
    add_data_option(p, "CMU folder")
    p.add_argument("--out", type=Path, default=ROOT / "results", help="where to write (default results/)")
    p.add_argument("--no-pictures", action="store_true")
    p.add_argument("--video", action="store_true", help="also write each case's generated.mp4")
    p.add_argument(
        "--samples",
        type=int,
        default=GenerationSettings.samples,
        help="sampled repetitions per primitive that its distances and range are averaged over "
        f"(default {GenerationSettings.samples})",
    )
    p.add_argument(
        "--seed",
        type=int,
        default=0,
        help="the generators' seed of the first run of each case (run k uses seed + k; default 0)",
    )
    args = p.parse_args(argv)
    try:
        GenerationSettings(samples=args.samples, seed=args.seed)
    except ValueError as exc:
        p.error(str(exc))
    data = args.data or default_data_dir()
    t0 = time.perf_counter()
    rows, full = [], []
    for case in args.cases:
        for k, (label, watched_motion, held, chain) in enumerate(
            runs_for(case, args.seeds, args.markov, data)
        ):
            t1 = time.perf_counter()
            learner = watch(watched_motion)
            settings = GenerationSettings(seed=args.seed + k, samples=args.samples)
            result = generation_report(learner, watched_motion, held, chain, settings)
            took = time.perf_counter() - t1
            print(f"== {case}, {label}: {learner.library.n_primitives} primitives ({took:.0f} s)")
            for line in summary_lines(result.report):
                print("   " + line)
            if k == 0 and not args.no_pictures:
                folder = args.out / "generation" / case
                folder.mkdir(parents=True, exist_ok=True)
                write_outputs(result, folder, video=args.video)
                (folder / "generation.json").unlink()  # the report is in eval_generation.json
                if case == "cmu_all":
                    result.report["squat_arm_circle"] = squat_arm_circle(learner, folder, args.video)
                    result.report["routine"] = cmu_routine(learner, folder, args.video)
            rows.append(table_rows(case, label, result.report))
            full.append({"case": case, "run": label, "report": result.report})
    meta = {
        "command": "python scripts/eval_generation.py "
        + " ".join(argv if argv is not None else sys.argv[1:]),
        "seconds": time.perf_counter() - t0,
    }
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "eval_generation.json").write_text(dumps_json({**meta, "runs": full}, indent=None))
    (args.out / "eval_generation.md").write_text(markdown(rows, meta))
    print(f"wrote {args.out / 'eval_generation.json'} and {args.out / 'eval_generation.md'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
