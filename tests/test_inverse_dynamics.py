"""Inverse dynamics under the feet's contact (``envs.inverse_dynamics``), ``TrackingEnv(dynamics=True)``."""

from __future__ import annotations

import numpy as np
import pytest

from envs import TrackingEnv
from envs.inverse_dynamics import reference_torques
from hhmm_gym.motion import Motion, markov_script
from tests.conftest import fall_only_env

REFLEX = (45.0, 8.0, 30.0, 3.0)
V3 = {"root": "free", "feedforward": True, "integrator": "implicitfast", "fall": "contact"}


@pytest.fixture(scope="module")
def short_motion():
    return markov_script(6, seed=2)  # ~7 s


@pytest.fixture(scope="module")
def env_model(short_motion):
    return fall_only_env(short_motion, **V3)


def test_standing_still_the_feet_carry_the_body_weight(env_model):
    env = env_model
    q = np.repeat(env.reference_qpos[:1], 20, axis=0)
    r = reference_torques(env.model, q, env.rate)
    weight = float(env.model.body_subtreemass[1]) * 9.81
    np.testing.assert_allclose(r.support, weight, rtol=1e-3)
    assert (r.residual < 1e-3 * weight).all() and (r.points >= 4).all()
    assert np.isfinite(r.joints).all() and r.joints.shape == (20, env.model.nv - 6)


def test_feet_that_hover_a_few_cm_still_stand(env_model):
    """A recording's feet hover above the floor; the simulated body stands on them all the same."""
    env = env_model
    q = np.repeat(env.reference_qpos[:1], 5, axis=0)
    q[:, 2] += 0.03
    r = reference_torques(env.model, q, env.rate)
    np.testing.assert_allclose(r.support, float(env.model.body_subtreemass[1]) * 9.81, rtol=1e-3)


def test_in_the_air_nothing_carries_the_root_and_the_residual_says_so(env_model):
    env = env_model
    q = np.repeat(env.reference_qpos[:1], 5, axis=0)
    q[:, 2] += 0.5  # half a metre above the floor: no foot down
    r = reference_torques(env.model, q, env.rate)
    weight = float(env.model.body_subtreemass[1]) * 9.81
    assert (r.points == 0).all() and (r.support == 0).all()
    np.testing.assert_allclose(r.residual, weight, rtol=1e-3)  # gravity, with nothing to hold it


def test_the_torques_and_the_floor_give_the_references_accelerations(short_motion):
    """Forward dynamics with the motors' torques and the contact forces solved for applied as
    generalised forces (contacts and actuators off): the reference's own accelerations, wherever
    the feet could carry it (residual ~0)."""
    import copy

    import mujoco

    from envs.inverse_dynamics import _velocities

    env = fall_only_env(markov_script(6, seed=3), **V3)
    q = env.reference_qpos
    r = reference_torques(env.model, q, env.rate)
    m = copy.deepcopy(env.model)
    off = mujoco.mjtDisableBit
    m.opt.disableflags |= int(off.mjDSBL_CONSTRAINT) | int(off.mjDSBL_ACTUATION)
    d = mujoco.MjData(m)
    vel, acc = _velocities(m, q, env.rate, 1.5)
    exact = np.flatnonzero(r.residual < 1e-3)  # N: the ridge on the forces leaves a little
    assert len(exact) > 0.5 * len(q)
    for t in exact[::7]:
        d.qpos[:], d.qvel[:] = q[t], vel[t]
        d.qfrc_applied[:] = r.contact[t]
        d.qfrc_applied[6:] += r.joints[t]
        mujoco.mj_forward(m, d)
        np.testing.assert_allclose(d.qacc, acc[t], atol=0.02)  # accelerations of up to 10 rad/s^2, m/s^2
        d.qfrc_applied[:6] = 0.0  # without the floor's share: gravity wins
        mujoco.mj_forward(m, d)
        assert np.abs(d.qacc - acc[t]).max() > 5.0


