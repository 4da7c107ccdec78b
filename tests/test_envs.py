"""The Gymnasium environments, checked by Gymnasium's and SB3's own checkers and used for real."""

from __future__ import annotations

import functools
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env as gym_check_env
from stable_baselines3.common.env_checker import check_env as sb3_check_env

import envs  # noqa: F401  (registers the ids)
from envs import DemoStreamEnv, TrackingEnv
from hhmm_gym.motion import markov_script, paper_protocol, pose_features


@pytest.fixture(scope="module")
def short_motion():
    return markov_script(6, seed=2)  # ~7 s


@pytest.mark.parametrize(
    "kwargs",
    [{}, {"script": "markov", "n_primitives": 5, "seed": 3}, {"horizon": 5}],
)
def test_demo_stream_passes_both_checkers(kwargs):
    env = DemoStreamEnv(**kwargs)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        gym_check_env(env, skip_render_check=True)
        sb3_check_env(env, warn=False)


@pytest.mark.parametrize(
    "root, termination, feedforward, dynamics",
    [
        ("fixed", "joint", False, False),
        ("free", "joint", False, False),
        ("fixed", "pose", False, False),
        ("free", "pose", True, False),
        ("free", "fall", True, True),
    ],
)
def test_tracking_passes_both_checkers(root, termination, feedforward, dynamics, short_motion):
    env = TrackingEnv.at_version(
        "v0",
        source="motion",
        motion=short_motion,
        root=root,
        termination=termination,
        feedforward=feedforward,
        dynamics=dynamics,
    )
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        gym_check_env(env, skip_render_check=True)
        sb3_check_env(env, warn=False)


def test_demo_stream_rewards_predictions_and_ends_by_truncation():
    m = paper_protocol(0).slice(0, 120)
    env = gym.make("hhmm_gym/DemoStream-v0", source="motion", motion=m, horizon=2)
    F = pose_features(m).values
    obs, info = env.reset(seed=0)
    np.testing.assert_allclose(obs, F[0])
    assert info["frame"] == 0 and info["label"] == "idle" and info["boundary"]
    steps, done = 0, False
    while not done:
        t = info["frame"]
        obs, r, term, trunc, info = env.step(F[t + 2])  # a perfect prediction
        assert r == pytest.approx(0.0) and info["copy_reward"] <= 0.0
        assert not term
        done = trunc
        steps += 1
    assert steps == 118 and info["frame"] == 118
    env.reset()
    _, r, *_ = env.step(F[0])  # copying the current frame: the baseline
    assert r == pytest.approx(-np.mean((F[0] - F[2]) ** 2))
    assert env.unwrapped.metadata["render_fps"] == 30.0


def test_make_by_module_path_and_vector_envs(short_motion):
    env = gym.make("envs:hhmm_gym/Tracking-v0", source="motion", motion=short_motion, root="fixed")
    assert env.action_space.shape == (56,) and env.action_space.dtype == np.float32
    vec = gym.make_vec("hhmm_gym/DemoStream-v0", num_envs=2, vectorization_mode="sync")
    obs, _ = vec.reset(seed=1)
    obs, r, term, trunc, _ = vec.step(obs)
    assert obs.shape == (2, 59) and r.shape == (2,)
    vec.close()


def test_subprocess_vec_env_and_a_short_ppo_run(short_motion, tmp_path):
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import SubprocVecEnv

    make = functools.partial(
        gym.make, "envs:hhmm_gym/Tracking-v0", source="motion", motion=short_motion, root="fixed"
    )
    vec = SubprocVecEnv([make, make], start_method="forkserver")
    try:
        model = PPO("MlpPolicy", vec, n_steps=32, batch_size=32, n_epochs=1, seed=0, device="cpu")
        model.learn(64)
        obs = vec.reset()
        action, _ = model.predict(obs, deterministic=True)
        assert action.shape == (2, 56) and np.isfinite(action).all()
    finally:
        vec.close()


