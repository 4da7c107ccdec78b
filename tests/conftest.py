"""Shared test helpers: random but valid HMM parameters, a learner that watched the paper protocol, a
tracking env whose episodes only a fall ends."""

from __future__ import annotations

import os
from typing import TYPE_CHECKING

# Headless rendering (as ``import envs`` sets it), before any test module imports mujoco: MuJoCo
# picks its GL backend on first import, so a test file importing mujoco before envs broke rendering.
os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np  # noqa: E402
import pytest  # noqa: E402

from hhmm_gym.hmm import GaussianHMM  # noqa: E402

if TYPE_CHECKING:
    from envs import TrackingEnv
    from hhmm_gym.motion import Motion


def random_model(
    n_states: int,
    n_features: int,
    topology: str,
    covariance_type: str,
    rng: np.random.Generator,
    max_jump: int = 1,
) -> GaussianHMM:
    """A GaussianHMM with random valid parameters (no fitting)."""
    m = GaussianHMM(n_states, topology=topology, covariance_type=covariance_type, max_jump=max_jump)
    mask = m.transition_mask
    A = rng.random((n_states, n_states)) * mask + 0.05 * mask
    if topology == "left-right":
        A[np.arange(n_states), np.arange(n_states)] += 2.0  # linger in each state
        pi = np.zeros(n_states)
        pi[0] = 1.0
    else:
        pi = rng.random(n_states) + 0.1
        pi /= pi.sum()
    m.transmat_ = A / A.sum(1, keepdims=True)
    m.startprob_ = pi
    m.means_ = rng.normal(scale=2.0, size=(n_states, n_features))
    if covariance_type == "diag":
        m.covars_ = rng.uniform(0.3, 1.5, size=(n_states, n_features))
    else:
        L = rng.normal(scale=0.4, size=(n_states, n_features, n_features))
        m.covars_ = L @ np.swapaxes(L, 1, 2) + 0.3 * np.eye(n_features)
    return m


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(12345)


def watched(seed: int, n_frames: int = 1500):
    """An IncrementalHHMMLearner that watched the first ``n_frames`` of the paper protocol (``seed``)."""
    from agents import watch
    from hhmm_gym.motion import paper_protocol

    return watch(paper_protocol(seed).slice(0, n_frames))


def fall_only_env(reference: Motion, **settings) -> TrackingEnv:
    """A ``TrackingEnv`` on v0's rules tracking ``reference`` (a Motion), an episode ended only by a fall.

    ``settings``: the env's other keyword arguments (root, feedforward, integrator, fall, balance...).
    """
    from envs import TrackingEnv

    return TrackingEnv.at_version("v0", references=[reference], termination="fall", **settings)
