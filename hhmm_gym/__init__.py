"""hhmm-gym: incremental hierarchical HMMs that learn human behaviour by watching it.

The learner, :class:`IncrementalHHMMLearner` (``hhmm_gym.learner``), is imported on first use,
so ``import hhmm_gym`` stays light.
"""

__version__ = "0.1.0"
__all__ = ["IncrementalHHMMLearner", "LearnerConfig", "watch", "__version__"]


def __getattr__(name: str):
    if name in ("IncrementalHHMMLearner", "LearnerConfig", "watch"):
        from . import learner

        return getattr(learner, name)
    raise AttributeError(f"module 'hhmm_gym' has no attribute {name!r}")