def test_seeded_resets_repeat(short_motion):
    env = TrackingEnv.at_version("v0", source="motion", motion=short_motion)
    a, ia = env.reset(seed=7)
    b, ib = env.reset(seed=7)
    np.testing.assert_array_equal(a, b)
    assert ia["frame"] == ib["frame"]
    starts = {env.reset(seed=s)[1]["frame"] for s in range(8)}
    assert len(starts) > 3  # reference state initialisation picks different frames


def test_tracking_starts_on_the_reference_and_maps_actions_to_the_right_joints(short_motion):
    env = TrackingEnv.at_version("v0", source="motion", motion=short_motion, root="fixed", action_scale=0.2)
    obs, info = env.reset(options={"start": 50})
    ref_part = obs[122 : 122 + 59]
    assert np.abs(ref_part).max() < 0.3  # the next reference frame is close to the current pose
    j = 20
    a = np.zeros(56, np.float32)
    a[j] = 1.0
    env.step(a)
    k = int(np.flatnonzero(env._hinge == j)[0])
    lo, hi = env._lo[j], env._hi[j]
    assert env.data.ctrl[k] == pytest.approx(np.clip(env._ref_q[51, 7 + j] + 0.2, lo, hi))
    errs = []
    env.reset(options={"start": 10})
    for _ in range(60):
        _, r, term, trunc, info = env.step(np.zeros(56, np.float32))
        errs.append(info["mean_joint_error"])
        assert set(info["reward_terms"]) == {"pose", "velocity", "end_effector", "com"}
        assert 0.0 <= r <= 1.0
    assert np.mean(errs) < 0.1  # the PD actuators alone follow the reference with a pinned pelvis


def test_free_root_falls_without_a_policy(short_motion):
    env = TrackingEnv.at_version("v0", source="motion", motion=short_motion, root="free")
    env.reset(options={"start": 5})
    for _ in range(150):
        _, _, term, trunc, info = env.step(np.zeros(56, np.float32))
        if term or trunc:
            break
    assert term and not trunc


def test_bad_input_is_refused(short_motion):
    env = DemoStreamEnv()
    env.reset()
    with pytest.raises(ValueError, match="shape"):
        env.step(np.zeros(58))
    with pytest.raises(ValueError, match="NaN"):
        env.step(np.full(59, np.nan))
    with pytest.raises(ValueError, match="unknown source"):
        DemoStreamEnv(source="kinect")
    with pytest.raises(ValueError, match="unknown script"):
        TrackingEnv.at_version("v0", script="dance")
    with pytest.raises(ValueError, match="lookahead"):
        TrackingEnv.at_version("v0", source="motion", motion=short_motion.slice(0, 4))
    t = TrackingEnv.at_version("v0", source="motion", motion=short_motion)
    t.reset()
    with pytest.raises(ValueError, match="56"):
        t.step(np.zeros(3, np.float32))
    with pytest.raises(ValueError, match="NaN"):
        t.step(np.full(56, np.nan, np.float32))


def test_record_video_wrapper_writes_a_video(tmp_path):
    m = paper_protocol(0).slice(0, 30)
    env = gym.make(
        "hhmm_gym/DemoStream-v0", source="motion", motion=m, render_mode="rgb_array", width=96, height=96
    )
    env = gym.wrappers.RecordVideo(env, str(tmp_path), episode_trigger=lambda e: True, disable_logger=True)
    obs, _ = env.reset(seed=0)
    done = False
    while not done:
        obs, _, term, trunc, _ = env.step(obs)
        done = term or trunc
    env.close()
    videos = list(tmp_path.glob("*.mp4"))
    assert videos and videos[0].stat().st_size > 1000


