"""The incremental HHMM learner: segmenter -> primitives -> partial sequences -> upper HMM, per frame.

One module, one class (above the usual 400 lines): the per-frame pipeline and its prediction share
the learner's state.
"""

from __future__ import annotations

import logging
from collections import deque
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from . import backend, state_checks
from .errors import BadFrameError, FormatError
from .hmm.validation import stacked
from .persistence import load_state, read_meta, save_state
from .primitives import LibraryConfig, PrimitiveLibrary
from .primitives.online import OnlineRecognizer
from .saving import Saved
from .segmentation import OnlineSegmenter, SegmenterConfig
from .segmentation.compiled import kernels as _compiled  # the per-frame kernels, on first use
from .upper import PartialSequences, UpperHMM
from .validation import as_float_array, check_finite, check_number, check_numbers

log = logging.getLogger(__name__)
FORMAT = "hhmm-gym-learner"
FORMAT_VERSION = 4
# Older versions this code still reads (version 3: the HMMs share one vocabulary, hhmm_gym.hmm.base;
# version 4: the per-frame labels, ``online``).
FORMAT_READS = (2, 3)
MAX_KEPT = 10**9  # most frames matched or segments kept (a deque's length must fit a C size)


def _mean_square(d: np.ndarray) -> float:
    return float(d @ d) / len(d)


_NO_PATH = np.zeros((1, 1))  # act()'s kernel takes a path even where there is none to follow
_F8 = np.dtype(np.float64)  # `a.dtype is _F8`: the quick test of the fast paths (else the full checks)


class _RecentRows:
    """The learner's last ``match_frames`` frames stacked, oldest first: what :meth:`act` matches.

    ``rows[-count:]`` equals ``np.stack(list(learner._recent)[-match_frames:])``,
    kept up to date by ``observe`` instead of stacked again for every frame.
    A cache: not saved (``_rows_cache`` is among the learner's ``_saved.caches``),
    and stacked afresh when missing or out of step with ``_recent``.

    Attributes
    ----------
    rows : ndarray, shape (match_frames, D)
    count : int
        Rows filled (the last ``count``).
    last : ndarray
        The newest frame, as held in ``_recent`` (identity marks the cache as current).
    serial : int
        Frames added since it was stacked (what :class:`_MatchErrors` follows).
    """

    def __init__(self, recent: deque, keep: int) -> None:
        frames = list(recent)[-keep:]
        self.rows = np.zeros((keep, len(frames[-1])))
        self.rows[keep - len(frames) :] = frames
        self.count, self.last = len(frames), frames[-1]
        self.serial = 0

    def add(self, x: np.ndarray) -> None:
        """``x`` was appended to ``_recent``."""
        self.rows[:-1] = self.rows[1:]
        self.rows[-1] = x
        self.count = min(self.count + 1, len(self.rows))
        self.last = x
        self.serial += 1


class _MatchErrors:
    """Squared errors between the recent frames and every frame of the primitives' paths.

    Kept with the gathered paths (``_match``, rebuilt whenever the library
    changes), row for row with a :class:`_RecentRows`: each new frame adds
    one row (:func:`~hhmm_gym.segmentation.kernels.window_match`).

    Attributes
    ----------
    errors : ndarray, shape (match_frames, N)
    rows : _RecentRows or None
        The rows the errors were worked out for, and ``serial``, their count of frames then.
    serial : int
    """

    def __init__(self, keep: int, n_path_frames: int) -> None:
        self.errors = np.zeros((keep, n_path_frames))
        self.rows: _RecentRows | None = None
        self.serial = 0

    def plan(self, rows: _RecentRows) -> tuple[bool, int]:
        """``(shift, fill_from)`` for :func:`~hhmm_gym.segmentation.kernels.window_match` to bring the
        errors up to ``rows``; the errors are then taken as theirs."""
        w = len(self.errors)
        if self.rows is rows and self.serial == rows.serial:
            plan = False, w
        elif self.rows is rows and self.serial == rows.serial - 1:
            plan = True, w - 1
        else:
            plan = False, w - rows.count
        self.rows, self.serial = rows, rows.serial
        return plan


