"""The model-predictive tracker (``agents.tracking.mpc``) and its distillation into an SB3 policy."""

from __future__ import annotations

import json

import numpy as np
import pytest

import envs  # noqa: F401  (registers the ids)
from agents.tracking import MPCConfig, SamplingMPC, ZeroPolicy, evaluate
from agents.tracking.distill import DistillConfig, distill
from envs import TrackingEnv
from hhmm_gym.motion import Motion, markov_script
from tests.conftest import fall_only_env

REFLEX = (45.0, 8.0, 30.0, 3.0)
V3 = {"root": "free", "feedforward": True, "integrator": "implicitfast", "fall": "contact", "balance": REFLEX}
LEARNER = "policies/tracking_fixed/learner.npz"  # committed with the fixed-root policy


@pytest.fixture(scope="module")
def short_motion():
    return markov_script(6, seed=2)  # ~7 s


@pytest.fixture(scope="module")
def still(short_motion):
    q = np.repeat(short_motion.qpos[:1], 300, axis=0)  # 10 s standing
    return Motion(q, short_motion.rate, "still", np.zeros(len(q), int), ["still"])


@pytest.mark.parametrize("dynamics", [False, True])
def test_the_planning_model_predicts_what_the_env_does(short_motion, dynamics):
    """The zero plan rolled out on the planning model against the env stepped with zero actions
    (with ``dynamics`` the motors' inverse-dynamics torques, and the springs they hold against)."""
    gaps = {}
    for substeps in (17, 4):
        env = fall_only_env(short_motion, **V3, dynamics=dynamics)
        env.reset(seed=0, options={"start": 0})
        mpc = SamplingMPC(MPCConfig(substeps=substeps, horizon=10, dynamics=dynamics)).bind(env)
        cost, poses = mpc.rollout(np.zeros((2, 10, 56)))
        assert cost[0] == cost[1] and np.isfinite(cost).all()
        executed = []
        for _ in range(10):
            env.step(np.zeros(56, np.float32))
            executed.append(env.data.qpos.copy())
        executed = np.array(executed)
        gaps[substeps] = (
            np.linalg.norm(poses[0, :, :3] - executed[:, :3], axis=1).max(),
            np.abs(poses[0, :, 7:] - executed[:, 7:]).mean(axis=1).max(),
        )
    assert gaps[17][0] < 0.01 and gaps[17][1] < 0.01  # the env's own step: within 1 cm and 0.01 rad
    if dynamics:  # the planner's motors carry the reference's torques as the env's do: without them it errs
        env = fall_only_env(short_motion, **V3, dynamics=True)
        env.reset(seed=0, options={"start": 0})
        mpc = SamplingMPC(MPCConfig(substeps=17, horizon=10, dynamics=True)).bind(env)
        _, poses = mpc.rollout(np.zeros((2, 10, 56)))
        env.frame_torque = lambda t: np.zeros(56)  # the planner (only) forgets them
        _, blind = mpc.rollout(np.zeros((2, 10, 56)))
        del env.frame_torque
        executed = []
        for _ in range(10):
            env.step(np.zeros(56, np.float32))
            executed.append(env.data.qpos.copy())
        gap = np.abs(poses[0, :, 7:] - np.array(executed)[:, 7:]).mean()
        assert gap < 0.5 * np.abs(blind[0, :, 7:] - np.array(executed)[:, 7:]).mean()
    assert gaps[4][0] < 0.03 and gaps[4][1] < 0.03  # a quarter of the steps, the same integrator


