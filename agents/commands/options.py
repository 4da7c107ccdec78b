"""Checks of command-line values, each naming the option it refuses; the commands' error and settings record;
the options that several commands and scripts take (``--data``, ``--fall``, ``--dynamics``).

Every command checks its options with these before it creates a run folder or
loads anything, so a bad value is one line (``hhmm-gym CMD: error: --opt ...``)
with exit status 2, never a traceback from deep inside numpy or SB3.
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path


class JobError(ValueError):
    """A command that cannot go on as asked (a missing input, a bad option); the CLI prints it as one line."""


def command_settings(args) -> dict:
    """A command's parsed options (an ``argparse.Namespace``) as JSON-able settings."""
    out = {}
    for k, v in vars(args).items():
        if callable(v):
            continue
        out[k] = v if isinstance(v, (str, int, float, bool, type(None), list, dict)) else str(v)
    return out


def at_least(option: str, value: int | float | None, minimum: int | float, what: str = "") -> None:
    """Refuse ``value`` below ``minimum`` (None passes: the option was not given).

    Parameters
    ----------
    option : str
        The option as the user typed it, e.g. ``"--seed"``.
    value : int, float or None
    minimum : int or float
    what : str
        What the value counts, for the message (e.g. ``"primitives"``).
    """
    if value is None:
        return
    if not math.isfinite(value) or value < minimum:
        unit = f" {what}" if what else ""
        raise JobError(f"{option} must be a finite number >= {minimum}{unit}, got {value}")


def in_range(option: str, value: float | None, low: float, high: float, what: str = "") -> None:
    """Refuse ``value`` outside ``[low, high]`` (None passes)."""
    if value is None:
        return
    if not (math.isfinite(value) and low <= value <= high):
        unit = f" ({what})" if what else ""
        raise JobError(f"{option} must be in [{low}, {high}]{unit}, got {value}")


def check_seed(option: str, value: int | None) -> None:
    """Refuse a negative seed (numpy's generators take seeds >= 0)."""
    at_least(option, value, 0, "(a random seed)")


def existing_file(path: str | Path, what: str) -> Path:
    """``path`` as a readable file, or a :class:`JobError` that says what is there instead.

    Parameters
    ----------
    path : str or Path
    what : str
        What the file should be, e.g. ``"AMC file"``.
    """
    p = Path(path)
    if p.is_dir():
        raise JobError(f"{path} is a directory; give the {what} itself")
    if not p.exists():
        raise JobError(f"no such {what}: {path}")
    if not p.is_file():
        raise JobError(f"{path} is not a regular file; give the {what} itself")
    return p


def add_data_option(parser: argparse.ArgumentParser, what: str) -> None:
    """``--data DIR``: a folder of CMU recordings; None where not given, for the caller to take
    :func:`hhmm_gym.motion.amc.default_data_dir` (``../shared/data/cmu``).

    Parameters
    ----------
    parser : argparse.ArgumentParser
    what : str
        What the folder holds, for the help text (``"labelled AMC folder"``); the default is said after it.
    """
    parser.add_argument("--data", type=Path, default=None, help=f"{what} (default ../shared/data/cmu)")


def add_fall_option(parser: argparse.ArgumentParser) -> None:
    """``--fall {contact,height}``: what ends a free-root episode as a fall (``TrackingEnv(fall=)``).

    Parameters
    ----------
    parser : argparse.ArgumentParser
        Gets the option, default ``contact`` (Tracking-v3's rule).
    """
    parser.add_argument(
        "--fall",
        choices=["contact", "height"],
        default="contact",
        help="what a fall is with the root free: contact (Tracking-v3: a body other than the feet on the "
        "floor, or the torso tilted past 0.7 rad from the reference's; the default) or height (v0-v2: the "
        "pelvis below half its reference height, which a humanoid folded at the waist passes)",
    )


def add_dynamics_option(parser: argparse.ArgumentParser, note: str) -> None:
    """``--dynamics``: motors that also apply the reference's inverse dynamics (``TrackingEnv(dynamics=)``).

    Parameters
    ----------
    parser : argparse.ArgumentParser
        Gets the flag (off by default).
    note : str
        What the flag does in this command, appended to the help (``"recorded in policy.json"``).
    """
    parser.add_argument(
        "--dynamics",
        action="store_true",
        help="the motors also apply the reference's inverse dynamics, the feet carrying the body "
        f"(TrackingEnv(dynamics=True)); {note}",
    )