@dataclass(frozen=True)
class LearnerConfig:
    """Settings of :class:`IncrementalHHMMLearner`; each stage's own config inside.

    Attributes
    ----------
    rate : float
        Frames per second of the stream.
    segmenter : SegmenterConfig
    library : LibraryConfig
    new_state_prob, min_visits, min_prob, prune : float
        The upper HMM's settings (:class:`hhmm_gym.upper.UpperHMM`).
    match_frames : int
        Recent frames matched against the primitives' trajectories to predict the next pose.
    max_history : int
        Segments kept (with their frames) for the offline comparison model and reports
        (:meth:`IncrementalHHMMLearner.watched_frames`). Both at most :data:`MAX_KEPT`.
        The default, 1000 segments, is 13-23 minutes of the streams here (43-75 segments a
        minute) and about 35 MB of 112 pose features: what bounds the learner's memory over
        a long stream, where everything else it keeps is capped per primitive.
    online_restart, online_upper_weight : float
        The per-frame recognition of the movement in progress
        (:class:`~hhmm_gym.primitives.online.OnlineRecognizer`: ``restart``, ``upper_weight``).
    """

    rate: float = 30.0
    segmenter: SegmenterConfig = field(default_factory=SegmenterConfig)
    library: LibraryConfig = field(default_factory=LibraryConfig)
    new_state_prob: float = 0.01
    min_visits: float = 0.5
    min_prob: float = 1e-3
    prune: float = 30.0
    match_frames: int = 5
    max_history: int = 1000
    online_restart: float = 1e-3
    online_upper_weight: float = 0.0

    def __post_init__(self) -> None:
        check_number(self.rate, "LearnerConfig.rate", 0, open_low=True)
        check_numbers(self, ("match_frames", "max_history"), 1, MAX_KEPT, integer=True)
        check_numbers(self, ("online_restart", "online_upper_weight"), 0, 1)
        check_numbers(self, ("new_state_prob", "min_prob"), 0, 1, open_low=True, open_high=True)
        check_numbers(self, ("min_visits", "prune"), 0)
        if not isinstance(self.segmenter, SegmenterConfig) or not isinstance(self.library, LibraryConfig):
            raise ValueError(
                "LearnerConfig.segmenter and .library must be a SegmenterConfig and a LibraryConfig"
            )

    def to_dict(self) -> dict:
        return asdict(self)


@dataclass
class Event:
    """Something an observed frame caused.

    ``kind`` is ``"segment"`` (a segment came out of the segmenter; ``segment``
    is its index in :attr:`IncrementalHHMMLearner.segments`), ``"recognised"``
    (``primitive``), ``"formed"`` (a new ``primitive``), ``"merged"`` (two
    primitives were one movement and are now ``primitive``; ids above the
    other one shift down: events returned before it keep the ids of their
    time, :attr:`IncrementalHHMMLearner.segments` follows) or ``"update"``
    (the upper HMM trained on a partial sequence of ``sequence`` primitive ids),
    or, once :meth:`IncrementalHHMMLearner.start_monitoring` was called,
    ``"monitor"`` (``report``: a :class:`~hhmm_gym.monitor.MonitorReport`, how
    normal the segment was against what was learned before it).
    """

    kind: str
    frame: int
    segment: int | None = None
    primitive: int | None = None
    sequence: list[int] | None = None
    report: object | None = None


def _restore(learner: IncrementalHHMMLearner) -> None:
    """A loaded learner made ready to go on: ``act``'s paths gathered afresh, and the deques that
    files written before them held as lists."""
    learner._traj = {}
    learner._match = None
    learner.history = deque(learner.history, maxlen=learner.config.max_history)
    learner._recent = deque(learner._recent, maxlen=learner.config.match_frames + 1)
    if learner.online is None:  # a file from before the per-frame labels: none for what it watched
        c = learner.config
        learner.online = OnlineRecognizer(c.online_restart, c.online_upper_weight)
        learner.online.skip(learner.n_frames)


