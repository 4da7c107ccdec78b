"""The primitive library on the synthetic demonstrator and on real motion."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from hhmm_gym.motion import load_cmu_trial, paper_protocol, pose_features
from hhmm_gym.motion.humanoid import hinge_index
from hhmm_gym.primitives import LibraryConfig, PrimitiveLibrary
from hhmm_gym.primitives.plot import plot_tree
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
    names = sorted(lib.nodes[p].majority_label() for p in lib.primitives)
    assert names == sorted(["AR", "AL", "BL", "BR", "SL", "SR"])
    for p in lib.primitives:
        node = lib.nodes[p]
        assert node.labels.most_common(1)[0][1] == sum(node.labels.values())  # pure
        assert 5 <= node.formed_at <= 60
    formed = {r.formed for _, r, _ in recs if r.formed is not None}
    assert formed == set(lib.primitives)
    by_label = {lib.nodes[p].majority_label(): p for p in lib.primitives}
    hits = n = 0
    for i, (lab, r, s) in enumerate(recs):
        if lab in by_label and i > lib.nodes[by_label[lab]].formed_at and s.n_frames >= 25:
            n += 1
            hits += r.primitive == by_label[lab]
    assert n > 25 and hits / n >= 0.9


def test_loglik_vector_is_each_models_likelihood(learned):
    m, lib, recs = learned
    _, r, s = recs[-3]
    assert len(r.loglik) == lib.n_primitives
    for p in lib.primitives:
        assert r.loglik[p] == pytest.approx(lib.model(p).score(s.frames), rel=1e-9, abs=1e-6)
    assert r.primitive == int(np.argmax(np.where(r.accepted, r.loglik, -np.inf)))


def test_generated_primitive_moves_like_its_exemplars(learned):
    m, lib, recs = learned
    ar = next(p for p in lib.primitives if lib.nodes[p].majority_label() == "AR")
    g = lib.generate(ar, duration=2.0)
    assert g.n_frames == 60 and np.isfinite(g.qpos).all()
    f = pose_features(g).values
    ex = lib.nodes[ar].exemplars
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
    assert lib.n_primitives == 0 and len(lib.nodes[-1].exemplars) == 0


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
    lib = PrimitiveLibrary(rate=30.0, min_exemplars=4)
    for s in segs:
        r = lib.observe(s, label=majority(m, s))
        assert np.isfinite(r.loglik).all()
    assert lib.n_primitives >= 1
    for p in lib.primitives:
        mod = lib.model(p)
        assert all(np.isfinite(a).all() for a in (mod.means_, mod.covars_, mod.transmat_))
        assert np.isfinite(lib.nodes[p].accept)


def test_primitive_states_follow_the_length_of_its_exemplars():
    lib = PrimitiveLibrary(rate=30.0)  # state_duration 0.3 s: 9 frames per state
    assert lib._primitive_hmm([np.zeros((27, 3))] * 4).n_states == 3
    assert lib._primitive_hmm([np.zeros((45, 3)), np.zeros((40, 3)), np.zeros((90, 3))]).n_states == 5
    assert lib._primitive_hmm([np.zeros((300, 3))]).n_states == lib.config.primitive_states
    assert lib._primitive_hmm([np.zeros((10, 3))]).n_states == 2


@pytest.mark.skipif(not DATA.is_dir(), reason=f"CMU data not found at {DATA}")
def test_on_real_motion_the_library_beats_kmeans_and_held_out_acceptance_recognises_more():
    from sklearn.cluster import KMeans

    from hhmm_gym.metrics import many_to_one_accuracy

    trials = [load_cmu_trial(t, data_dir=DATA) for t in ("13_29", "13_30", "14_14")]
    segs = [(m, s) for m in trials for s in segment_offline(pose_features(m).values, 30.0)[0]]
    true = np.concatenate([m.labels[s.start : s.end] for m, s in segs])
    results = {}
    for folds in (5, 0):
        lib = PrimitiveLibrary(rate=30.0, held_out_folds=folds)
        for m, s in segs:
            lib.observe(s, label=None if s.idle else majority(m, s))
        ids = [None if s.idle else lib.recognise(s.frames)[0] for _, s in segs]  # by the final library
        est = np.concatenate(
            [np.full(s.n_frames, -1 if i is None else i) for (_, s), i in zip(segs, ids, strict=True)]
        )
        results[folds] = (lib.n_primitives, many_to_one_accuracy(est, true), float(np.mean(est < 0)))
    k, acc, _ = results[5]
    X = np.concatenate([pose_features(m).values[s.start : s.end] for m, s in segs])
    km = many_to_one_accuracy(KMeans(n_clusters=k + 1, n_init=10, random_state=0).fit_predict(X), true)
    assert acc > km  # the target: better than k-means with as many clusters (+1 for unknown)
    assert results[5][2] < results[0][2]  # held-out spread: fewer segments left unknown