def test_the_floor_holds_sideways_only_as_far_as_friction_does(env_model):
    """A standing pose whose root is asked to accelerate sideways at 1 m/s^2: the feet's friction
    (0.7) gives it; a friction of 0.05 gives 0.49 m/s^2, and the residual says what is missing."""
    env = env_model
    T, a = 21, 1.0
    q = np.repeat(env.reference_qpos[:1], T, axis=0)
    q[:, 0] += 0.5 * a * (np.arange(T) / env.rate) ** 2
    mass = float(env.model.body_subtreemass[1])
    held = reference_torques(env.model, q, env.rate, smooth=0.0)
    assert (held.residual[5:-5] < 1e-2 * mass * a).all()
    slippery = reference_torques(env.model, q, env.rate, smooth=0.0, friction=0.05)
    np.testing.assert_allclose(slippery.residual[5:-5], mass * (a - 0.05 * 9.81), rtol=0.02)


def test_bad_references_are_refused(env_model):
    m = env_model.model
    with pytest.raises(ValueError, match="shape"):
        reference_torques(m, np.zeros((5, 10)), 30.0)
    q = np.repeat(env_model.reference_qpos[:1], 5, axis=0)
    q[2, 9] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        reference_torques(m, q, 30.0)
    with pytest.raises(ValueError, match="root='free'"):
        TrackingEnv.at_version("v3", references=[Motion(q[:1].repeat(10, 0), 30.0)], dynamics=True)


def _run(env) -> tuple[int, list[float], float]:
    """Zero offsets from the first frame until the episode ends: steps, global body error per step
    (m), the largest generalised force applied from outside."""
    env.reset(seed=0, options={"start": 0})
    steps, errs, applied = 0, [], 0.0
    while True:
        _, _, term, trunc, info = env.step(np.zeros(56, np.float32))
        steps += 1
        errs.append(info["body_error_global"])
        outside = max(np.abs(env.data.qfrc_applied).max(), np.abs(env.data.xfrc_applied).max())
        applied = max(applied, float(outside))
        if term or trunc:
            return steps, errs, applied


@pytest.mark.parametrize("seed", [2, 3, 4])
def test_the_motors_with_inverse_dynamics_track_closer_with_no_outside_force(seed):
    """PD + feedforward + reflex, root free, on short generated sequences: the same motors with the
    reference's inverse dynamics added stay nearer the reference (global body error over the frames
    both reach: 1.3-1.7 cm against 2.3-3.2 cm when measured) and no generalised force acts but theirs."""
    motion = markov_script(6, seed=seed)
    plain = _run(fall_only_env(motion, **V3, balance=REFLEX))
    with_id = _run(fall_only_env(motion, **V3, balance=REFLEX, dynamics=True))
    n = min(plain[0], with_id[0])
    assert n >= 60
    assert np.mean(with_id[1][:n]) < 0.75 * np.mean(plain[1][:n])
    assert with_id[2] == 0.0


def test_distill_and_evaluate_carry_the_dynamics_into_the_policy_and_the_planner(tmp_path, capsys):
    import json

    from agents.cli import main
    from agents.tracking import NumpyPolicy, TrackerConfig, env_settings

    out, ev = tmp_path / "distilled", tmp_path / "eval"
    argv = ["distill-tracker", "--learner", "policies/tracking_fixed/learner.npz", "--references", "1"]
    argv += ["--length", "3", "--rounds", "1", "--epochs", "3", "--samples", "4", "--horizon", "3"]
    assert main([*argv, "--dynamics", "--out", str(out)]) == 0
    pol = NumpyPolicy.load(out)
    assert pol.meta["config"]["dynamics"] is True and pol.meta["teacher"]["dynamics"] is True
    assert env_settings(pol.meta)["dynamics"] is True
    assert env_settings({"config": {}})["dynamics"] is False  # a policy saved before the option
    args = ["evaluate", str(out), "--sequences", "1", "--length", "3", "--whole", "--mpc", "--out", str(ev)]
    assert main(args) == 0
    report = json.loads((ev / "evaluation.json").read_text())
    assert report["dynamics"] is True and report["mpc"]["applied_force_max"] == 0.0
    assert "reflex_dynamics" not in report  # the student's own reflex run has them already
    with pytest.raises(ValueError, match="dynamics"):
        TrackerConfig(root="fixed", dynamics=True)
    assert main(["evaluate", str(out), "--dynamics", "--out", str(tmp_path / "e2")]) != 0
    assert "--dynamics applies to the planner" in capsys.readouterr().err
