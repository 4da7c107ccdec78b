"""Sampled motion, trained upper rows and whole routines (issue 36)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from agents.cli import main
from hhmm_gym.generation import PrimitiveSampler, generation_upper, sequence_motion
from hhmm_gym.hmm import GaussianHMM
from hhmm_gym.hmm.trajectory import path_through, restore_range, sample_durations
from hhmm_gym.motion import Motion
from hhmm_gym.primitives.sampling import repetition_model, sample_repetition, smooth_noise
from hhmm_gym.upper import RoutineModel, UpperHMM, exercise_groups
from hhmm_gym.upper.routines import bouts_of
from tests.conftest import watched


def left_right(stay: list[float]) -> np.ndarray:
    N = len(stay)
    A = np.zeros((N, N))
    for i, a in enumerate(stay):
        A[i, i] = a
        if i + 1 < N:
            A[i, i + 1] = 1 - a
        else:
            A[i, i] = 1.0
    return A


def test_drawn_durations_follow_the_self_transitions(rng):
    A = left_right([0.9, 0.5, 0.75, 1.0])
    d = np.stack([sample_durations(A, rng) for _ in range(20000)])
    # geometric: mean 1 / (1 - a), P(d = 1) = 1 - a; the absorbing last state gets the others' mean
    np.testing.assert_allclose(d[:, :3].mean(0), [10.0, 2.0, 4.0], rtol=0.03)
    np.testing.assert_allclose((d[:, :3] == 1).mean(0), [0.1, 0.5, 0.25], atol=0.015)
    np.testing.assert_allclose(d[:, 3], np.mean([10.0, 2.0, 4.0]))
    assert (d >= 1).all()


def test_path_through_holds_each_state_its_frames_and_range_is_restored():
    means = np.array([[0.0], [1.0], [3.0]])
    p = path_through(means, np.array([10.0, 5.0, 10.0]), sigma=0.0)
    assert p.shape == (25, 1)
    assert p[0, 0] == 0 and p[-1, 0] == 3 and np.all(np.diff(p[:, 0]) >= 0)
    wide = restore_range(p * 0.5, np.array([3.0]))
    np.testing.assert_allclose(np.ptp(wide), 3.0)
    np.testing.assert_allclose(restore_range(p, np.array([1.0])), p)  # never narrower
    np.testing.assert_allclose(np.ptp(restore_range(p * 0.1, np.array([30.0]))), 0.3 * 3.0)  # capped gain


@pytest.fixture(scope="module")
def toy():
    """A 3-state left-right HMM of a 2-D movement, and repetitions of it that vary in amplitude."""
    r = np.random.default_rng(3)
    reps = []
    for _ in range(8):
        amp = 1.0 + 0.2 * r.standard_normal()
        n = int(r.integers(25, 35))
        t = np.linspace(0, 1, n)[:, None]
        reps.append(np.hstack([amp * np.sin(np.pi * t), amp * t]) + 0.01 * r.standard_normal((n, 2)))
    model = GaussianHMM(3, random_state=0).fit(reps)
    return model, reps


def test_a_sampled_repetition_varies_in_length_as_its_hmm_says(toy):
    model, reps = toy
    rep = repetition_model(model, reps)
    r = np.random.default_rng(0)
    lens = np.array([len(sample_repetition(rep, r, restore=False)) for _ in range(4000)])
    stay = np.diag(model.transmat_)[:-1]
    scale = rep.frames / rep.expected.sum()
    # the drawn part (all states but the absorbing last) is a sum of geometrics, rescaled to the HMM's time
    np.testing.assert_allclose(lens.mean(), rep.frames, rtol=0.05)
    np.testing.assert_allclose(lens.std(), scale * np.sqrt(np.sum(stay / (1 - stay) ** 2)), rtol=0.12)


def test_sampled_poses_vary_like_the_repetitions_and_zero_scale_keeps_the_mean_key_poses(toy):
    model, reps = toy
    rep = repetition_model(model, reps)
    peaks = [
        sample_repetition(rep, np.random.default_rng(s), restore=False, detail=False)[:, 0].max()
        for s in range(400)
    ]
    real = [x[:, 0].max() for x in reps]
    # the amplitudes spread about as the repetitions' do (not zero, not twice)
    assert 0.5 * np.std(real) < np.std(peaks) < 2.0 * np.std(real)
    flat = [
        sample_repetition(rep, np.random.default_rng(s), scale=0.0, restore=False, detail=False)
        for s in range(20)
    ]
    assert np.std([f[:, 0].max() for f in flat]) < 0.2 * np.std(real)  # only the timing varies


def test_detail_has_the_repetitions_spread_and_smoothness(toy):
    model, reps = toy
    rep = repetition_model(model, reps)
    # what the 3-state key-pose path misses of each repetition (0.01 of noise, its own corners): some,
    # but far less than the movement itself
    spread = np.concatenate(reps).std(axis=0)
    assert np.all((rep.detail_sd > 0.008) & (rep.detail_sd < 0.5 * spread)), (rep.detail_sd, spread)
    r = np.random.default_rng(0)
    sd, width = np.array([0.5, 2.0]), np.array([1.5, 3.0])
    z = smooth_noise(100000, sd, width, r)
    np.testing.assert_allclose(z.std(axis=0), sd, rtol=0.03)
    rho = [(z[1:, k] * z[:-1, k]).mean() / z[:, k].var() for k in range(2)]
    np.testing.assert_allclose(
        rho, np.exp(-1 / (4 * width**2)), atol=0.01
    )  # the lag-one correlation asked for


def test_smooth_noise_is_each_columns_gaussian_filter_of_the_same_white_noise():
    """All columns at once are scipy's gaussian_filter1d column by column (what it was written as)."""
    from scipy.ndimage import gaussian_filter1d

    sd, width, n = np.array([0.5, 2.0, 0.1, 1.0]), np.array([0.3, 1.5, 3.0, 6.9]), 40
    got = smooth_noise(n, sd, width, np.random.default_rng(4))
    pad = int(np.ceil(4 * width.max())) + 1
    z = np.random.default_rng(4).standard_normal((n + 2 * pad, len(sd)))
    for k, w in enumerate(width):
        r = int(4.0 * w + 0.5)
        kern = np.exp(-0.5 * (np.arange(-r, r + 1) / w) ** 2)
        gain = np.sqrt(np.sum((kern / kern.sum()) ** 2))
        want = gaussian_filter1d(z[:, k], w, mode="wrap")[pad : pad + n] * sd[k] / gain
        np.testing.assert_allclose(got[:, k], want, rtol=1e-12, atol=1e-14)


