"""Where the learner used to live: it is :mod:`hhmm_gym.learner` now (this module re-exports it)."""

from hhmm_gym.learner import Event, IncrementalHHMMLearner, LearnerConfig, watch

__all__ = ["Event", "IncrementalHHMMLearner", "LearnerConfig", "watch"]
