"""The online segmenter: frames in, segments out, while the demonstrator moves.

Above the usual 400 lines on purpose: the per-frame state of one stream (the signal, idle spans,
the window distances, the switch-Viterbi and the assembler's events) is read and advanced by
every step; the stages, windows, Viterbi and kernels live in modules of their own.

Per frame (see :class:`~hhmm_gym.segmentation.SegmenterConfig` for the
settings and the rules that set sigma and C):

1. velocity over ``velocity_lag`` and its delay embedding (m, tau);
2. the RMS joint speed over a centred span of ``speed_span`` seconds (known
   half a span later), which finds idle spans and the speed minima that
   boundaries snap to;
3. once ``calibration`` seconds of moving frames have arrived, sigma and C
   are set from them and the held frames are replayed; from then on every
   frame costs O((H + W) D): the window-density distances to the live
   states (:class:`~hhmm_gym.segmentation.windows.WindowDistanceStream`)
   and one step of the online Viterbi recursion
   (:class:`~hhmm_gym.segmentation.viterbi.SwitchViterbi`);
4. settled state changes become boundaries: moved back by ``shift`` frames
   (half a window and half the embedding span: where a change inside the
   window is centred), then to the speed minimum within half a window;
5. boundaries and idle spans are put in frame order and cut the stream.

A segment comes out once nothing later can change it: after the Viterbi
path has settled (``settle_delays`` holds the measured delays, in frames),
plus half a window for the snap. :func:`segment_offline` runs the same
algorithm on a whole array, computing the distances directly and the path by
backtracking; the two give the same segments (tested).
"""

from __future__ import annotations

import logging
from collections import deque

import numpy as np

from .. import backend, state_checks
from ..errors import BadFrameError
from ..saving import Saved
from ..validation import as_float_array, check_finite
from .compiled import kernels
from .config import FrameSettings, SegmenterConfig
from .signal import compress, delay_embed, segmenter_signal, snap_to_minimum, speed, speed_between
from .stages import Assembler, IdleRuns, Segment, calibrate
from .viterbi import SwitchViterbi, switch_viterbi_offline
from .windows import WindowDistanceStream, window_distance_band

log = logging.getLogger(__name__)
_F8 = np.dtype(np.float64)  # `a.dtype is _F8`: the quick test of the fast path (else the full checks)


class _Series:
    """A growing float series that keeps only its last ``keep`` values."""

    # what a learner file holds of it (hhmm_gym.saving)
    _saved = Saved(
        attributes={"data", "keep", "n", "start"},
    )  # fmt: skip

    def __init__(self, keep: int) -> None:
        self.keep, self.start, self.data = keep, 0, np.zeros(self.capacity(keep))
        self.n = 0

    @staticmethod
    def capacity(keep: int) -> int:
        """Values held for ``keep`` kept: twice as many, so that the oldest are dropped rarely."""
        return max(16, 2 * keep)

    def append(self, v: float) -> None:
        if self.n - self.start == len(self.data):
            drop = self.n - self.start - self.keep
            self.data[: self.keep] = self.data[drop:].copy()
            self.start += drop
        self.data[self.n - self.start] = v
        self.n += 1

    def view(self, a: int, b: int) -> np.ndarray:
        """Values for frames a .. b-1 (a >= start)."""
        if a < self.start:
            raise IndexError(f"frame {a} was dropped (kept from {self.start})")
        return self.data[a - self.start : b - self.start]


class _SignalRing:
    """The segmented signal of the last frames as one array, for the compiled per-frame step.

    Row ``g % len(z)`` holds frame g's signal, the twin of the segmenter's
    ``_zhist`` deque; with it the settings the step takes, worked out once.
    A cache: not saved with the segmenter (``_signal_ring`` is in
    the segmenter's ``_saved.caches``), and built again from the deque when
    missing or out of step with it.

    Attributes
    ----------
    width : int
        Z, the length of a frame's signal.
    z : ndarray, shape ((m - 1) lag + 1, Z)
    y : ndarray, shape (m Z,)
        The embedded vector of the newest frame, once the window stream takes it (it copies it);
        before calibration each one is held, in an array of its own.
    n : int
        Frames written.
    last : ndarray or None
        The signal of frame ``n - 1``, as appended to the deque.
    scales, lags : ndarray
        The settings :func:`~hhmm_gym.segmentation.kernels.frame_signal` takes.
    first_embedded, shift : int
        ``fs.first_embedded`` and ``fs.shift``.
    """

    def __init__(self, seg: OnlineSegmenter, n_features: int, n: int) -> None:
        fs, cfg = seg.fs, seg.config
        hist = seg._zhist
        width = n_features * (2 if cfg.position_weight > 0 else 1)
        self.width = width
        self.z = np.zeros((hist.maxlen, width))
        self.y = np.zeros(fs.embed_dim * width)
        self.n = n
        for i, z in enumerate(reversed(hist)):  # the newest is frame n - 1
            self.z[(n - 1 - i) % len(self.z)] = z
        self.last = hist[-1] if hist else None
        s0 = cfg.direction_speed
        self.scales = np.array(
            [seg.rate / fs.velocity_lag, 0.0 if s0 is None else s0, cfg.position_weight, seg.rate]
        )
        self.lags = np.array([fs.velocity_lag, fs.embed_lag, fs.embed_dim, fs.smooth_half], dtype=np.int64)
        self.first_embedded, self.shift = fs.first_embedded, fs.shift