def test_two_seeds_give_different_repetitions_the_library_still_recognises():
    lr = watched(2)
    lib = lr.library
    for pid in lib.primitives:
        a = PrimitiveSampler(lib, np.random.default_rng(0))(pid)
        b = PrimitiveSampler(lib, np.random.default_rng(1))(pid)
        again = PrimitiveSampler(lib, np.random.default_rng(0))(pid)
        np.testing.assert_array_equal(a, again)  # seeded
        n = min(len(a), len(b))
        assert len(a) != len(b) or np.abs(a[:n] - b[:n]).max() > 1e-3  # different
        assert np.isfinite(a).all() and a.shape[1] == lib.n_features
        hits = [
            lib.recognise(PrimitiveSampler(lib, np.random.default_rng(s))(pid)).primitive for s in range(5)
        ]
        assert hits.count(pid) >= 4, (pid, hits)  # valid: still the primitive it was drawn from
    m = sequence_motion(lib, lib.primitives, 30.0, motion="sampled", rng=np.random.default_rng(0))
    replay = PrimitiveSampler(lib, np.random.default_rng(0))  # the same draws, in the same order
    lens = [len(replay(pid)) for pid in lib.primitives]
    assert m.boundaries.tolist() == np.cumsum([0] + lens[:-1]).tolist() and m.n_frames == sum(lens)
    assert [int(m.labels[a]) for a in m.boundaries] == list(lib.primitives)
    assert [int(m.labels[a - 1]) for a in m.boundaries[1:]] == list(lib.primitives[:-1])
    with pytest.raises(ValueError, match="seeded"):
        sequence_motion(lib, lib.primitives, 30.0, motion="sampled")
    with pytest.raises(ValueError, match="motion must be"):
        sequence_motion(lib, lib.primitives, 30.0, motion="fast")