def test_a_refused_reset_changes_nothing(short_motion):
    env = DemoStreamEnv()
    env.reset()
    n = env.motion.n_frames
    with pytest.raises(ValueError, match="start"):
        env.reset(options={"motion": short_motion.slice(0, 20), "start": 50})
    assert env.motion.n_frames == n
    t = TrackingEnv.at_version("v0", source="motion", motion=short_motion)
    t.reset(options={"start": 100})
    with pytest.raises(ValueError, match="start"):
        t.reset(options={"motion": short_motion.slice(0, 20), "start": 50})
    t.set_reference(short_motion.slice(0, 20))  # takes effect at the next reset, not mid-episode
    t.step(np.zeros(56, np.float32))
    assert t.reset(options={"start": 5})[1]["frame"] == 5 and t.reference.n_frames == 20
    frame = 1.0 / t.rate
    assert t.substeps * t.model.opt.timestep == pytest.approx(frame)  # physics keeps the reference's clock


def test_a_refused_reset_with_a_new_motion_keeps_the_references(short_motion):
    t = TrackingEnv.at_version("v0", references=[short_motion, short_motion.slice(0, 60)])
    with pytest.raises(ValueError, match="reference"):
        t.reset(options={"motion": short_motion.slice(0, 30), "reference": 1})
    assert len(t._next_packs) == 2
    t.reset(options={"reference": 1, "start": 3})
    assert t.reference.n_frames == 60


def test_the_demonstrator_stands_on_flat_feet_on_the_floor():
    import mujoco

    from hhmm_gym.motion.humanoid import foot_geoms, model, sole_points

    m = model()
    d = mujoco.MjData(m)
    d.qpos[:] = paper_protocol(0).qpos[0]
    mujoco.mj_kinematics(m, d)
    z = sole_points(m, d, foot_geoms(m))[:, 2]
    # heels, soles and toes all touch the floor (within the sensor noise): a stance a body can hold
    assert np.abs(z).max() < 0.012


def test_tracking_references_are_put_on_the_floor(short_motion):
    from hhmm_gym.motion import Motion
    from hhmm_gym.motion.humanoid import sole_height

    env = TrackingEnv.at_version("v0", source="motion", motion=short_motion, root="free")
    q = short_motion.qpos.copy()
    q[:, 2] += 0.1  # floating 10 cm up
    up = Motion(q, short_motion.rate, "test", short_motion.labels, short_motion.label_names)
    pa, pb = env._prepare(short_motion), env._prepare(up)
    a, b = pa["q"], pb["q"]
    np.testing.assert_allclose(a, b, atol=1e-9)
    np.testing.assert_allclose(pa["feat"], pb["feat"], atol=1e-9)  # the observed reference moves too
    assert abs(sole_height(b, env.model)) < 1e-9
    # a jump stays a jump: one shift for the whole motion, not one per frame
    q[40:50, 2] += 0.2
    jump = env._prepare(Motion(q, short_motion.rate, "test", short_motion.labels, short_motion.label_names))
    np.testing.assert_allclose(jump["q"][40:50, 2] - a[40:50, 2], 0.2, atol=1e-9)


def test_the_action_filter_low_passes_the_offsets(short_motion):
    env = TrackingEnv.at_version("v0", source="motion", motion=short_motion, root="fixed", action_filter=0.5)
    env.reset(options={"start": 20})
    a = np.zeros(56, np.float32)
    a[20] = 1.0
    k = int(np.flatnonzero(env._hinge == 20)[0])
    got = []
    for _ in range(3):
        t1 = env._t + 1
        env.step(a)
        got.append((env.data.ctrl[k] - env._ref_q[t1, 7 + 20]) / env.action_scale)
    np.testing.assert_allclose(got, [0.5, 0.75, 0.875], atol=1e-9)
    env.reset(options={"start": 20})  # a new episode starts unfiltered
    t1 = env._t + 1
    env.step(a)
    assert (env.data.ctrl[k] - env._ref_q[t1, 7 + 20]) / env.action_scale == pytest.approx(0.5)
    with pytest.raises(ValueError, match="action_filter"):
        TrackingEnv.at_version("v0", source="motion", motion=short_motion, action_filter=1.0)


