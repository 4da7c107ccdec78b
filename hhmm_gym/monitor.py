"""Activity monitoring: how normal each watched segment is, against what the learner learned.

Above the usual 400 lines on purpose: the monitor's settings, its standardised signals, the
calibration that sets their scales and the report are one job, each reading the others' numbers.

The paper names monitoring as a use of the learned hierarchy: a movement
no primitive explains, a known movement done oddly, or known movements in an
order the upper HMM has not seen. :class:`ActivityMonitor` takes a trained
learner (frozen: it learns nothing more), segments a new stream with the
learner's segmenter settings, and scores every segment on signals that are
each standardised against what the learner saw, so that one threshold (in
standard deviations) serves them all:

- **likelihood** (``z_loglik``): the segment's per-frame log-likelihood under
  its primitive (the nearest one by likelihood when none accepts it),
  against that primitive's held-out scores (each exemplar scored by a model
  trained without it, as the library's acceptance rule does);
- **duration**, **speed**, **amplitude** and **shake** (``z_duration``,
  ``z_speed``, ``z_amplitude``, ``z_shake``): the log of the segment's
  length, of its speed (RMS of the smoothed velocity's norm), of its
  range of motion (norm over features of max - min) and of its roughness
  (RMS of what a 5-frame moving average leaves), against the primitive's
  exemplars. Speed as well as duration: a slow movement's slow ends fall
  below the idle speed, so its moving part is shorter than its whole;
- **order** (``z_order``): the surprise ``-log A[prev, cur]`` of the
  transition from the previous segment's primitive under the upper HMM,
  against the surprise of the transitions the learner watched (within runs
  not broken by idle or unknown segments, rows the upper HMM trained only).
  A transition the learner watched (:func:`watched_transitions`: the watched
  stream as the final library recognises it) scores at most 1, though the
  upper HMM's rows lack it: they learned online, from partial sequences cut
  wherever a segment was not yet known, often at a change of exercise.

Flags, when a signal passes its threshold: ``"unknown movement"`` (no
primitive accepts the segment), ``"unusual order"`` and ``"unusual
execution"`` (with what: ``slower``, ``faster``, ``smaller``, ``larger``,
``shaky``, ``unlikely``). Every signal's threshold starts at
``MonitorConfig.threshold`` standard deviations; :meth:`ActivityMonitor.calibrate`
sets each one from a normal stream the learner did not watch, so that the
share of normal segments flagged is about a chosen false-alarm rate (the
signals are not equally heavy-tailed: the order surprise has a few large
values wherever the upper HMM's rows are uneven). The segment's ``score``
is the largest of its z values: one number to rank, which
``scripts/eval_monitor.py`` scores by ROC AUC against injected anomalies;
its ``level`` is the largest z over that signal's threshold (flagged above 1).
"""

from __future__ import annotations

import logging
from dataclasses import asdict, dataclass, field

import numpy as np

from .evaluation.recognition import recognise_watched
from .segmentation import OnlineSegmenter
from .validation import as_float_array, check_number, check_numbers

log = logging.getLogger(__name__)

FORMAT = "hhmm-gym/monitor"
FORMAT_VERSION = 1
SIGNALS = ("loglik", "duration", "speed", "amplitude", "shake", "order")
# Signals that flag both ways (slower and faster, smaller and larger): their threshold bounds |z|.
TWO_SIDED = ("duration", "speed", "amplitude")


def excess(z: dict[str, float]) -> dict[str, float]:
    """How far each signal is towards a flag: ``|z|`` for two-sided signals, ``z`` for the others."""
    return {k: abs(v) if k in TWO_SIDED else v for k, v in z.items()}