class OnlineSegmenter:
    """Kohlmorgen-Lemm segmentation of a live stream of frames.

    Parameters
    ----------
    n_features : int or None
        Length of a frame; None takes it from the first frame.
    rate : float
        Frames per second.
    config : SegmenterConfig, optional
        Every setting (default ``SegmenterConfig()``), e.g. ``SegmenterConfig(window=0.4)``.

    Attributes
    ----------
    sigma_, switch_cost_ : float or None
        Kernel width and switching cost, once calibrated.
    n_frames : int
        Frames pushed so far.
    settle_delays : list of int
        For each boundary, the frames between the state change and its settlement.

    Examples
    --------
    >>> seg = OnlineSegmenter(rate=30.0)
    >>> for frame in features:               # doctest: +SKIP
    ...     for s in seg.push(frame):
    ...         print(s.start, s.end, s.idle)
    >>> rest = seg.flush()                   # doctest: +SKIP
    """

    _saved = Saved(
        attributes={
            "_asm",
            "_calib_frame",
            "_cap",
            "_finished",
            "_frames",
            "_frames_start",
            "_held",
            "_idle",
            "_keep",
            "_kl_start",
            "_moving",
            "_pending",
            "_reach",
            "_smooth",
            "_viterbi",
            "_windows",
            "_xhist",
            "_xspan",
            "_zhist",
            "config",
            "fs",
            "n_features",
            "n_frames",
            "rate",
            "sigma_",
            "switch_cost_",
        },
        caches={"_signal_ring"},
        methods={"_get_frames"},  # the assembler's callback
        check=state_checks.segmenter_state,
    )  # what a learner file holds of it (hhmm_gym.saving)

    def __init__(
        self,
        n_features: int | None = None,
        rate: float = 30.0,
        config: SegmenterConfig | None = None,
    ) -> None:
        self.config = config or SegmenterConfig()
        self.rate = float(rate)
        self.fs: FrameSettings = self.config.frames(self.rate)
        self.n_features = n_features
        self.sigma_: float | None = None
        self.switch_cost_: float | None = None
        fs = self.fs
        self._reach, self._cap, self._keep = self.layout(fs)
        self.n_frames = 0
        self._finished = False
        self._frames: list[np.ndarray] = []
        self._frames_start = 0
        self._xhist: deque[np.ndarray] = deque(maxlen=fs.velocity_lag + 1)
        self._zhist: deque[np.ndarray] = deque(maxlen=(fs.embed_dim - 1) * fs.embed_lag + 1)
        self._xspan: deque[np.ndarray] = deque(maxlen=2 * fs.smooth_half + 1)
        self._smooth = _Series(self._keep)
        self._idle = IdleRuns(self.config.idle_speed, fs.min_idle)
        self._asm = Assembler(fs, self._get_frames)
        self._held: deque[tuple[int, np.ndarray]] = deque(maxlen=self._cap + fs.smooth_half + 2)
        self._moving = 0
        self._calib_frame: int | None = None
        self._windows: WindowDistanceStream | None = None
        self._viterbi: SwitchViterbi | None = None
        self._kl_start = 0
        self._pending: list[int] = []  # raw boundary frames waiting for the snap

    @staticmethod
    def layout(fs: FrameSettings) -> tuple[int, int, int]:
        """The sizes a segmenter with frame settings ``fs`` works with, before it allocates them.

        Returns
        -------
        reach : int
            Frames a boundary may move to the speed minimum (half a window).
        cap : int
            Frames of history held while calibrating.
        keep : int
            Frames of smoothed speed kept.
        """
        keep = max(fs.max_segment, 10 * fs.horizon) + 4 * fs.window + fs.horizon + 2 * fs.smooth_half + 8
        return fs.window // 2, fs.calibration + fs.horizon, keep

    # -- public -------------------------------------------------------------------------
    @property
    def settle_delays(self) -> list[int]:
        return list(self._viterbi.settle_delays) if self._viterbi else []

    @property
    def last_frame(self) -> np.ndarray | None:
        """The last frame pushed as the segmenter holds it (a checked float64 copy); None before any.

        Read it, do not write to it: the segmenter's history shares it.
        """
        return self._xhist[-1] if self._xhist else None

    @property
    def forced(self) -> int:
        """Boundaries decided by the fixed-lag rule instead of settling (should be 0)."""
        return self._viterbi.forced if self._viterbi else 0

    def push(self, frame: np.ndarray) -> list[Segment]:
        """Add one frame.

        Parameters
        ----------
        frame : array-like, shape (D,)

        Returns
        -------
        list of Segment
            The segments completed by this frame (usually none).

        Raises
        ------
        ValueError
            A frame of the wrong length, not 1-D, or with NaN/inf; the
            segmenter is unchanged and takes the next good frame normally.
        RuntimeError
            After :meth:`flush`.
        """
        x = self._check(frame)
        if self.n_features is None:
            self.n_features = len(x)
        f = self.n_frames
        self.n_frames += 1
        self._frames.append(x)
        self._xhist.append(x)
        self._xspan.append(x)
        fs = self.fs
        g = f - fs.smooth_half
        if backend.compiled():
            ring = self.__dict__.get("_signal_ring")
            if ring is None or ring.n != f or (f > 0 and ring.last is not self._zhist[-1]):
                ring = self._signal_ring = _SignalRing(self, len(x), f)
            z = np.empty(ring.width)
            embedded = f >= ring.first_embedded
            y = np.empty(len(ring.y)) if embedded and self._windows is None else ring.y
            s = kernels().frame_signal(
                x, self._xhist[0], self._xspan[0], ring.z, ring.scales, ring.lags, f, z, y
            )
            self._zhist.append(z)
            ring.n, ring.last = f + 1, z
            if embedded:
                self._new_embedded(f, y)
            if g >= 0:
                self._new_smooth(g, s)
            return self._emit(ring.shift)
        if f >= fs.velocity_lag:
            v = (x - self._xhist[0]) * (self.rate / fs.velocity_lag)
        else:
            v = np.zeros_like(x)
        vz = compress(v, self.config.direction_speed)
        pw = self.config.position_weight
        z = np.concatenate([pw * x, vz]) if pw > 0 else vz
        self._zhist.append(z)
        if f >= fs.first_embedded:
            y = np.concatenate([self._zhist[-1 - j * fs.embed_lag] for j in range(fs.embed_dim)])
            self._new_embedded(f, y)
        if g >= 0:
            lo = max(0, g - fs.smooth_half)
            self._new_smooth(g, speed_between(x, self._xspan[0], f - lo, self.rate))
        return self._emit()

    def flush(self) -> list[Segment]:
        """End of stream: settle what is left and return the last segments."""
        if self._finished:
            return []
        fs, n = self.fs, self.n_frames
        first_kept = n - len(self._xspan)
        for g in range(max(0, n - fs.smooth_half), n):
            lo = max(0, g - fs.smooth_half)
            self._new_smooth(
                g, speed_between(self._xspan[-1], self._xspan[lo - first_kept], n - 1 - lo, self.rate)
            )
        if self._windows is None and self._calib_frame is None and n > 0:
            self._start_kl(n - 1, final=True)
        if self._viterbi is not None:
            self._add_raw(self._viterbi.finish())
        for b in self._pending:
            self._asm.add("boundary", self._snap(b))
        self._pending = []
        for kind, frame in self._idle.finish():
            self._asm.add(kind, frame)
        self._finished = True
        out = self._asm.finish(n)
        self._frames, self._frames_start = [], n
        return out

    # -- stages -----------------------------------------------------------------------
    def _check(self, frame: np.ndarray) -> np.ndarray:
        """A float64 copy of ``frame``, checked; the detailed checks (and their messages) only for
        a frame that is not a plain 1-D float64 array of the right length and plausible values."""
        if self._finished:
            raise RuntimeError("this segmenter was flushed; make a new OnlineSegmenter for a new stream")
        D = self.n_features
        if (
            type(frame) is np.ndarray
            and frame.dtype is _F8
            and frame.ndim == 1
            and (frame.shape[0] == D if D is not None else frame.shape[0] > 0)
        ):
            x = frame.copy()
            limit = self.config.max_abs_value
            if kernels().within(x, limit) if backend.compiled() else np.abs(x).max() <= limit:
                return x
        return self._check_detailed(frame)

    def _check_detailed(self, frame: np.ndarray) -> np.ndarray:
        what = f"frame {self.n_frames}"
        x = as_float_array(
            frame, what, ndim=1, expect="1-D (one feature vector)", width=self.n_features,
            hint="the length of the first frame: push frames from the same feature extractor",
            error=BadFrameError,
        )  # fmt: skip
        if len(x) == 0:
            raise BadFrameError(f"{what} is empty")
        check_finite(
            x, what, axes=("feature",), error=BadFrameError,
            advice="drop or repair the frame (e.g. hold the last good value) and push the next one; "
            "nothing was stored",
        )  # fmt: skip
        limit = self.config.max_abs_value
        big = np.flatnonzero(np.abs(x) > limit)
        if len(big):
            i = int(big[0])
            raise BadFrameError(
                f"frame {self.n_frames}, feature {i}: {x[i]:.6g} is outside +-{limit:g}, not a pose "
                f"({len(big)} such features); drop or repair the frame and push the next one; "
                "nothing was stored"
            )
        return x

    def _new_embedded(self, f: int, y: np.ndarray) -> None:
        if self._windows is not None:
            self._kl_push(y)
        else:
            self._held.append((f, y))

    def _new_smooth(self, g: int, s: float) -> None:
        self._smooth.append(s)
        for kind, frame in self._idle.feed(s):
            self._asm.add(kind, frame)
        if self._windows is None and g >= self.fs.first_embedded and s >= self.config.idle_speed:
            self._moving += 1
            if self._moving >= self.fs.calibration:
                self._start_kl(g, final=False)

    def _start_kl(self, g_c: int, final: bool) -> None:
        """Calibrate on the held frames up to g_c, then replay all held frames."""
        fs = self.fs
        k0 = max(fs.first_embedded, g_c - self._cap)
        held = [(f, y) for f, y in self._held if f >= k0]
        if not held:
            return
        frames = np.array([f for f, _ in held])
        ys = np.stack([y for _, y in held])
        block = frames <= g_c
        moving = self._smooth.view(frames[block][0], frames[block][-1] + 1) >= self.config.idle_speed
        if final and moving.sum() < 2 * fs.window:
            return  # too little movement to segment: the stream is idle spans and one segment
        self.sigma_, self.switch_cost_ = calibrate(ys[block], moving, self.config, fs)
        self._calib_frame, self._kl_start = g_c, int(frames[0])
        log.info("segmenter calibrated at frame %d: sigma=%.4g, C=%.4g", g_c, self.sigma_, self.switch_cost_)
        self._windows = WindowDistanceStream(ys.shape[1], fs.window, fs.horizon, self.sigma_)
        self._viterbi = SwitchViterbi(self.switch_cost_, fs.horizon)
        self._held.clear()
        for y in ys:
            self._kl_push(y)

    def _kl_push(self, y: np.ndarray) -> None:
        new = self._kl_step_compiled(y) if backend.compiled() else None
        if new is None:
            first, d = self._windows.push(y)
            if first < 0:
                return
            new = self._viterbi.step(first, d)
        if new:
            self._add_raw(new)

    def _kl_step_compiled(self, y: np.ndarray) -> list[int] | None:
        """The window distances and the Viterbi step in one compiled call; None (nothing done) where
        either is not in the state that call takes (the first steps), for them to go one by one."""
        w, v = self._windows, self._viterbi
        t = w.t + 1
        n = w.n_live(t)
        if n == 0:
            return None
        first = t - n + 1
        ready = v._compiled_inputs(first, n, t)
        if ready is None:
            return None
        y = w._compiled_input(y)
        drop, links, c_new, t_new = ready
        d = links.scratch if len(links.scratch) == n else np.empty(n)
        links.scratch = d
        first, parent, lca, earliest = kernels().window_viterbi_step(
            w.push_args(y, t, d),
            v._cost, v._tau, drop, v.switch_cost, links.links, links.base, v._root, c_new, t_new,
        )  # fmt: skip
        w.t = t
        return v._compiled_result(first, t, links, c_new, t_new, parent, lca, earliest)

    def _add_raw(self, starts: list[int]) -> None:
        # window-end time (relative to the KL start) at which a new state begins -> frame
        for s in starts:
            self._pending.append(self._kl_start + s - self.fs.shift)

    def _snap(self, b: int) -> int:
        if not self.config.snap:
            return b
        lo = max(self._smooth.start, 0)
        s = self._smooth.view(lo, self._smooth.n)
        return snap_to_minimum(b - lo, s, self._reach) + lo

    def _emit(self, shift: int | None = None) -> list[Segment]:
        """The segments that nothing later can change; ``shift`` is ``fs.shift``, if known."""
        pending = self._pending
        if pending:
            known = self._smooth.n
            while pending and pending[0] + self._reach < known:
                self._asm.add("boundary", self._snap(pending.pop(0)))
        fs = self.fs
        shift = fs.shift if shift is None else shift
        if self._viterbi is not None:
            nxt = self._kl_start + self._viterbi.earliest_open() + 1 - shift
        else:
            nxt = max(fs.first_embedded, self.n_frames - fs.smooth_half - self._cap) + fs.window - shift
        if self._pending:
            nxt = min(nxt, self._pending[0])
        if self._asm.idle_open and self._idle.confirmed:
            # inside an idle span every boundary the segmenter may still settle is ignored, and the
            # span cannot end before the next frame: cut it (max_segment) without waiting for them
            frontier = self._idle.next
        else:
            frontier = min(nxt - self._reach, self._idle.frontier)
        out = self._asm.advance(frontier)
        self._trim()
        return out

    def _get_frames(self, a: int, b: int) -> np.ndarray:
        return np.array(self._frames[a - self._frames_start : b - self._frames_start])

    def _trim(self) -> None:
        drop = self._asm.cursor - self._frames_start
        if drop > 64:
            del self._frames[:drop]
            self._frames_start += drop


