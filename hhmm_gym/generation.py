"""New motion from what was learned: primitive sequences from the upper HMM, joined smoothly.

Each primitive's trajectory is its HMM's smoothed mean path
(:meth:`~hhmm_gym.hmm.GaussianHMM.generate_mean_trajectory`). Consecutive
primitives are joined without a jump in pose or velocity: the second one is
bent by a cubic Hermite correction over its first ``blend`` frames,

    d(u) = p h(u) + v T g(u),  h = 1 - 3u^2 + 2u^3,  g = u - 2u^2 + u^3,  u = t / T,

where p is the gap in pose and v the gap in velocity at the join (T the
blend length in frames), so the joined path starts where the previous one
ended, moving as it moved, and is back on its own course at u = 1.
Pose features carry no position on the floor, so the feet on the floor are
held where they are: the root moves in the floor plane and the legs bend by
damped least squares IK (:func:`~hhmm_gym.motion.contacts.pin_feet`,
``feet="pin"``), or only the root moves (:func:`~hhmm_gym.motion.humanoid.plant_feet`,
``feet="plant"``, which holds one foot but not two that move apart).

``motion="sampled"`` plays a new repetition of each primitive instead of its
mean path: durations drawn from its HMM's self-transitions, poses from the
variation of the repetitions it was trained on
(:mod:`hhmm_gym.primitives.sampling`), so no two repetitions are the same.

For generation the upper HMM's rows that no partial sequence trained (a
primitive formed late in the stream) are trained on the stored segments
re-scored by the final primitives (:func:`generation_upper`), and
:func:`routine` draws whole routines, bouts of one exercise and changes
between exercises, as the demonstrator did them (:class:`~hhmm_gym.upper.RoutineModel`).
"""

from __future__ import annotations

import copy
import logging

import numpy as np

from .motion import Motion, feature_names, features_to_qpos
from .motion.contacts import pin_feet
from .motion.humanoid import N_HINGES, foot_tracks, hinge_ranges, plant_feet
from .primitives.sampling import repetition_model, sample_repetition, state_means
from .upper import RoutineModel, UpperHMM
from .validation import check_choice

logger = logging.getLogger(__name__)

#: What ``sequence_motion`` plays for each primitive.
MOTIONS = ("mean", "sampled")
#: How it keeps the feet on the floor from sliding.
FEET = ("pin", "plant")


def place_feet(qpos: np.ndarray, rate: float, feet: str = "pin") -> np.ndarray:
    """Poses (T, 63) rebuilt from features, with the feet on the floor held (``"pin"``) or the root
    moved over them (``"plant"``)."""
    check_choice(feet, "feet", FEET)
    return pin_feet(qpos, rate) if feet == "pin" else plant_feet(qpos)


def join(trajectories: list[np.ndarray], blend: int = 10) -> np.ndarray:
    """Concatenate feature trajectories with C1-continuous joins.

    Parameters
    ----------
    trajectories : list of ndarray, each shape (T_i, F), T_i >= 2
    blend : int
        Frames over which each join is corrected (capped at a trajectory's
        length; a trajectory of a few frames cannot absorb a large gap smoothly).

    Returns
    -------
    ndarray, shape (sum T_i, F)
    """
    if not trajectories:
        raise ValueError("nothing to join")
    if int(blend) != blend or blend < 0:
        raise ValueError(f"blend must be a whole number of frames >= 0, got {blend}")
    if len(trajectories[0]) < 2:
        raise ValueError("every trajectory needs at least 2 frames")
    out = [np.asarray(trajectories[0], dtype=np.float64)]
    for tr in trajectories[1:]:
        tr = np.array(tr, dtype=np.float64)
        if len(tr) < 2:
            raise ValueError("every trajectory needs at least 2 frames")
        prev = out[-1]
        end, end_vel = prev[-1], prev[-1] - prev[-2]
        # the first frame of tr follows the previous end by one step of the previous velocity
        p = (end + end_vel) - tr[0]
        v = end_vel - (tr[1] - tr[0])
        T = max(2, min(blend, len(tr)))
        u = np.arange(T)[:, None] / (T - 1)
        h = 1 - 3 * u**2 + 2 * u**3
        g = u - 2 * u**2 + u**3
        tr[:T] += p * h + v * (T - 1) * g
        out.append(tr)
    return np.concatenate(out)


