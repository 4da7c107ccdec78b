"""Errors the learning core raises at its boundary."""

from __future__ import annotations


class BadFrameError(ValueError):
    """A frame (or its label) refused before anything was stored: the learner is as it was.

    Raised by :meth:`hhmm_gym.segmentation.OnlineSegmenter.push` and the
    learner's ``observe`` for a frame of the wrong shape, with NaN or inf, or
    with an implausible value, and for a label that is not a string. A caller
    may skip the frame and go on (``hhmm-gym learn --skip-bad-frames``).
    """


class FormatError(ValueError):
    """A file that is not a readable hhmm-gym state file (corrupt, truncated, other format or version).

    Raised by :func:`hhmm_gym.persistence.load_state` (and so by
    ``IncrementalHHMMLearner.load`` and ``hhmm-gym learn --resume``) for
    any value in a file that the learner could not have written: the message
    names the field and what is wrong with it. Also importable as
    ``hhmm_gym.persistence.FormatError``.
    """
