"""Tracking-v3: its integrator, its fall rule (``envs.falls``), whole sequences, the do-nothing baseline."""

from __future__ import annotations

import warnings

import gymnasium as gym
import mujoco
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env as gym_check_env
from stable_baselines3.common.env_checker import check_env as sb3_check_env

import envs  # noqa: F401  (registers the ids)
from agents.tracking import ZeroPolicy, evaluate, frozen_pose
from envs import TrackingEnv
from envs.falls import FallRule
from hhmm_gym.motion import Motion, markov_script
from tests.conftest import fall_only_env

FOLD = ("lowerbackrx", "upperbackrx", "thoraxrx")


@pytest.fixture(scope="module")
def short_motion():
    return markov_script(6, seed=2)  # ~7 s


@pytest.fixture(scope="module")
def still(short_motion):
    q = np.repeat(short_motion.qpos[:1], 120, axis=0)
    return Motion(q, short_motion.rate, "still", np.zeros(len(q), int), ["still"])


def _folded(env: TrackingEnv, radians: float) -> np.ndarray:
    """The env's current pose bent forward at the spine: ``radians`` at each of the three spine pitches."""
    q = env.data.qpos.copy()
    for n in FOLD:
        q[env.model.jnt_qposadr[env.model.joint(n).id]] += radians
    return q


def test_v3_is_v2_with_the_contact_fall_rule_and_passes_both_checkers(short_motion):
    env = gym.make("hhmm_gym/Tracking-v3", source="motion", motion=short_motion, root="free")
    u = env.unwrapped
    assert u.fall_rule.rule == "contact" and u.feedforward and u.termination == "pose"
    assert (
        u.integrator == "implicitfast" and u.model.opt.integrator == mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    )
    assert env.spec.max_episode_steps == 300
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        gym_check_env(u, skip_render_check=True)
        sb3_check_env(u, warn=False)
    assert gym.make(
        "hhmm_gym/Tracking-v2", source="motion", motion=short_motion
    ).unwrapped.fall_rule.rule == ("height")


def test_a_torso_folded_over_is_a_fall_under_v3_and_not_under_the_height_rule(still):
    """The fold the height rule let go on: pelvis up, the spine bent 0.45 rad at each of three joints."""
    outcome = {}
    for fall in ("height", "contact"):
        env = fall_only_env(still, root="free", fall=fall, feedforward=True)
        env.reset(seed=0, options={"start": 0})
        env.data.qpos[:] = _folded(env, 0.45)
        mujoco.mj_forward(env.model, env.data)
        _, _, term, _, info = env.step(np.zeros(56, np.float32))
        outcome[fall] = (term, info)
    term, info = outcome["height"]
    assert not term and not info["fell"] and info["fall_reason"] == ""
    assert info["torso_tilt"] > 1.0  # the same fold: measured, but no fall
    term, info = outcome["contact"]
    assert term and info["fell"] and info["fall_reason"] == "torso"


def test_a_body_on_the_floor_is_a_fall_and_feet_on_it_are_not(still):
    env = TrackingEnv.at_version("v0", references=[still], root="free", fall="contact")
    env.reset(seed=0, options={"start": 0})
    rule = FallRule(env.model, "contact")
    up = rule.torso_up(env.data)
    for _ in range(10):  # stand: the feet settle on the floor
        mujoco.mj_step(env.model, env.data)
    assert env.data.ncon > 0 and rule.floor_contact(env.data) is None
    assert rule.check(env.data, float(env.data.qpos[2]), up) == ("", pytest.approx(0.0, abs=0.05))
    # lying on its back, 15 cm above the floor: the height rule fires first against a standing reference;
    # against a reference lying as low, the contact does
    d = mujoco.MjData(env.model)
    d.qpos[:] = env.data.qpos
    d.qpos[2] = 0.12
    d.qpos[3:7] = [np.cos(np.pi / 4), np.sin(np.pi / 4), 0.0, 0.0]  # 90 degrees about x
    mujoco.mj_forward(env.model, d)
    assert rule.check(d, 0.9, up)[0] == "height"
    reason = rule.check(d, 0.12, rule.torso_up(d))[0]
    assert reason.startswith("contact:") and reason.split(":")[1] not in ("lfoot", "rfoot", "ltoes", "rtoes")


def test_the_reference_itself_never_falls_by_the_rule(short_motion):
    env = TrackingEnv.at_version("v0", source="motion", motion=short_motion, root="free", fall="contact")
    env.reset(seed=0, options={"start": 0})
    q = env.reference_qpos
    assert all(env.pose_fall(q[t], t) == "" for t in range(len(q)))
    # ... while the reference's first pose folded 0.45 rad at each spine pitch is one
    folded = q[0].copy()
    for n in FOLD:
        folded[env.model.jnt_qposadr[env.model.joint(n).id]] += 0.45
    assert env.pose_fall(folded, 0) == "torso"


