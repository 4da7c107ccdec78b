"""The tracking policy: SB3 training with checkpoints and resume, the pickle-free export, evaluation."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from agents import IncrementalHHMMLearner
from agents.tracker import (
    NumpyPolicy,
    TrackerConfig,
    ZeroPolicy,
    edit_distance,
    evaluate,
    recognised_sequence,
    train,
)
from hhmm_gym.generation import sequence_motion
from hhmm_gym.motion import markov_script, paper_protocol, pose_features

POLICY = Path(__file__).resolve().parents[1] / "policies" / "tracking_fixed"


@pytest.fixture(scope="module")
def learner():
    m = paper_protocol(0).slice(0, 1500)
    F = pose_features(m).values
    lr = IncrementalHHMMLearner()
    for t in range(len(F)):
        lr.observe(F[t], m.label_name(t))
    lr.flush()
    return lr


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

    from agents.tracker import make_env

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
    res = evaluate(pol, refs, pol.meta["root"], record=True)
    base = evaluate(ZeroPolicy(), refs, pol.meta["root"])
    for r in (res, base):
        assert np.isfinite(
            [r["mean_joint_error"], r["normalised_episode_length"], r["normalised_return"]]
        ).all()
    assert res["mean_joint_error"] < 0.1
    from agents.tracker_job import _video

    mp4 = _video(refs[0], res["executed"][0][:20], tmp_path / "e.mp4", size=96)
    assert mp4.stat().st_size > 1000
    assert json.loads((POLICY / "policy.json").read_text())["mujoco"]