def test_untrained_rows_are_trained_on_sequences_seen_again_and_trained_rows_kept():
    up = UpperHMM(3)
    up.update(np.log(np.array([[0.98, 0.01, 0.01], [0.01, 0.98, 0.01]])))  # 0 -> 1: trains row 0 only
    assert up.trained_.tolist() == [True, False, False]
    before = up.transmat_[0].copy()
    assert len(up.sample(10, random_state=0, start=0)) == 2  # stops at 1, not trained
    # segment log-likelihoods differ by tens of nats between primitives, as real segments' do
    seq = np.array([[-50.0, 0, -50], [-50, -50, 0], [-50, 0, -50], [-50, -50, 0]])
    rows = up.train_untrained([seq])
    assert rows.tolist() == [1, 2] and up.trained_.all()
    np.testing.assert_array_equal(up.transmat_[0], before)
    assert up.transmat_[1, 2] > 0.9 and up.transmat_[2, 1] > 0.9
    r = np.random.default_rng(0)
    assert all(len(up.sample(12, random_state=r)) == 12 for _ in range(50))


def test_a_learner_with_untrained_rows_generates_walks_that_never_stop(cmu_learner):
    lr = cmu_learner
    assert not lr.upper.trained_.all()  # primitives formed late: the case the refresh is for
    up, rows = generation_upper(lr)
    assert len(rows) > 0 and up.trained_.all()
    assert not lr.upper.trained_.all()  # the learner's own is unchanged
    r = np.random.default_rng(0)
    assert all(len(up.sample(20, random_state=r)) == 20 for _ in range(200))


@pytest.fixture(scope="module")
def cmu_learner():
    from agents import watch
    from hhmm_gym.motion import load_amc
    from hhmm_gym.motion.amc import default_data_dir

    d = default_data_dir()
    return watch(load_amc(d / "14_14.amc", rate=30.0, labels=d / "labels" / "14_14.txt"))


def bouts_stream(r: np.random.Generator, n_bouts: int = 12) -> list[int | None]:
    """Exercise A (0, 1 alternating) in bouts of 10, exercise B (2, 3) in bouts of 8, idle between or not.

    Every change goes from 1 to 2 or from 3 to 0: the hardest case for telling exercises apart.
    """
    out: list[int | None] = []
    for k in range(n_bouts):
        a, n = ((0, 1), 10) if k % 2 == 0 else ((2, 3), 8)
        out += [a[j % 2] for j in range(n)] + ([None] if r.random() < 0.5 else [])
    return out


def test_routines_have_the_watched_bouts_and_change_exercise():
    r = np.random.default_rng(0)
    stream = bouts_stream(r)
    runs = [[0, 1] * 5, [2, 3] * 4] * 3
    assert exercise_groups(runs, 4) == [[0, 1], [2, 3]]
    A = np.full((4, 4), 0.05)
    A[0, 1] = A[1, 0] = A[2, 3] = A[3, 2] = 0.85
    A /= A.sum(1, keepdims=True)
    model = RoutineModel.fit(stream, A, labels=["A", "A", "B", "B"])
    assert model.groups == [[0, 1], [2, 3]] and model.names == ["A", "B"]
    assert model.bout_lengths == [[10] * 6, [8] * 6]
    ids = model.sample(200, np.random.default_rng(1))
    assert len(ids) == 200
    summary = model.bout_summary(ids)
    assert 8.5 <= summary["mean_bout_length"] <= 9.5 and summary["exercises_visited"] == 2
    # a first-order chain over primitives with the same transitions: bouts of geometric length (mean 1 / 0.1)
    first_order = UpperHMM(4)
    first_order.transmat_, first_order.trained_ = A, np.ones(4, dtype=bool)
    walks = [first_order.sample(200, random_state=np.random.default_rng(k)) for k in range(5)]
    chain_bouts = [len(b) for w in walks for _, b in bouts_of(w, model.group_of)]
    routine_bouts = [
        len(b)
        for k in range(5)
        for _, b in bouts_of(model.sample(200, np.random.default_rng(k)), model.group_of)[:-1]
    ]
    assert set(routine_bouts) <= {8, 10} and np.std(chain_bouts) > 5
    # a length in frames, a named start
    timed = model.sample(0, np.random.default_rng(2), frames=lambda p: 30.0, n_frames=600)
    assert len(timed) == 20  # 20 primitives of 1 s each
    assert model.sample(5, np.random.default_rng(2), exercise=1)[0] in (2, 3)
    assert model.sample(5, np.random.default_rng(2), start=3)[0] == 3
    with pytest.raises(ValueError, match="no recognised segment"):
        RoutineModel.fit([None, None], A)
    with pytest.raises(ValueError, match="not one of"):
        RoutineModel.fit([0, 7], A)