def test_the_tilt_targets_are_the_references_frame_by_frame(short_motion):
    """The planner's pelvis and torso up axes at each frame are the reference's at that frame."""
    import mujoco

    env = fall_only_env(short_motion, **V3)
    env.reset(seed=0, options={"start": 0})
    mpc = SamplingMPC(MPCConfig(samples=2, horizon=2)).bind(env)
    d, chest = mujoco.MjData(env.model), env.model.body("thorax").id
    q = env.reference_qpos
    for t in (0, len(q) // 2, len(q) - 1):
        d.qpos[:] = q[t]
        mujoco.mj_kinematics(env.model, d)
        np.testing.assert_array_equal(mpc.ref_up[t, 0], d.xmat[1].reshape(3, 3)[:, 1])
        np.testing.assert_array_equal(mpc.ref_up[t, 1], d.xmat[chest].reshape(3, 3)[:, 1])
    assert np.ptp(mpc.ref_up[:, 1], axis=0).max() > 0.01  # the torso's axis moves with the motion


def test_bind_refuses_an_env_it_cannot_plan_for(short_motion):
    for wrong, says in (
        ({"root": "fixed"}, "root='free'"),
        ({"integrator": "euler"}, "integrator='implicitfast'"),
        ({"balance": None}, "balance="),
        ({"feedforward": False}, "feedforward=True"),
        ({"dynamics": True}, "dynamics=False"),  # the planner must model the motors the env has
    ):
        env = TrackingEnv.at_version("v0", references=[short_motion], **{**V3, **wrong})
        with pytest.raises(ValueError, match=says):
            SamplingMPC().bind(env)
    with pytest.raises(RuntimeError, match="bind"):
        SamplingMPC()(None)
    with pytest.raises(ValueError, match="samples"):
        MPCConfig(samples=1)
    with pytest.raises(ValueError, match="w_effort"):
        MPCConfig(w_effort=float("nan"))


def test_the_controller_keeps_a_standing_humanoid_up_for_10_s_under_a_push(still):
    """A 30 N push forward on the chest for 0.2 s at 2 s; PD + feedforward alone falls standing still."""
    cfg = MPCConfig(samples=16, horizon=8, substeps=8, w_effort=0.1)
    out = {}
    for name in ("pd", "mpc"):
        env = fall_only_env(still, **{**V3, "balance": None if name == "pd" else REFLEX})
        policy = ZeroPolicy() if name == "pd" else SamplingMPC(cfg).bind(env)
        obs, _ = env.reset(seed=0, options={"start": 0})
        if name == "mpc":
            policy.reset()
        chest, steps, applied = env.model.body("thorax").id, 0, 0.0
        while True:
            env.data.xfrc_applied[chest, :3] = [0.0, 30.0, 0.0] if 60 <= steps < 66 else 0.0
            act = policy(obs)
            applied = max(applied, float(np.abs(env.data.qfrc_applied).max()))
            obs, _, term, trunc, info = env.step(act)
            steps += 1
            if term or trunc:
                break
        out[name] = (term, steps, info)
    term, steps, info = out["pd"]
    assert term and info["fell"] and steps < 290
    term, steps, info = out["mpc"]
    assert not term and steps == 296 and not info["fell"] and info["torso_tilt"] < 0.2
    assert applied == 0.0  # no generalised force but the motors'


def test_evaluate_runs_the_controller_with_no_outside_force(short_motion):
    cfg = MPCConfig(samples=8, horizon=6, substeps=4, w_effort=0.1)
    res = evaluate(
        SamplingMPC(cfg),
        [short_motion],
        "free",
        termination="fall",
        **{k: v for k, v in V3.items() if k != "root"},
    )
    assert res["applied_force_max"] == 0.0 and res["episodes"] == 1
    assert 0.0 < res["normalised_episode_length"] <= 1.0 and np.isfinite(res["body_error_global_cm"])


def test_the_distilled_policy_matches_the_teacher_on_its_training_states(short_motion):
    mpc = MPCConfig(samples=6, horizon=4, substeps=4, w_effort=0.1)
    model, vecnorm, history = distill([short_motion], mpc, DistillConfig(rounds=2, epochs=60, seed=0))
    assert [h["round"] for h in history] == [0, 1] and history[1]["samples"] > history[0]["samples"]
    assert history[0]["beta"] == 1.0 and history[1]["beta"] == 0.5
    # the student's actions on the gathered states: well within the labels' own spread
    last = history[-1]
    assert last["loss"] < 0.25 * last["label_variance"] and last["label_variance"] > 0


def test_distill_tracker_writes_an_sb3_policy_that_evaluate_and_ppo_load_open(tmp_path):
    from stable_baselines3 import PPO

    from agents.cli import main
    from agents.tracking import NumpyPolicy, load_sb3

    out = tmp_path / "distilled"
    argv = ["distill-tracker", "--learner", LEARNER, "--references", "1", "--length", "3", "--rounds", "1"]
    assert main([*argv, "--epochs", "3", "--samples", "4", "--horizon", "3", "--out", str(out)]) == 0
    pol = NumpyPolicy.load(out)
    cfg = pol.meta["config"]
    assert cfg["integrator"] == "implicitfast" and cfg["fall"] == "contact" and cfg["root"] == "free"
    assert pol.meta["teacher"]["kind"] == "SamplingMPC" and pol.meta["teacher"]["samples"] == 4
    report = json.loads((out / "distill.json").read_text())
    assert len(report["rounds"]) == 1 and report["rounds"][0]["samples"] > 0
    model = PPO.load(str(out / "sb3_model.zip"), device="cpu")
    env = TrackingEnv.at_version("v0", references=[markov_script(3, seed=0)], **V3)
    obs, _ = env.reset(seed=0, options={"start": 0})
    sb3, vecnorm = load_sb3(out, None)
    assert sb3.observation_space.shape == model.observation_space.shape
    norm = np.clip((obs - pol.obs_mean) / np.sqrt(pol.obs_var + pol.epsilon), -pol.clip_obs, pol.clip_obs)
    act, _ = model.predict(norm.astype(np.float32), deterministic=True)
    np.testing.assert_allclose(act, np.clip(pol(obs), -1, 1), atol=1e-5)
    ev = tmp_path / "eval"
    args = ["evaluate", str(out), "--sequences", "1", "--length", "3", "--whole", "--repeats", "2"]
    assert main([*args, "--out", str(ev)]) == 0
    report = json.loads((ev / "evaluation.json").read_text())
    assert report["integrator"] == "implicitfast" and report["fall"] == "contact" and "frozen_pose" in report
    spread = report["policy"]["perturbed"]  # the student's figures over 2 runs with 1e-6 action noise
    assert spread["repeats"] == 2 and len(spread["normalised_episode_length"]["runs"]) == 2
    lo, hi = spread["normalised_episode_length"]["min"], spread["normalised_episode_length"]["max"]
    assert 0 < lo <= hi <= 1
