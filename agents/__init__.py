"""Agents: the incremental HHMM learner (and, later, the tracking policy)."""

from .learner import Event, IncrementalHHMMLearner, LearnerConfig

__all__ = ["Event", "IncrementalHHMMLearner", "LearnerConfig"]