@dataclass(frozen=True)
class MonitorConfig:
    """Settings of :class:`ActivityMonitor`.

    Attributes
    ----------
    threshold : float
        A signal flags when its z value passes this many standard deviations.
    spread_floor : float
        Smallest standard deviation of the log duration, log amplitude and
        log roughness (0.1: a tenth more or less than usual is within one).
    loglik_floor : float
        Smallest spread of held-out per-frame log-likelihoods, nats per frame.
    order_floor : float
        Smallest spread of the transition surprise, nats.
    smooth : int
        Frames of the moving average that roughness is measured against.
    """

    threshold: float = 4.0
    spread_floor: float = 0.1
    loglik_floor: float = 1.0
    order_floor: float = 0.5
    smooth: int = 5

    def __post_init__(self) -> None:
        check_numbers(self, ("threshold", "spread_floor", "loglik_floor", "order_floor"), 0, open_low=True)
        check_number(self.smooth, "MonitorConfig.smooth", 3, integer=True)


def watched_transitions(ids: list[int | None], n: int) -> np.ndarray:
    """How often each primitive came right after each other in the watched stream.

    ``ids`` is the watched stream recognised by the final library
    (:func:`~hhmm_gym.evaluation.recognition.recognise_watched`). The upper
    HMM learned online, from partial sequences cut wherever a segment was
    unknown at the time: a transition whose segment was only recognised
    later (often the first repetition of a new exercise, a change of
    exercise) is here but in none of its rows.

    Parameters
    ----------
    ids : list of int or None
        Each watched segment's primitive (None: idle or unknown), in stream order.
    n : int
        Size of the table (primitive ids run below it).

    Returns
    -------
    ndarray of int, shape (n, n)
        ``[a, b]``: how often segment ``b`` directly followed segment ``a`` (no idle
        or unknown segment between).
    """
    counts = np.zeros((n, n), dtype=np.int64)
    for a, b in zip(ids[:-1], ids[1:], strict=True):
        if a is not None and b is not None and 0 <= a < n and 0 <= b < n:
            counts[a, b] += 1
    return counts


def roughness(x: np.ndarray, smooth: int = 5) -> float:
    """RMS of what a centred moving average of ``smooth`` frames leaves of ``x``, shape (T, K)."""
    if len(x) < smooth:
        return float(np.sqrt(np.mean((x - x.mean(axis=0)) ** 2)))
    avg = _moving_average(x, smooth)
    h = smooth // 2
    return float(np.sqrt(np.mean((x[h : h + len(avg)] - avg) ** 2)))


def _moving_average(x: np.ndarray, n: int) -> np.ndarray:
    if len(x) < n:
        return x
    k = np.ones(n) / n
    return np.stack([np.convolve(x[:, j], k, mode="valid") for j in range(x.shape[1])], axis=1)


def mean_speed(x: np.ndarray, rate: float, smooth: int = 5, span: float = 0.2) -> float:
    """RMS over frames of the norm of the velocity of ``x``, shape (T, K), per second.

    Of the frames averaged over ``smooth``, differenced over ``span`` seconds:
    at 30 Hz a frame-to-frame difference of 0.005 rad of sensor noise on 56
    hinges is about 1.6 rad/s, as much as a slow movement's own speed; so
    smoothed and over 0.2 s it is about 0.1.
    """
    y = _moving_average(x, smooth)
    lag = min(max(1, int(round(span * rate))), len(y) - 1)
    if lag < 1:
        return 0.0
    v = (y[lag:] - y[:-lag]) * (rate / lag)
    return float(np.sqrt(np.mean(np.sum(v**2, axis=1))))


def motion_range(x: np.ndarray) -> float:
    """Range of motion of ``x``, shape (T, K): the norm over features of max - min."""
    return float(np.linalg.norm(np.ptp(x, axis=0)))


@dataclass
class PrimitiveStats:
    """What is usual for one primitive: mean and spread of each signal over its exemplars."""

    loglik: tuple[float, float]
    log_duration: tuple[float, float]
    log_speed: tuple[float, float]
    log_amplitude: tuple[float, float]
    log_roughness: tuple[float, float]


