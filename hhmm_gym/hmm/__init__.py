"""The HMM core: Gaussian-output HMMs and log-space recursions.

Everything else in hhmm-gym (primitive models, KL distances for clustering,
the upper HMM, recognition, generation) is built from this package.
"""

from .bank import ModelBank
from .factorial import FactorialHMM
from .gaussian import GaussianHMM
from .mixture import GMMHMM
from .recursions import backward, expected_transitions, forward, posteriors, viterbi

__all__ = [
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
