"""The library's corrective mechanisms (issue #16): merging, re-recognition, splitting a primitive.

Small constructed cases. Merging and re-recognition each fail with their
switch off (``merge=False``, ``rerecognise=False``); splitting is the tree's
own growth (a child forms inside a primitive), checked on a mixed primitive.
Segments are 30 frames of 6 features: movement A raises feature 0 from 0 to 1
(a half cosine), movement B feature 2; 0.02 noise on every feature, and a
posture offset on feature 4 where a case needs one.
"""

from __future__ import annotations

import numpy as np
import pytest

from hhmm_gym.motion import paper_protocol, pose_features
from hhmm_gym.primitives import LibraryConfig, PrimitiveLibrary
from hhmm_gym.segmentation import OnlineSegmenter

K, T = 6, 30


def seg(joint: int, rng: np.random.Generator, offset: float = 0.0, amp: float = 1.0) -> np.ndarray:
    x = rng.normal(0.0, 0.02, (T, K))
    x[:, 4] += offset
    x[:, joint] += amp * (1 - np.cos(np.pi * np.linspace(0, 1, T))) / 2
    return x


def two_primitives(rng, **cfg) -> PrimitiveLibrary:
    """A (P1) and B (P0), three repetitions each, interleaved."""
    lib = PrimitiveLibrary(n_features=K, rate=30.0, config=LibraryConfig(min_exemplars=3, **cfg))
    for _ in range(3):
        lib.observe(seg(0, rng), label="A")
        lib.observe(seg(2, rng), label="B")
    assert lib.n_primitives == 2
    return lib


def found_again(lib: PrimitiveLibrary, rng, offset: float) -> list:
    """Four more repetitions of A that reach the root (as when the primitive, formed from few
    segments, does not yet cover them), with a posture offset."""
    lib._descend = lambda ex, per_frame: lib.nodes_[-1]
    return [lib.observe(seg(0, rng, offset=offset), label="A") for _ in range(4)]


@pytest.mark.parametrize("merge", [True, False])
def test_a_movement_found_twice_is_merged(merge):
    lib = two_primitives(np.random.default_rng(0), merge=merge)
    a = next(p for p in lib.primitives if lib.nodes_[p].majority_label() == "A")
    n_a = len(lib.nodes_[a].exemplars)
    recs = found_again(lib, np.random.default_rng(1), offset=0.02)
    if merge:
        assert lib.n_primitives == 2
        assert [r.merged for r in recs if r.merged is not None] == [a]
        assert all(r.formed is None for r in recs)
        assert len(lib.nodes_[a].exemplars) > n_a  # it took the cluster in and was retrained
        assert lib.nodes_[a].labels == {"A": len(lib.nodes_[a].exemplars)}
    else:  # the same movement twice
        assert lib.n_primitives == 3
        assert sorted(lib.nodes_[p].majority_label() for p in lib.primitives) == ["A", "A", "B"]


def test_a_different_posture_is_not_merged():
    """0.15 rad of posture offset (2.5x the variance floor's scale): a movement of its own."""
    lib = two_primitives(np.random.default_rng(0))
    recs = found_again(lib, np.random.default_rng(1), offset=0.15)
    assert lib.n_primitives == 3
    assert all(r.merged is None for r in recs)
    assert sum(r.formed is not None for r in recs) == 1


def test_merge_keeps_the_paper_protocol_at_six_primitives():
    """Primitives form from 3 segments; without merging, the paper protocol grows duplicates."""
    feats = pose_features(paper_protocol(0)).values
    seg_ = OnlineSegmenter(rate=30.0)
    segments = [s for x in feats for s in seg_.push(x)] + seg_.flush()
    counts = {}
    for merge in (True, False):
        lib = PrimitiveLibrary(rate=30.0, config=LibraryConfig(merge=merge))
        for s in segments:
            lib.observe(s)
        counts[merge] = lib.n_primitives
    assert counts[True] == 6
    assert counts[False] > 6


