"""TrackingEnv's defaults are the current version's; earlier versions and the shared MotionSource."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import envs  # noqa: F401  (registers the ids)
from envs import VERSIONS, DemoStreamEnv, MotionSource, TrackingEnv
from hhmm_gym.motion import markov_script

SETTINGS = ("root", "termination", "reachable", "feedforward", "integrator")


@pytest.fixture(scope="module")
def short_motion():
    return markov_script(4, seed=5)


def _settings(env) -> dict:
    env = env.unwrapped
    return {k: getattr(env, k) for k in SETTINGS} | {"fall": env.fall_rule.rule}


# Every default of TrackingEnv.__init__, which v3 is and v0-v2 build on (VERSIONS holds only what each
# changes). A default changed here changes every registered version at once: give the older ids the
# old value in VERSIONS (or make a new version) before changing this table.
TRACKING_DEFAULTS = {
    "source": "synthetic",
    "script": "paper",
    "seed": 0,
    "n_primitives": 100,
    "files": None,
    "motion": None,
    "references": None,
    "root": "fixed",
    "rate": 30.0,
    "lookahead": 3,
    "action_scale": 0.3,
    "kp_scale": 4.0,
    "max_joint_error": 0.6,
    "termination": "pose",
    "max_pose_error": 0.05,
    "fall": "contact",
    "max_torso_tilt": 0.7,
    "integrator": "implicitfast",
    "reachable": True,
    "balance": None,
    "action_filter": 0.0,
    "feedforward": True,
    "dynamics": False,
    "render_mode": None,
    "width": 320,
    "height": 320,
    "bad_frames": "error",
}


def test_every_default_every_version_builds_on_is_pinned():
    import inspect

    params = inspect.signature(TrackingEnv.__init__).parameters
    assert {k: p.default for k, p in params.items() if k != "self"} == TRACKING_DEFAULTS
    assert all(set(changes) <= set(TRACKING_DEFAULTS) for changes in VERSIONS.values())


def test_the_class_defaults_are_tracking_v3s_and_each_version_matches_its_id(short_motion):
    plain = TrackingEnv(source="motion", motion=short_motion)
    v3 = gym.make("hhmm_gym/Tracking-v3", source="motion", motion=short_motion)
    assert _settings(plain) == _settings(v3)
    assert _settings(plain) == {
        "root": "fixed",
        "termination": "pose",
        "reachable": True,
        "feedforward": True,
        "integrator": "implicitfast",
        "fall": "contact",
    }
    seen = set()
    for version in VERSIONS:
        made = gym.make(f"hhmm_gym/Tracking-{version}", source="motion", motion=short_motion)
        direct = TrackingEnv.at_version(version, source="motion", motion=short_motion)
        assert _settings(made) == _settings(direct), version
        seen.add(tuple(sorted(_settings(direct).items())))
        assert made.spec.max_episode_steps == (None if version == "v0" else 300)
    assert len(seen) == 4  # four different versions, not one under four names
    v0 = TrackingEnv.at_version("v0", source="motion", motion=short_motion, root="fixed")
    assert v0.root == "fixed" and v0.termination == "joint"  # an override wins over the version
    with pytest.raises(ValueError, match="unknown version 'v9'"):
        TrackingEnv.at_version("v9")


def test_a_version_steps_as_its_registered_id(short_motion):
    """The same seed and actions give the same trajectory through gym.make and at_version."""
    made = gym.make("hhmm_gym/Tracking-v1", source="motion", motion=short_motion).unwrapped
    direct = TrackingEnv.at_version("v1", source="motion", motion=short_motion)
    a = np.random.default_rng(0).uniform(-1, 1, (20, 56)).astype(np.float32)
    for env in (made, direct):
        env.reset(seed=3, options={"start": 10})
        for x in a:
            env.step(x)
    np.testing.assert_array_equal(made.data.qpos, direct.data.qpos)


def test_both_envs_read_the_source_arguments_into_one_motion_source(short_motion):
    stream = DemoStreamEnv(script="markov", n_primitives=3, seed=4)
    track = TrackingEnv(script="markov", n_primitives=3, seed=4)
    assert stream.source == track.source == MotionSource("synthetic", "markov", 4, 3)
    np.testing.assert_allclose(stream.motion.qpos[:, 7:], stream.source.load(30.0).qpos[:, 7:])
    given = MotionSource("motion", motion=short_motion)
    for cls in (DemoStreamEnv, TrackingEnv):
        env = cls(source=given)
        assert env.source is given
        with pytest.raises(ValueError, match="seed must be left out"):
            cls(source=given, seed=2)


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"source": "bvh"}, "unknown source 'bvh'"),
        ({"script": "dance"}, "unknown script 'dance'"),
        ({"source": "amc"}, "needs files"),
        ({"source": "amc", "files": "a.amc"}, "single path"),
        ({"source": "motion"}, "needs motion=<Motion>"),
        ({"bad_frames": "drop"}, "bad_frames must be"),
        ({"files": ["a.amc"]}, "files= are read only with source='amc'"),  # not the demonstrator instead
        ({"source": "motion", "motion": "m", "files": ["a.amc"]}, "files= are read only"),
    ],
)
def test_a_motion_source_is_checked_when_made(kwargs, message):
    with pytest.raises(ValueError, match=message):
        MotionSource(**kwargs)
    with pytest.raises(ValueError, match=message):
        TrackingEnv(**kwargs)


def test_a_motion_given_without_its_source_is_refused_not_dropped(short_motion):
    """It used to play the synthetic demonstrator instead, without a word."""
    for cls in (DemoStreamEnv, TrackingEnv):
        with pytest.raises(ValueError, match="motion= is played only with source='motion'"):
            cls(motion=short_motion)
    assert TrackingEnv(source="motion", motion=short_motion).reference.n_frames == short_motion.n_frames