@pytest.mark.parametrize("cls_name", ["DemoStreamEnv", "TrackingEnv"])
def test_env_docs_follow_gymnasium_and_list_every_argument(cls_name):
    import inspect
    import re

    cls = getattr(envs, cls_name)
    doc = inspect.getdoc(cls)
    sections = re.findall(r"^## (.+)$", doc, re.M)
    for want in (
        "Action space",
        "Observation space",
        "Reward",
        "Starting state",
        "Episode end",
        "Arguments",
        "Version history",
    ):
        assert want in sections, f"{cls_name} docstring has no '## {want}'"
    table = doc.split("## Arguments", 1)[1].split("\n## ", 1)[0]
    assert "| Parameter | Type | Default | Description |" in table
    for name in inspect.signature(cls.__init__).parameters:
        if name != "self":
            assert f"``{name}``" in table, f"{cls_name}: argument {name} is not in the Arguments table"


def test_tracking_v1_is_registered_with_pose_termination_a_fixed_root_and_a_time_limit(short_motion):
    env = gym.make("hhmm_gym/Tracking-v1", source="motion", motion=short_motion)
    assert env.spec.max_episode_steps == 300
    assert env.unwrapped.root == "fixed" and env.unwrapped.termination == "pose"
    v2 = gym.make("hhmm_gym/Tracking-v2", source="motion", motion=short_motion)
    assert v2.spec.max_episode_steps == 300 and v2.unwrapped.feedforward and not env.unwrapped.feedforward
    assert v2.unwrapped.termination == "pose" and v2.unwrapped.root == "fixed"
    v0 = gym.make("hhmm_gym/Tracking-v0", source="motion", motion=short_motion)
    assert v0.unwrapped.termination == "joint" and v0.unwrapped.root == "free"  # v0 as it was
    env.reset(seed=0, options={"start": 0})
    _, _, _, _, info = env.step(np.zeros(56, np.float32))
    for k in ("reward_pose", "reward_velocity", "reward_end_effector", "reward_com"):
        assert info[k] == info["reward_terms"][k.removeprefix("reward_")]
    for k in ("body_error", "body_error_global", "root_position_error", "termination_error", "looks_right"):
        assert np.isfinite(info[k])


def test_the_errors_are_zero_on_the_reference_itself(short_motion):
    env = TrackingEnv.at_version("v0", source="motion", motion=short_motion, root="free", termination="pose")
    for start in (0, 40, 120):
        env.reset(seed=0, options={"start": start})  # the humanoid is put in the reference pose
        e = env.tracking_errors()
        assert e["looks_right"] == 1.0
        for k, v in e.items():
            if k != "looks_right":
                assert v == pytest.approx(0.0, abs=1e-9), k


def test_v1_ends_an_episode_bent_at_the_waist_that_v0_lets_go_on(short_motion):
    # The case of issue 18: pelvis at its height (pinned here), upper body folded forward.
    outcome = {}
    for termination in ("joint", "pose"):
        env = TrackingEnv.at_version(
            "v0",
            source="motion",
            motion=short_motion,
            root="fixed",
            termination=termination,
            action_scale=1.0,
        )
        names = [env.model.joint(j).name for j in range(1, env.model.njnt)]
        bend = np.zeros(56, np.float32)
        for n in ("lowerbackrx", "upperbackrx", "thoraxrx"):
            bend[names.index(n)] = 1.0  # PD targets 1 rad forward of the reference at each joint
        env.reset(seed=0, options={"start": 0})
        steps, term, trunc = 0, False, False
        while steps < 60 and not (term or trunc):
            _, _, term, trunc, info = env.step(bend)
            steps += 1
        outcome[termination] = (term, steps, info)
    term, _, info = outcome["joint"]
    assert not term and info["mean_joint_error"] < 0.6  # v0: the fold hardly moves the mean joint error
    term, step, info = outcome["pose"]
    assert term and step < 30 and not info["fell"]
    assert info["termination_error"] > 0.05 and info["max_body_error"] > 0.2 and info["looks_right"] == 0.0


