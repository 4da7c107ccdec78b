"""How much the generation report generates, and which pose features it compares."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..motion import feature_names
from ..validation import check_number, check_numbers

#: Frames (Gaussian std) the angles are smoothed over for the second jerk figure.
JERK_SMOOTH = 2.0
#: Pose-feature columns that are angles (rad): all but the root height (m).
ANGLES = np.array([i for i, n in enumerate(feature_names()) if n != "root_height"])


@dataclass
class GenerationSettings:
    """How much to generate.

    Attributes
    ----------
    repeats : int
        Generated runs per observed run (each as long as the observed one).
    walks, walk_length : int
        Walks asked for ``walk_length`` primitives, for the length distribution.
    sequences, sequence_length : int
        Generated motions (sampled primitive sequences) for the whole-motion measures.
    blend : int
        Frames over which each join is smoothed.
    frames : int
        Frames executions are resampled to before a distance.
    samples : int
        Sampled repetitions of each primitive scored (their mean distance, their spread).
    seed : int
    """

    repeats: int = 20
    walks: int = 500
    walk_length: int = 20
    sequences: int = 3
    sequence_length: int = 10
    blend: int = 10
    frames: int = 64
    samples: int = 4
    seed: int = 0

    def __post_init__(self) -> None:
        check_numbers(
            self,
            ("repeats", "walks", "walk_length", "sequences", "sequence_length", "samples"),
            1,
            integer=True,
        )
        check_number(self.blend, "GenerationSettings.blend", 2, integer=True)
        check_number(self.frames, "GenerationSettings.frames", 4, integer=True)
        check_number(self.seed, "GenerationSettings.seed", 0, integer=True)  # numpy's seeds are >= 0