@pytest.mark.parametrize("rerecognise", [True, False])
def test_root_segments_are_re_recognised_when_a_primitive_forms(rerecognise):
    """An early repetition of A with a posture offset waits at the root, outside the cluster
    that forms A; the new primitive recognises it and takes it in."""
    rng = np.random.default_rng(0)
    lib = PrimitiveLibrary(
        n_features=K, rate=30.0, config=LibraryConfig(min_exemplars=3, rerecognise=rerecognise)
    )
    lib.observe(seg(0, rng, offset=0.09), label="A early")
    for _ in range(3):
        lib.observe(seg(2, rng), label="B")
    recs = [lib.observe(seg(0, rng), label="A") for _ in range(3)]
    formed = [r for r in recs if r.formed is not None]
    assert len(formed) == 1
    a = formed[0].formed
    root = [e.label for e in lib.nodes_[-1].exemplars]
    if rerecognise:
        assert formed[0].adopted == [0]  # observation 0, the early repetition
        assert root == []
        assert lib.nodes_[a].labels["A early"] == 1
        # and it is recognised as A now
        assert lib.recognise(lib.nodes_[a].exemplars[0].frames[:, :K]).primitive == a
    else:
        assert root == ["A early"]
        assert formed[0].adopted == []


def test_a_mixed_primitive_is_split():
    """A loose first primitive takes A and a variant A' (feature 3 raised too); once A' has
    shown itself apart from A, it splits off as a child and the parent keeps A."""
    rng = np.random.default_rng(0)
    lib = PrimitiveLibrary(n_features=K, rate=30.0, config=LibraryConfig(min_exemplars=3))

    def variant() -> np.ndarray:
        x = seg(0, rng)
        x[:, 3] += 0.5 * (1 - np.cos(np.pi * np.linspace(0, 1, T))) / 2
        return x

    for _ in range(3):
        lib.observe(seg(0, rng), label="A")
        lib.observe(seg(2, rng), label="B")
    a = next(p for p in lib.primitives if lib.nodes_[p].majority_label() == "A")
    for _ in range(8):
        lib.observe(variant(), label="A'")
        lib.observe(seg(0, rng), label="A")
    kinds = {lib.nodes_[p].majority_label(): p for p in lib.primitives}
    assert set(kinds) == {"A", "A'", "B"}
    for p in lib.primitives:
        lab = lib.nodes_[p].labels
        assert lab.most_common(1)[0][1] / sum(lab.values()) >= 0.9
    assert kinds["A"] == a


@pytest.mark.parametrize("recognition", ["distance", "likelihood"])
def test_a_broad_primitive_does_not_take_what_a_narrow_one_accepts(recognition):
    """A narrow primitive (4 repetitions of A) and a broad one (A at amplitudes 0.3-1.7 and
    postures -0.4..0.4): a repetition of A with a 0.15 posture offset is accepted by both.
    The broad model gives it the higher likelihood (the paper's rule picks it); the
    symmetrised distance also asks how well the segment's model explains the broad
    primitive's own segments, and picks the narrow one."""
    from hhmm_gym.primitives.tree import Node

    rng = np.random.default_rng(0)
    lib = PrimitiveLibrary(n_features=K, rate=30.0, config=LibraryConfig(recognition=recognition))
    groups = [
        [seg(0, rng) for _ in range(4)],
        [
            seg(0, rng, offset=o, amp=a)
            for o, a in zip(np.linspace(-0.4, 0.4, 8), rng.uniform(0.3, 1.7, 8), strict=True)
        ],
    ]
    for pid, segs in enumerate(groups):
        node = Node(pid, -1, formed_at=0)
        lib.nodes_[pid] = node
        lib.nodes_[-1].children.append(pid)
        lib._adopt(node, [lib._encode(lib._augment(x), i, None) for i, x in enumerate(segs)])
    got = []
    for _ in range(10):
        p, ll, acc = lib.recognise(seg(0, rng, offset=0.15))
        assert acc.all()
        got.append(p)
    assert got == ([0] * 10 if recognition == "distance" else [1] * 10)


