"""Online segmentation of a motion stream (Kohlmorgen and Lemm), the first stage of the pipeline.

* :class:`OnlineSegmenter`: ``push(frame) -> list[Segment]``, ``flush()``.
* :func:`segment_offline`: the same algorithm over a whole array.
* :class:`SegmenterConfig`: the settings and the data-scale rules for sigma and C.
* :class:`Segment`: start, end, frames, idle.
"""

from .config import SegmenterConfig
from .segmenter import OnlineSegmenter, segment_offline
from .stages import Segment

__all__ = ["OnlineSegmenter", "Segment", "SegmenterConfig", "segment_offline"]
