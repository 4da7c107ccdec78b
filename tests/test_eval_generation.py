"""Evaluating generation: each measure is zero (or at its floor) on the observed set itself, and it
tells a deliberately wrong generator (shuffled order, primitives played backwards) from the learner's."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from agents.cli import main
from hhmm_gym.evaluation import GenerationSettings, generation_report
from hhmm_gym.evaluation import motion as mm
from hhmm_gym.evaluation import sequences as sq
from hhmm_gym.motion import paper_protocol
from hhmm_gym.motion.humanoid import NQ, hinge_ranges
from hhmm_gym.upper import UpperHMM
from tests.conftest import watched

# ------------------------------------------------------------------ order


def test_ngram_distances_are_zero_on_the_observed_runs_and_see_a_shuffle(rng):
    runs = [[0, 1, 2, 0, 1, 2, 0, 1], [2, 0, 1, 2], [1, 2, 0]]
    assert sq.ngram_distances(runs, runs, 3) == {"unigram_tv": 0.0, "bigram_tv": 0.0}
    flat = np.concatenate(runs)
    shuffled = [rng.permutation(flat).tolist()]
    d = sq.ngram_distances(shuffled, runs, 3)
    assert d["unigram_tv"] == pytest.approx(0.0)  # same primitives ...
    assert d["bigram_tv"] > 0.3  # ... in another order
    uni, bi = sq.ngram_distributions(runs, 3)
    assert uni.sum() == pytest.approx(1) and bi.sum() == pytest.approx(1)
    assert bi[0, 1] == pytest.approx(4 / 12)  # 0 -> 1 four times among 12 transitions


def test_log_likelihood_per_symbol_by_hand():
    pi = np.array([0.5, 0.5])
    A = np.array([[0.9, 0.1], [0.2, 0.8]])
    r = sq.log_likelihood_per_symbol(pi, A, [[0, 0, 1], [1]])
    want = (np.log(0.5) + np.log(0.9) + np.log(0.1) + np.log(0.5)) / 4
    assert r["per_symbol"] == pytest.approx(want)
    assert r["per_transition"] == pytest.approx((np.log(0.9) + np.log(0.1)) / 2)
    assert r["impossible"] == 0
    zero = sq.log_likelihood_per_symbol(pi, np.array([[1.0, 0.0], [0.0, 1.0]]), [[0, 1]])
    assert zero["impossible"] == 1 and np.isfinite(zero["per_symbol"])
    u = sq.UniformOrder(4)
    assert sq.log_likelihood_per_symbol(u.startprob_, u.transmat_, [[0, 3, 2]])[
        "per_symbol"
    ] == pytest.approx(-np.log(4))


def test_bad_runs_are_refused_with_the_reason():
    with pytest.raises(ValueError, match="outside"):
        sq.ngram_counts([[0, 5]], 3)
    with pytest.raises(ValueError, match="empty"):
        sq.ngram_counts([[]], 3)
    with pytest.raises(ValueError, match="integers"):
        sq.ngram_counts([[0.5, 1.0]], 3)


def test_walks_stop_at_untrained_rows_and_the_chain_distance_is_zero_on_the_chain(rng):
    up = UpperHMM(3)
    up.transmat_ = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [1 / 3, 1 / 3, 1 / 3]])
    up.startprob_ = np.array([1.0, 0.0, 0.0])
    up.trained_ = np.array([True, True, False])
    lens = sq.walk_lengths(up, 10, 50, rng)
    assert lens["stopped_early"] == 1.0 and lens["mean"] == 3.0  # 0 -> 1 -> 2, and 2 is NT
    P = np.array([[0.1, 0.9], [0.6, 0.4]])
    w = sq.stationary(P)
    np.testing.assert_allclose(w @ P, w)
    exact = sq.row_distance_to_chain(P * 100, P, w)
    assert exact["weighted_row_tv"] == pytest.approx(0.0) and exact["rows_missing"] == 0
    wrong = sq.row_distance_to_chain(P[::-1] * 100, P, w)
    assert wrong["weighted_row_tv"] > 0.4
    missing = sq.row_distance_to_chain(np.array([[10.0, 90.0], [0.0, 0.0]]), P, w)
    assert missing["rows_missing"] == 1 and missing["weighted_row_tv"] == pytest.approx(w[1])


def test_bootstrap_floor_is_what_an_ideal_generator_scores(rng):
    truth = np.array([[0.1, 0.9, 0.0], [0.0, 0.2, 0.8], [0.7, 0.0, 0.3]])
    up = UpperHMM(3)
    up.transmat_, up.startprob_, up.trained_ = truth, np.array([1.0, 0, 0]), np.ones(3, bool)
    floors, ideals, uniforms = [], [], []
    for _ in range(8):  # over several demonstrations of 40 runs, the floor is what a perfect generator scores
        runs = [up.sample(8, random_state=rng) for _ in range(40)]
        floors.append(sq.bootstrap_floor(runs, 3, rng)["bigram_tv"])
        ideals.append(sq.ngram_distances(sq.matched_walks(up, runs, rng), runs, 3)["bigram_tv"])
        uniform = sq.matched_walks(sq.UniformOrder(3), runs, rng)
        uniforms.append(sq.ngram_distances(uniform, runs, 3)["bigram_tv"])
    assert 0.6 * np.mean(ideals) < np.mean(floors) < 1.5 * np.mean(ideals)
    assert np.mean(uniforms) > 5 * np.mean(floors)


# ----------------------------------------------------------------- motion


def test_distances_are_zero_on_the_same_execution_and_dtw_forgives_tempo():
    t = np.linspace(0, 1, 60)[:, None]
    a = np.hstack([np.sin(np.pi * t), t**2])
    assert mm.normalised_distance(a, a) == 0.0 and mm.dtw_distance(a, a) == 0.0
    u = (np.linspace(0, 1, 45) ** 1.6)[:, None]  # the same path, slow then fast
    b = np.hstack([np.sin(np.pi * u), u**2])
    assert mm.dtw_distance(a, b) < 0.3 * mm.normalised_distance(a, b)
    assert mm.dtw_distance(a, b) == pytest.approx(mm.dtw_distance(b, a))
    assert mm.dtw_distance(a, a[::-1]) > 10 * mm.dtw_distance(a, b)  # backwards is another movement
    with pytest.raises(ValueError, match="features"):
        mm.dtw_distance(a, a[:, :1])
    with pytest.raises(ValueError, match="NaN"):
        mm.normalised_distance(a, np.full_like(a, np.nan))


def test_jerk_limits_sliding_and_joins_on_known_motions():
    rate = 30.0
    T = 90
    q = np.zeros((T, NQ))
    q[:, 2] = 1.0
    q[:, 3] = 1.0
    t = np.arange(T) / rate
    q[:, 7] = 0.1 * t**3  # jerk 0.6 rad/s^3 on one of 56 hinges
    assert mm.jerk(q, rate) == pytest.approx(np.sqrt(0.6**2 / 56), rel=1e-6)
    lo, hi = hinge_ranges().T
    h = np.clip(np.zeros((T, 56)), lo, hi)
    assert mm.limit_violations(h)["fraction"] == 0.0
    h[:10, 3] = hi[3] + 0.2
    lim = mm.limit_violations(h)
    assert lim["fraction"] == pytest.approx(10 / (T * 56)) and lim["max_excess"] == pytest.approx(0.2)
    still = np.tile(paper_protocol(0).qpos[0], (20, 1))
    assert mm.foot_sliding(still, rate)["cm_per_s"] == pytest.approx(0.0, abs=1e-9)
    moving = still.copy()
    moving[:, 0] += 0.01 * np.arange(20)  # the whole body glides 1 cm a frame
    assert mm.foot_sliding(moving, rate)["cm_per_s"] == pytest.approx(30.0, rel=1e-6)
    x = np.sin(np.linspace(0, 6, 120))[:, None] * np.ones((1, 3))
    smooth = mm.join_continuity(x, [30, 60, 90], rate)
    jumped = x.copy()
    jumped[60:] += 0.3
    assert smooth["ratio"] < 2 < 10 < mm.join_continuity(jumped, [60], rate)["ratio"]


# ----------------------------------------------------------------- report


@pytest.fixture(scope="module")
def paper_report():
    lr = watched(0, n_frames=2500)
    m = paper_protocol(0).slice(0, 2500)
    held = paper_protocol(1).slice(0, 2500)
    s = GenerationSettings(repeats=5, walks=50, sequences=1, sequence_length=6)
    return lr, m, generation_report(lr, m, held, settings=s)


def test_report_orders_generators_as_they_deserve(paper_report, rng):
    lr, m, res = paper_report
    rep = res.report
    assert rep["format"] == "hhmm-gym/generation-report" and rep["version"] == 1
    gens = rep["sequences"]["generators"]
    assert set(gens) >= {"upper_hmm", "graph", "unigram", "uniform"}
    # the learned order is far closer to the demonstrator's than no order at all
    assert gens["upper_hmm"]["bigram_tv"] < 0.5 * gens["uniform"]["bigram_tv"]
    assert gens["upper_hmm"]["bigram_tv"] < 0.5 * gens["unigram"]["bigram_tv"]
    assert gens["upper_hmm"]["log_likelihood"]["per_symbol"] > gens["unigram"]["log_likelihood"]["per_symbol"]
    # shuffling the observed primitives keeps the unigram and breaks the order
    from hhmm_gym.evaluation.report import recognise_segments, runs_of
    from hhmm_gym.motion import pose_features

    runs = runs_of(recognise_segments(lr.library, lr.segments, pose_features(m).values))
    n = lr.library.n_primitives
    flat = rng.permutation(np.concatenate(runs))
    cuts = np.cumsum([len(r) for r in runs])[:-1]
    shuffled = [list(p) for p in np.split(flat, cuts)]
    assert sq.ngram_distances(runs, runs, n)["bigram_tv"] == 0.0
    assert sq.ngram_distances(shuffled, runs, n)["bigram_tv"] > 2 * gens["upper_hmm"]["bigram_tv"]


def test_report_motion_measures(paper_report):
    _, _, res = paper_report
    mot = res.report["motion"]
    assert mot["real_executions_from"] == "held_out"
    d = mot["summary"]["dtw"]
    assert d["primitives_scored"] >= 4
    # generated paths lie among real executions; played backwards they do not
    assert d["normalised"]["hmm_mean"] < 0.2 < 0.6 < d["normalised"]["time_reversed"]
    assert d["floor"] < d["ceiling"]
    whole = mot["whole"]
    gen, cut = whole["generators"]["hmm_mean"], whole["generators"]["hard_cut"]
    assert gen["joins"]["ratio"] < 2 < cut["joins"]["ratio"]  # the Hermite joins cannot be seen
    assert gen["joint_limits"]["fraction"] < 0.01
    for paths in res.trajectories.values():
        assert paths["hmm_mean"].shape[1] == 59
        # an execution's distance to itself is the floor of the measure: zero
        for r in paths["real"][:1]:
            assert mm.dtw_distance(r, r) == 0.0
    json.dumps(res.report)  # JSON-able as it is


def test_report_scores_sampled_motion_routines_and_the_measures_themselves(paper_report):
    _, _, res = paper_report
    rep = res.report
    gens = rep["sequences"]["generators"]
    for g in ("upper_hmm_trained", "routine"):  # every row trained: no walk stops early
        assert gens[g]["lengths"]["stopped_early"] == 0.0
    assert gens["routine"]["log_likelihood"]["per_symbol"] is None  # not a first-order chain
    # routines change exercise about as often as the demonstrator; unigram order at most steps
    obs = rep["sequences"]["observed"]["exercises"]
    assert gens["routine"]["exercises"]["cross_exercise"] < 3 * obs["cross_exercise"]
    assert gens["unigram"]["exercises"]["cross_exercise"] > 10 * obs["cross_exercise"]
    held = rep["sequences"]["held_out"]
    assert 0.0 <= held["watched_chain"]["bigram_tv"] <= 1.0
    mot = rep["motion"]["summary"]
    assert mot["range_ratio"]["sampled"] > mot["range_ratio"]["hmm_mean"]
    v = mot["variability"]
    assert v["primitives"] >= 4 and 0.5 < v["ratio"] < 2.0  # sampled repetitions differ as real ones do
    # on synthetic motion the distance does not reward flattening a real execution
    assert mot["dtw"]["flattened_real"]["normalised"] > 0.05
    assert mot["dtw"]["normalised"]["sampled"] < 0.2
    whole = rep["motion"]["whole"]["generators"]["sampled"]
    assert whole["foot_sliding"]["cm_per_s"] < 0.5 and whole["joint_limits"]["fraction"] == 0.0
    # the lower sole does not bob off the local floor (a constant height is the next test's, on z = 0)
    assert whole["foot_sliding"]["p95_clearance_cm"] < 2.0


def test_report_refuses_what_it_cannot_evaluate():
    from agents import IncrementalHHMMLearner

    m = paper_protocol(0).slice(0, 100)
    with pytest.raises(ValueError, match="no primitive"):
        generation_report(IncrementalHHMMLearner(), m)
    lr = watched(0, n_frames=1500)
    with pytest.raises(ValueError, match="watched 1500 frames"):
        generation_report(lr, paper_protocol(0).slice(0, 1400))
    with pytest.raises(ValueError, match="Hz"):
        generation_report(lr, paper_protocol(0, rate=60.0).slice(0, 1500))


# -------------------------------------------------------------------- CLI


def test_evaluate_generation_command(tmp_path: Path, capsys: pytest.CaptureFixture[str]):
    run = tmp_path / "learn"
    assert main(["learn", "--markov", "24", "--seed", "3", "--no-video", "--out", str(run)]) == 0
    out = tmp_path / "eval"
    args = ["evaluate-generation", str(run), "--repeats", "3", "--sequences", "1", "--no-video"]
    assert main([*args, "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "upper_hmm" in text and "true-chain TV" in text
    rep = json.loads((out / "generation.json").read_text())
    assert rep["held_out"]["source"] == "synthetic:markov"  # seed 4, not watched
    assert "true_chain" in rep["sequences"]
    for name in ("bigrams.png", "generated_strip.png"):
        assert (out / name).stat().st_size > 1000
    # a folder without a learner: one line, exit 2, no run folder left behind
    bad = tmp_path / "bad"
    assert main(["evaluate-generation", str(tmp_path / "nothing"), "--out", str(bad)]) == 2
    assert "no learner.npz" in capsys.readouterr().err
    assert not bad.exists()


def test_true_chain_within_runs_leaves_idle_out():
    from hhmm_gym.evaluation.report import true_chain_rows
    from hhmm_gym.motion.synthetic import default_markov_chain

    P, names = default_markov_chain()
    rows, w, kept = true_chain_rows(P, names)
    assert "idle" not in kept and len(kept) == len(names) - 1
    np.testing.assert_allclose(rows.sum(1), 1.0)
    i_ar, i_al = kept.index("AR"), kept.index("AL")
    assert rows[i_ar, i_al] == pytest.approx(1.0)  # a go is always followed by its return
    # a return goes to idle 1 time in 10: its transitions within runs count 0.9 of a go's
    pi = sq.stationary(P)
    assert w[i_al] / w[i_ar] == pytest.approx(0.9 * pi[names.index("AL")] / pi[names.index("AR")])
    with pytest.raises(ValueError, match="names"):
        true_chain_rows(P[:3, :3], names)


def test_distribution_checks_and_empty_bigrams():
    a = np.array([0.5, 0.5])
    assert sq.total_variation(np.zeros(2), np.zeros(2)) == 0.0
    assert sq.total_variation(np.zeros(2), a) == 1.0  # walks of length 1 show no order at all
    with pytest.raises(ValueError, match="not a distribution"):
        sq.total_variation(np.array([0.5, 0.6]), a)
    with pytest.raises(ValueError, match="not a distribution"):
        sq.total_variation(np.array([1.5, -0.5]), a)
    assert sq.ngram_distances([[0], [1]], [[0, 1]], 2)["bigram_tv"] == 1.0
    with pytest.raises(ValueError, match="no observed run"):
        sq.bootstrap_floor([], 2, np.random.default_rng(0))
    with pytest.raises(ValueError, match="chain"):
        sq.log_likelihood_per_symbol(np.ones(2) / 2, np.eye(3), [[0, 1]])
    with pytest.raises(ValueError, match="agree"):
        sq.row_distance_to_chain(np.ones((2, 2)), np.eye(3), np.ones(3))
    with pytest.raises(ValueError, match="63"):
        mm.jerk(np.zeros((10, 5)), 30.0)
    with pytest.raises(ValueError, match="2 frames"):
        mm.resample(np.zeros((5, 2)), 1)


def test_range_of_motion_and_key_poses():
    t = np.linspace(0, 1, 50)[:, None]
    x = np.hstack([2 * t, -t])
    assert mm.range_of_motion(x) == pytest.approx(np.sqrt(5))
    assert mm.range_of_motion(0.5 * x) == pytest.approx(0.5 * np.sqrt(5))
    # a straight movement is its own key-pose interpolation; a there-and-back one is not
    assert mm.normalised_distance(mm.key_pose_path([x, x], 50), x) == pytest.approx(0.0, abs=1e-12)
    back = np.vstack([x, x[::-1]])
    assert mm.normalised_distance(mm.key_pose_path([back], 100, keys=2), back) > 0.3


def test_foot_contact_is_judged_against_the_local_floor():
    still = np.tile(paper_protocol(0).qpos[0], (60, 1))
    high = still.copy()
    high[:, 2] += 0.10  # a second recording whose floor is 10 cm higher
    high[:, 0] += 0.01 * np.arange(60)  # ... gliding 1 cm a frame
    both = np.vstack([still, high])
    r = mm.foot_sliding(both, 30.0, window=0.5)
    # both recordings stand on their own floor (but for the 0.5 s after the join, which still
    # sees the lower floor); judged against the whole motion's lowest point, the higher one would not
    assert r["stance_fraction"] == pytest.approx(105 / 120)
    # and the glide is seen: 44 of the 103 stance steps slide 1 cm (30 cm/s), the others none
    assert r["cm_per_s"] == pytest.approx(30.0 * 44 / 103, rel=1e-6)


def test_no_real_execution_to_score_is_reported_not_a_crash(paper_report):
    from agents.commands.evaluate_generation import summary_lines

    lr, m, _ = paper_report
    still = paper_protocol(1).slice(0, 300)
    still.qpos[:] = still.qpos[0]  # a held-out performance with no movement in it
    res = generation_report(lr, m, still, settings=GenerationSettings(repeats=2, walks=10, sequences=1))
    d = res.report["motion"]["summary"]["dtw"]
    assert d["primitives_scored"] == 0 and d["hmm_mean"] is None
    assert any("no primitive has two real executions" in line for line in summary_lines(res.report))


def test_range_kept_against_the_primitives_own_repetitions(paper_report):
    """Beside the range against the real executions, the range against what a generator is made
    from: the primitive's own exemplars. The sampled repetitions' range restoration takes them to
    that range, so every primitive keeps most of it."""
    from hhmm_gym.evaluation.settings import ANGLES

    lr, _, res = paper_report
    lib = lr.library
    per = res.report["motion"]["per_primitive"]
    own = [p["range_ratio_own"] for p in per.values() if "range_ratio_own" in p]
    assert len(own) >= 4
    pid = next(int(k) for k, p in per.items() if "range_ratio_own" in p)
    ex = [lib.pose_frames(e.frames)[:, ANGLES] for e in lib.nodes_[pid].exemplars]
    own_range = np.mean([mm.range_of_motion(e) for e in ex])
    by_hand = mm.range_of_motion(lib.trajectory(pid)[:, ANGLES]) / own_range
    assert per[str(pid)]["range_ratio_own"]["hmm_mean"] == pytest.approx(by_hand, rel=1e-12)
    assert min(r["sampled"] for r in own) > 0.9
    lowest = res.report["motion"]["summary"]["range_ratio_own_min"]
    assert lowest["sampled"] == pytest.approx(min(r["sampled"] for r in own))
    assert lowest["hmm_mean"] < lowest["sampled"]  # the mean path averages extremes away


def test_eval_generation_script_refuses_no_draws(capsys: pytest.CaptureFixture[str]):
    """``--samples`` is checked before anything is watched (a learner takes seconds to minutes)."""
    import importlib
    import sys

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "scripts"))
    script = importlib.import_module("eval_generation")
    with pytest.raises(SystemExit) as exc:
        script.main(["--samples", "0", "--cases", "paper"])
    assert exc.value.code == 2
    assert "samples must be an integer >= 1" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        script.main(["--seed", "-1", "--cases", "paper"])
    assert "seed must be an integer >= 0" in capsys.readouterr().err
