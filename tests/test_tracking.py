"""The tracking policy: SB3 training with checkpoints and resume, the pickle-free export, evaluation."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from agents.commands.options import JobError
from agents.tracking import (
    NumpyPolicy,
    TrackerConfig,
    ZeroPolicy,
    edit_distance,
    env_settings,
    evaluate,
    export_checkpoint,
    recognised_sequence,
    train,
)
from hhmm_gym.generation import sequence_motion
from hhmm_gym.motion import markov_script
from hhmm_gym.runs import read_csv
from tests.conftest import watched

POLICY = Path(__file__).resolve().parents[1] / "policies" / "tracking_fixed"
FREE_POLICY = POLICY.parent / "tracking_free"


@pytest.fixture(scope="module")
def learner():
    return watched(0)


def test_edit_distance():
    assert edit_distance([1, 2, 3], [1, 2, 3]) == 0
    assert edit_distance([1, 3], [1, 2, 3]) == 1
    assert edit_distance([], [4, 4]) == 2


def test_generated_sequences_are_recognised_on_the_kinematic_motion(learner):
    from hhmm_gym.generation import sample_sequence

    rng = np.random.default_rng(0)
    hits = total = 0
    for start in learner.library.primitives:
        ids = sample_sequence(learner.upper, 8, rng, start=start)
        m = sequence_motion(learner.library, ids, 30.0)
        got = recognised_sequence(learner.library, m.qpos, m.rate)
        total += len(ids)
        hits += max(0, len(ids) - edit_distance(got, ids))
    assert total >= 16 and hits / total >= 0.8


def test_training_checkpoints_resume_and_export_match_sb3(tmp_path):
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

    from agents.tracking import make_env

    refs = [markov_script(4, seed=s) for s in range(2)]
    cfg = TrackerConfig(
        total_steps=256,
        n_envs=1,
        n_steps=128,
        batch_size=64,
        n_epochs=1,
        net=[32, 32],
        eval_every=128,
        eval_episodes=1,
        checkpoint_every=128,
        ent_coef=0.02,
    )
    train(cfg, refs, refs[:1], tmp_path, progress=False)
    ckpts = sorted((tmp_path / "checkpoints").glob("model_*_steps.zip"))
    assert ckpts and (tmp_path / "curve.csv").read_text().count("\n") >= 2
    pol = train(
        TrackerConfig(**{**cfg.to_dict(), "total_steps": 512}),
        refs,
        refs[:1],
        tmp_path,
        resume=True,
        progress=False,
    )
    assert pol.meta["steps"] == 512
    # the numpy export acts exactly like SB3's deterministic policy
    venv = VecNormalize.load(
        str(tmp_path / "checkpoints" / "model_vecnormalize_512_steps.pkl"),
        DummyVecEnv([make_env(refs, "fixed", 0)]),
    )
    venv.training = False
    model = PPO.load(str(tmp_path / "checkpoints" / "model_512_steps.zip"), device="cpu")
    obs = venv.reset()
    raw = venv.get_original_obs()
    sb3, _ = model.predict(obs, deterministic=True)
    ours = NumpyPolicy.load(tmp_path)(raw)
    np.testing.assert_allclose(ours, np.clip(sb3, -1, 1), atol=1e-5)
    venv.close()
    # any complete checkpoint exports to the same policy; the best evaluated one was kept in best/
    (tmp_path / "config.json").write_text(json.dumps(cfg.to_dict()))
    again = export_checkpoint(tmp_path, 512)
    np.testing.assert_allclose(again(raw), ours, atol=1e-6)
    rows = read_csv(tmp_path / "curve.csv")  # one format line and one header, though written by two runs
    assert (tmp_path / "curve.csv").read_text().count("# format: hhmm-gym/tracking-curve") == 1
    best = max(rows, key=lambda r: float(r["normalised_return"]))  # over both runs, not the resumed one
    best_steps = int(best["steps"])
    assert NumpyPolicy.load(tmp_path / "best").meta["steps"] == best_steps
    with pytest.raises(FileNotFoundError, match="no complete checkpoint"):
        export_checkpoint(tmp_path, 999)
    # the run folder holds the policy as SB3 saves it too: PPO.load, and fine-tuning from it
    from agents.tracking import load_sb3

    zipped = PPO.load(str(tmp_path / "sb3_model.zip"), device="cpu")
    assert zipped.num_timesteps == 512 and zipped.ent_coef == 0.02  # --set ent_coef reaches SB3
    model, vecnorm = load_sb3(tmp_path, DummyVecEnv([make_env(refs, "fixed", 0)]))
    obs = vecnorm.reset()
    sb3, _ = model.predict(obs, deterministic=True)
    np.testing.assert_allclose(
        ours_now := NumpyPolicy.load(tmp_path)(vecnorm.get_original_obs()), np.clip(sb3, -1, 1), atol=1e-5
    )
    assert ours_now.shape == (1, 56)
    vecnorm.training = True
    model.learn(128, reset_num_timesteps=False)
    assert model.num_timesteps == 640
    vecnorm.close()
    assert PPO.load(str(tmp_path / "best" / "sb3_model.zip"), device="cpu").num_timesteps == best_steps
    with pytest.raises(FileNotFoundError, match="sb3_model.zip"):
        load_sb3(tmp_path / "checkpoints")


def test_policy_files_are_validated(tmp_path):
    with pytest.raises(FileNotFoundError, match="train-tracker"):
        NumpyPolicy.load(tmp_path)
    (tmp_path / "policy.json").write_text("{not json")
    (tmp_path / "policy.npz").write_bytes(b"")
    with pytest.raises(ValueError, match="readable"):
        NumpyPolicy.load(tmp_path)


@pytest.mark.skipif(not (POLICY / "policy.npz").exists(), reason="no committed policy")
def test_the_committed_policy_evaluates(learner, tmp_path):
    pol = NumpyPolicy.load(POLICY)
    refs = [sequence_motion(learner.library, learner.library.primitives, 30.0)]
    settings = env_settings(pol.meta)  # the gains it was trained with
    res = evaluate(pol, refs, pol.meta["root"], record=True, **settings)
    base = evaluate(ZeroPolicy(), refs, pol.meta["root"], **settings)
    for r in (res, base):
        assert np.isfinite(
            [r["mean_joint_error"], r["normalised_episode_length"], r["normalised_return"]]
        ).all()
    assert res["mean_joint_error"] < 0.1
    from agents.commands.evaluate import _video

    two = [refs[0], refs[0]]  # every evaluated sequence goes into the video, one after the other
    exe = [res["executed"][0][:20], res["executed"][0][:12]]
    err = [res["step_errors"][0]["body_error_cm"][:19], res["step_errors"][0]["body_error_cm"][:11]]
    # the reference drawn is the one the env tracked: on the floor, within the joint ranges
    from envs import TrackingEnv

    tracked = res["tracked_references"][0]
    assert tracked.shape == refs[0].qpos.shape
    lo, hi = TrackingEnv.at_version("v0", references=refs).model.jnt_range[1:].T
    assert np.all(tracked[:, 7:] >= lo - 1e-9) and np.all(tracked[:, 7:] <= hi + 1e-9)
    mp4 = _video(two, exe, err, tmp_path / "e.mp4", size=96, tracked=[tracked, tracked])
    import imageio

    with imageio.get_reader(mp4) as rd:
        frames = [f for f in rd]
    assert len(frames) == 32 and frames[0].shape[1] == 2 * frames[0].shape[0]
    assert len(res["step_errors"][0]["looks_right"]) == len(res["executed"][0]) - 1
    meta = json.loads((POLICY / "policy.json").read_text())
    assert meta["mujoco"] and meta["stable_baselines3"]
    assert {"kp_scale", "action_filter", "balance"} <= set(meta["config"])  # the env settings it needs


def test_mocap_clips_cover_the_file(tmp_path):
    from agents.commands.train_tracker import amc_clips
    from hhmm_gym.motion import load_amc
    from hhmm_gym.motion.amc import default_data_dir

    path = default_data_dir() / "13_29.amc"
    whole = load_amc(path, rate=30.0, labels=False)
    clips = amc_clips([str(path)], 10.0)
    assert sum(c.n_frames for c in clips) == whole.n_frames
    assert all(5.0 <= c.duration < 15.0 for c in clips)
    np.testing.assert_array_equal(clips[1].qpos[0], whole.qpos[300])
    with pytest.raises(JobError, match="no such AMC file"):
        amc_clips([str(tmp_path / "missing.amc")], 10.0)


def test_the_balance_reflex_keeps_the_free_humanoid_up_longer(learner):
    from envs import TrackingEnv
    from hhmm_gym.generation import sample_sequence

    rng = np.random.default_rng(5)
    refs = [sequence_motion(learner.library, sample_sequence(learner.upper, 6, rng), 30.0) for _ in range(3)]
    up = {"termination": "joint"}  # staying up is the question here: episodes end on a fall (v0's rule)
    plain = evaluate(ZeroPolicy(), refs, "free", **up)["normalised_episode_length"]
    forward = evaluate(ZeroPolicy(), refs, "free", balance=[45.0, 8.0], **up)["normalised_episode_length"]
    both = evaluate(ZeroPolicy(), refs, "free", balance=[45.0, 8.0, 30.0, 3.0], **up)
    both = both["normalised_episode_length"]
    # the ankles hold the forward lean; without the hips' sideways reflex the body tips over sideways
    assert both > 1.5 * plain and both > forward
    for bad in [(1.0, float("nan")), (1.0, 2.0, 3.0)]:
        with pytest.raises(ValueError, match="balance"):
            TrackingEnv.at_version("v0", references=refs, root="free", balance=bad)


def test_the_balance_reflex_is_quiet_on_the_reference(learner):
    import mujoco

    from envs import TrackingEnv

    ref = sequence_motion(learner.library, learner.library.primitives, 30.0)
    env = TrackingEnv.at_version("v0", references=[ref], root="free", balance=(45.0, 0.0, 30.0, 0.0))
    for start in (0, 40, 90):  # the humanoid exactly in the reference's pose: no offset error
        env.reset(seed=0, options={"start": start})
        assert max(abs(v) for v in env._reflex()) < 1e-9
    env = TrackingEnv.at_version("v0", references=[ref], root="free", balance=(45.0, 8.0, 30.0, 3.0))
    env.reset(seed=0, options={"start": 40})  # its velocity against the reference's finite difference
    assert max(abs(v) for v in env._reflex()) < 0.1
    env.data.qpos[1] -= 0.02  # the body 2 cm forward (facing -y), feet and all: the ankles move too
    mujoco.mj_forward(env.model, env.data)
    assert max(abs(v) for v in env._reflex()) < 0.1


def test_train_tracker_and_evaluate_from_the_command_line(learner, tmp_path):
    from agents.cli import main
    from hhmm_gym.motion.amc import default_data_dir

    learner.save(tmp_path / "learn" / "learner.npz")
    out = tmp_path / "run"
    amc = default_data_dir() / "14_14.amc"
    args = ["train-tracker", "--learner", str(tmp_path / "learn"), "--root", "free"]
    args += ["--balance", "45", "8", "30", "3"]
    args += ["--steps", "256", "--envs", "1", "--eval-every", "128", "--amc", str(amc), "--out", str(out)]
    assert main(args) == 0
    cfg = json.loads((out / "config.json").read_text())
    assert cfg["balance"] == [45.0, 8.0, 30.0, 3.0] and cfg["amc"] == [str(amc)] and cfg["kp_scale"] == 4.0
    meta = NumpyPolicy.load(out).meta
    assert meta["config"]["balance"] == [45.0, 8.0, 30.0, 3.0]
    # the generated sequences it trained and validated on are recorded, and evaluation avoids them
    from agents.commands.train_tracker import references, seen_in_training

    train, held = meta["training_sequences"], meta["validation_sequences"]
    assert (
        len(train) == 8
        and len(held) == 4
        and all(len(s) == 8 and all(isinstance(i, int) for i in s) for s in train)
    )
    drawn = references(str(tmp_path / "learn"), 8, 8, 0, avoid=[])[0]  # 8 that differ
    assert train == [[int(m.labels[b]) for b in m.boundaries] for m in drawn]
    assert len({tuple(s) for s in train}) == 8
    assert seen_in_training(str(tmp_path / "learn"), [NumpyPolicy.load(out)], 8) == train + held
    assert NumpyPolicy.load(out / "best").meta["training_sequences"] == train  # the best checkpoint too
    # the run keeps its learner and names it relative to itself: it works once the learn run is gone
    assert meta["learner"] == "learner.npz" and (out / "learner.npz").is_file()
    assert NumpyPolicy.load(out / "best").meta["learner"] == "../learner.npz"
    import shutil

    shutil.rmtree(tmp_path / "learn")
    ev = tmp_path / "eval"
    assert main(["evaluate", str(out), "--sequences", "1", "--length", "3", "--out", str(ev)]) == 0
    report = json.loads((ev / "evaluation.json").read_text())
    assert not (out / "evaluation.json").exists()  # the policy's folder is not written
    assert set(report) >= {"policy", "pd_only", "reflex_only"} and report["balance"] == [45.0, 8.0, 30.0, 3.0]
    # the reflex, the same one the policy was trained with, is applied to it and to reflex_only only
    assert report["reflex_only"]["normalised_episode_length"] > report["pd_only"]["normalised_episode_length"]
    # --resume goes on with the run's own settings, whatever the command line leaves out
    assert main(["train-tracker", "--resume", "--out", str(out), "--set", "gamma=0.9"]) == 2
    assert main(["train-tracker", "--resume", "--out", str(out), "--steps", "2048"]) == 0
    again = json.loads((out / "config.json").read_text())
    own = [k for k in cfg if k not in ("total_steps", "written", "settings")]  # the header says which command
    assert {k: again[k] for k in own} == {k: cfg[k] for k in own}
    assert NumpyPolicy.load(out).meta["steps"] == 2048


@pytest.mark.skipif(not (FREE_POLICY / "policy.npz").exists(), reason="no committed free-root policy")
def test_the_committed_free_root_policy_does_better_than_its_reflex_alone(tmp_path):
    from agents.cli import main
    from agents.commands.train_tracker import primitive_ids, references, seen_in_training

    pol = NumpyPolicy.load(FREE_POLICY)
    settings = env_settings(pol.meta)
    assert pol.meta["root"] == "free" and settings["balance"]
    # the benchmark's held-out sequences: the main job's learner, sequences drawn with seed 1000,
    # none of them one the policy was trained or validated on
    assert main(["learn", "--no-video", "--out", str(tmp_path / "learn")]) == 0
    learn = str(tmp_path / "learn")
    seen = seen_in_training(learn, [pol], 8)
    refs, _ = references(learn, 8, 8, 1000, avoid=seen)
    assert not {tuple(primitive_ids(m)) for m in refs} & {tuple(s) for s in seen}
    res = evaluate(pol, refs, "free", **settings)
    reflex = evaluate(ZeroPolicy(), refs, "free", **settings)
    assert np.isfinite([res["mean_joint_error"], res["normalised_return"]]).all()
    # the residual helps: it stays up longer than its reflex alone and tracks better
    assert res["normalised_episode_length"] > reflex["normalised_episode_length"]
    assert res["normalised_return"] > reflex["normalised_return"]


def test_numpy_policy_works_with_sb3_evaluate_policy():
    import gymnasium as gym
    from stable_baselines3.common.evaluation import evaluate_policy
    from stable_baselines3.common.monitor import Monitor

    import envs  # noqa: F401

    policy = NumpyPolicy.load(POLICY)
    ref = markov_script(3, seed=0)
    env = Monitor(
        gym.make("hhmm_gym/Tracking-v1", references=[ref], root="fixed", **env_settings(policy.meta))
    )
    mean, std = evaluate_policy(policy, env, n_eval_episodes=2, deterministic=True)
    assert np.isfinite(mean) and mean > 0 and std >= 0
    obs, _ = env.reset(seed=0)
    action, state = policy.predict(obs[None], deterministic=True)
    assert action.shape == (1, 56) and state is None
    np.testing.assert_array_equal(action[0], policy(obs))
    with pytest.raises(ValueError, match="deterministic"):
        policy.predict(obs, deterministic=False)


def test_evaluate_leaves_the_policy_folder_untouched(tmp_path, monkeypatch):
    import shutil

    from agents.cli import main

    folder = tmp_path / "policies" / "tracking_fixed"
    shutil.copytree(POLICY, folder)
    before = {p.name: p.stat().st_mtime_ns for p in folder.iterdir()}
    monkeypatch.chdir(tmp_path)
    assert main(["evaluate", str(folder), "--sequences", "1", "--length", "3"]) == 0
    assert {p.name: p.stat().st_mtime_ns for p in folder.iterdir()} == before
    (run,) = (tmp_path / "runs").iterdir()
    assert run.name.startswith("eval-") and (run / "evaluation.json").is_file()


def test_set_takes_any_tracker_config_field():
    from agents.commands.options import JobError
    from agents.commands.settings import config_overrides

    got = config_overrides(
        TrackerConfig,
        ["net=128,64", "ent_coef=0.01", "tensorboard_log=runs/tb", "termination=joint", "gamma=0.99"],
    )
    assert got == {
        "net": [128, 64],
        "ent_coef": 0.01,
        "tensorboard_log": "runs/tb",
        "termination": "joint",
        "gamma": 0.99,
    }
    assert TrackerConfig(**got).net == [128, 64]
    for bad, msg in (
        ("nope=1", "TrackerConfig has no field 'nope'"),
        ("net=a,b", r"--set net: 'a' is not a number"),
        ("termination=x", "termination"),
        ("gamma", "NAME=VALUE"),
    ):
        with pytest.raises(JobError, match=msg):
            config_overrides(TrackerConfig, [bad])
    assert config_overrides(TrackerConfig, ["balance=none", "feedforward=false"]) == {
        "balance": None,
        "feedforward": False,
    }


@pytest.mark.skipif(not (POLICY / "sb3_model.zip").exists(), reason="no committed SB3 zip")
@pytest.mark.parametrize("folder", [POLICY, FREE_POLICY], ids=["fixed", "free"])
def test_the_committed_sb3_zip_loads_and_acts_as_the_numpy_policy(folder):
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import DummyVecEnv

    from agents.tracking import load_sb3, make_env

    assert PPO.load(str(folder / "sb3_model.zip"), device="cpu").policy is not None
    pol = NumpyPolicy.load(folder)
    refs = [markov_script(3, seed=0)]
    env = make_env(refs, pol.meta["root"], 0, **env_settings(pol.meta))
    model, vecnorm = load_sb3(folder, DummyVecEnv([env]))
    obs = vecnorm.reset()
    for _ in range(5):
        sb3, _ = model.predict(obs, deterministic=True)
        np.testing.assert_allclose(pol(vecnorm.get_original_obs()), np.clip(sb3, -1, 1), atol=1e-5)
        obs, *_ = vecnorm.step(sb3)
    vecnorm.close()


def test_an_export_without_an_sb3_zip_is_converted_and_fine_tunes(tmp_path):
    """to_sb3: a NumpyPolicy alone (no zip) becomes a PPO model with the same actions that learns on."""
    import shutil

    from stable_baselines3.common.vec_env import DummyVecEnv

    from agents.tracking import load_sb3, make_env, to_sb3

    for f in ("policy.json", "policy.npz"):
        shutil.copy(POLICY / f, tmp_path / f)
    pol = NumpyPolicy.load(tmp_path)
    to_sb3(pol, tmp_path)
    refs = [markov_script(3, seed=0)]
    venv = DummyVecEnv([make_env(refs, "fixed", 0, **env_settings(pol.meta))])
    model, vecnorm = load_sb3(tmp_path, venv)
    obs = vecnorm.reset()
    sb3, _ = model.predict(obs, deterministic=True)
    np.testing.assert_allclose(pol(vecnorm.get_original_obs()), np.clip(sb3, -1, 1), atol=1e-5)
    vecnorm.training = True
    model.n_steps = model.rollout_buffer.buffer_size = 64  # a short rollout, then one update
    model.rollout_buffer.reset()
    before = model.policy.action_net.weight.detach().clone()
    model.learn(64)
    assert not np.allclose(before.numpy(), model.policy.action_net.weight.detach().numpy())
    # the normaliser carries its training statistics on (64 more steps barely move them)
    np.testing.assert_allclose(vecnorm.obs_rms.mean, pol.obs_mean, atol=0.05 * np.sqrt(pol.obs_var).max())
    ratio = vecnorm.obs_rms.var / pol.obs_var
    assert 0.9 < ratio.min() and ratio.max() < 1.1
    vecnorm.close()


def test_a_run_saved_before_tracking_v1_resumes_and_exports_with_v0_rules():
    from agents.tracking import config_from_saved, make_env

    old = {"root": "fixed", "algo": "ppo", "kp_scale": 4.0, "action_filter": 0.7}  # no termination
    cfg = config_from_saved(old)
    assert cfg.termination == "joint" and cfg.reachable is False
    assert config_from_saved({**old, "termination": "pose"}).reachable is True
    refs = [markov_script(3, seed=0)]
    env = make_env(refs, "fixed", 0, termination=cfg.termination, reachable=cfg.reachable)()
    assert env.spec.id == "hhmm_gym/Tracking-v0" and env.spec.max_episode_steps is None
    assert env.unwrapped.termination == "joint" and not env.unwrapped.reachable
    new = make_env(refs, "fixed", 0)()
    assert new.spec.id == "hhmm_gym/Tracking-v1" and new.spec.max_episode_steps == 300
    # runs from before the motors' feedforward trained without it; new runs train on v2
    assert cfg.feedforward is False and config_from_saved({**old, "termination": "pose"}).feedforward is False
    assert TrackerConfig().feedforward is True
    ff = make_env(refs, "fixed", 0, feedforward=True)()
    # the feedforward with v0's fall rule and Euler steps (make_env's defaults) is Tracking-v2, and says so
    assert ff.spec.id == "hhmm_gym/Tracking-v2" and ff.unwrapped.feedforward
    assert ff.unwrapped.fall_rule.rule == "height"


def test_make_env_names_the_version_whose_physics_it_builds():
    from agents.tracking import make_env
    from envs.tracking import tracking_id

    refs = [markov_script(3, seed=0)]
    v3 = make_env(refs, "free", 0, feedforward=True, fall="contact", integrator="implicitfast")()
    assert v3.spec.id == "hhmm_gym/Tracking-v3" and v3.unwrapped.fall_rule.rule == "contact"
    # a mix no version has: the nearest id, with the settings over it
    mix = make_env(refs, "fixed", 0, feedforward=False, integrator="implicitfast")()
    assert mix.spec.id == "hhmm_gym/Tracking-v1" and mix.unwrapped.model.opt.integrator != 0
    assert tracking_id({}) == "hhmm_gym/Tracking-v3"
    assert tracking_id({"fall": "height", "integrator": "euler"}) == "hhmm_gym/Tracking-v2"
    v1 = {"feedforward": False, "fall": "height", "integrator": "euler"}
    assert tracking_id(v1) == "hhmm_gym/Tracking-v1"
    assert tracking_id({"feedforward": False}) is None


def test_policy_env_rebuilds_the_env_a_committed_policy_trained_in():
    """The id and every setting, the rules included (env_settings gives the physics only)."""
    from agents.tracking import NumpyPolicy, policy_env

    fixed_id, fixed = policy_env(NumpyPolicy.load(POLICY).meta)
    assert fixed_id == "hhmm_gym/Tracking-v2"  # trained under v2's Euler steps and fall rule
    assert fixed["root"] == "fixed" and fixed["fall"] == "height" and fixed["integrator"] == "euler"
    assert (
        fixed["action_filter"] == 0.7 and fixed["termination"] == "pose" and fixed["max_pose_error"] == 0.05
    )
    student_id, student = policy_env(NumpyPolicy.load(POLICY.parent / "tracking_distilled_dynamics").meta)
    # distilled in whole sequences (distill.tracking_env): no step limit, only a fall ends an episode
    assert student_id == "hhmm_gym/Tracking-v0" and student["termination"] == "fall"
    assert student["root"] == "free" and student["fall"] == "contact" and student["dynamics"] is True
    assert student["integrator"] == "implicitfast" and student["feedforward"] is True
    import gymnasium as gym

    env = gym.make(student_id, references=[markov_script(3, seed=0)], **student).unwrapped
    assert env.fall_rule.rule == "contact" and env.dynamics and env.root == "free"


def test_training_sequences_differ_from_each_other_and_from_validation(learner, tmp_path):
    from agents.commands.train_tracker import primitive_ids, training_sets

    learner.save(tmp_path / "learner.npz")
    train, held = training_sets(str(tmp_path / "learner.npz"), 8, 8, 0)
    ids = [tuple(primitive_ids(m)) for m in train]
    assert len(set(ids)) == len(ids) == 8  # plain draws from this nearly deterministic upper HMM repeat
    assert not set(ids) & {tuple(primitive_ids(m)) for m in held}


def test_the_perturbed_spread_is_the_plain_figure_without_noise_and_refuses_a_planner():
    from agents.tracking import NumpyPolicy, SamplingMPC, env_settings, evaluate, perturbed, perturbed_spread

    pol = NumpyPolicy.load(POLICY)
    refs = [markov_script(3, seed=0)]
    settings = env_settings(pol.meta)
    plain = evaluate(pol, refs, "fixed", **settings)
    spread = perturbed_spread(pol, refs, "fixed", 2, scale=0.0, **settings)
    assert spread["repeats"] == 2 and spread["scale"] == 0.0
    for key in ("normalised_episode_length", "looks_right_of_sequence", "body_error_global_cm", "falls"):
        assert spread[key]["runs"] == [float(plain[key])] * 2, key
    noisy = perturbed_spread(pol, refs, "fixed", 2, scale=0.05, **settings)["body_error_global_cm"]["runs"]
    assert noisy[0] != noisy[1] and all(v != plain["body_error_global_cm"] for v in noisy)  # seeds differ
    a = perturbed(pol, 5.0, 3)(np.zeros(len(pol.obs_mean), np.float32))
    assert a.dtype == np.float32 and a.shape == (56,) and np.abs(a).max() == 1.0  # clipped to the space
    with pytest.raises(TypeError, match="not a planner"):
        perturbed(SamplingMPC(), 1e-6, 0)
    with pytest.raises(ValueError, match="scale must be"):
        perturbed(pol, -1.0, 0)
