"""Hand-written numerics against the dependency that does the same (issue 32).

Each function here either calls the library now (and is checked against the
formula it replaced) or keeps its own code for a reason its docstring gives
(and is checked against the library, the oracle).
"""

from __future__ import annotations

import itertools
import math

import mujoco
import numpy as np
import pytest
from scipy.spatial.transform import Rotation
from sklearn.cluster import kmeans_plusplus as sklearn_kmeans_plusplus

from envs.tracking_errors import quat_angle
from hhmm_gym.hmm.gaussian import kmeans, kmeans_plusplus
from hhmm_gym.motion.features import quat_to_matrix
from hhmm_gym.motion.ik import _kabsch


def _unit_quats(rng: np.random.Generator, n: int) -> np.ndarray:
    q = rng.normal(size=(n, 4))
    return q / np.linalg.norm(q, axis=1, keepdims=True)


# ----------------------------------------------------------------- k-means++ (kept; sklearn oracle)
def _d2_law(X: np.ndarray) -> dict[tuple[int, int], float]:
    """Exact probability of each ordered pair of first two k-means++ centres (D^2 sampling)."""
    T = len(X)
    d2 = ((X[:, None] - X[None]) ** 2).sum(-1)
    return {(i, j): d2[i, j] / d2[i].sum() / T for i in range(T) for j in range(T) if i != j}


def _pair_counts(draw, X: np.ndarray, n: int) -> np.ndarray:
    """How often each ordered pair of first two centres came out in ``n`` draws, ``_d2_law`` order."""
    keys = list(_d2_law(X))
    counts = dict.fromkeys(keys, 0)
    for s in range(n):
        centres, idx = draw(s)
        np.testing.assert_array_equal(centres, X[idx])  # centres are data points
        counts[(int(idx[0]), int(idx[1]))] += 1
    return np.array([counts[k] for k in keys])


def test_kmeans_plusplus_draws_the_same_law_of_centres_as_sklearn():
    # Five points in the plane, k = 2: 20 ordered pairs with exactly known
    # probabilities. Ours (a Generator per draw) and sklearn's plain k-means++
    # (n_local_trials=1, an int seed per draw) both sample them 2000 times:
    # each passes a chi-square test against the exact law (p > 1e-3; measured
    # 0.09 and 0.60) and they lie within 0.12 total variation of each other
    # (measured 0.08; sampling noise ~0.06). sklearn's default, greedy
    # k-means++, fails the same test (p 2e-15, TV 0.21 from ours): the test can tell.
    from scipy.stats import chisquare

    X = np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 2.0], [3.0, 1.0], [0.5, 0.4]])
    exact = np.array(list(_d2_law(X).values()))
    n = 2000
    ours = _pair_counts(lambda s: kmeans_plusplus(X, 2, np.random.default_rng(s)), X, n)
    plain = _pair_counts(lambda s: sklearn_kmeans_plusplus(X, 2, random_state=s, n_local_trials=1), X, n)
    assert chisquare(ours, exact * n).pvalue > 1e-3
    assert chisquare(plain, exact * n).pvalue > 1e-3
    assert 0.5 * np.abs(ours - plain).sum() / n < 0.12
    greedy = _pair_counts(lambda s: sklearn_kmeans_plusplus(X, 2, random_state=s), X, 500)
    assert chisquare(greedy, exact * 500).pvalue < 1e-10
    assert 0.5 * np.abs(ours / n - greedy / 500).sum() > 0.15


def _inertia(X: np.ndarray, centres: np.ndarray) -> float:
    return float(((X[:, None] - centres[None]) ** 2).sum(-1).min(1).sum())


def test_kmeans_plusplus_and_kmeans_find_the_clusters_as_often_as_sklearn():
    # Five well-separated Gaussian blobs in 10-D, 60 points each, k = 5.
    # Seeding: the fraction of 500 seeds whose centres fall one in each blob,
    # ours against sklearn's plain k-means++ (measured 0.866 and 0.860;
    # binomial noise of the difference ~0.022), within 0.07; sklearn's greedy
    # default does better (1.0), so the test tells the two variants apart.
    # After Lloyd iterations (ours; sklearn's KMeans from its own plain
    # seeding, at most 30 iterations): the same best inertia, reached as often
    # over 100 seeds (measured 0.92 and 0.91; noise ~0.04) within 0.12. Mean
    # inertias are no test here: one missed blob costs 5x, so their noise is ~8%.
    from sklearn.cluster import KMeans

    rng = np.random.default_rng(0)
    X = np.concatenate([rng.normal(size=(60, 10)) * 0.5 + 4 * rng.normal(size=10) for _ in range(5)])
    blob = np.repeat(np.arange(5), 60)

    def covers(idx: np.ndarray) -> bool:
        return len(set(blob[idx])) == 5

    n = 500
    ours = np.mean([covers(kmeans_plusplus(X, 5, np.random.default_rng(s))[1]) for s in range(n)])
    plain = [sklearn_kmeans_plusplus(X, 5, random_state=s, n_local_trials=1) for s in range(n)]
    theirs = np.mean([covers(idx) for _, idx in plain])
    assert abs(ours - theirs) < 0.07
    greedy = np.mean([covers(sklearn_kmeans_plusplus(X, 5, random_state=s)[1]) for s in range(100)])
    assert greedy > theirs + 0.08

    lloyd = np.array([_inertia(X, kmeans(X, 5, np.random.default_rng(s))[0]) for s in range(100)])
    sk = np.array(
        [KMeans(5, init=c, n_init=1, max_iter=30, algorithm="lloyd").fit(X).inertia_ for c, _ in plain[:100]]
    )
    assert lloyd.min() == pytest.approx(sk.min(), rel=1e-9)
    best = lloyd.min()
    assert abs(np.mean(lloyd < 1.01 * best) - np.mean(sk < 1.01 * best)) < 0.12


