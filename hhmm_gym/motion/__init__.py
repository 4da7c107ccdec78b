"""Demonstrator motion on dm_control's CMU humanoid.

* :class:`Motion`: a joint-space trajectory with rate, source, labels, boundaries;
  :func:`check_qpos` the check of its frames.
* :func:`load_amc`, :func:`load_labels`, :func:`load_cmu_trial`: CMU mocap.
* :func:`pose_features`: named, heading-invariant pose features.
* :mod:`hhmm_gym.motion.synthetic`: a procedural demonstrator with ground truth.
* :mod:`hhmm_gym.motion.render`: PNG strips and MP4s (headless, EGL).
"""

import os

# Headless rendering unless the user chose a backend; must precede importing mujoco.
os.environ.setdefault("MUJOCO_GL", "egl")

from .amc import EXERCISE_NAMES, AMCError, load_amc, load_cmu_trial, load_labels, parse_amc_values
from .features import Features, feature_names, features_to_qpos, pose_features
from .motion import Motion, check_qpos, concatenate
from .synthetic import markov_script, paper_protocol

__all__ = [
    "AMCError",
    "EXERCISE_NAMES",
    "Features",
    "Motion",
    "check_qpos",
    "concatenate",
    "feature_names",
    "features_to_qpos",
    "load_amc",
    "load_cmu_trial",
    "load_labels",
    "markov_script",
    "paper_protocol",
    "parse_amc_values",
    "pose_features",
]
