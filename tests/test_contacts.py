"""Foot contacts (hhmm_gym.motion.contacts.pin_feet): feet on the floor held still, legs only."""

from __future__ import annotations

import numpy as np
import pytest

from hhmm_gym.evaluation.motion import foot_sliding, jerk, limit_violations
from hhmm_gym.motion import features_to_qpos
from hhmm_gym.motion.contacts import (
    LEG_JOINTS,
    blend_corrections,
    foot_stance,
    pin_feet,
    reachable_anchor,
    stance_intervals,
)
from hhmm_gym.motion.humanoid import NQ, foot_tracks, hinge_index, hinge_ranges, sole_height

RATE = 30.0
LEGS = [7 + hinge_index(n) for leg in LEG_JOINTS for n in leg]
MAY_CHANGE = [0, 1, *LEGS]  # root x, y and the twelve leg hinges
FIXED = [i for i in range(NQ) if i not in MAY_CHANGE]


def standing(knee: float = 0.3) -> np.ndarray:
    """A standing pose, knees a little bent, the soles on z = 0."""
    f = np.zeros((1, 59))
    f[0, 56] = 1.0
    q = features_to_qpos(f)[0]
    for side in "lr":
        q[7 + hinge_index(f"{side}tibiarx")] = knee
        q[7 + hinge_index(f"{side}femurrx")] = -knee / 2
        q[7 + hinge_index(f"{side}footrx")] = knee / 2
    q[2] -= sole_height(q)
    return q


def spreading(T: int = 30, angle: float = 0.15) -> np.ndarray:
    """Both feet on the floor while the hips abduct by ``angle`` over ``T`` frames: the feet slide apart."""
    Q = np.repeat(standing()[None], T, axis=0)
    a = np.linspace(0.0, angle, T)
    Q[:, 7 + hinge_index("lfemurrz")] += a
    Q[:, 7 + hinge_index("rfemurrz")] -= a
    for t in range(T):
        Q[t, 2] -= sole_height(Q[t])  # the soles stay on the floor
    return Q


@pytest.fixture(scope="module")
def spread():
    Q = spreading()
    return Q, pin_feet(Q, RATE)


def test_two_feet_moving_apart_are_held_by_the_legs(spread):
    Q, P = spread
    before, after = foot_sliding(Q, RATE), foot_sliding(P, RATE)
    assert before["cm_per_s"] > 8.0 and before["stance_fraction"] == 1.0
    assert after["cm_per_s"] < 0.3  # from about 11 cm/s
    assert after["stance_fraction"] == 1.0  # no foot lifted off the floor
    # the soles are where they were in height: nothing lifted, nothing sunk
    np.testing.assert_allclose(foot_tracks(P)[1], foot_tracks(Q)[1], atol=1e-3)
    # only the root's floor-plane position and the leg hinges changed, the legs did
    np.testing.assert_array_equal(P[:, FIXED], Q[:, FIXED])
    assert np.abs(P[:, LEGS] - Q[:, LEGS]).max() > 0.05


def test_the_fix_respects_joint_limits_and_does_not_jump(spread):
    Q, P = spread
    lo, hi = hinge_ranges().T
    assert np.all(P[:, 7:] >= lo - 1e-12) and np.all(P[:, 7:] <= hi + 1e-12)
    assert limit_violations(P[:, 7:])["fraction"] <= limit_violations(Q[:, 7:])["fraction"]
    assert np.abs(np.diff(P[:, LEGS], axis=0)).max() < 0.05  # rad per frame: no jump
    assert jerk(P, RATE, smooth=2.0) < 20.0  # rad/s^3; CMU motion has 30-60


def test_an_input_outside_the_joint_limits_gets_no_further_out():
    Q = spreading()
    kl, kr = 7 + hinge_index("lfootrz"), 7 + hinge_index("rfootrz")
    Q[:, kl] = hinge_ranges()[kl - 7, 1] + 0.03  # both ankles past the limit the IK pushes them towards
    Q[:, kr] = hinge_ranges()[kr - 7, 0] - 0.03
    for t in range(len(Q)):
        Q[t, 2] -= sole_height(Q[t])
    P = pin_feet(Q, RATE)
    assert foot_sliding(P, RATE)["cm_per_s"] < 0.3
    assert np.all(P[:, kl] <= Q[:, kl]) and np.all(P[:, kr] >= Q[:, kr])
    assert (P[:, kl] < Q[:, kl] - 1e-3).any()  # moved back in where the feet asked for it
    before, after = limit_violations(Q[:, 7:]), limit_violations(P[:, 7:])
    assert after["fraction"] <= before["fraction"] and after["max_excess"] <= before["max_excess"]


