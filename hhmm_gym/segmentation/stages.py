"""Pieces the online and offline segmenters share: calibration, idle runs, assembly."""

from __future__ import annotations

import heapq
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from ..saving import Saved
from .config import FrameSettings, SegmenterConfig
from .cycles import cycle_cuts
from .signal import speed
from .windows import window_distance_band


@dataclass
class Segment:
    """A piece of the stream between two boundaries.

    Attributes
    ----------
    start, end : int
        Frame indices in the stream, ``end`` exclusive.
    frames : ndarray, shape (end - start, D)
        The frames as pushed (a copy).
    idle : bool
        True for a span without significant movement.
    cut : str
        Why it ended: ``"boundary"``, ``"idle"`` (an idle span begins),
        ``"moving"`` (an idle span ends), ``"turn"`` (the body stops and
        turns back: :func:`turning_points`), ``"cycle"`` (one repetition of a
        periodic movement ends: :func:`~hhmm_gym.segmentation.cycles.cycle_cuts`),
        ``"max_segment"`` or ``"end"``.
    """

    start: int
    end: int
    frames: np.ndarray
    idle: bool = False
    cut: str = "boundary"

    @property
    def n_frames(self) -> int:
        return self.end - self.start

    def __repr__(self) -> str:
        kind = "idle" if self.idle else "motion"
        return f"Segment({self.start}, {self.end}, {kind}, cut={self.cut!r})"


def calibrate(
    y: np.ndarray, moving: np.ndarray, config: SegmenterConfig, fs: FrameSettings
) -> tuple[float, float]:
    """Kernel width sigma and switching cost C from the data's own scale.

    Parameters
    ----------
    y : ndarray, shape (n, D)
        Embedded vectors of the calibration block.
    moving : ndarray of bool, shape (n,)
        Which of them are moving frames.

    Returns
    -------
    sigma, switch_cost : float
    """
    W = fs.window
    idx = np.flatnonzero(moving)
    idx = idx[idx >= W]
    if config.sigma is not None:
        sigma = float(config.sigma)
    else:
        if len(idx) == 0:
            idx = np.arange(W, len(y))
        gaps = np.linalg.norm(y[idx] - y[idx - W], axis=1)
        scale = float(np.median(gaps)) if len(gaps) else 0.0
        sigma = config.sigma_scale * max(scale, 1e-6)
    if config.switch_cost is not None:
        return sigma, float(config.switch_cost)
    band = window_distance_band(y, W, W, sigma)
    dW = band[:, W]
    sel = idx[idx >= 2 * W - 1] if len(idx) else np.arange(2 * W - 1, len(y))
    vals = dW[sel]
    vals = vals[np.isfinite(vals)]
    med = float(np.median(vals)) if len(vals) else 1.0
    return sigma, config.switch_cost_scale * W * max(med, 1e-6)


class IdleRuns:
    """Finds runs of still frames, fed one smoothed speed at a time.

    A run of at least ``min_idle`` frames below ``threshold`` is an idle span;
    it is reported (``("idle_start", a)``) once it is that long and closed
    (``("idle_end", e)``) at the first moving frame.
    """

    # what a learner file holds of it (hhmm_gym.saving)
    _saved = Saved(
        attributes={"confirmed", "min_idle", "next", "run_start", "threshold"},
    )  # fmt: skip

    def __init__(self, threshold: float, min_idle: int) -> None:
        self.threshold, self.min_idle = threshold, min_idle
        self.run_start: int | None = None
        self.confirmed = False
        self.next = 0

    def feed(self, speed: float) -> list[tuple[str, int]]:
        g = self.next
        self.next += 1
        out: list[tuple[str, int]] = []
        if speed < self.threshold:
            if self.run_start is None:
                self.run_start = g
            if not self.confirmed and g - self.run_start + 1 >= self.min_idle:
                self.confirmed = True
                out.append(("idle_start", self.run_start))
        else:
            if self.confirmed:
                out.append(("idle_end", g))
            self.run_start, self.confirmed = None, False
        return out

    def finish(self) -> list[tuple[str, int]]:
        out: list[tuple[str, int]] = []
        if self.confirmed:
            out.append(("idle_end", self.next))
        self.run_start, self.confirmed = None, False
        return out

    @property
    def frontier(self) -> int:
        """Every idle event before this frame is known (a confirmed run can only end from now on)."""
        if self.confirmed or self.run_start is None:
            return self.next
        return self.run_start