@dataclass
class MonitorReport:
    """How normal one segment is.

    Attributes
    ----------
    start, end : int
        Frames of the monitored stream, ``end`` exclusive.
    frame : int
        The frame whose arrival let the segment out (detection time).
    primitive : int or None
        The primitive that recognises it (None: unknown, or idle).
    nearest : int or None
        The primitive it was scored against (``primitive``, or the most likely one).
    z : dict of str to float
        ``loglik``, ``duration``, ``speed``, ``amplitude``, ``shake``, ``order`` (those that apply).
    score : float
        The largest z (0 for an idle segment).
    level : float
        The largest z over its signal's threshold (:attr:`ActivityMonitor.thresholds`): above 1, flagged.
    flags : list of str
        ``"unknown movement"``, ``"unusual order"``, ``"unusual execution: slower"``, ...
    sequence_surprise : float or None
        Mean transition surprise (nats) of the run of known primitives this segment ends.
    """

    start: int
    end: int
    frame: int
    primitive: int | None
    nearest: int | None
    idle: bool = False
    z: dict[str, float] = field(default_factory=dict)
    score: float = 0.0
    level: float = 0.0
    flags: list[str] = field(default_factory=list)
    sequence_surprise: float | None = None

    def to_dict(self) -> dict:
        return asdict(self)


def _mean_sd(v: np.ndarray, floor: float) -> tuple[float, float]:
    v = np.asarray(v, dtype=float)
    sd = float(np.std(v, ddof=1)) if len(v) > 1 else 0.0
    return float(np.mean(v)), max(sd, floor)