def test_kmeans_plusplus_draws_from_the_callers_generator_which_sklearn_cannot():
    # The reason it is kept: a run is reproducible from one Generator, which
    # the seeding advances like any other draw; sklearn refuses a Generator.
    X = np.random.default_rng(1).normal(size=(50, 3))
    a, b = np.random.default_rng(7), np.random.default_rng(7)
    c1, i1 = kmeans_plusplus(X, 4, a)
    c2, i2 = kmeans_plusplus(X, 4, b)
    np.testing.assert_array_equal(i1, i2)
    assert a.random() == b.random()  # the same stream afterwards
    fresh = np.random.default_rng(7).bit_generator.state["state"]["state"]
    assert a.bit_generator.state["state"]["state"] != fresh  # the caller's Generator was drawn from
    with pytest.raises(ValueError):
        sklearn_kmeans_plusplus(X, 4, random_state=np.random.default_rng(7))


def test_kmeans_plusplus_on_fewer_distinct_frames_than_clusters():
    X = np.ones((5, 2))
    centres, idx = kmeans_plusplus(X, 3, np.random.default_rng(0))
    np.testing.assert_array_equal(centres, np.ones((3, 2)))
    assert ((idx >= 0) & (idx < 5)).all()


# ---------------------------------------------------- quat_to_matrix (kept; mju_quat2Mat oracle)
def test_quat_to_matrix_matches_mujoco_quat2mat():
    rng = np.random.default_rng(0)
    q = _unit_quats(rng, 5000)
    q[0], q[1] = [1.0, 0.0, 0.0, 0.0], [-1.0, 0.0, 0.0, 0.0]
    ref = np.empty((len(q), 9))
    for i, x in enumerate(q):
        mujoco.mju_quat2Mat(ref[i], x)
    np.testing.assert_allclose(quat_to_matrix(q), ref.reshape(-1, 3, 3), rtol=0, atol=1e-12)
    # it normalises first; mju_quat2Mat wants unit quaternions
    np.testing.assert_allclose(quat_to_matrix(3.7 * q), ref.reshape(-1, 3, 3), rtol=0, atol=1e-12)


def test_root_tilt_with_the_offset_matrix_made_once_is_bitwise_what_it_was():
    from hhmm_gym.motion.features import root_tilt
    from hhmm_gym.motion.humanoid import ROOT_OFFSET_QUAT

    q = _unit_quats(np.random.default_rng(2), 500)
    for batch in (q, q[:1], q[7:8]):
        R = quat_to_matrix(batch) @ quat_to_matrix(ROOT_OFFSET_QUAT[None])[0].T  # as it was computed
        roll, pitch = root_tilt(batch)
        np.testing.assert_array_equal(pitch, np.arcsin(np.clip(-R[:, 2, 0], -1.0, 1.0)))
        np.testing.assert_array_equal(roll, np.arctan2(R[:, 2, 1], R[:, 2, 2]))


# ------------------------------------------------- quat_angle (now mju_subQuat; old formula checked)
def _old_quat_angle(a: np.ndarray, b: np.ndarray) -> float:
    """The formula quat_angle used before it called MuJoCo."""
    c = abs(float(np.dot(a, b))) / max(float(np.linalg.norm(a) * np.linalg.norm(b)), 1e-12)
    return 2.0 * float(np.arccos(min(c, 1.0)))