def test_feet_moving_together_are_held_by_the_root_alone():
    Q = np.repeat(standing()[None], 40, axis=0)
    Q[:, 0] = np.linspace(0.0, 0.3, 40)  # the whole body skates along x
    assert foot_sliding(Q, RATE)["cm_per_s"] > 20.0
    P = pin_feet(Q, RATE)
    assert foot_sliding(P, RATE)["cm_per_s"] < 1e-6
    np.testing.assert_array_equal(P[:, 2:], Q[:, 2:])  # the legs untouched
    np.testing.assert_allclose(P[:, 0], 0.0, atol=1e-12)


def test_a_motion_with_no_foot_down_is_returned_unchanged():
    Q = spreading()
    Q[:, 2] += 1.0  # a metre up in the air
    P = pin_feet(Q, RATE, max_floor=0.1)
    np.testing.assert_array_equal(P, Q)
    assert P is not Q
    # standing still on the floor: nothing to fix either
    S = np.repeat(standing()[None], 20, axis=0)
    np.testing.assert_array_equal(pin_feet(S, RATE), S)


def test_stance_is_the_metrics_stance(spread):
    Q, _ = spread
    Q = Q.copy()
    Q[10:20, 2] += 0.1  # a hop
    pos, low = foot_tracks(Q)
    down = foot_stance(pos, low, RATE)
    assert down.mean() == pytest.approx(foot_sliding(Q, RATE)["stance_fraction"])
    assert not down[10:20].any() and down[:10].all() and down[20:].all()
    assert stance_intervals(down[:, 0]) == [(0, 10), (20, 30)]
    assert not foot_stance(pos, low, RATE, max_speed=0.05).any()  # the feet slide at about 0.11 m/s
    np.testing.assert_array_equal(foot_stance(pos, low, RATE, max_speed=0.5), down)


def test_corrections_are_carried_smoothly_between_stance_intervals():
    T = 60
    down = np.zeros(T, dtype=bool)
    down[10:20] = down[26:40] = True
    corr = np.zeros((T, 2))
    corr[10:20] = np.c_[np.linspace(0.02, 0.05, 10), np.full(10, -0.03)]
    corr[26:40] = np.c_[np.full(14, -0.01), np.linspace(0.0, 0.02, 14)]
    out = blend_corrections(corr, down, blend=4)
    np.testing.assert_array_equal(out[down], corr[down])
    assert np.all(out[45:] == 0.0) and np.all(out[:5] == 0.0)
    # no jump: steps across the interval ends are no larger than those inside plus a smooth fade's
    assert np.abs(np.diff(out, axis=0)).max() < 0.02
    with pytest.raises(ValueError, match="shape"):
        blend_corrections(corr[:, 0], down, blend=4)


def test_anchor_is_pulled_into_the_legs_reach():
    hips = np.array([[0.0, 0.0], [0.2, 0.0]])
    radii = np.array([0.15, 0.15])
    np.testing.assert_allclose(reachable_anchor(np.array([0.1, 0.0]), hips, radii), [0.1, 0.0])
    a = reachable_anchor(np.array([0.1, 0.3]), hips, radii)  # the mean is out of reach: the nearest point in
    assert np.all(np.linalg.norm(a - hips, axis=1) <= radii + 1e-6)
    np.testing.assert_allclose(a, [0.1, np.sqrt(0.15**2 - 0.1**2)], atol=1e-5)


@pytest.mark.parametrize("shape", [(63,), (10, 62), (2, 10, 63)])
def test_wrong_shapes_raise(shape):
    with pytest.raises(ValueError, match="shape"):
        pin_feet(np.zeros(shape), RATE)


def test_bad_values_raise():
    Q = spreading(5)
    Q[2, 9] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        pin_feet(Q, RATE)
    with pytest.raises(ValueError, match="rate"):
        pin_feet(spreading(5), 0.0)
    with pytest.raises(ValueError, match="iters"):
        pin_feet(spreading(5), RATE, iters=0)