def test_a_short_segment_is_recognised_without_its_own_model():
    """Fewer frames than a segment model has states: the distance rule cannot encode it, the
    likelihood rule decides (found by review: recognise() raised on 3-frame segments)."""
    lib = two_primitives(np.random.default_rng(0))
    x = seg(0, np.random.default_rng(5))[:3]
    p, _, acc = lib.recognise(x)
    assert acc.sum() >= 1
    assert p is None or acc[p]


def test_a_learner_saved_before_the_merge_rules_keeps_its_rules(tmp_path):
    """An older file has no recognition/merge/rerecognise fields: it goes on with the old rules."""
    import json

    from hhmm_gym.learner import IncrementalHHMMLearner

    lr = IncrementalHHMMLearner()
    for x in np.random.default_rng(0).normal(0, 0.1, (40, K)):
        lr.observe(x)
    path = lr.save(tmp_path / "new.npz")
    with np.load(path) as f:
        arrays = {k: f[k] for k in f.files}
    meta = json.loads(arrays["__meta__"].tobytes())
    text = json.dumps(meta)
    found = []

    def strip(node):
        if isinstance(node, dict):
            if node.get("class") == "hhmm_gym.primitives.config:LibraryConfig" or (
                "attrs" in node and "merge_accept" in node["attrs"]
            ):
                for k in ("recognition", "merge", "rerecognise"):
                    found.append(node["attrs"].pop(k, None) is not None)
            for v in node.values():
                strip(v)
        elif isinstance(node, list):
            for v in node:
                strip(v)

    strip(meta)
    assert found and all(found), text[:300]
    arrays["__meta__"] = np.frombuffer(json.dumps(meta).encode(), dtype=np.uint8)
    old = tmp_path / "old.npz"
    np.savez(old, **arrays)
    cfg = IncrementalHHMMLearner.load(old).library.config
    assert (cfg.recognition, cfg.merge, cfg.rerecognise) == ("likelihood", False, False)
    cfg = IncrementalHHMMLearner.load(path).library.config
    assert (cfg.recognition, cfg.merge, cfg.rerecognise) == ("distance", True, True)


def test_two_existing_primitives_of_one_movement_are_merged_and_ids_shift():
    """merge(): the younger primitive's segments go to the older one, ids above it shift down,
    the tree stays whole and recognition uses the new ids."""
    rng = np.random.default_rng(0)
    lib = PrimitiveLibrary(n_features=K, rate=30.0, config=LibraryConfig(min_exemplars=3, merge=False))
    for _ in range(3):
        lib.observe(seg(0, rng), label="A")
        lib.observe(seg(2, rng), label="B")
    found_again(lib, np.random.default_rng(1), offset=0.02)  # a second A primitive (merge off)
    for _ in range(3):
        lib.observe(seg(5, rng), label="C")  # and one more movement after it
    names = {p: lib.nodes_[p].majority_label() for p in lib.primitives}
    a1, a2 = sorted(p for p, n in names.items() if n == "A")
    c = next(p for p, n in names.items() if n == "C")
    assert c > a2
    n_a = len(lib.nodes_[a1].exemplars) + len(lib.nodes_[a2].exemplars)
    remap = lib.merge(a1, a2)
    assert remap[a2] == a1 and remap[c] == c - 1
    assert lib.primitives == list(range(len(names) - 1))
    assert lib.nodes_[a1].labels["A"] == sum(1 for _ in range(n_a))
    assert lib.nodes_[c - 1].majority_label() == "C"
    for p in lib.primitives:  # the tree is whole
        node = lib.nodes_[p]
        assert node.id == p and p in lib.nodes_[node.parent].children
    assert lib.recognise(seg(5, rng)).primitive == c - 1
    assert lib.recognise(seg(0, rng)).primitive == a1
    with pytest.raises(ValueError, match="cannot merge"):
        lib.merge(a1, 99)