def test_generate_cli_routines_seconds_and_exercises(tmp_path, capsys):
    lr = watched(0, 3111)
    path = lr.save(tmp_path / "learner.npz")
    out = tmp_path / "r"
    code = main(
        ["generate", str(path), "--seconds", "20", "--exercise", "BL", "--no-video", "--out", str(out)]
    )
    assert code == 0
    seq = json.loads((out / "sequence.json").read_text())
    assert seq["frames"] >= 20 * 30 and seq["motion"] == "sampled"
    assert seq["names"][0].split(":")[-1] == "BL"  # the exercise BL is in, started with BL itself
    assert any("BL" in name for name in seq["exercises"])
    assert main(["generate", str(path), "--routine", "--exercise", "XX", "--out", str(tmp_path / "x")]) == 2
    assert "no exercise 'XX'" in capsys.readouterr().err
    assert not (tmp_path / "x").exists()
    assert (
        main(["generate", str(path), "--sequence", "AR", "--seconds", "5", "--out", str(tmp_path / "y")]) == 2
    )
    assert "--sequence gives the order" in capsys.readouterr().err
    mean = tmp_path / "m"
    assert main(["generate", str(path), "--motion", "mean", "--no-video", "--out", str(mean)]) == 0
    assert json.loads((mean / "sequence.json").read_text())["motion"] == "mean"
    m = Motion.load(mean / "generated.npz")
    np.testing.assert_allclose(m.qpos[: m.boundaries[1], 7:], m.qpos[: m.boundaries[1], 7:])
    bad = {
        "--start": (["--routine", "--start", "AR", "--exercise", "BL"], "is not in the exercise"),
        "empty": (["--sequence", " , "], "names no primitive"),
        "keep": (["--routine", "--keep-untrained"], "--keep-untrained"),
    }
    for k, (extra, msg) in bad.items():
        assert main(["generate", str(path), *extra, "--out", str(tmp_path / k)]) == 2, k
        assert msg in capsys.readouterr().err, k
        assert not (tmp_path / k).exists()


def test_carried_columns_are_drawn_with_the_poses(toy):
    model, reps = toy
    carried = [2.0 * x[:, :1] for x in reps]  # a column the model does not hold: twice the first feature
    rep = repetition_model(model, reps, carried)
    z = sample_repetition(rep, np.random.default_rng(0), restore=False, detail=False)
    assert z.shape[1] == 3
    # drawn together, as they were (up to the HMM's state means against the exemplars' own)
    assert np.corrcoef(z[:, 2], z[:, 0])[0, 1] > 0.99
    np.testing.assert_allclose(z[:, 2], 2.0 * z[:, 0], atol=0.1)
    assert rep.detail_sd[2] == 0 and rep.target_range[2] == 0  # carried: no detail, no stretching
    with pytest.raises(ValueError, match="one row per exemplar frame"):
        repetition_model(model, reps, [c[:-1] for c in carried])


def test_sampled_motion_stands_on_the_floor():
    from hhmm_gym.generation import ground
    from hhmm_gym.motion.humanoid import foot_tracks, sole_height

    lr = watched(2)
    m = sequence_motion(
        lr.library, lr.library.primitives * 2, 30.0, motion="sampled", rng=np.random.default_rng(0)
    )
    low = foot_tracks(m.qpos)[1].min(axis=1)
    # the paper's movements keep a foot down: the lower sole stays within a few mm of the floor and
    # never sinks (the leg IK that holds the feet moves a sole by under a millimetre)
    assert low.min() > -1e-3 and np.percentile(low, 95) < 0.01
    q = m.qpos[:5].copy()
    q[:, 2] += 0.3
    np.testing.assert_allclose(foot_tracks(ground(q, np.zeros(5)))[1].min(axis=1), 0.0, atol=1e-9)
    assert abs(sole_height(ground(q, np.full(5, 0.05))) - 0.05) < 1e-9
    with pytest.raises(ValueError, match="one value per frame"):
        ground(q, np.zeros(4))


