"""The primitive library on the synthetic demonstrator and on real motion."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from hhmm_gym.motion import load_cmu_trial, paper_protocol, pose_features
from hhmm_gym.motion.humanoid import hinge_index
from hhmm_gym.primitives import LibraryConfig, PrimitiveLibrary
from hhmm_gym.primitives.plot import plot_tree
from hhmm_gym.primitives.tree import Node
from hhmm_gym.segmentation import segment_offline

DATA = Path(__file__).resolve().parents[2] / "shared" / "data" / "cmu"


def majority(m, s) -> str:
    return m.label_names[int(np.bincount(m.labels[s.start : s.end]).argmax())]


@pytest.fixture(scope="module")
def learned():
    m = paper_protocol(0)
    segs, _ = segment_offline(pose_features(m).values, 30.0)
    lib = PrimitiveLibrary(rate=30.0)
    recs = [(majority(m, s), lib.observe(s, label=majority(m, s)), s) for s in segs]
    return m, lib, recs


def test_the_six_primitives_form_once_and_are_recognised(learned):
    m, lib, recs = learned
    names = sorted(lib.nodes_[p].majority_label() for p in lib.primitives)
    assert names == sorted(["AR", "AL", "BL", "BR", "SL", "SR"])
    for p in lib.primitives:
        node = lib.nodes_[p]
        assert node.labels.most_common(1)[0][1] == sum(node.labels.values())  # pure
        assert 5 <= node.formed_at <= 60
    formed = {r.formed for _, r, _ in recs if r.formed is not None}
    assert formed == set(lib.primitives)
    by_label = {lib.nodes_[p].majority_label(): p for p in lib.primitives}
    hits = n = 0
    for i, (lab, r, s) in enumerate(recs):
        if lab in by_label and i > lib.nodes_[by_label[lab]].formed_at and s.n_frames >= 25:
            n += 1
            hits += r.primitive == by_label[lab]
    assert n > 25 and hits / n >= 0.9


def test_loglik_vector_is_each_models_likelihood(learned):
    m, _, recs = learned
    lib = PrimitiveLibrary(rate=30.0)  # the same stream again, checked against the models of the moment
    checked = 0
    for _, _, s in recs:
        want = [lib.model(p).score(lib.observation(s.frames)) for p in lib.primitives]
        r = lib.observe(s)
        if r.skipped or not want:
            continue
        assert len(r.loglik) == len(want)
        assert r.loglik == pytest.approx(np.array(want), rel=1e-9, abs=1e-6)
        assert r.primitive == (
            int(np.argmax(np.where(r.accepted, r.loglik, -np.inf))) if r.accepted.any() else None
        )
        checked += 1
    assert checked > 40


def test_generated_primitive_moves_like_its_exemplars(learned):
    m, lib, recs = learned
    ar = next(p for p in lib.primitives if lib.nodes_[p].majority_label() == "AR")
    g = lib.generate(ar, duration=2.0)
    assert g.n_frames == 60 and np.isfinite(g.qpos).all()
    f = pose_features(g).values
    ex = lib.nodes_[ar].exemplars
    j = hinge_index("rhumerusrx")
    assert abs(f[0, j] - np.mean([e.frames[0, j] for e in ex])) < 0.15
    assert abs(f[-1, j] - np.mean([e.frames[-1, j] for e in ex])) < 0.15
    assert np.all(np.diff(f[:, j]) > -0.02)  # an arm raise rises


def test_tree_can_be_walked_printed_and_drawn(learned, tmp_path):
    m, lib, recs = learned
    nodes = list(lib.walk())
    assert nodes[0][1].is_root and len(nodes) == lib.n_primitives + 1
    text = lib.describe()
    assert "P0:" in text and "exemplars" in text
    png = plot_tree(lib, tmp_path / "tree.png")
    assert png.stat().st_size > 5000


def test_bad_segments_are_skipped_or_refused():
    lib = PrimitiveLibrary(n_features=59)
    rng = np.random.default_rng(0)
    r = lib.observe(rng.normal(size=(5, 59)))
    assert r.skipped == "too short" and r.primitive is None
    r = lib.observe(np.ones((40, 59)) + rng.normal(0, 1e-4, (40, 59)))
    assert r.skipped == "still"
    with pytest.raises(ValueError, match="59"):
        lib.observe(rng.normal(size=(40, 58)))
    bad = rng.normal(size=(40, 59))
    bad[3, 3] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        lib.observe(bad)
    with pytest.raises(ValueError, match="2-D|\\(T, K\\)"):
        lib.observe(rng.normal(size=40))
    assert lib.n_primitives == 0 and len(lib.nodes_[-1].exemplars) == 0


def test_node_memory_is_bounded(learned):
    m, _, recs = learned
    lib = PrimitiveLibrary(config=LibraryConfig(max_exemplars=8, max_unknown=20))
    for lab, _, s in recs + recs:
        lib.observe(s, label=lab)
    assert all(len(n.exemplars) <= (20 if n.is_root else 8) for _, n in lib.walk())
    assert lib.n_primitives >= 6


@pytest.mark.skipif(not DATA.is_dir(), reason=f"CMU data not found at {DATA}")
def test_real_motion_gives_finite_models():
    m = load_cmu_trial("14_14", data_dir=DATA)
    segs, _ = segment_offline(pose_features(m).values, 30.0)
    lib = PrimitiveLibrary(rate=30.0, config=LibraryConfig(min_exemplars=4))
    for s in segs:
        r = lib.observe(s, label=majority(m, s))
        assert np.isfinite(r.loglik).all()
    assert lib.n_primitives >= 1
    for p in lib.primitives:
        mod = lib.model(p)
        assert all(np.isfinite(a).all() for a in (mod.means_, mod.covars_, mod.transmat_))
        assert np.isfinite(lib.nodes_[p].accept)


def test_primitive_states_follow_the_length_of_its_exemplars():
    lib = PrimitiveLibrary(rate=30.0)  # state_duration 0.3 s: 9 frames per state
    assert lib._primitive_hmm([np.zeros((27, 3))] * 4).n_states == 3
    assert lib._primitive_hmm([np.zeros((45, 3)), np.zeros((40, 3)), np.zeros((90, 3))]).n_states == 5
    assert lib._primitive_hmm([np.zeros((300, 3))]).n_states == lib.config.primitive_states
    assert lib._primitive_hmm([np.zeros((10, 3))]).n_states == 2


@pytest.mark.skipif(not DATA.is_dir(), reason=f"CMU data not found at {DATA}")
def test_on_real_motion_the_library_beats_kmeans_and_held_out_acceptance_recognises_more():
    """The final library's frame labels against k-means with as many clusters.

    Hungarian Hamming distance pays for every extra cluster of an exercise,
    so it is the fair comparison at equal k: the library is below k-means.
    Many-to-one accuracy rewards many small clusters, so it gets a floor of
    its own (it was 0.779 with 14 primitives before cycle cuts, 0.786 with 17
    after; k-means with 18 clusters reaches 0.79-0.80).
    """
    from sklearn.cluster import KMeans

    from hhmm_gym.metrics import strict_scores

    trials = [load_cmu_trial(t, data_dir=DATA) for t in ("13_29", "13_30", "14_14")]
    segs = [(m, s) for m in trials for s in segment_offline(pose_features(m).values, 30.0)[0]]
    true = np.concatenate([m.labels[s.start : s.end] for m, s in segs])
    results = {}
    for folds in (5, 0):
        lib = PrimitiveLibrary(rate=30.0, config=LibraryConfig(held_out_folds=folds))
        for m, s in segs:
            lib.observe(s, label=None if s.idle else majority(m, s))
        ids = [None if s.idle else lib.recognise(s.frames).primitive for _, s in segs]  # by the final library
        est = np.concatenate(
            [np.full(s.n_frames, -1 if i is None else i) for (_, s), i in zip(segs, ids, strict=True)]
        )
        results[folds] = (lib.n_primitives, strict_scores(est, true), float(np.mean(est < 0)))
    k, sc, _ = results[5]
    X = np.concatenate([pose_features(m).values[s.start : s.end] for m, s in segs])
    km = strict_scores(KMeans(n_clusters=k, n_init=10, random_state=0).fit_predict(X), true)
    assert sc["strict_hamming"] < km["strict_hamming"]
    assert sc["strict_many_to_one_accuracy"] >= 0.75
    assert results[5][2] < results[0][2]  # held-out spread: fewer segments left unknown


def test_observation_adds_the_direction_of_movement(learned):
    m, lib, _ = learned
    t = np.linspace(0, 1, 30)[:, None]
    ramp = np.hstack([0.5 * t, np.zeros((30, 58))])
    z = lib.observation(ramp)
    assert z.shape == (30, 118)
    np.testing.assert_array_equal(z[:, :59], ramp)
    d = z[:, 59:]
    scale = lib.config.direction_scale
    assert np.all(np.linalg.norm(d, axis=1) <= scale + 1e-12)
    assert np.all(d[:, 0] > 0.5 * scale) and np.allclose(d[:, 1:], 0)  # the way it moves
    np.testing.assert_allclose(lib.observation(ramp[::-1])[:, 59:], -d[::-1], atol=1e-12)  # its return
    assert np.all(lib.observation(np.ones((30, 59)))[:, 59:] == 0)  # still: no direction
    assert PrimitiveLibrary(config=LibraryConfig(direction_scale=0)).observation(ramp).shape == (30, 59)
    assert lib.trajectory(lib.primitives[0]).shape[1] == 59  # generation gives poses only


def test_a_movement_and_its_return_form_separate_pure_primitives():
    from hhmm_gym.motion.synthetic import generate

    # Small twists and bows, each type 16 times: a twist to the left and the
    # twist back visit the same poses, while posture offsets that change
    # between repetitions spread each type.
    seq = (["TL", "TR"] * 4 + ["idle"] + ["BL", "BR"] * 4 + ["idle"]) * 4
    m = generate(seq, np.random.default_rng(7))
    segs, _ = segment_offline(pose_features(m).values, 30.0)
    labelled = [(majority(m, s), s) for s in segs if not s.idle]
    lib = PrimitiveLibrary(rate=30.0)
    for lab, s in labelled:
        lib.observe(s, label=lab)
    names = sorted(lib.nodes_[p].majority_label() for p in lib.primitives)
    assert names == ["BL", "BR", "TL", "TR"]
    for p in lib.primitives:
        node = lib.nodes_[p]
        assert node.labels.most_common(1)[0][1] >= 0.95 * sum(node.labels.values())
        assert len(node.exemplars) >= lib.config.min_exemplars  # every primitive keeps its own

    # Why the direction: between the twist and its return, pose-only models
    # are hardly farther apart than two repetitions of one of them.
    def separation(scale: float) -> float:
        enc = PrimitiveLibrary(rate=30.0, config=LibraryConfig(direction_scale=scale))
        ex = [enc._encode(enc.observation(s.frames), i, lab) for i, (lab, s) in enumerate(labelled)]
        ex = [e for e in ex if e.label in ("TL", "TR")][:16]
        node = Node(-1, None, exemplars=ex)
        node.cross = np.array([[b.model.score(a.frames) / len(a.frames) for b in ex] for a in ex])
        D = node.distances()
        same = np.array([[a.label == b.label for b in ex] for a in ex])
        return float(D[~same].mean() / D[same & ~np.eye(len(ex), dtype=bool)].mean())

    assert separation(lib.config.direction_scale) > 1.3 * separation(0.0)  # measured 3.9 against 2.6


def test_a_primitive_splits_only_into_two_movements():
    lib = PrimitiveLibrary(rate=30.0, config=LibraryConfig(min_exemplars=6, tightness=0.5))
    rng = np.random.default_rng(0)

    def dist(points):  # squared differences, as KL distances between Gaussians
        return (points[:, None] - points[None, :]) ** 2, np.arange(len(points))

    D, i = dist(np.r_[rng.normal(0, 0.1, 8), rng.normal(5, 0.1, 7)])
    assert lib._splits(D, i < 8)  # two movements: the rest is one of its own
    D, i = dist(np.r_[rng.normal(0, 0.1, 8), rng.normal(5, 0.1, 3)])
    assert not lib._splits(D, i < 8)  # three outliers are not a primitive
    D, i = dist(np.r_[rng.normal(0, 0.1, 8), rng.normal(0, 2.0, 10)])
    assert not lib._splits(D, i < 8)  # the tight core of a broad primitive: the rest is no movement
    # the defaults (3 segments, 0.9): three are a movement of their own, two are outliers
    lib = PrimitiveLibrary(rate=30.0)
    D, i = dist(np.r_[rng.normal(0, 0.1, 8), rng.normal(5, 0.1, 3)])
    assert lib._splits(D, i < 8)
    D, i = dist(np.r_[rng.normal(0, 0.1, 8), rng.normal(5, 0.1, 2)])
    assert not lib._splits(D, i < 8)
    D, i = dist(np.r_[rng.normal(0, 0.1, 8), rng.normal(0, 2.0, 10)])
    assert not lib._splits(D, i < 8)
