"""Settings of the online segmenter, in seconds, and the rules that fill in the rest."""

from __future__ import annotations

from dataclasses import asdict, dataclass

from ..validation import check_fields, check_number


@dataclass(frozen=True)
class SegmenterConfig:
    """Settings of :class:`~hhmm_gym.segmentation.OnlineSegmenter`.

    Durations are in seconds and turned into frames with the stream's rate,
    so the same settings serve 30 Hz and 120 Hz data.

    Attributes
    ----------
    window : float
        W, the span of frames whose kernel density describes a moment
        (Kohlmorgen-Lemm's sliding window); 2/3 s, about half a typical
        human motion primitive.
    embed_dim : int
        m, the number of delayed copies in the delay embedding.
    embed_lag : float
        tau, the delay between the copies.
    velocity_lag : float
        The frames are first mapped to their velocity over this lag,
        ``(x_t - x_{t-k}) / (k / rate)``, so that a movement and its return
        (the same poses, visited in opposite directions) have different
        densities. This is itself a linear map of a two-point delay
        embedding.
    position_weight : float
        Weight of the pose itself beside its velocity in the segmented
        signal (0 segments on velocity alone, which measured best).
    direction_speed : float or None
        The velocity is divided by its RMS plus this speed (rad/s; the
        default is the idle speed) before embedding: the segmenter then sees
        the direction of movement, so a slow twist of the trunk counts as
        much as a fast arm swing (with raw velocities a kernel width that
        suits one blurs the other: boundary F1 on a 12-primitive Markov
        script 0.85 raw, 0.97 compressed). None: raw velocity.
    horizon : float
        States (candidate window densities) older than this are dropped:
        memory and per-frame work stay constant on an endless stream.
    sigma : float or None
        Kernel width. None: ``sigma_scale`` times the median distance
        between embedded vectors one window apart, measured over the
        calibration block (the data's own scale).
    sigma_scale : float
    switch_cost : float or None
        C, the cost of switching to a new state. None: ``switch_cost_scale``
        x W x the median distance between window densities one window apart
        in the calibration block, i.e. a switch pays when a new regime differs
        from the current one for longer than about ``switch_cost_scale``
        windows.
    switch_cost_scale : float
    calibration : float
        Seconds of moving frames (above ``idle_speed``) from which sigma and
        C are set; until then frames are held, not lost.
    idle_speed : float
        rad/s, root-mean-square over the features of the velocity over a
        centred ``speed_span``: below it a frame is still. Sensor noise of a
        few mrad reads as a few hundredths of this; a turning point between
        two primitives reads below it too, but for well under ``min_idle``
        (at most 0.45 s on the synthetic demonstrator, against at least
        1.2 s for its idle spans).
    min_idle : float
        A still run at least this long is an idle span.
    min_segment : float
        Boundaries closer than this to the previous one are dropped.
    snap : bool
        Move each boundary to the nearest local minimum of the smoothed
        joint speed within half a window: primitives start and end where
        the body slows down (Fod, Mataric and Jenkins 2002), which the
        window densities only locate to within a window.
    max_segment : float
        A segment still open after this long is cut, so a stream with no
        boundaries still yields segments and bounded memory.
    speed_span : float
        Span of the centred difference that measures joint speed.
    turn_ratio : float or None
        A moving segment is also cut where the body turns: at an interior
        minimum of the joint speed below ``turn_ratio`` x the lower of the
        speed peaks on either side of it (a stop between two strokes, like a
        twist to the left and the twist back, which the window densities of
        a repeated back-and-forth movement can merge). Zero-velocity cuts
        after Fod, Mataric and Jenkins (2002), within the segments the
        Kohlmorgen-Lemm step found. None: no such cuts.
    min_stroke : float
        Neither piece of a turning-point cut may be shorter than this (at
        30 Hz 9 frames, one fewer than the primitive library encodes: such
        a piece is skipped there as too short).
    cycle_corr : float or None
        A moving segment that repeats a movement is cut into its cycles, at
        one phase (:func:`~hhmm_gym.segmentation.cycles.cycle_cuts`): when its
        normalised autocorrelation r has a peak at a lag P between
        ``min_period`` and ``max_period`` that rises from the trough before
        it by at least twice this, ``(r(P) - min r(lag < P)) / 2 >=
        cycle_corr`` (1 for a pure sinusoid), and the segment holds at least
        two periods. The window densities see a periodic bout as
        one regime, so this is what makes one segment one repetition. None:
        no such cuts.
    min_period, max_period : float
        Shortest and longest period of a cycle cut, in seconds.
    max_abs_value : float
        A frame with a feature beyond +-this is refused (pose features are
        angles in radians and heights in metres: 100 is 16 turns; a larger
        value is a corrupt frame, not motion).
    """

    window: float = 2 / 3
    embed_dim: int = 2
    embed_lag: float = 0.1
    velocity_lag: float = 0.1
    position_weight: float = 0.0
    direction_speed: float | None = 0.05
    horizon: float = 5.0
    sigma: float | None = None
    sigma_scale: float = 0.5
    switch_cost: float | None = None
    switch_cost_scale: float = 0.3
    calibration: float = 3.0
    idle_speed: float = 0.05
    min_idle: float = 0.7
    min_segment: float = 0.2
    snap: bool = True
    max_segment: float = 30.0
    speed_span: float = 1 / 3
    turn_ratio: float | None = 0.3
    min_stroke: float = 0.3
    cycle_corr: float | None = 0.5
    min_period: float = 0.4
    max_period: float = 2.5
    max_abs_value: float = 100.0

    def __post_init__(self) -> None:
        optional = ("direction_speed", "sigma", "switch_cost", "turn_ratio", "cycle_corr")
        check_fields(self, flags=("snap",), optional=optional)
        if not self.max_abs_value > 0:
            raise ValueError(f"SegmenterConfig.max_abs_value must be > 0, got {self.max_abs_value}")
        positive = (
            "window",
            "embed_lag",
            "velocity_lag",
            "horizon",
            "calibration",
            "min_idle",
            "max_segment",
        )
        for name in positive:
            if not getattr(self, name) > 0:
                raise ValueError(f"SegmenterConfig.{name} must be > 0, got {getattr(self, name)}")
        check_number(self.embed_dim, "SegmenterConfig.embed_dim", 1, integer=True)
        for name in ("sigma", "switch_cost", "direction_speed"):
            v = getattr(self, name)
            if v is not None and not v > 0:
                raise ValueError(f"SegmenterConfig.{name} must be > 0 or None, got {v}")
        for name in ("sigma_scale", "switch_cost_scale", "idle_speed"):
            if not getattr(self, name) > 0:
                raise ValueError(f"SegmenterConfig.{name} must be > 0, got {getattr(self, name)}")
        if self.turn_ratio is not None and not 0 < self.turn_ratio < 1:
            raise ValueError(f"SegmenterConfig.turn_ratio must be in (0, 1) or None, got {self.turn_ratio}")
        if self.cycle_corr is not None and not 0 < self.cycle_corr < 1:
            raise ValueError(f"SegmenterConfig.cycle_corr must be in (0, 1) or None, got {self.cycle_corr}")
        if not 0 < self.min_period < self.max_period:
            raise ValueError(
                f"SegmenterConfig: need 0 < min_period < max_period, got {self.min_period}, {self.max_period}"
            )
        if self.position_weight < 0 or self.min_segment < 0 or self.speed_span < 0:
            raise ValueError("SegmenterConfig: position_weight, min_segment and speed_span must be >= 0")
        if self.horizon <= self.window:
            raise ValueError(f"SegmenterConfig.horizon ({self.horizon}) must exceed window ({self.window})")

    def frames(self, rate: float) -> FrameSettings:
        """The settings in frames at ``rate`` frames per second."""
        if not rate > 0:
            raise ValueError(f"rate must be > 0, got {rate}")

        def n(sec: float, lo: int = 1) -> int:
            return max(lo, int(round(sec * rate)))

        return FrameSettings(
            window=n(self.window, 2),
            embed_dim=int(self.embed_dim),
            embed_lag=n(self.embed_lag),
            velocity_lag=n(self.velocity_lag),
            horizon=n(self.horizon, 3),
            calibration=n(self.calibration, 2),
            min_idle=n(self.min_idle),
            min_segment=n(self.min_segment, 1),
            max_segment=n(self.max_segment, 2),
            smooth_half=max(1, int(round(self.speed_span * rate / 2))),
            turn_ratio=self.turn_ratio,
            min_stroke=n(self.min_stroke, 2),
            min_period=0 if self.cycle_corr is None else n(self.min_period, 2),
            max_period=n(self.max_period, 3),
            cycle_corr=1.0 if self.cycle_corr is None else float(self.cycle_corr),
        )

    def to_dict(self) -> dict:
        return asdict(self)


@dataclass(frozen=True)
class FrameSettings:
    """:class:`SegmenterConfig` durations converted to frames."""

    window: int
    embed_dim: int
    embed_lag: int
    velocity_lag: int
    horizon: int
    calibration: int
    min_idle: int
    min_segment: int
    max_segment: int
    smooth_half: int
    turn_ratio: float | None = None
    min_stroke: int = 2
    min_period: int = 0
    max_period: int = 0
    cycle_corr: float = 1.0

    @property
    def first_embedded(self) -> int:
        """Index of the first frame with a full embedded vector."""
        return self.velocity_lag + (self.embed_dim - 1) * self.embed_lag

    @property
    def shift(self) -> int:
        """Frames from a window's end back to where a change inside it is centred."""
        return self.window // 2 + ((self.embed_dim - 1) * self.embed_lag) // 2 + self.velocity_lag // 2