class IncrementalHHMMLearner:
    """Learns motion primitives and their sequencing online, as frames arrive.

    The learner takes any feature vector; the first frame it observes fixes the width (a later
    frame of another width is refused), so give it frames of one extractor, such as
    :func:`hhmm_gym.motion.pose_features`' 59 per frame.

    Parameters
    ----------
    config : LearnerConfig, optional

    Attributes
    ----------
    segmenter : OnlineSegmenter
    library : PrimitiveLibrary
    upper : UpperHMM
    segments : list of dict
        One record per segment: start, end, idle, primitive (or None), formed, label.
    tables : list of dict
        The upper transition matrix after each incremental update (for Tables I-III).
    online : OnlineRecognizer
        The movement in progress, frame by frame: ``online.label`` (the last frame's primitive,
        -1 before the first one forms) and ``online.labels`` (every frame's, as labelled then).
    n_frames : int
    prediction : dict
        Squared-error sums of :meth:`act`'s predictions and of copying the frame, per feature.

    Examples
    --------
    >>> learner = IncrementalHHMMLearner()
    >>> for frame in features:                 # doctest: +SKIP
    ...     events = learner.observe(frame)
    >>> learner.flush()                         # doctest: +SKIP
    >>> learner.save("learner.npz")             # doctest: +SKIP
    """

    # what a learner file holds of it (hhmm_gym.saving)
    _saved = Saved(
        attributes={
            "_labels", "_labels_start", "_pending_prediction", "_recent", "_traj", "_velocity_prediction",
            "config", "finished", "history", "library", "n_frames", "online", "prediction", "segmenter",
            "segments", "sequences", "tables", "upper"
        },
        legacy={"online": None},  # files from before the per-frame labels
        caches={"_match", "_rows_cache", "monitor"},
        check=state_checks.learner_state,
        restore=_restore,
    )  # fmt: skip

    monitor = None  # an ActivityMonitor once start_monitoring() is called; never saved

    def __init__(self, config: LearnerConfig | None = None) -> None:
        self.config = config or LearnerConfig()
        c = self.config
        self.segmenter = OnlineSegmenter(rate=c.rate, config=c.segmenter)
        self.library = PrimitiveLibrary(rate=c.rate, config=c.library)
        self.upper = UpperHMM(0, c.new_state_prob, c.min_visits, c.min_prob, c.prune)
        self.online = OnlineRecognizer(c.online_restart, c.online_upper_weight)
        self.sequences = PartialSequences()
        self.segments: list[dict] = []
        self.history: deque[np.ndarray] = deque(maxlen=c.max_history)  # frames of the last segments
        self.tables: list[dict] = []
        self.n_frames = 0
        self.finished = False
        self._labels: list = []
        self._labels_start = 0
        self._recent: deque[np.ndarray] = deque(maxlen=c.match_frames + 1)
        self._pending_prediction: np.ndarray | None = None
        self._traj: dict[int, tuple[tuple, np.ndarray]] = {}
        self._match: tuple | None = None  # act()'s paths, concatenated
        self.prediction = {"n": 0, "sse": 0.0, "copy_sse": 0.0, "velocity_sse": 0.0}
        self._velocity_prediction: np.ndarray | None = None

    def start_monitoring(self, config=None):
        """From now on, also judge each segment against what was learned before it.

        Every segment then gives an ``Event("monitor", ..., report=...)``
        (:class:`~hhmm_gym.monitor.MonitorReport`: z values, score, flags) before
        the learner learns from it. Not saved with the learner.

        Parameters
        ----------
        config : MonitorConfig, optional

        Returns
        -------
        ActivityMonitor
            Also ``self.monitor``.
        """
        from .monitor import ActivityMonitor

        self.monitor = ActivityMonitor(self, config, live=True)
        return self.monitor

    # ------------------------------------------------------------------ stream
    def observe(self, frame: np.ndarray, label: str | None = None) -> list[Event]:
        """Run one frame through the whole pipeline.

        Parameters
        ----------
        frame : array-like, shape (D,)
            Pose features (as ``DemoStream-v0`` observes them).
        label : str, optional
            The true label of the frame, kept only to name primitives in reports.

        Returns
        -------
        list of Event

        Raises
        ------
        ValueError
            A bad frame (wrong length, NaN, not real numbers: complex, text or
            dates): nothing learned is lost and the next good frame continues
            normally. The learner keeps a copy of each frame, so the caller may
            reuse one buffer for every frame.
        """
        if self.finished:
            raise RuntimeError("this learner was flushed (end of stream); load a checkpoint to go on")
        if label is not None and not isinstance(label, str):
            raise BadFrameError(
                f"label must be a str or None, got {type(label).__name__}; nothing was stored"
            )
        segs = self.segmenter.push(frame)  # validates first: a bad frame changes nothing
        # the segmenter's checked copy: the caller may read the next frame into its buffer
        x = self.segmenter.last_frame
        if self._pending_prediction is not None:
            self._score_prediction(x)
        rows = self.__dict__.get("_rows_cache")
        if (
            rows is not None
            and self._recent
            and rows.last is self._recent[-1]
            and rows.rows.shape[1] == len(x)
        ):
            rows.add(x)
        else:
            self._rows_cache = None  # stacked afresh when act() asks
        self._recent.append(x)
        self._labels.append(label)
        self.n_frames += 1
        events: list[Event] = []
        for s in segs:
            events += self._segment(s)
        self.online.step(self.library, x, self.upper, len(self.tables))
        return events

    def _score_prediction(self, x: np.ndarray) -> None:
        """Add the squared errors of the pending predictions of frame ``x`` to :attr:`prediction`."""
        pred, copy, vel = self._pending_prediction, self._recent[-1], self._velocity_prediction
        scores = self.prediction
        scores["n"] += 1
        if (
            backend.compiled()
            and type(pred) is np.ndarray
            and type(copy) is np.ndarray
            and type(vel) is np.ndarray
            and pred.dtype is copy.dtype is vel.dtype is x.dtype is _F8
            and pred.shape == copy.shape == vel.shape == x.shape
        ):
            sse, copy_sse, velocity_sse = _compiled().mean_squares(x, pred, copy, vel)
        else:
            sse, copy_sse = _mean_square(pred - x), _mean_square(copy - x)
            velocity_sse = _mean_square(vel - x)
        scores["sse"] += sse
        scores["copy_sse"] += copy_sse
        scores["velocity_sse"] += velocity_sse
        self._pending_prediction = None

    def flush(self) -> list[Event]:
        """End of stream: the last segments and the last partial sequence."""
        events: list[Event] = []
        for s in self.segmenter.flush():
            events += self._segment(s)
        done = self.sequences.flush()
        if done is not None:
            events.append(self._update(done))
        self.finished = True
        return events

    def _segment(self, s) -> list[Event]:
        idx = len(self.segments)
        a, b = s.start - self._labels_start, s.end - self._labels_start
        labels = [lab for lab in self._labels[a:b] if lab]
        true = max(dict.fromkeys(labels), key=labels.count) if labels else None  # ties: the first seen
        drop = s.end - self._labels_start
        del self._labels[:drop]
        self._labels_start = s.end
        mon = self.monitor
        report = mon.assess(s, s.end) if mon is not None else None  # before it learns from the segment
        rec = self.library.observe(s, label=None if s.idle else true)
        self.segments.append(
            {
                "start": s.start,
                "end": s.end,
                "idle": s.idle,
                "primitive": rec.primitive,
                "formed": rec.formed,
                "label": true,
                "skipped": rec.skipped,
            }
        )
        self.history.append(s.frames)  # the deque drops the oldest beyond max_history
        self._match = None  # the library may have changed: act() gathers the paths again
        events = [Event("segment", s.end, segment=idx)]
        if report is not None:
            events.append(Event("monitor", s.end, segment=idx, report=report))
        if rec.primitive is not None:
            events.append(Event("recognised", s.end, segment=idx, primitive=rec.primitive))
        if rec.formed is not None:
            events.append(Event("formed", s.end, segment=idx, primitive=rec.formed))
        done = self.sequences.feed(rec)
        while self.upper.n_states < self.library.n_primitives + (rec.renumbered is not None):
            self.upper.add_state()
        if done is not None:
            events.append(self._update(done))  # in the ids from before a merge: it came before it
        if rec.renumbered is not None:
            self._renumber(*rec.renumbered, events)
            events.append(Event("merged", s.end, segment=idx, primitive=rec.renumbered[0]))
        return events

    def _renumber(self, keep: int, drop: int, events: list[Event] = ()) -> None:
        """Primitive ``drop`` was merged into ``keep``: the upper HMM, the records and ``events`` follow."""
        self.upper.merge_states(keep, drop)
        self.online.renumber(keep, drop)

        def m(i):
            return i if i is None or i < drop else (keep if i == drop else i - 1)

        for ev in events:
            ev.primitive = m(ev.primitive)
            if ev.sequence is not None:
                ev.sequence = [m(i) for i in ev.sequence]

        for rec in self.segments:
            rec["primitive"], rec["formed"] = m(rec["primitive"]), m(rec["formed"])
        for t in self.tables:  # what each row and column of an earlier table is now
            t["ids"] = [m(i) for i in t.get("ids", range(len(t["trained"])))]
            t["sequence"] = [m(i) for i in t["sequence"]]
        self._traj = {}
        self._match = None

    def _update(self, seg_loglik: np.ndarray) -> Event:
        while self.upper.n_states < seg_loglik.shape[1]:
            self.upper.add_state()
        L = np.full((len(seg_loglik), self.upper.n_states), -np.inf)
        L[:, : seg_loglik.shape[1]] = seg_loglik  # primitives born since: not there to be seen
        self.upper.update(L)
        ids = self.sequences.last_ids
        self.tables.append(
            {
                "frame": self.n_frames,
                "segment": len(self.segments) - 1,
                "sequence": ids,
                "transmat": self.upper.transmat_.copy(),
                "trained": self.upper.trained_.copy(),
            }
        )
        return Event("update", self.n_frames, segment=len(self.segments) - 1, sequence=ids)

    # ----------------------------------------------------------------- predict
    def _trajectory(self, pid: int) -> np.ndarray:
        match = getattr(self, "_match", None)
        if match is not None:  # gathered since the library last changed
            return match[3][pid]
        node = self.library.nodes_[pid]
        key = (node.version, len(node.exemplars), sum(len(e.frames) for e in node.exemplars))
        if pid not in self._traj or self._traj[pid][0] != key:
            self._traj[pid] = (key, self.library.trajectory(pid))
        return self._traj[pid][1]

    def act(self, obs: np.ndarray, horizon: int = 1) -> np.ndarray:
        """Predict the pose features ``horizon`` frames ahead (``DemoStream-v0``'s action).

        The last ``match_frames`` observed frames are matched against every
        primitive's mean trajectory; the best-matching primitive and phase
        give the step to come (at the end of a primitive, the upper HMM's
        most likely successor takes over), averaged with the step observed
        over the last two frames. With no primitive learned yet it is that
        observed step alone. :attr:`prediction` keeps the squared errors of
        this prediction, of copying the current frame, and of the observed
        step alone, so each can be compared.

        Parameters
        ----------
        obs : array-like, shape (D,)
            The current frame (already passed to :meth:`observe`).
        horizon : int

        Returns
        -------
        ndarray, shape (D,)
        """
        x = self._check_obs(obs)
        if isinstance(horizon, bool) or not isinstance(horizon, (int, np.integer)) or horizon < 1:
            raise ValueError(f"horizon must be an integer >= 1, got {horizon!r}")
        recent = self._recent
        n_recent = min(len(recent), self.config.match_frames)
        # the primitive's step to come, as (mode, path, to, at, successor, then, start): none (0),
        # path[to] - path[at] (1), or that plus successor[then] - successor[start] (2)
        step = (0, None, 0, 0, None, 0, 0)
        if self.library.n_primitives and n_recent >= 2:
            pid, k = self._best_match(self._recent_rows(), self.__dict__.get("_rows_cache"))
            tr = self._trajectory(pid)
            if k + horizon < len(tr):
                step = (1, tr, k + horizon, k, tr, 0, 0)
            else:
                row = (
                    self.upper.transmat_[pid]
                    if pid < self.upper.n_states and self.upper.trained_[pid]
                    else None
                )
                nxt = int(np.argmax(row)) if row is not None else pid
                tn = self._trajectory(nxt)
                rest = k + horizon - (len(tr) - 1)
                step = (2, tr, len(tr) - 1, k, tn, min(rest, len(tn) - 1), 0)
        mode, path, to, at, successor, then, start = step
        steady = len(recent) >= 3  # the recent step, smoothed over two frames: what the body does now
        D = len(x)
        if backend.compiled() and (mode == 0 or path.shape[1] == successor.shape[1] == D):
            pred, velocity = np.empty(D), np.empty(D)
            if mode == 0:
                path = successor = _NO_PATH  # not read
            _compiled().predict_pose(
                x, recent[-3] if steady else x, steady, float(horizon), path, to, at, successor, then,
                start, mode, pred, velocity,
            )  # fmt: skip
        else:
            vel = (x - recent[-3]) / 2 * horizon if steady else np.zeros_like(x)
            velocity = pred = x + vel
            if mode:
                move = path[to] - path[at]
                if mode == 2:
                    move = move + (successor[then] - successor[start])
                pred = x + 0.5 * (move + vel)  # the primitive's next step, steadied by the observed one
            else:
                velocity = pred.copy()  # pred goes to the caller: the score keeps its own
        self._velocity_prediction = velocity
        self._pending_prediction = pred if horizon == 1 and self._recent else None
        return pred

    def _recent_rows(self) -> np.ndarray:
        """The last ``match_frames`` observed frames, oldest first, shape (n, D): ``_recent``'s tail
        stacked (kept by ``observe``; a view, valid until the next frame)."""
        rows = self.__dict__.get("_rows_cache")
        w = self.config.match_frames
        if rows is None or rows.last is not self._recent[-1] or rows.count != min(len(self._recent), w):
            rows = self._rows_cache = _RecentRows(self._recent, w)
        return rows.rows[len(rows.rows) - rows.count :]

    def drop_prediction(self) -> None:
        """Forget the pending prediction (its frame will not come: the caller skipped it)."""
        self._pending_prediction = None

    def _check_obs(self, obs) -> np.ndarray:
        """``act``'s frame (normally the one just observed): the same checks as ``observe``'s.

        A plain 1-D float64 array of the observed width is checked in one pass over its values;
        anything else, or a frame that fails, goes through the detailed checks and their messages.
        """
        D = len(self._recent[-1]) if self._recent else None
        if (
            D is not None
            and type(obs) is np.ndarray
            and obs.dtype is _F8
            and obs.shape == (D,)
            and obs.strides == (8,)
        ):
            limit = self.config.segmenter.max_abs_value
            if _compiled().within(obs, limit) if backend.compiled() else np.abs(obs).max() <= limit:
                return obs
        x = as_float_array(
            obs, "obs", ndim=1, expect=f"one frame of shape ({D or 'D'},)", width=D,
            hint="act() on the frame given to observe()", copy=False,
        )  # fmt: skip
        if len(x) == 0:
            raise ValueError("obs must be one frame of shape (D,), one feature vector, got shape (0,)")
        check_finite(x, "obs", axes=("feature",), advice="act() on the frame given to observe()")
        limit = self.config.segmenter.max_abs_value
        if np.abs(x).max() > limit:
            raise ValueError(f"obs has a feature outside +-{limit:g}, not a pose")
        return x

    def _best_match(self, R: np.ndarray, rows: _RecentRows | None = None) -> tuple[int, int]:
        """The primitive and phase whose mean trajectory best matches ``R``, the recent frames (n, D).

        ``rows``, where given, is the :class:`_RecentRows` whose last rows ``R`` is: the compiled
        match then keeps the frames' errors against the paths from one frame to the next.
        """
        if backend.compiled():
            if getattr(self, "_match", None) is None:
                pids = self.library.primitives
                paths = [self._trajectory(p) for p in pids]
                cat, offsets = stacked(paths)
                errors = _MatchErrors(self.config.match_frames, len(cat))
                self._match = (pids, cat, offsets, dict(zip(pids, paths, strict=True)), errors)
            pids, paths, offsets, _, errors = self._match
            if paths.shape[1] != R.shape[1]:  # compiled code does not check bounds
                raise ValueError(
                    f"the primitives' paths have {paths.shape[1]} features, the frames {R.shape[1]}"
                )
            if rows is not None and rows.rows.shape == (len(errors.errors), R.shape[1]):
                shift, fill_from = errors.plan(rows)
                p, k = _compiled().window_match(
                    errors.errors, rows.rows, rows.count, shift, fill_from, paths, offsets
                )
                return pids[p], k
            p, k, _ = _compiled().best_window_match(R, paths, offsets)
            return pids[p], int(k)
        best = (np.inf, None, 0)
        for pid in self.library.primitives:
            tr = self._trajectory(pid)
            n = min(len(R), len(tr))
            win = np.lib.stride_tricks.sliding_window_view(tr, n, axis=0)  # (len-n+1, D, n)
            d = np.mean((np.swapaxes(win, 1, 2) - R[-n:][None]) ** 2, axis=(1, 2))
            k = int(np.argmin(d))
            if d[k] < best[0]:
                best = (float(d[k]), pid, k + n - 1)
        return best[1], best[2]

    # -------------------------------------------------------------- reporting
    def primitive_names(self) -> list[str]:
        """``"P3:AR"`` style names of the primitives, in id order."""
        return [self.library.name(p) for p in self.library.primitives]

    def watched_frames(self) -> list[np.ndarray | None]:
        """The frames of each of :attr:`segments` (shape (T, D)), as :attr:`history` keeps them;
        None for a segment older than the last ``max_history``."""
        segs = self.segments
        kept = list(self.history)[-len(segs) :] if self.history and segs else []
        return [None] * (len(segs) - len(kept)) + kept

    def offline_upper(self) -> UpperHMM:
        """Baum-Welch on every kept segment (idle and unknown ones too), scored by the final primitives."""
        scored = [self.library.score(f) for f in self.history if len(f) >= 2]
        if len(scored) < 2 or self.library.n_primitives == 0:
            raise ValueError("the offline model needs at least two segments and one primitive")
        L = np.stack(scored)
        return UpperHMM(self.library.n_primitives, min_prob=self.config.min_prob).fit_offline(L)

    # ------------------------------------------------------------- persistence
    def save(self, path: str | Path, extra: dict | None = None) -> Path:
        """Write the whole learner to ``path`` (npz + JSON, no pickle), atomically.

        Parameters
        ----------
        extra : dict, optional
            JSON-able metadata to keep beside it (e.g. where the stream came from).
        """
        return save_state(
            self, path, FORMAT, FORMAT_VERSION, extra={"n_frames": self.n_frames, **(extra or {})}
        )

    @classmethod
    def load(cls, path: str | Path) -> IncrementalHHMMLearner:
        """Read a learner written by :meth:`save` (a file, or a run folder holding ``learner.npz``).

        Raises
        ------
        hhmm_gym.errors.FormatError
            (a ``ValueError``) for a corrupt, truncated or foreign file, another format version,
            or any value the learner could not have written (naming the field): a file that
            loads goes on as the learner that saved it would have.
        """
        path = Path(path)
        if path.is_dir():
            path = path / "learner.npz"
        # every value checked (hhmm_gym.state_checks)
        obj = load_state(path, FORMAT, FORMAT_VERSION, FORMAT_READS)
        if not isinstance(obj, cls):
            raise FormatError(f"{path} does not hold an {cls.__name__}")
        return obj  # its caches started afresh by _restore (the class's _saved.restore)

    @staticmethod
    def read_extra(path: str | Path) -> dict:
        """The metadata saved beside a learner."""
        return read_meta(path, FORMAT, FORMAT_VERSION, FORMAT_READS)


def watch(motion, config: LearnerConfig | None = None) -> IncrementalHHMMLearner:
    """A new learner that watched a whole :class:`~hhmm_gym.motion.Motion` (pose features, frame by frame).

    The motion's labels, where it has them, only name the primitives.
    The learner is flushed at the end of the motion.
    """
    from .motion import pose_features

    learner = IncrementalHHMMLearner(config)
    if abs(motion.rate - learner.config.rate) > 1e-9:
        raise ValueError(f"the motion is at {motion.rate} Hz, the learner at {learner.config.rate} Hz")
    F = pose_features(motion).values
    for t in range(len(F)):
        learner.observe(F[t], motion.label_name(t))
    learner.flush()
    return learner
