"""A Stable-Baselines3 tracking policy for ``Tracking-v1``, one module per job (after SB3's ``common/``).

* :mod:`.config`: :class:`TrackerConfig`, :func:`env_settings`, :func:`policy_env`, :func:`make_env`;
* :mod:`.policy`: :class:`NumpyPolicy` (pickle-free export), :class:`ZeroPolicy`, :func:`export`,
  :func:`export_checkpoint`, :func:`save_sb3`, :func:`load_sb3`, :func:`load_vecnormalize`, :func:`to_sb3`;
* :mod:`.training`: :func:`train`, :func:`plot_curve` (callbacks in :mod:`.callbacks`);
* :mod:`.evaluation`: :func:`evaluate`, :func:`frozen_pose` (the do-nothing baseline),
  :func:`perturbed_spread` (the spread of a policy's figures under 1e-6 action noise);
* :mod:`.mpc`: :class:`SamplingMPC`, :class:`MPCConfig` (model-predictive tracking, no learning);
* :mod:`.metrics`: :func:`recognised_sequence`, :func:`sequence_accuracy`, :func:`edit_distance`.
"""

from .config import TrackerConfig, config_from_saved, env_settings, make_env, policy_env
from .evaluation import evaluate, frozen_pose, perturbed, perturbed_spread
from .metrics import edit_distance, recognised_sequence, sequence_accuracy
from .mpc import MPCConfig, SamplingMPC
from .policy import (
    POLICY_FORMAT,
    POLICY_VERSION,
    NumpyPolicy,
    ZeroPolicy,
    export,
    export_checkpoint,
    load_sb3,
    load_vecnormalize,
    save_sb3,
    to_sb3,
)
from .training import plot_curve, train

__all__ = [
    "POLICY_FORMAT",
    "POLICY_VERSION",
    "MPCConfig",
    "NumpyPolicy",
    "SamplingMPC",
    "TrackerConfig",
    "ZeroPolicy",
    "config_from_saved",
    "edit_distance",
    "env_settings",
    "evaluate",
    "export",
    "export_checkpoint",
    "frozen_pose",
    "load_sb3",
    "load_vecnormalize",
    "make_env",
    "perturbed",
    "perturbed_spread",
    "policy_env",
    "plot_curve",
    "recognised_sequence",
    "save_sb3",
    "sequence_accuracy",
    "to_sb3",
    "train",
]