class PrimitiveSampler:
    """New repetitions of a library's primitives, seeded (see :mod:`hhmm_gym.primitives.sampling`).

    For the CMU humanoid's pose features each repetition also carries the
    feet's height above the floor, drawn with the poses from the
    repetitions' own (the lower sole's clearance, per aligned state), so
    that a sampled repetition can be put on the floor as its repetitions were
    (:func:`ground`): stretching angles and adding their detail would
    otherwise lift or sink the feet.

    Parameters
    ----------
    library : PrimitiveLibrary
    rng : numpy.random.Generator
    scale : float
        Spread of the poses relative to the repetitions' (0: timing varies, poses are the HMM's).
    restore : bool
        Stretch each feature to the repetitions' mean range.
    """

    def __init__(self, library, rng: np.random.Generator, scale: float = 1.0, restore: bool = True) -> None:
        if not np.isfinite(scale) or scale < 0:
            raise ValueError(f"scale must be a finite number >= 0, got {scale}")
        self.library, self.rng, self.scale, self.restore = library, rng, float(scale), bool(restore)
        self._models: dict[int, tuple[object, int]] = {}

    def _model(self, pid: int):
        if pid not in self._models:
            lib = self.library
            ex = [e.frames for e in lib.nodes_[pid].exemplars]
            poses = [lib.pose_frames(x) for x in ex]
            carried = None
            if poses and poses[0].shape[1] == len(feature_names()):  # the humanoid's pose features
                carried = [_clearance(features_to_qpos(p))[:, None] for p in poses]
            self._models[pid] = (repetition_model(lib.model(pid), ex, carried), ex[0].shape[1])
        return self._models[pid]

    def draw(self, pid: int) -> tuple[np.ndarray, np.ndarray | None]:
        """One repetition of primitive ``pid``: pose features (T, K), T >= 2, and the feet's
        clearance above the floor (T,) (None for features other than the humanoid's)."""
        rep, width = self._model(pid)
        z = sample_repetition(rep, self.rng, self.scale, self.restore)
        clear = z[:, width] if z.shape[1] > width else None
        return self.library.pose_frames(z[:, :width]), clear

    def __call__(self, pid: int) -> np.ndarray:
        """One repetition of primitive ``pid``: pose features, shape (T, K), T >= 2."""
        return self.draw(pid)[0]


def can_sample(library) -> bool:
    """Whether every primitive is a single-chain HMM, which sampled motion needs (not a factorial one)."""
    try:
        for p in library.primitives:
            state_means(library.model(p))
    except ValueError:
        return False
    return True


def _clearance(qpos: np.ndarray) -> np.ndarray:
    """Height (m) of the lower sole above the lowest it reaches in the motion, shape (T,)."""
    _, low = foot_tracks(qpos)
    lowest = low.min(axis=1)
    return lowest - lowest.min()


def ground(qpos: np.ndarray, clearance: np.ndarray) -> np.ndarray:
    """Poses (T, 63) with the root raised or lowered so the lower sole is ``clearance`` (T,) above the floor.

    The floor is the model's (z = 0); ``clearance`` is clipped at 0 (no foot below it).
    """
    q = np.array(qpos, dtype=float)
    c = np.maximum(np.asarray(clearance, dtype=float), 0.0)
    if c.shape != (len(q),):
        raise ValueError(f"clearance must have one value per frame ({len(q)}), got shape {c.shape}")
    _, low = foot_tracks(q)
    q[:, 2] += c - low.min(axis=1)
    return q


