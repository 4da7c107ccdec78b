"""The synthetic demonstrator: protocol counts, labels, Markov statistics, physics sanity."""

from __future__ import annotations

from collections import Counter

import numpy as np
import pytest

from hhmm_gym.motion import humanoid, markov_script, paper_protocol
from hhmm_gym.motion.synthetic import (
    LABEL_NAMES,
    default_markov_chain,
    generate,
    markov_sequence,
    paper_protocol_sequence,
)


@pytest.fixture(scope="module")
def paper():
    return paper_protocol(seed=3)


def test_paper_protocol_counts_and_labels(paper) -> None:
    names = [paper.label_names[paper.labels[b]] for b in paper.boundaries]
    assert Counter(names) == {"AR": 12, "AL": 12, "BL": 10, "BR": 10, "SL": 14, "SR": 14, "idle": 3}
    # Labels are constant inside a segment and change exactly at boundaries.
    edges = np.append(paper.boundaries, paper.n_frames)
    for a, b in zip(edges[:-1], edges[1:], strict=True):
        assert np.all(paper.labels[a:b] == paper.labels[a])
    changes = np.flatnonzero(np.diff(paper.labels)) + 1
    assert set(changes) <= set(paper.boundaries)
    # Repetitions vary in duration (about +/-20%).
    ar = np.diff(edges)[[n == "AR" for n in names]] / paper.rate
    assert 0.8 * 1.2 - 0.05 <= ar.min() < ar.max() <= 1.2 * 1.2 + 0.05


def test_seed_reproduces_and_varies() -> None:
    a = paper_protocol(seed=1)
    np.testing.assert_array_equal(a.qpos, paper_protocol(seed=1).qpos)
    b = paper_protocol(seed=2)
    assert a.n_frames != b.n_frames or not np.allclose(a.qpos, b.qpos)


def test_joint_limits_and_planted_feet(paper) -> None:
    lo, hi = humanoid.hinge_ranges().T
    assert np.all(paper.qpos[:, 7:] >= lo - 1e-12) and np.all(paper.qpos[:, 7:] <= hi + 1e-12)
    # The body itself (no sensor noise) keeps both feet where they stood.
    paper = generate(paper_protocol_sequence(), np.random.default_rng(3), noise=0.0)
    feet = np.array(
        [
            humanoid.body_positions(q)[[humanoid.body_id("lfoot"), humanoid.body_id("rfoot")]]
            for q in paper.qpos[::5]
        ]
    )
    # Every pose stands on both feet; only the squat spreads them, by under 2 cm.
    assert np.ptp(feet, axis=0).max() < 0.025


def test_markov_frequencies_converge() -> None:
    P, names = default_markov_chain()
    seq = markov_sequence(P, names, 20000, np.random.default_rng(0))
    idx = np.array([names.index(s) for s in seq])
    counts = np.zeros_like(P)
    np.add.at(counts, (idx[:-1], idx[1:]), 1)
    emp = counts / counts.sum(1, keepdims=True)
    np.testing.assert_allclose(emp, P, atol=0.03)


def test_knee_raise_keeps_the_standing_foot_planted() -> None:
    m = generate(["idle", "KR", "KL", "KR", "KL"], np.random.default_rng(2), noise=0.0)
    lfoot = np.array([humanoid.body_positions(q)[humanoid.body_id("lfoot")] for q in m.qpos[::3]])
    rfoot = np.array([humanoid.body_positions(q)[humanoid.body_id("rfoot")] for q in m.qpos[::3]])
    assert np.ptp(lfoot, axis=0).max() < 0.01
    assert np.ptp(rfoot[:, 2]) > 0.2  # the right knee really comes up


def test_markov_script_follows_its_sequence() -> None:
    m = markov_script(n_primitives=40, seed=5)
    names = [m.label_names[m.labels[b]] for b in m.boundaries]
    assert names[0] == "idle" and len(names) >= 41
    P, chain = default_markov_chain()
    for a, b in zip(names[:-1], names[1:], strict=True):
        assert P[chain.index(a), chain.index(b)] > 0, (a, b)


def test_bad_scripts_are_refused() -> None:
    rng = np.random.default_rng(0)
    with pytest.raises(ValueError, match=r"sequence\[1\]: unknown primitive 'JUMP'"):
        generate(["AR", "JUMP"], rng)
    with pytest.raises(
        ValueError,
        match=r"sequence\[1\]: AR .* starts from 'neutral' but the previous primitive ended in "
        "'arms_forward'",
    ):
        generate(["AR", "AR"], rng)
    P = np.eye(len(LABEL_NAMES))
    with pytest.raises(ValueError, match="the chain allows AR -> AR"):
        markov_sequence(P, list(LABEL_NAMES), 5, rng)


def test_features_invert_to_the_same_pose() -> None:
    from hhmm_gym.motion import Motion, features_to_qpos, paper_protocol, pose_features

    m = paper_protocol(0).slice(0, 400)
    f = pose_features(m).values
    q = features_to_qpos(f, heading=0.7)
    np.testing.assert_allclose(pose_features(Motion(q, m.rate)).values, f, atol=1e-9)
    np.testing.assert_allclose(np.linalg.norm(q[:, 3:7], axis=1), 1.0)
