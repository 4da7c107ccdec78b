"""The HMM core: Gaussian, mixture and factorial HMMs on one base, and log-space recursions.

Everything else in hhmm-gym (primitive models, KL distances for clustering,
the upper HMM, recognition, generation) is built from this package.
"""

from .bank import ModelBank
from .base import PRIMITIVE_MODELS, BaseHMM, NotFittedError
from .factorial import FactorialHMM
from .gaussian import GaussianHMM
from .mixture import GMMHMM
from .recursions import backward, expected_transitions, forward, posteriors, viterbi

__all__ = [
    "BaseHMM",
    "NotFittedError",
    "PRIMITIVE_MODELS",
    "FactorialHMM",
    "GaussianHMM",
    "GMMHMM",
    "ModelBank",
    "forward",
    "backward",
    "posteriors",
    "viterbi",
    "expected_transitions",
]