def test_the_range_gain_takes_the_mean_draw_to_the_repetitions_range():
    """Measured on enough draws: a draw's range varies by a fifth to a half of its mean, and a gain
    from 32 draws missed its column's target by 3% on average here."""
    from hhmm_gym.primitives.sampling import MAX_GAIN

    lib = watched(2).library
    for pid in lib.primitives:
        rep, _ = PrimitiveSampler(lib, np.random.default_rng(0))._model(pid)
        r = np.random.default_rng(11)
        got = np.mean([np.ptp(sample_repetition(rep, r), axis=0) for _ in range(2000)], axis=0)
        free = (rep.range_gain > 1.0) & (rep.range_gain < MAX_GAIN)  # the columns the gain sets
        assert free.sum() > 10
        err = np.abs(got[free] / rep.target_range[free] - 1.0)
        assert err.mean() < 0.022, (lib.name(pid), err.mean())


def test_restored_samples_keep_their_spread_of_amplitude(toy):
    model, reps = toy
    rep = repetition_model(model, reps)
    ranges = [np.ptp(sample_repetition(rep, np.random.default_rng(k))[:, 0]) for k in range(300)]
    real = [np.ptp(x[:, 0]) for x in reps]
    # on average the repetitions' range ...
    assert 0.85 * rep.target_range[0] < np.mean(ranges) < 1.15 * rep.target_range[0]
    # ... and one gain for every draw, so a narrow draw stays narrower than a wide one: the relative
    # spread of the repetitions' amplitudes is kept (one gain per draw made every range the mean)
    cv, real_cv = np.std(ranges) / np.mean(ranges), np.std(real) / np.mean(real)
    assert 0.5 * real_cv < cv < 2.0 * real_cv


def test_a_state_an_exemplar_skips_takes_no_part_in_its_mean():
    r = np.random.default_rng(0)
    reps = [np.linspace(0, 3, 30)[:, None] + 0.01 * r.standard_normal((30, 1)) for _ in range(6)]
    model = GaussianHMM(3, random_state=0).fit(reps)
    short = [np.linspace(0, 1.2, 12)[:, None]]  # never reaches the last state
    rep = repetition_model(model, reps + short)
    from hhmm_gym.hmm.recursions import viterbi

    visits = [set(viterbi(model.log_emission(x), model.startprob_, model.transmat_)[1]) for x in reps + short]
    last = model.n_states - 1
    assert last not in visits[-1] and all(last in v for v in visits[:-1])
    np.testing.assert_allclose(rep.deviations[-1, last], 0.0)  # no deviation where it was not
    np.testing.assert_allclose(rep.deviations[:-1, last].sum(axis=0), 0.0, atol=1e-9)  # centred on visitors


def test_routines_with_one_exercise_walk_on_and_unwatched_exercises_are_not_drawn():
    A = np.array([[0.02, 0.98, 0.0], [0.98, 0.02, 0.0], [0.5, 0.5, 0.0]])
    A[0, 2] = A[1, 2] = 0.0
    one = RoutineModel.fit([0, 1, 0, 1, 0, None, 0, 1, 0, 1], A[:2, :2] / A[:2, :2].sum(1, keepdims=True))
    ids = one.sample(200, np.random.default_rng(0))
    repeats = sum(a == b for a, b in zip(ids[:-1], ids[1:], strict=True))
    assert repeats < 15  # ~2% of 199 steps, not one at every bout boundary (40 bouts of 5)
    three = RoutineModel.fit([0, 1, 0, 1], np.full((3, 3), 1 / 3))  # primitive 2 never recognised
    assert three.groups == [[0, 1], [2]] and three.start.tolist() == [1.0, 0.0]
    assert 2 not in three.sample(100, np.random.default_rng(0))
    assert three.sample(5, np.random.default_rng(0), exercise=1)[0] == 2  # asked for, it is given


def test_a_factorial_library_is_reported_without_sampled_motion():
    from agents import watch
    from hhmm_gym.evaluation import GenerationSettings
    from hhmm_gym.evaluation.motion_report import motion_section
    from hhmm_gym.generation import can_sample
    from hhmm_gym.learner import LearnerConfig
    from hhmm_gym.motion import paper_protocol
    from hhmm_gym.primitives import LibraryConfig

    lr = watch(paper_protocol(0).slice(0, 900), LearnerConfig(library=LibraryConfig(model="fhmm")))
    assert lr.library.n_primitives >= 1 and not can_sample(lr.library)
    mot, paths = motion_section(lr.library, {}, GenerationSettings())
    assert mot["summary"]["range_ratio"]["sampled"] is None
    assert all(p["sampled"] is None for p in paths.values())
    with pytest.raises(ValueError, match="--motion mean"):
        PrimitiveSampler(lr.library, np.random.default_rng(0))(lr.library.primitives[0])