def segment_offline(
    frames: np.ndarray, rate: float = 30.0, config: SegmenterConfig | None = None
) -> tuple[list[Segment], dict]:
    """The same segmentation on a whole array, for plots, tests and baselines.

    Distances are summed directly (:func:`window_distance_band`) and the
    optimal state sequence is found by backtracking
    (:func:`switch_viterbi_offline`) instead of incrementally.

    Parameters
    ----------
    frames : ndarray, shape (T, D)
    rate : float
    config : SegmenterConfig, optional

    Returns
    -------
    segments : list of Segment
    info : dict
        ``sigma``, ``switch_cost``, ``raw_boundaries`` (before the snap),
        ``boundaries`` (segment starts after the first), ``speed`` (joint speed, (T,)).
    """
    cfg = config or SegmenterConfig()
    x = as_float_array(frames, "frames", ndim=2, expect="a non-empty (T, D) array", copy=False)
    if len(x) == 0:
        raise ValueError(f"frames must be a non-empty (T, D) array, got shape {x.shape}")
    check_finite(x, "frames")
    fs = cfg.frames(rate)
    T = len(x)
    z = segmenter_signal(x, fs, rate, cfg.position_weight, cfg.direction_speed)
    sm = speed(x, fs.smooth_half, rate)
    # calibration frame: where the count of moving embedded frames reaches `calibration`
    moving = (sm >= cfg.idle_speed) & (np.arange(T) >= fs.first_embedded)
    count = np.cumsum(moving)
    hit = np.flatnonzero(count >= fs.calibration)
    g_c, final = (int(hit[0]), False) if len(hit) else (T - 1, True)
    info: dict = {"sigma": None, "switch_cost": None, "raw_boundaries": [], "speed": sm}
    starts: list[int] = []
    y_all = delay_embed(z, fs) if T > fs.first_embedded else np.empty((0, z.shape[1] * fs.embed_dim))
    k0 = max(fs.first_embedded, g_c - (fs.calibration + fs.horizon))
    ys = y_all[k0 - fs.first_embedded :]
    block_moving = sm[k0 : g_c + 1] >= cfg.idle_speed
    if len(ys) and not (final and block_moving.sum() < 2 * fs.window):
        block = ys[: g_c - k0 + 1]
        sigma, C = calibrate(block, block_moving, cfg, fs)
        info["sigma"], info["switch_cost"] = sigma, C
        band = window_distance_band(ys, fs.window, fs.horizon, sigma)
        starts = [k0 + s - fs.shift for s in switch_viterbi_offline(band, C)]
    info["raw_boundaries"] = starts
    asm = Assembler(fs, lambda a, b: x[a:b].copy())
    for b in starts:
        asm.add("boundary", snap_to_minimum(b, sm, fs.window // 2) if cfg.snap else b)
    idle = IdleRuns(cfg.idle_speed, fs.min_idle)
    for s in sm:
        for kind, frame in idle.feed(s):
            asm.add(kind, frame)
    for kind, frame in idle.finish():
        asm.add(kind, frame)
    segs = asm.finish(T)
    info["boundaries"] = [s.start for s in segs[1:]]
    return segs, info
