"""The synthetic demonstrator: protocol counts, labels, Markov statistics, physics sanity."""

from __future__ import annotations

from collections import Counter

import numpy as np
import pytest

from hhmm_gym.motion import humanoid, markov_script, paper_protocol
from hhmm_gym.motion.synthetic import (
    BALANCE_AHEAD,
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


def test_the_demonstrator_keeps_its_centre_of_mass_over_its_feet() -> None:
    import mujoco

    from hhmm_gym.motion.synthetic import _pose_vector, _Poser

    sequence = ["idle", "AR", "AL", "BL", "BR", "SL", "SR", "SAR", "SAL", "TL", "TR", "idle"]
    body = generate(sequence, np.random.default_rng(4), noise=0.0)  # the body, without sensor noise
    margin = humanoid.support_margin(body.qpos)
    assert margin.shape == (body.n_frames,)
    assert margin.min() > 0.03  # >= 3 cm inside the feet in every frame, squat and bow included
    # the CoM sits BALANCE_AHEAD in front of the ankles (where no joint limit stops the lean)
    m = humanoid.model()
    d = mujoco.MjData(m)
    feet = [humanoid.body_id("lfoot"), humanoid.body_id("rfoot")]
    ahead = []
    for q in body.qpos[::7]:
        d.qpos[:] = q
        mujoco.mj_kinematics(m, d)
        mujoco.mj_comPos(m, d)
        ahead.append(d.xpos[feet, 1].mean() - d.subtree_com[1, 1])  # facing -y
    assert np.median(np.abs(np.array(ahead) - BALANCE_AHEAD)) < 0.002
    # the squat posed without the lean: its weight comes within 2 cm of the heels
    poser = _Poser()
    a, b = _pose_vector("neutral"), _pose_vector("squat")
    squat = [a + s * (b - a) for s in np.linspace(0.0, 1.0, 11)]
    assert humanoid.support_margin(np.array([poser.qpos(h) for h in squat])).min() < 0.02
    assert humanoid.support_margin(np.array([poser.balanced(h)[0] for h in squat])).min() > 0.03


def test_support_margin_is_negative_outside_the_feet() -> None:
    from hhmm_gym.motion.synthetic import _pose_vector, _Poser

    poser = _Poser()
    h = _pose_vector("neutral")
    standing = poser.balanced(h)[0]
    assert humanoid.support_margin(standing).shape == ()
    assert float(humanoid.support_margin(standing)) > 0.03
    for lean in (0.4, -0.4):  # the legs tilted 0.4 rad over the planted feet: forward, then back
        tilted = h.copy()
        tilted[poser.hips] += lean
        tilted[poser.ankles] -= lean
        assert float(humanoid.support_margin(poser.qpos(tilted))) < -0.05


def test_the_bow_leans_at_the_hips_with_the_legs_as_posed() -> None:
    import mujoco

    from hhmm_gym.motion.synthetic import KEY_POSES, PELVIS_PITCH, _pose_vector, _Poser

    poser = _Poser()
    m = humanoid.model()
    d = mujoco.MjData(m)
    bodies = [humanoid.body_id(n) for n in ("lfemur", "ltibia", "lfoot", "rfemur", "rtibia", "rfoot")]

    def legs(posture):
        d.qpos[:] = poser.qpos(posture)
        mujoco.mj_kinematics(m, d)
        return d.xmat[bodies].copy(), d.xmat[1].reshape(3, 3)[:, 1].copy()  # pelvis up axis

    upright, up0 = legs(_pose_vector("neutral"))
    bowed, up1 = legs(_pose_vector("bowed"))
    # the legs hardly move in a bow (the model's hip pitch axes are 0.04 rad off the world's x axis)
    np.testing.assert_allclose(bowed, upright, atol=0.05)
    tilt = float(np.arccos(np.clip(up0 @ up1, -1, 1)))
    assert tilt == pytest.approx(KEY_POSES["bowed"][PELVIS_PITCH], abs=1e-6)
    assert up1[1] < up0[1]  # forward is -y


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
