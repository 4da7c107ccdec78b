"""Agents: the incremental HHMM learner, the main job, and the SB3 tracking policy (``agents.tracking``)."""

from hhmm_gym.learner import Event, IncrementalHHMMLearner, LearnerConfig, watch

__all__ = ["Event", "IncrementalHHMMLearner", "LearnerConfig", "watch"]