class ActivityMonitor:
    """Scores a stream against a trained learner, segment by segment.

    Parameters
    ----------
    learner : IncrementalHHMMLearner
        Trained; the monitor reads it and never changes it.
    config : MonitorConfig, optional
    live : bool
        The learner goes on learning while it is monitored
        (:meth:`~hhmm_gym.learner.IncrementalHHMMLearner.start_monitoring`):
        a primitive is calibrated again when it changes, the order every 50
        segments, and a learner with no primitive yet calls every movement unknown.

    Attributes
    ----------
    stats : dict of int to PrimitiveStats
        What is usual for each primitive (calibrated on its exemplars).
    order : (float, float) or None
        Mean and spread of the transition surprise over the watched
        transitions; None when the upper HMM trained no row the learner saw used.
    reports : list of MonitorReport
        Every segment so far.
    thresholds : dict of str to float
        Each signal's flag threshold, in its z units (``MonitorConfig.threshold``
        until :meth:`calibrate` sets them).

    Examples
    --------
    >>> mon = ActivityMonitor(learner)           # doctest: +SKIP
    >>> for frame in features:                   # doctest: +SKIP
    ...     for r in mon.push(frame):
    ...         print(r.start, r.end, r.score, r.flags)
    """

    def __init__(self, learner, config: MonitorConfig | None = None, live: bool = False) -> None:
        self.learner = learner
        self.config = config or MonitorConfig()
        self.library = learner.library
        self.upper = learner.upper
        self.rate = float(learner.config.rate)
        self.live = bool(live)
        if self.library.n_primitives == 0 and not self.live:
            raise ValueError(
                "the learner has no primitives: watch a demonstration with it first "
                "(hhmm-gym learn), then monitor with what it learned"
            )
        self._stats: dict[int, tuple[tuple, PrimitiveStats]] = {}
        self._order: tuple[tuple, tuple[float, float] | None] | None = None
        self._watched: np.ndarray | None = None  # transitions in the watched stream (_calibrate_order)
        self.thresholds = {k: float(self.config.threshold) for k in SIGNALS}
        self.reset()

    def reset(self) -> None:
        """Start a new stream: a fresh segmenter, no reports; the calibration stays."""
        self.segmenter = OnlineSegmenter(rate=self.rate, config=self.learner.config.segmenter)
        self.reports: list[MonitorReport] = []
        self._prev: int | None = None
        self._run: list[float] = []
        self.n_frames = 0

    @property
    def stats(self) -> dict[int, PrimitiveStats]:
        """What is usual for each primitive now (calibrated on its exemplars, again when it changes)."""
        return {p: self._stats_of(p) for p in self.library.primitives}

    @property
    def order(self) -> tuple[float, float] | None:
        """Mean and spread of the surprise of the watched transitions (None: too few trained)."""
        key = (self.library.n_primitives, int(self.upper.trained_.sum()), len(self.learner.segments) // 50)
        if not self.live and self._order is not None:
            return self._order[1]
        if self._order is None or self._order[0] != key:
            self._order = (key, self._calibrate_order())
        return self._order[1]

    def _stats_of(self, pid: int) -> PrimitiveStats:
        node = self.library.nodes_[pid]
        key = (id(node), node.version, len(node.exemplars))
        hit = self._stats.get(pid)
        if hit is None or hit[0] != key:
            hit = self._stats[pid] = (key, self._calibrate(pid))
        return hit[1]

    # ------------------------------------------------------------------ calibration
    def calibrate(self, features: np.ndarray, false_alarm: float = 0.01, floor: float = 2.0) -> dict:
        """Set each signal's threshold from a normal stream the learner did not watch.

        The monitor watches ``features`` (a normal performance: no anomalies)
        and sets every signal's threshold to the larger of its empirical
        ``1 - false_alarm / 6`` quantile over those segments and the Gaussian
        tail at that level (mean + z_q x the spread's 95% upper confidence
        bound: a short stream's largest value is a poor quantile), at least ``floor``. Six signals, each
        ``false_alarm / 6``: about ``false_alarm`` of normal segments flagged
        in all. "Unknown movement" is the library's own acceptance rule and
        is not changed. The stream's reports are discarded (:meth:`reset`).

        Parameters
        ----------
        features : ndarray, shape (T, K)
            Pose features of normal behaviour, not the stream the learner watched.
        false_alarm : float
            Target share of normal segments flagged, in (0, 0.5).
        floor : float
            Smallest threshold, in standard deviations.

        Returns
        -------
        dict
            ``thresholds`` (per signal), ``segments`` (normal segments used), ``values`` (how
            many per signal) and ``false_alarm``.

        Raises
        ------
        ValueError
            A bad ``false_alarm``, or a stream with fewer than 10 known, moving segments.
        """
        from scipy.stats import chi2, norm

        if not (0 < false_alarm < 0.5):
            raise ValueError(f"false_alarm must be in (0, 0.5), got {false_alarm!r}")
        self.reset()
        reps = [r for r in self.watch(features) if not r.idle and r.primitive is not None]
        self.reset()
        if len(reps) < 10:
            raise ValueError(
                f"the calibration stream gave {len(reps)} known, moving segments; calibrating needs at "
                "least 10: give a longer normal performance"
            )
        q = 1.0 - false_alarm / len(SIGNALS)
        out = {}
        for k in SIGNALS:
            v = np.array([excess(r.z)[k] for r in reps if k in r.z])
            if len(v) < 5:  # too few (the order needs trained rows): keep the default
                out[k] = self.thresholds[k]
                continue
            # the spread's 95% upper confidence bound: a quantile this far out, from tens of
            # segments, is an extrapolation, and an underestimate costs false alarms
            sd = float(np.std(v, ddof=1)) * np.sqrt((len(v) - 1) / chi2.ppf(0.05, len(v) - 1))
            tail = float(np.mean(v) + norm.ppf(q) * sd)
            out[k] = max(float(np.quantile(v, q)), tail, float(floor))
        self.thresholds = out
        log.info("monitor calibrated on %d segments: %s", len(reps), {k: round(v, 2) for k, v in out.items()})
        return {
            "thresholds": dict(out),
            "segments": len(reps),
            "values": {k: sum(k in r.z for r in reps) for k in SIGNALS},
            "false_alarm": float(false_alarm),
        }

    def _pose(self, z: np.ndarray) -> np.ndarray:
        return z[:, : self.library.n_features]

    def _calibrate(self, pid: int) -> PrimitiveStats:
        c, lib = self.config, self.library
        node = lib.nodes_[pid]
        seqs = [e.frames for e in node.exemplars]
        if len(seqs) >= 3 and lib.config.held_out_folds >= 2:
            held = lib.held_out_scores(seqs)
        else:
            held = np.asarray(node.member_ll, dtype=float)
        poses = [self._pose(z) for z in seqs]
        return PrimitiveStats(
            loglik=_mean_sd(held, c.loglik_floor),
            log_duration=_mean_sd(np.log([len(x) for x in poses]), c.spread_floor),
            log_speed=_mean_sd(
                np.log([max(mean_speed(x, self.rate, c.smooth), 1e-9) for x in poses]), c.spread_floor
            ),
            log_amplitude=_mean_sd(np.log([max(motion_range(x), 1e-9) for x in poses]), c.spread_floor),
            log_roughness=_mean_sd(
                np.log([max(roughness(x, c.smooth), 1e-9) for x in poses]), c.spread_floor
            ),
        )

    def _calibrate_order(self) -> tuple[float, float] | None:
        ids = recognise_watched(self.learner)
        self._watched = watched_transitions(ids, self.upper.transmat_.shape[0])
        s = []
        for a, b in zip(ids[:-1], ids[1:], strict=True):
            if a is not None and b is not None and self._trained(a):
                s.append(self._surprise(a, b))
        if len(s) < 2:
            return None
        return _mean_sd(np.array(s), self.config.order_floor)

    def _trained(self, pid: int) -> bool:
        return pid < len(self.upper.trained_) and bool(self.upper.trained_[pid])

    def _surprise(self, a: int, b: int) -> float:
        return float(-np.log(max(self.upper.transmat_[a, b], 1e-300)))

    def _order_z(self, a: int, b: int, order: tuple[float, float]) -> tuple[float, float]:
        """The surprise of ``a -> b`` and its z against the watched transitions.

        The upper HMM learned online, within partial sequences cut wherever a
        segment was not yet known (often at a change of exercise), so a
        transition the learner watched may be in none of them and its row give
        it almost nothing. Watched, it is not unusual when it comes again: its z
        is at most 1.
        """
        sur = self._surprise(a, b)
        z = (sur - order[0]) / order[1]
        w = self._watched
        if w is not None and a < len(w) and b < len(w) and w[a, b] > 0:
            z = min(z, 1.0)
        return sur, z

    # ------------------------------------------------------------------ streaming
    def push(self, frame: np.ndarray) -> list[MonitorReport]:
        """Add one frame of pose features, shape (K,); return the reports of the segments it let out.

        Raises
        ------
        ValueError
            A bad frame (wrong length, NaN): nothing changes, push the next one.
        """
        out = [self._assess(s) for s in self.segmenter.push(frame)]
        self.n_frames += 1
        return out

    def flush(self) -> list[MonitorReport]:
        """End of stream: the reports of the last segments."""
        return [self._assess(s) for s in self.segmenter.flush()]

    def watch(self, features: np.ndarray) -> list[MonitorReport]:
        """Monitor a whole array of frames, shape (T, K), as a stream; return every report."""
        x = as_float_array(features, "features", ndim=2, expect="a (T, K) array of pose features")
        out: list[MonitorReport] = []
        for f in x:
            out += self.push(f)
        return out + self.flush()

    # ------------------------------------------------------------------ scoring
    def assess(self, segment, frame: int | None = None) -> MonitorReport:
        """Score one segment (a :class:`~hhmm_gym.segmentation.Segment`) against the learner as it is now.

        The learner calls this for each segment before it learns from it,
        once :meth:`~hhmm_gym.learner.IncrementalHHMMLearner.start_monitoring` was called.
        """
        return self._assess(segment, frame)

    def _assess(self, seg, frame: int | None = None) -> MonitorReport:
        at = self.n_frames if frame is None else int(frame)
        rep = MonitorReport(seg.start, seg.end, at, None, None, idle=seg.idle)
        lib = self.library
        if lib.n_primitives == 0 and not seg.idle:
            rep.flags.append("unknown movement")
            self._end_run(rep)
            self.reports.append(rep)
            return rep
        if seg.idle or len(seg.frames) < max(lib.config.min_frames, 2):
            rep.idle = True
            self._end_run(rep)
            self.reports.append(rep)
            return rep
        z = lib.observation(seg.frames)
        best, ll, _ = lib.recognise_observation(z)  # the observation made once
        per = ll / len(z)
        near = best if best is not None else lib.primitives[int(np.argmax(per))]
        rep.primitive, rep.nearest = best, near
        st = self._stats_of(near)
        pose = self._pose(z)
        m, s = st.loglik
        rep.z["loglik"] = (m - float(per[lib.primitives.index(near)])) / s
        m, s = st.log_duration
        rep.z["duration"] = (np.log(len(pose)) - m) / s
        m, s = st.log_speed
        rep.z["speed"] = (np.log(max(mean_speed(pose, self.rate, self.config.smooth), 1e-9)) - m) / s
        m, s = st.log_amplitude
        rep.z["amplitude"] = (np.log(max(motion_range(pose), 1e-9)) - m) / s
        m, s = st.log_roughness
        rep.z["shake"] = (np.log(max(roughness(pose, self.config.smooth), 1e-9)) - m) / s
        if (
            best is not None
            and self._prev is not None
            and self.order is not None
            and self._trained(self._prev)
        ):
            sur, rep.z["order"] = self._order_z(self._prev, best, self.order)
            self._run.append(sur)
        th = self.thresholds
        rep.level = float(max(v / th[k] for k, v in excess(rep.z).items()))
        rep.score = float(
            max(
                rep.z["loglik"],
                abs(rep.z["duration"]),
                abs(rep.z["speed"]),
                abs(rep.z["amplitude"]),
                rep.z["shake"],
                rep.z.get("order", 0.0),
            )
        )
        if best is None:
            rep.flags.append("unknown movement")
        else:
            what = []
            if rep.z["duration"] > th["duration"] or rep.z["speed"] < -th["speed"]:
                what.append("slower")
            if rep.z["duration"] < -th["duration"] or rep.z["speed"] > th["speed"]:
                what.append("faster")
            if rep.z["amplitude"] < -th["amplitude"]:
                what.append("smaller")
            if rep.z["amplitude"] > th["amplitude"]:
                what.append("larger")
            if rep.z["shake"] > th["shake"]:
                what.append("shaky")
            if rep.z["loglik"] > th["loglik"] and not what:
                what.append("unlikely")
            rep.flags += [f"unusual execution: {w}" for w in what]
            if rep.z.get("order", 0.0) > th["order"]:
                rep.flags.append("unusual order")
        if best is None:
            self._end_run(rep)
        else:
            self._prev = best
            rep.sequence_surprise = float(np.mean(self._run)) if self._run else None
        self.reports.append(rep)
        return rep

    def _end_run(self, rep: MonitorReport) -> None:
        rep.sequence_surprise = float(np.mean(self._run)) if self._run else None
        self._prev, self._run = None, []

    # ------------------------------------------------------------------ output
    def summary(self) -> dict:
        """Counts of each flag and the score's spread over the reports so far."""
        moving = [r for r in self.reports if not r.idle]
        flags: dict[str, int] = {}
        for r in moving:
            for f in r.flags:
                flags[f] = flags.get(f, 0) + 1
        scores = np.array([r.score for r in moving]) if moving else np.zeros(1)
        return {
            "segments": len(moving),
            "flagged": sum(bool(r.flags) for r in moving),
            "flags": flags,
            "score_median": float(np.median(scores)),
            "score_max": float(scores.max()),
        }
