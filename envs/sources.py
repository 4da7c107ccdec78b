"""Where an environment's motion comes from: :class:`MotionSource`, one value object both envs take.

The synthetic demonstrator (the paper's protocol or a Markov-chain script), CMU AMC files, or a given
:class:`~hhmm_gym.motion.Motion`. ``DemoStreamEnv`` and ``TrackingEnv`` take the same source
arguments (``source``, ``script``, ``seed``, ``n_primitives``, ``files``, ``motion``,
``bad_frames``) and read them through :meth:`MotionSource.from_arguments`, or take a
``MotionSource`` as ``source``.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any

from hhmm_gym.motion import Motion, concatenate, load_amc, markov_script, paper_protocol
from hhmm_gym.validation import check_choice

SOURCES = ("synthetic", "amc", "motion")
SCRIPTS = ("paper", "markov")
BAD_FRAMES = ("error", "skip")


@dataclass(frozen=True)
class MotionSource:
    """Where an environment's motion comes from; checked when made, loaded by :meth:`load`.

    Parameters
    ----------
    source : {"synthetic", "amc", "motion"}
    script : {"paper", "markov"}
        For the synthetic demonstrator: the paper's protocol or a Markov-chain script.
    seed : int
        Seed of the synthetic demonstrator.
    n_primitives : int
        Length of a Markov-chain script.
    files : tuple of paths
        AMC files, played one after another (labels from ``labels/NAME.txt``
        beside them when present).
    motion : Motion
        The motion of ``source="motion"``.
    bad_frames : {"error", "skip"}
        AMC frames with implausible values refused or dropped
        (:func:`hhmm_gym.motion.parse_amc_values`).

    Raises
    ------
    ValueError
        An unknown source, script or ``bad_frames``, the argument a source needs missing, or
        ``files`` / ``motion`` given for a source that does not read them.
    """

    source: str = "synthetic"
    script: str = "paper"
    seed: int = 0
    n_primitives: int = 100
    files: tuple[str | Path, ...] | None = None
    motion: Motion | None = None
    bad_frames: str = "error"

    def __post_init__(self) -> None:
        if self.source not in SOURCES:
            raise ValueError(f"unknown source {self.source!r}; choose one of {', '.join(SOURCES)}")
        if self.script not in SCRIPTS:
            raise ValueError(f"unknown script {self.script!r}; choose one of {', '.join(SCRIPTS)}")
        check_choice(self.bad_frames, "bad_frames", BAD_FRAMES)
        if self.files is not None:
            if isinstance(self.files, (str, Path)):
                raise ValueError(f"files must be a list of paths, got the single path {self.files!r}")
            object.__setattr__(self, "files", tuple(self.files))
        # a file or motion given for another source would be dropped, and the demonstrator played
        if self.files is not None and self.source != "amc":
            raise ValueError(
                f"files= are read only with source='amc', got source={self.source!r}: pass source='amc'"
            )
        if self.motion is not None and self.source != "motion":
            raise ValueError(
                f"motion= is played only with source='motion', got source={self.source!r}: pass "
                "source='motion'"
            )
        if self.source == "amc" and not self.files:
            raise ValueError("source='amc' needs files=[...] (one or more AMC files)")
        if self.source == "motion" and not isinstance(self.motion, Motion):
            raise ValueError(f"source='motion' needs motion=<Motion>, got {type(self.motion).__name__}")

    @classmethod
    def from_arguments(cls, source: str | MotionSource, *rest: Any) -> MotionSource:
        """An env's source arguments as one value: ``source`` itself when it is a MotionSource.

        Parameters
        ----------
        source : str or MotionSource
        *rest
            The other fields, in their order (``script``, ``seed``, ``n_primitives``, ``files``,
            ``motion``, ``bad_frames``), as the env got them.

        Raises
        ------
        ValueError
            A MotionSource given together with source arguments that differ from its defaults.
        """
        if not isinstance(source, MotionSource):
            return cls(source, *rest)
        given = [
            f.name
            for f, v in zip(fields(cls)[1:], rest, strict=True)
            if v is not f.default and v != f.default
        ]
        if given:
            raise ValueError(
                f"source is a MotionSource, so {', '.join(given)} must be left out (set them on it)"
            )
        return source

    def load(self, rate: float = 30.0) -> Motion:
        """The motion, at ``rate`` frames per second (other motions are resampled).

        Returns
        -------
        Motion
            At least 2 frames.

        Raises
        ------
        ValueError
            An empty motion, or an AMC file the parser refuses.
        """
        if self.source == "synthetic":
            m = (
                paper_protocol(self.seed, rate=rate)
                if self.script == "paper"
                else markov_script(self.n_primitives, self.seed, rate=rate)
            )
        elif self.source == "amc":
            parts = []
            for f in self.files:
                f = Path(f)
                lab = f.parent / "labels" / f"{f.stem}.txt"
                labels = lab if lab.exists() else False
                parts.append(load_amc(f, rate=rate, labels=labels, bad_frames=self.bad_frames))
            m = parts[0] if len(parts) == 1 else concatenate(parts)
        else:
            m = self.motion if abs(self.motion.rate - rate) < 1e-9 else self.motion.resample(rate)
        if m.n_frames < 2:
            raise ValueError(f"the motion has {m.n_frames} frame(s); an environment needs at least 2")
        return m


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
    """The motion an environment plays or tracks: ``MotionSource(...).load(rate)``.

    Parameters and errors as :class:`MotionSource`; ``rate`` in frames per second.
    """
    return MotionSource(source, script, seed, n_primitives, files, motion, bad_frames).load(rate)


def motion_source_args(settings: dict) -> dict:
    """The :class:`MotionSource` fields of a run's recorded source settings (``load_source``'s
    arguments): a marker run's ``observation`` and ``marker_*`` faults are the env's, not the motion's."""
    names = {f.name for f in fields(MotionSource)}
    return {k: v for k, v in settings.items() if k in names}


def check_options(options) -> dict:
    """An env's ``reset`` options: None or a dict, else a clear error."""
    if options is None:
        return {}
    if not isinstance(options, dict):
        raise ValueError(f"options must be a dict (or None), got {type(options).__name__}")
    return options