def turning_points(frames: np.ndarray, fs: FrameSettings) -> list[int]:
    """Where a moving segment stops and turns: interior cuts, in frames from its start.

    The deepest interior minimum of the joint speed (centred over
    ``fs.smooth_half`` frames each side) that lies below ``fs.turn_ratio`` x
    the lower of the speed peaks before and after it is cut, leaving at
    least ``fs.min_stroke`` frames either side; then each piece in turn.
    The test compares the speed with itself, so it does not depend on units.

    Parameters
    ----------
    frames : ndarray, shape (T, D)

    Returns
    -------
    list of int
        Sorted cut positions, each in ``[min_stroke, T - min_stroke]``.
    """
    if fs.turn_ratio is None or len(frames) < 2 * fs.min_stroke:
        return []
    s = speed(frames, fs.smooth_half, 1.0)
    cuts: list[int] = []
    todo = [(0, len(s))]
    while todo:
        a, b = todo.pop()
        lo, hi = a + fs.min_stroke, b - fs.min_stroke
        if hi < lo:
            continue
        inner = s[lo : hi + 1]
        before = np.maximum.accumulate(s[a : hi + 1])[lo - a :]  # peak of s[a..t]
        after = np.maximum.accumulate(s[lo:b][::-1])[::-1][: hi - lo + 1]  # peak of s[t..b-1]
        depth = inner / np.maximum(np.minimum(before, after), 1e-300)
        k = int(np.argmin(depth))
        if depth[k] >= fs.turn_ratio:
            continue
        t = lo + k
        cuts.append(t)
        todo += [(a, t), (t, b)]
    return sorted(cuts)


def interior_cuts(frames: np.ndarray, fs: FrameSettings) -> list[tuple[int, str]]:
    """Cuts inside a moving segment: its cycles (:func:`cycle_cuts`), then turning points in each.

    Returns
    -------
    list of (int, str)
        Sorted positions from the segment's start, each with why it is cut
        (``"cycle"`` or ``"turn"``).
    """
    out: list[tuple[int, str]] = []
    a = 0
    for b in [*cycle_cuts(frames, fs), len(frames)]:
        out += [(a + t, "turn") for t in turning_points(frames[a:b], fs)]
        if b < len(frames):
            out.append((b, "cycle"))
        a = b
    return out


_ORDER = {"idle_end": 0, "boundary": 1, "idle_start": 2}


class Assembler:
    """Turns boundary and idle events into segments, in frame order.

    Parameters
    ----------
    fs : FrameSettings
    get_frames : callable(start, end) -> ndarray, shape (end - start, D)
    """

    _saved = Saved(
        attributes={"_events", "cursor", "fs", "get_frames", "idle_open"},
    )  # what a learner file holds of it (hhmm_gym.saving)

    def __init__(self, fs: FrameSettings, get_frames: Callable[[int, int], np.ndarray]) -> None:
        self.fs, self.get_frames = fs, get_frames
        self.cursor = 0
        self.idle_open = False
        self._events: list[tuple[int, int, str]] = []

    def add(self, kind: str, frame: int) -> None:
        heapq.heappush(self._events, (frame, _ORDER[kind], kind))

    def _emit(self, end: int, cut: str, out: list[Segment]) -> None:
        if end <= self.cursor:
            return
        frames = self.get_frames(self.cursor, end)
        a = self.cursor
        if not self.idle_open:
            for t, why in interior_cuts(frames, self.fs):
                out.append(Segment(a, self.cursor + t, frames[a - self.cursor : t], False, why))
                a = self.cursor + t
        out.append(Segment(a, end, frames[a - self.cursor :], self.idle_open, cut))
        self.cursor = end

    def _cut_long(self, upto: int, out: list[Segment]) -> None:
        while upto - self.cursor > self.fs.max_segment:
            self._emit(self.cursor + self.fs.max_segment, "max_segment", out)

    def advance(self, frontier: int) -> list[Segment]:
        """Emit every segment that ends before ``frontier``."""
        out: list[Segment] = []
        while self._events and self._events[0][0] < frontier:
            frame, _, kind = heapq.heappop(self._events)
            self._cut_long(frame, out)
            if kind == "boundary":
                if not self.idle_open and frame - self.cursor >= self.fs.min_segment:
                    self._emit(frame, "boundary", out)
            elif kind == "idle_start":
                if frame - self.cursor >= self.fs.min_segment:
                    self._emit(frame, "idle", out)
                self.idle_open = True
            else:  # idle_end
                self._emit(frame, "moving", out)
                self.idle_open = False
        self._cut_long(frontier, out)
        return out

    def finish(self, n_frames: int) -> list[Segment]:
        out = self.advance(n_frames + 1)
        self._emit(n_frames, "end", out)
        return out
