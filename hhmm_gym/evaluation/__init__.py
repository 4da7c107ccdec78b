"""Evaluating what the learner generates against what it watched.

* :mod:`hhmm_gym.evaluation.sequences`: primitive order (n-gram distances,
  log-likelihoods, walk lengths, distance to a known chain, baselines).
* :mod:`hhmm_gym.evaluation.motion`: motion (time-normalised and DTW distances,
  jerk, joint limits, foot sliding, join continuity).
* :mod:`hhmm_gym.evaluation.report`: :func:`generation_report`, both levels with baselines.
* :mod:`hhmm_gym.evaluation.plots`: the pictures.
"""

from .report import GenerationResult, GenerationSettings, generation_report

__all__ = ["GenerationResult", "GenerationSettings", "generation_report"]