def test_the_learner_follows_a_merge_of_two_primitives():
    """The upper HMM merges the two states and the segment records take the new ids."""
    from hhmm_gym.learner import IncrementalHHMMLearner

    lr = IncrementalHHMMLearner()
    lr.library = PrimitiveLibrary(n_features=K, rate=30.0, config=LibraryConfig(min_exemplars=3, merge=False))
    rng = np.random.default_rng(0)
    for _ in range(3):
        for j in (0, 2):
            lr.library.observe(seg(j, rng))
    for _ in range(3):
        lr.library.observe(seg(5, rng))
    M = lr.library.n_primitives
    while lr.upper.n_states < M:
        lr.upper.add_state()
    lr.upper.transmat_ = np.full((M, M), 1.0 / M)
    lr.upper.trained_[:] = True
    lr.upper.row_counts_[:] = 1
    lr.segments = [{"primitive": p, "formed": None} for p in range(M)]
    lr.tables = [{"sequence": list(range(M)), "trained": np.ones(M, bool), "transmat": np.eye(M)}]
    lr.library.merge(0, 1)
    lr._renumber(0, 1)
    assert lr.upper.n_states == M - 1
    np.testing.assert_allclose(lr.upper.transmat_.sum(axis=1), 1.0)
    assert lr.upper.transmat_[0, 0] > lr.upper.transmat_[0, 1]  # into 0 or 1 now both go to 0
    assert [s["primitive"] for s in lr.segments] == [0, 0] + list(range(1, M - 1))
    assert lr.tables[0]["ids"] == [0, 0] + list(range(1, M - 1))


@pytest.mark.parametrize("merge_existing", [True, False])
def test_primitives_that_grew_alike_are_merged_when_retrained(merge_existing):
    lib = two_primitives(np.random.default_rng(0), merge=False, merge_existing=merge_existing)
    found_again(lib, np.random.default_rng(1), offset=0.02)
    assert lib.n_primitives == 3
    del lib._descend  # from here on segments find their way as usual
    rng = np.random.default_rng(2)
    recs = [lib.observe(seg(0, rng, offset=0.01), label="A") for _ in range(12)]
    merged = [r.renumbered for r in recs if r.renumbered is not None]
    if merge_existing:
        assert len(merged) == 1 and lib.n_primitives == 2
        assert sorted(lib.nodes_[p].majority_label() for p in lib.primitives) == ["A", "B"]
    else:
        assert merged == [] and lib.n_primitives == 3


def test_a_stream_with_merges_of_existing_primitives_stays_consistent():
    """Markov script seed 1 with merge_existing: its second SL primitive is merged into the
    first while streaming; the upper HMM, the records, the tables and the events stay in step."""
    from hhmm_gym.learner import IncrementalHHMMLearner, LearnerConfig
    from hhmm_gym.motion.synthetic import markov_script

    lr = IncrementalHHMMLearner(LearnerConfig(library=LibraryConfig(merge_existing=True)))
    m = markov_script(300, seed=1)
    events = []
    for x, lab in zip(pose_features(m).values, m.labels, strict=True):
        events += lr.observe(x, m.label_names[lab])
    events += lr.flush()
    M = lr.library.n_primitives
    assert any(e.kind == "merged" for e in events)
    assert M == 12 and lr.upper.n_states == M
    assert lr.library.primitives == list(range(M))
    assert all(s["primitive"] is None or 0 <= s["primitive"] < M for s in lr.segments)
    for t in lr.tables:
        assert all(0 <= i < M for i in t.get("ids", range(len(t["trained"]))))
        assert all(0 <= i < M for i in t["sequence"])
    last = max(i for i, e in enumerate(events) if e.kind == "merged")
    for e in events[last:]:  # events carry the ids of their time: after the last merge, today's
        assert e.primitive is None or e.primitive < M
    # the records agree with the library: most SL segments are recognised as the one SL primitive
    sl = [p for p in lr.library.primitives if lr.library.nodes_[p].majority_label() == "SL"]
    assert len(sl) == 1


def _pose_seg(rng: np.random.Generator, hands: float = 0.0, joint: str = "lfemurrx") -> np.ndarray:
    """30 frames of the humanoid's 59 pose features: ``joint`` moves 0 to 1 rad (the left hip
    raises the thigh); ``hands`` offsets both hands' and the neck's angles (how one holds them)."""
    from hhmm_gym.motion.features import feature_names

    names = feature_names()
    x = rng.normal(0.0, 0.02, (T, len(names)))
    x[:, names.index(joint)] += (1 - np.cos(np.pi * np.linspace(0, 1, T))) / 2
    for n in ("lhandrx", "rhandrx", "lowerneckrx", "upperneckrx"):
        x[:, names.index(n)] += hands
    return x


