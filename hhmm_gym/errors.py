"""Errors the learning core raises at its boundary."""

from __future__ import annotations


class BadFrameError(ValueError):
    """A frame (or its label) refused before anything was stored: the learner is as it was.

    Raised by :meth:`hhmm_gym.segmentation.OnlineSegmenter.push` and the
    learner's ``observe`` for a frame of the wrong shape, with NaN or inf, or
    with an implausible value, and for a label that is not a string. A caller
    may skip the frame and go on (``hhmm-gym learn --skip-bad-frames``).
    """