def test_whole_sequence_episodes_end_only_on_a_fall(short_motion):
    # root fixed: it cannot fall, so "fall" runs the whole reference even with the PD targets 0.3 rad off
    env = TrackingEnv.at_version("v0", source="motion", motion=short_motion, root="fixed", termination="fall")
    env.reset(seed=0, options={"start": 0})
    steps, done = 0, False
    while not done:
        _, _, term, trunc, info = env.step(np.full(56, 1.0, np.float32))
        steps += 1
        done = term or trunc
    assert not term and trunc and steps == env.last_frame and info["termination_error"] > 0.05


def test_evaluate_reports_the_fraction_reached_the_falls_and_no_outside_force(still, short_motion):
    res = evaluate(ZeroPolicy(), [short_motion], "free", termination="fall", fall="contact")
    reason = res["fall_reasons"][0]
    assert res["falls"] == 1 and (reason in ("height", "torso") or reason.startswith("contact:"))
    assert res["normalised_episode_length"] < 1.0
    # one episode: frames right of the sequence = frames right of those reached x the fraction reached
    assert res["looks_right_of_sequence"] == pytest.approx(
        res["looks_right"] * res["normalised_episode_length"]
    )
    assert res["applied_force_max"] == 0.0 and res["fall"] == "contact"


def test_the_frozen_first_pose_baseline(still, short_motion):
    res = frozen_pose([still], "free", termination="pose", fall="contact")
    assert res["normalised_episode_length"] == 1.0 and res["looks_right_of_sequence"] == 1.0
    assert res["body_error_global_cm"] == pytest.approx(0.0, abs=1e-9) and res["falls"] == 0
    moving = frozen_pose([short_motion], "free", termination="pose", fall="contact")
    assert 0.0 < moving["normalised_episode_length"] < 1.0 and moving["terminated"] == 1
    # the errors are the env's own, of the held pose against each frame
    env = TrackingEnv.at_version(
        "v0", references=[short_motion], root="free", termination="pose", reachable=True
    )
    env.reset(seed=0, options={"start": 0})
    q = env.reference_qpos
    errs = [env.pose_errors(q[0], t)["termination_error"] for t in range(1, env.last_frame + 1)]
    first_off = next(i for i, e in enumerate(errs) if e > 0.05) + 1
    assert moving["normalised_episode_length"] == pytest.approx(first_off / env.last_frame)
    whole = frozen_pose([short_motion], "free", termination="fall", fall="height")
    assert whole["normalised_episode_length"] == 1.0 and whole["looks_right_of_sequence"] < 1.0


def test_bad_fall_settings_are_refused(short_motion):
    with pytest.raises(ValueError, match="fall must be"):
        TrackingEnv.at_version("v0", source="motion", motion=short_motion, fall="sideways")
    with pytest.raises(ValueError, match="max_torso_tilt"):
        TrackingEnv.at_version("v0", source="motion", motion=short_motion, max_torso_tilt=0.0)
    with pytest.raises(TypeError, match="max_torso_tilt"):
        TrackingEnv.at_version("v0", source="motion", motion=short_motion, max_torso_tilt="0.5")
    with pytest.raises(ValueError, match="termination must be"):
        TrackingEnv.at_version("v0", source="motion", motion=short_motion, termination="never")


def test_under_euler_steps_the_spine_motors_chatter_and_implicitfast_holds_a_still_pose(still):
    """Root fixed, PD + feedforward, a standing pose held still: under v2's Euler steps every spine
    motor sits at its torque limit and the spine's joint speeds swing; with v3's integrator none does."""
    out = {}
    for integrator in ("euler", "implicitfast"):
        env = fall_only_env(still, root="fixed", feedforward=True, integrator=integrator)
        env.reset(seed=0, options={"start": 0})
        m = env.model
        spine = [
            m.actuator(f"{j}{a}").id for j in ("lowerback", "upperback", "thorax") for a in ("rx", "ry", "rz")
        ]
        saturated, speeds = 0.0, []
        for _ in range(60):
            _, _, _, _, info = env.step(np.zeros(56, np.float32))
            force = np.abs(env.data.actuator_force[spine])
            saturated += np.mean(force >= 0.99 * m.actuator_forcerange[spine, 1]) / 60
            speeds.append(env.data.qvel[6:][env._hinge[spine]].copy())
        out[integrator] = (saturated, float(np.std(speeds, axis=0).max()), info["body_error"])
    saturated, swing, _ = out["euler"]
    assert saturated > 0.8 and swing > 1.0
    saturated, swing, error = out["implicitfast"]
    assert saturated == 0.0 and swing < 0.1 and error < 0.005
    with pytest.raises(ValueError, match="integrator"):
        TrackingEnv.at_version("v0", references=[still], integrator="rk4")