@pytest.mark.parametrize("weight", [1.0, 0.25])
def test_down_weighted_extremities_let_another_persons_hand_posture_be_recognised(weight):
    """extremity_weight: a movement learned from one person is recognised in another who holds
    the hands and neck 0.35 rad differently only where those angles are down-weighted."""
    rng = np.random.default_rng(0)
    lib = PrimitiveLibrary(rate=30.0, config=LibraryConfig(min_exemplars=3, extremity_weight=weight))
    for _ in range(4):
        lib.observe(_pose_seg(rng), label="A")
        lib.observe(_pose_seg(rng, joint="rhumerusrx"), label="B")
    assert lib.n_primitives == 2
    a = lib.recognise(_pose_seg(rng)).primitive
    other = [lib.recognise(_pose_seg(rng, hands=0.35)).primitive for _ in range(4)]
    same = [lib.recognise(_pose_seg(rng)).primitive for _ in range(4)]
    assert a is not None and same == [a] * 4
    assert other == ([None] * 4 if weight == 1.0 else [a] * 4)


def test_extremity_weight_scales_the_model_columns_and_generation_keeps_the_units():
    from hhmm_gym.motion.features import feature_names

    names = feature_names()
    rng = np.random.default_rng(1)
    lib = PrimitiveLibrary(rate=30.0, config=LibraryConfig(min_exemplars=3, extremity_weight=0.5))
    segs = [_pose_seg(rng, hands=0.4) for _ in range(4)]
    for x in segs:
        lib.observe(x, label="A")
        lib.observe(_pose_seg(rng, joint="rhumerusrx"), label="B")
    z = lib.observation(segs[0])
    h, f = names.index("lhandrx"), names.index("lfemurrx")
    np.testing.assert_allclose(z[:, h], 0.5 * segs[0][:, h])
    np.testing.assert_allclose(z[:, f], segs[0][:, f])
    traj = lib.trajectory(lib.recognise(segs[0]).primitive)
    assert traj.shape[1] == len(names)
    # the generated path holds the hand where the person did (0.4 rad), not at the model's 0.2
    assert abs(float(np.mean(traj[:, h])) - 0.4) < 0.05
    assert float(np.ptp(traj[:, f])) > 0.7
    # frames that are not the humanoid's pose features are left as they are
    small = PrimitiveLibrary(n_features=K, rate=30.0, config=LibraryConfig(extremity_weight=0.5))
    x = seg(0, rng)
    np.testing.assert_array_equal(small.observation(x)[:, :K], x)
    with pytest.raises(ValueError, match="extremity_weight"):
        LibraryConfig(extremity_weight=0.0)


def test_a_learner_saved_before_extremity_weight_keeps_every_angle_alike(tmp_path):
    """Its exemplars were learned unweighted: loading must not scale them as it goes on."""
    import json

    from hhmm_gym.learner import IncrementalHHMMLearner, LearnerConfig

    lr = IncrementalHHMMLearner(LearnerConfig(library=LibraryConfig(extremity_weight=0.5)))
    for x in np.random.default_rng(0).normal(0, 0.1, (40, K)):
        lr.observe(x)
    path = lr.save(tmp_path / "new.npz")
    with np.load(path) as f:
        arrays = {k: f[k] for k in f.files}
    text = arrays["__meta__"].tobytes().decode()
    field = '"extremity_weight": {"__float__": "0.5"}, '
    assert text.count(field) == 1
    old = text.replace(field, "")
    arrays["__meta__"] = np.frombuffer(json.dumps(json.loads(old)).encode(), dtype=np.uint8)
    np.savez(tmp_path / "old.npz", **arrays)
    assert IncrementalHHMMLearner.load(tmp_path / "old.npz").library.config.extremity_weight == 1.0
    assert IncrementalHHMMLearner.load(path).library.config.extremity_weight == 0.5