def test_quat_angle_is_mujocos_subquat_and_agrees_with_the_old_formula():
    rng = np.random.default_rng(0)
    A, B = _unit_quats(rng, 20000), _unit_quats(rng, 20000)
    r = np.empty(3)
    for a, b in zip(A, B, strict=True):
        ang = quat_angle(a, b)
        mujoco.mju_subQuat(r, a, b)
        assert ang == pytest.approx(float(np.linalg.norm(r)), abs=1e-12)
        v = np.empty(3)
        d = np.empty(4)
        mujoco.mju_mulQuat(d, np.array([b[0], -b[1], -b[2], -b[3]]), a)
        mujoco.mju_quat2Vel(v, d, 1.0)
        assert ang == pytest.approx(float(np.linalg.norm(v)), abs=1e-12)
        assert 0.0 <= ang <= math.pi
        assert ang == pytest.approx(_old_quat_angle(a, b), abs=1e-12)
    # the rotation is the same for q and -q, and the length does not matter
    a, b = A[0], B[0]
    assert quat_angle(-a, b) == pytest.approx(quat_angle(a, b), abs=1e-12)
    assert quat_angle(2.5 * a, 0.3 * b) == pytest.approx(quat_angle(a, b), abs=1e-12)
    assert quat_angle(a, a) == 0.0 and quat_angle(a, -a) == 0.0


def test_quat_angle_is_exact_at_small_angles_where_the_old_formula_was_not():
    # b = a rotated by a known angle: MuJoCo recovers it to 1e-15; the arccos
    # formula agrees to 1e-12 above 1e-3 rad and only to ~6e-8 rad below.
    rng = np.random.default_rng(1)
    A = _unit_quats(rng, 3000)
    axis = rng.normal(size=(3000, 3))
    axis /= np.linalg.norm(axis, axis=1, keepdims=True)
    theta = 10 ** rng.uniform(-9, 0, 3000)
    for a, u, th in zip(A, axis, theta, strict=True):
        b = np.empty(4)
        mujoco.mju_mulQuat(b, a, np.r_[math.cos(th / 2), math.sin(th / 2) * u])
        assert quat_angle(b, a) == pytest.approx(th, abs=1e-15)
        assert _old_quat_angle(b, a) == pytest.approx(th, abs=1e-12 if th > 1e-3 else 1e-7)


def test_quat_angle_takes_qpos_slices_and_lists():
    qpos = np.zeros(63)
    qpos[3:7] = [math.cos(0.25), math.sin(0.25), 0.0, 0.0]
    assert quat_angle(qpos[3:7], [1.0, 0.0, 0.0, 0.0]) == pytest.approx(0.5, abs=1e-15)
    qs = np.zeros((4, 2))  # a non-contiguous column
    qs[:, 0] = [1.0, 0.0, 0.0, 0.0]
    assert quat_angle(qs[:, 0], qpos[3:7]) == pytest.approx(0.5, abs=1e-15)


# ------------------------------------------------------ Kabsch (kept; Rotation.align_vectors oracle)
def _scipy_rigid(a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    ca, cb = a.mean(0), b.mean(0)
    R = Rotation.align_vectors(b - cb, a - ca)[0].as_matrix()
    return R, cb - R @ ca


@pytest.mark.parametrize("n", [3, 4, 10, 41])
def test_kabsch_gives_scipys_align_vectors_rotation_and_translation(n):
    # marker-like point sets (20 cm spread, 5 mm noise), any rotation and offset
    rng = np.random.default_rng(n)
    for _ in range(300):
        a = 0.2 * rng.normal(size=(n, 3))
        R0 = Rotation.random(rng=rng).as_matrix()
        b = a @ R0.T + rng.normal(size=3) + rng.normal(scale=0.005, size=(n, 3))
        R, t = _kabsch(a, b)
        R2, t2 = _scipy_rigid(a, b)
        np.testing.assert_allclose(R, R2, rtol=0, atol=1e-12)
        np.testing.assert_allclose(t, t2, rtol=0, atol=1e-12)
        assert np.linalg.det(R) == pytest.approx(1.0, abs=1e-12)


def test_kabsch_returns_a_rotation_for_mirrored_points_as_scipy_does():
    rng = np.random.default_rng(3)
    for _ in range(100):
        a = rng.normal(size=(6, 3))
        b = a * np.array([1.0, 1.0, -1.0])  # the mirror image: no rotation fits it exactly
        R, t = _kabsch(a, b)
        R2, t2 = _scipy_rigid(a, b)
        assert np.linalg.det(R) == pytest.approx(1.0, abs=1e-12)
        np.testing.assert_allclose(R, R2, rtol=0, atol=1e-12)
        np.testing.assert_allclose(t, t2, rtol=0, atol=1e-12)


def test_kabsch_recovers_an_exact_rigid_motion():
    rng = np.random.default_rng(4)
    for a in (rng.normal(size=(4, 3)), np.array(list(itertools.product([0.0, 0.1], repeat=3)))):
        R0 = Rotation.random(rng=rng).as_matrix()
        t0 = rng.normal(size=3)
        R, t = _kabsch(a, a @ R0.T + t0)
        np.testing.assert_allclose(R, R0, atol=1e-12)
        np.testing.assert_allclose(t, t0, atol=1e-12)