@pytest.mark.parametrize("termination", ["joint", "pose"])
def test_measuring_the_tracking_errors_changes_nothing_in_the_simulation(short_motion, termination):
    runs = []
    for extra in (False, True):
        env = TrackingEnv.at_version(
            "v0",
            source="motion",
            motion=short_motion,
            root="free",
            balance=(45, 8, 30, 3),
            termination=termination,
        )
        env.reset(seed=0, options={"start": 0})
        out = []
        for k in range(30):
            if extra:
                env.tracking_errors()
            obs, r, term, trunc, _ = env.step(np.full(56, 0.1 * np.sin(k), np.float32))
            out.append(np.r_[obs, r, env.data.qpos])
            if term or trunc:
                break
        runs.append(np.array(out))
    np.testing.assert_array_equal(runs[0], runs[1])


def _still(motion, names: dict[str, float]):
    """``motion`` held at its first frame, with some hinges moved (rad): a pose held still."""
    from hhmm_gym.motion import Motion

    q = np.repeat(motion.qpos[:1], 90, axis=0)
    joints = TrackingEnv.at_version("v0", source="motion", motion=motion).model
    for n, v in names.items():
        q[:, joints.jnt_qposadr[joints.joint(n).id]] += v
    return Motion(q, motion.rate, "still", np.zeros(len(q), int), ["still"])


@pytest.mark.parametrize("feedforward", [False, True])
def test_feedforward_holds_a_pose_against_the_joint_springs_and_follows_a_movement(short_motion, feedforward):
    """PD alone, root fixed. Held still with the shoulders drawn forward 0.25 rad at the clavicles,
    plain PD settles off target (their 30 N m/rad springs pull, the position error has to hold
    them); with feedforward it holds the pose. On a moving reference plain PD lags (it damps
    towards standing still), feedforward follows."""
    spine = ("lclaviclerz", "rclaviclerz")
    held = _still(short_motion, {"lclaviclerz": 0.25, "rclaviclerz": -0.25})
    env = TrackingEnv.at_version(
        "v0", source="motion", motion=held, root="fixed", feedforward=feedforward, reachable=True
    )
    env.reset(seed=0, options={"start": 0})
    for _ in range(60):
        env.step(np.zeros(56, np.float32))
    twist = [env.model.jnt_qposadr[env.model.joint(n).id] for n in spine]
    off = np.abs(env.data.qpos[twist] - env._ref_q[env._t, twist])
    moving = TrackingEnv.at_version(
        "v0", source="motion", motion=short_motion, root="fixed", feedforward=feedforward
    )
    moving.reset(seed=0, options={"start": 0})
    errs = [moving.step(np.zeros(56, np.float32))[4]["mean_joint_error"] for _ in range(150)]
    if feedforward:
        assert off.max() < 0.006
        assert np.mean(errs) < 0.007
    else:
        assert off.min() > 0.012
        assert np.mean(errs) > 0.009


def test_a_users_own_envs_folder_shadows_the_ids_and_envs_file_tells(tmp_path):
    """docs/envs.md: the NamespaceNotFound a user met, its cause, and the documented imports."""
    import subprocess
    import sys

    (tmp_path / "envs").mkdir()
    (tmp_path / "envs" / "__init__.py").write_text("")  # a user's own package of the same name
    script = (
        "import gymnasium as gym, envs, hhmm_gym\n"
        "print(envs.__file__)\n"
        "try:\n    gym.make('hhmm_gym/Tracking-v2')\n"
        "except gym.error.NamespaceNotFound:\n    print('not found')\n"
    )
    r = subprocess.run(
        [sys.executable, "-c", script], cwd=tmp_path, capture_output=True, text=True, timeout=120
    )
    assert r.returncode == 0, r.stderr[-1000:]
    assert str(tmp_path) in r.stdout and "not found" in r.stdout
    ok = "import gymnasium as gym, envs\ngym.register_envs(envs)\n"
    ok += "print(gym.make('hhmm_gym/Tracking-v2').spec.id)\n"
    r = subprocess.run(
        [sys.executable, "-c", ok], cwd=tmp_path.parent, capture_output=True, text=True, timeout=120
    )
    assert r.returncode == 0 and "hhmm_gym/Tracking-v2" in r.stdout, r.stderr[-1000:]
