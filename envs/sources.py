"""Where an environment's motion comes from: the synthetic demonstrator, CMU AMC files, or a given Motion."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

from hhmm_gym.motion import Motion, concatenate, load_amc, markov_script, paper_protocol

SOURCES = ("synthetic", "amc", "motion")
SCRIPTS = ("paper", "markov")


def load_source(
    source: str = "synthetic",
    script: str = "paper",
    seed: int = 0,
    n_primitives: int = 100,
    files: Sequence[str | Path] | None = None,
    motion: Motion | None = None,
    rate: float = 30.0,
    bad_frames: str = "error",
) -> Motion:
    """The motion an environment plays or tracks.

    Parameters
    ----------
    source : {"synthetic", "amc", "motion"}
    script : {"paper", "markov"}
        For the synthetic demonstrator: the paper's protocol or a Markov-chain script.
    seed : int
        Seed of the synthetic demonstrator.
    n_primitives : int
        Length of a Markov-chain script.
    files : list of paths
        AMC files, played one after another (labels from ``labels/NAME.txt``
        beside them when present).
    motion : Motion
    rate : float
        Frames per second; other motions are resampled to it.
    bad_frames : {"error", "skip"}
        AMC frames with implausible values refused or dropped
        (:func:`hhmm_gym.motion.parse_amc_values`).

    Raises
    ------
    ValueError
        An unknown source or script, a missing argument, an empty motion.
    """
    if source not in SOURCES:
        raise ValueError(f"unknown source {source!r}; choose one of {', '.join(SOURCES)}")
    if source == "synthetic":
        if script not in SCRIPTS:
            raise ValueError(f"unknown script {script!r}; choose one of {', '.join(SCRIPTS)}")
        m = (
            paper_protocol(seed, rate=rate)
            if script == "paper"
            else markov_script(n_primitives, seed, rate=rate)
        )
    elif source == "amc":
        if not files:
            raise ValueError("source='amc' needs files=[...] (one or more AMC files)")
        parts = []
        for f in files:
            f = Path(f)
            lab = f.parent / "labels" / f"{f.stem}.txt"
            parts.append(load_amc(f, rate=rate, labels=lab if lab.exists() else False, bad_frames=bad_frames))
        m = parts[0] if len(parts) == 1 else concatenate(parts)
    else:
        if not isinstance(motion, Motion):
            raise ValueError(f"source='motion' needs motion=<Motion>, got {type(motion).__name__}")
        m = motion if abs(motion.rate - rate) < 1e-9 else motion.resample(rate)
    if m.n_frames < 2:
        raise ValueError(f"the motion has {m.n_frames} frame(s); an environment needs at least 2")
    return m


def check_options(options) -> dict:
    """An env's ``reset`` options: None or a dict, else a clear error."""
    if options is None:
        return {}
    if not isinstance(options, dict):
        raise ValueError(f"options must be a dict (or None), got {type(options).__name__}")
    return options