def sampled_qpos(
    library, names: list[int], rate: float, rng: np.random.Generator, blend: int = 10, feet: str = "pin"
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A sampled repetition of each primitive, joined, within the joint limits, on the floor, feet held.

    Returns
    -------
    qpos : ndarray, shape (T, 63)
    features : ndarray, shape (T, K)
        The joined pose features before they became poses (hinges within their ranges).
    starts : ndarray of int, shape (len(names),)
        The first frame of each primitive.
    """
    sampler = PrimitiveSampler(library, rng)
    drawn = [sampler.draw(pid) for pid in names]
    trajs = [f for f, _ in drawn]
    feats = within_limits(join(trajs, blend))
    q = features_to_qpos(feats)
    if all(c is not None for _, c in drawn):
        q = ground(q, join([c[:, None] for _, c in drawn], blend)[:, 0])
    starts = np.cumsum([0] + [len(t) for t in trajs[:-1]])
    return place_feet(q, rate, feet), feats, starts


def within_limits(features: np.ndarray) -> np.ndarray:
    """Pose features (T, K) with the hinge angles (the first 56 columns) clipped to the humanoid's ranges.

    Sampled repetitions add their repetitions' spread and detail to paths that
    already run near the limits (the retargeted recordings themselves break
    them in 6% of values), so they are kept inside, as a robot's joints would be.
    """
    f = np.array(features, dtype=float)
    lo, hi = hinge_ranges().T
    f[:, :N_HINGES] = np.clip(f[:, :N_HINGES], lo, hi)
    return f


def sequence_motion(
    library,
    names: list[int],
    rate: float,
    blend: int = 10,
    motion: str = "mean",
    rng: np.random.Generator | None = None,
    feet: str = "pin",
) -> Motion:
    """A Motion performing primitives ``names`` (ids) one after another, joined smoothly.

    Parameters
    ----------
    library : PrimitiveLibrary
    names : list of int
    rate : float
    blend : int
    motion : {"mean", "sampled"}
        Each primitive's mean path, or a new repetition drawn from its HMM and
        repetitions (its hinge angles kept within the joint ranges, :func:`within_limits`).
    rng : numpy.random.Generator, optional
        Required for ``"sampled"``.
    feet : {"pin", "plant"}
        See :func:`place_feet`.

    Labels: one per frame, the index of the primitive in ``library.primitives`` order.
    """
    check_choice(motion, "motion", MOTIONS)
    check_choice(feet, "feet", FEET)
    if motion == "sampled":
        if rng is None:
            raise ValueError(
                "sampled motion needs a seeded numpy Generator (rng=np.random.default_rng(seed))"
            )
        qpos, _, starts = sampled_qpos(library, names, rate, rng, blend, feet)
    else:
        trajs = [library.trajectory(pid) for pid in names]
        starts = np.cumsum([0] + [len(t) for t in trajs[:-1]])
        qpos = place_feet(features_to_qpos(join(trajs, blend)), rate, feet)
    ends = np.append(starts[1:], len(qpos))
    labels = [np.full(b - a, pid) for pid, a, b in zip(names, starts, ends, strict=True)]
    label_names = [library.name(p) for p in library.primitives]
    return Motion(
        qpos,
        rate,
        "generated:" + " ".join(label_names[i] for i in names),
        np.concatenate(labels),
        label_names,
        starts,
    )


def sample_sequence(upper, n: int, rng: np.random.Generator, start: int | None = None) -> list[int]:
    """Primitive ids drawn from the upper HMM (walks stop at untrained rows; see :meth:`UpperHMM.sample`)."""
    return upper.sample(n, random_state=rng, start=start)


def watched_stream(learner) -> tuple[list[int | None], list[np.ndarray]]:
    """Each watched segment re-recognised by the final library, and the score runs for the upper HMM.

    Returns
    -------
    ids : list of int or None
        One per segment (None: idle, skipped, unknown, or its frames no longer kept).
    runs : list of ndarray, each shape (T_r, M), T_r >= 2
        Log-likelihoods under every primitive of each run of consecutive recognised segments.
    """
    from .evaluation.recognition import recognise_watched  # evaluation imports this module

    ids = recognise_watched(learner)
    frames = learner.watched_frames()
    runs, cur = [], []
    for i, f in zip(ids, frames, strict=True):
        if i is None or f is None:
            if len(cur) >= 2:
                runs.append(np.stack(cur))
            cur = []
        else:
            cur.append(learner.library.score(f))
    if len(cur) >= 2:
        runs.append(np.stack(cur))
    return ids, runs


def generation_upper(learner) -> tuple[UpperHMM, np.ndarray]:
    """A copy of the learner's upper HMM with its untrained rows trained on the stored segments.

    Returns
    -------
    upper : UpperHMM
        The learner's own is unchanged.
    trained : ndarray of int
        The rows trained here (:meth:`UpperHMM.train_untrained`); rows still
        untrained have no stored segment after which to learn them.
    """
    upper = copy.deepcopy(learner.upper)
    n = learner.library.n_primitives
    while upper.n_states < n:
        upper.add_state()
    if upper.trained_.all():
        return upper, np.zeros(0, dtype=int)
    _, runs = watched_stream(learner)
    rows = upper.train_untrained(runs) if runs else np.zeros(0, dtype=int)
    left = np.flatnonzero(~upper.trained_)
    if len(left):
        logger.info("upper HMM rows %s stay untrained: no stored segment follows them", left.tolist())
    return upper, rows


def routine(learner, upper: UpperHMM | None = None) -> RoutineModel:
    """The routine structure of what ``learner`` watched (:class:`~hhmm_gym.upper.RoutineModel`).

    ``upper`` defaults to :func:`generation_upper`'s; its transitions drive each bout.
    """
    ids, _ = watched_stream(learner)
    upper = upper if upper is not None else generation_upper(learner)[0]
    labels = [learner.library.nodes_[p].majority_label() for p in learner.library.primitives]
    return RoutineModel.fit(ids, upper.transmat_, labels)


def primitive_frames(library) -> dict[int, float]:
    """Each primitive's mean exemplar length (frames), the length of its generated path."""
    return {
        p: float(np.mean([len(e.frames) for e in library.nodes_[p].exemplars])) for p in library.primitives
    }
