"""Optical markers on the CMU humanoid: the front end of the paper's Fig. 1.

A motion-capture system sees markers, not joint angles. This module puts a
virtual full-body marker set on dm_control's CMU humanoid, as MuJoCo sites,
and turns any :class:`~hhmm_gym.motion.Motion` into the marker stream a
capture system would record, optionally with the faults real systems have:
sensor noise, markers missing for spans of frames (occlusion) and two
markers' labels exchanged for a while (a swap). :mod:`hhmm_gym.motion.ik`
goes back from markers to joint angles, frame by frame.

The marker set (:data:`MARKER_SET`, 41 markers) follows the layout of the
common Plug-in Gait full-body set: four head markers, C7, T10, clavicle,
sternum and an asymmetric back marker (RBAK), four pelvis markers, and on
each limb shoulder, upper arm, elbow, forearm, two wrist markers, finger and
thumb; thigh, knee, shank, ankle, heel and toe. Thigh, shank, upper-arm and
forearm markers sit at different heights on the left and right, as in a
real set, so that the two sides cannot be confused. A thumb marker and a toe
marker on the toe segment are added to the standard set because the CMU
humanoid has thumb and toe joints which the learner sees.

Coordinates are metres in MuJoCo's world frame (z up). A missing marker is
NaN in all three coordinates.
"""

from __future__ import annotations

import functools
import logging
from dataclasses import dataclass, field
from typing import NamedTuple

import mujoco
import numpy as np

from .humanoid import ROOT_OFFSET_QUAT
from .motion import Motion, check_labels, rescale_boundaries

log = logging.getLogger(__name__)


class MarkerPlacement(NamedTuple):
    """Where one marker sits on the body.

    The marker is attached to ``body``. Its position is given in the
    humanoid's reference pose (root upright, every hinge at zero): the point
    ``along`` of the way from the body's origin (its joint) to the origin of
    ``toward`` (the next joint down the limb; "" for the body's origin
    itself), moved by ``offset`` = (left, forward, up) metres.
    """

    name: str
    body: str
    toward: str
    along: float
    offset: tuple[float, float, float]


def _mirror(p: MarkerPlacement, along: float | None = None) -> MarkerPlacement:
    """The right-side twin of a left-side marker (``along`` differs for asymmetric ones)."""

    def swap(s: str) -> str:
        return "r" + s[1:] if s.startswith("l") else s

    left, fwd, up = p.offset
    return MarkerPlacement(
        "R" + p.name[1:], swap(p.body), swap(p.toward), p.along if along is None else along, (-left, fwd, up)
    )


_HEAD = [
    MarkerPlacement("LFHD", "head", "", 0.0, (0.05, 0.07, 0.14)),
    MarkerPlacement("LBHD", "head", "", 0.0, (0.05, -0.08, 0.12)),
]
_TRUNK = [
    MarkerPlacement("C7", "lowerneck", "", 0.0, (0.0, -0.06, 0.02)),
    MarkerPlacement("T10", "upperback", "", 0.0, (0.0, -0.09, 0.0)),
    MarkerPlacement("CLAV", "thorax", "", 0.0, (0.0, 0.08, 0.10)),
    MarkerPlacement("STRN", "thorax", "", 0.0, (0.0, 0.11, -0.02)),
    MarkerPlacement("RBAK", "thorax", "", 0.0, (-0.08, -0.09, 0.04)),
]
_PELVIS = [
    MarkerPlacement("LASI", "root", "", 0.0, (0.11, 0.11, 0.0)),
    MarkerPlacement("LPSI", "root", "", 0.0, (0.05, -0.09, 0.02)),
]
# (left marker, right marker's "along" where the set is asymmetric)
_ARM = [
    (MarkerPlacement("LSHO", "lclavicle", "lhumerus", 1.0, (0.0, 0.0, 0.05)), None),
    (MarkerPlacement("LUPA", "lhumerus", "lradius", 0.5, (0.0, -0.045, 0.0)), 0.35),
    (MarkerPlacement("LELB", "lhumerus", "lradius", 1.0, (0.0, -0.035, 0.02)), None),
    (MarkerPlacement("LFRM", "lradius", "lwrist", 0.5, (0.0, -0.035, 0.0)), 0.65),
    (MarkerPlacement("LWRA", "lwrist", "lhand", 0.6, (0.0, 0.03, 0.0)), None),
    (MarkerPlacement("LWRB", "lwrist", "lhand", 0.6, (0.0, -0.03, 0.0)), None),
    (MarkerPlacement("LFIN", "lhand", "lfingers", 1.0, (0.0, 0.0, 0.02)), None),
    (MarkerPlacement("LTHM", "lthumb", "", 0.0, (0.04, 0.04, 0.0)), None),
]
_LEG = [
    (MarkerPlacement("LTHI", "lfemur", "ltibia", 0.55, (0.07, 0.0, 0.0)), 0.4),
    (MarkerPlacement("LKNE", "lfemur", "ltibia", 1.0, (0.055, 0.0, 0.0)), None),
    (MarkerPlacement("LTIB", "ltibia", "lfoot", 0.4, (0.05, 0.0, 0.0)), 0.6),
    (MarkerPlacement("LANK", "ltibia", "lfoot", 1.0, (0.045, 0.0, 0.0)), None),
    (MarkerPlacement("LHEE", "lfoot", "", 0.0, (0.0, -0.06, -0.03)), None),
    (MarkerPlacement("LTOE", "ltoes", "", 0.0, (0.0, 0.04, -0.01)), None),
]


def _marker_set() -> tuple[MarkerPlacement, ...]:
    out: list[MarkerPlacement] = []
    for p in _HEAD:
        out += [p, _mirror(p)]
    out += _TRUNK
    for p in _PELVIS:
        out += [p, _mirror(p)]
    for p, right_along in _ARM + _LEG:
        out += [p, _mirror(p, right_along)]
    return tuple(out)


MARKER_SET: tuple[MarkerPlacement, ...] = _marker_set()
"""The 41 markers of the virtual full-body set, in their fixed order."""


def marker_names() -> list[str]:
    """Names of the markers of :data:`MARKER_SET`, in order (``'LFHD'``, ``'RFHD'``, ...)."""
    return [p.name for p in MARKER_SET]


def _reference_data(m: mujoco.MjModel) -> mujoco.MjData:
    d = mujoco.MjData(m)
    d.qpos[2] = 1.0
    d.qpos[3:7] = ROOT_OFFSET_QUAT
    mujoco.mj_kinematics(m, d)
    return d


@functools.lru_cache(maxsize=1)
def marker_model() -> mujoco.MjModel:
    """The CMU humanoid with one MuJoCo site per marker (named as the marker).

    The same bodies, joints and qpos layout as
    :func:`hhmm_gym.motion.humanoid.model`; only sites are added. Shared:
    do not modify.
    """
    from dm_control.suite import humanoid_CMU

    xml, assets = humanoid_CMU.get_model_and_assets()
    include = {k.removeprefix("./"): v for k, v in assets.items()}
    spec = mujoco.MjSpec.from_string(xml.decode() if isinstance(xml, bytes) else xml, include=include)
    plain = spec.compile()
    ref = _reference_data(plain)
    # (left, forward, up) in the reference pose is world (+x, -y, +z): the humanoid faces -y there
    to_world = np.array([[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, 1.0]])
    for p in MARKER_SET:
        b = plain.body(p.body).id
        start = ref.xpos[b]
        end = ref.xpos[plain.body(p.toward).id] if p.toward else start
        world = start + p.along * (end - start) + to_world @ np.asarray(p.offset)
        local = ref.xmat[b].reshape(3, 3).T @ (world - start)
        spec.body(p.body).add_site(
            name=f"marker_{p.name}", pos=local, size=[0.012, 0.0, 0.0], rgba=[1.0, 0.4, 0.0, 1.0]
        )
    return spec.compile()


@functools.lru_cache(maxsize=1)
def marker_site_ids() -> np.ndarray:
    """Site ids of the markers in :func:`marker_model`, in :data:`MARKER_SET` order, shape (41,)."""
    m = marker_model()
    return np.array([m.site(f"marker_{n}").id for n in marker_names()])


def marker_positions(qpos: np.ndarray) -> np.ndarray:
    """Where every marker is for each pose.

    Parameters
    ----------
    qpos : ndarray, shape (63,) or (T, 63)

    Returns
    -------
    ndarray, shape (41, 3) or (T, 41, 3)
        World positions (m).
    """
    q = np.asarray(qpos, dtype=float)
    m = marker_model()
    if q.shape[-1] != m.nq:
        raise ValueError(f"qpos must have {m.nq} columns, got shape {q.shape}")
    d = mujoco.MjData(m)
    ids = marker_site_ids()
    rows = np.atleast_2d(q)
    out = np.empty((len(rows), len(ids), 3))
    for t, row in enumerate(rows):
        d.qpos[:] = row
        mujoco.mj_kinematics(m, d)
        out[t] = d.site_xpos[ids]
    return out[0] if q.ndim == 1 else out


@dataclass
class Markers:
    """A stream of labelled marker positions, as a capture system records it.

    Attributes
    ----------
    positions : ndarray, shape (T, K, 3)
        World positions (m); NaN in all three coordinates where a marker
        was not seen.
    names : list of str, length K
        Marker labels (a subset of, or all of, :func:`marker_names`, or others).
    rate : float
        Frames per second.
    source : str
    labels, label_names, boundaries
        Per-frame activity labels and known boundaries, as in :class:`Motion`.
    """

    positions: np.ndarray
    names: list[str]
    rate: float
    source: str = ""
    labels: np.ndarray | None = None
    label_names: list[str] = field(default_factory=list)
    boundaries: np.ndarray | None = None

    def __post_init__(self) -> None:
        self.positions = np.asarray(self.positions, dtype=float)
        p = self.positions
        if p.ndim != 3 or p.shape[2] != 3:
            raise ValueError(f"marker positions must have shape (frames, markers, 3), got {p.shape}")
        if len(p) == 0:
            raise ValueError("a marker stream needs at least one frame")
        if p.shape[1] != len(self.names):
            raise ValueError(f"{p.shape[1]} markers in the positions but {len(self.names)} names")
        if len(set(self.names)) != len(self.names):
            raise ValueError("marker names must be unique")
        if np.isinf(p).any():
            raise ValueError("marker positions contain inf; mark a missing marker with NaN")
        if not self.rate > 0:
            raise ValueError(f"rate must be > 0 frames per second, got {self.rate}")
        self.rate = float(self.rate)
        self.labels, self.boundaries = check_labels(self.labels, self.boundaries, len(p))

    @property
    def n_frames(self) -> int:
        return len(self.positions)

    @property
    def visible(self) -> np.ndarray:
        """Which markers were seen in each frame, shape (T, K), bool."""
        return ~np.isnan(self.positions).any(axis=2)

    def resample(self, rate: float) -> Markers:
        """The stream at another frame rate, each new frame the nearest old one.

        A capture at 120 Hz read at the learner's 30 Hz keeps every fourth
        frame; nearest-frame picking keeps a missing marker missing instead
        of inventing where it was.
        """
        if not rate > 0:
            raise ValueError(f"rate must be > 0, got {rate}")
        if abs(rate - self.rate) < 1e-9:
            return self
        n = max(1, int(round(self.n_frames * rate / self.rate)))
        idx = np.clip(np.round(np.arange(n) * self.rate / rate).astype(int), 0, self.n_frames - 1)
        bounds = rescale_boundaries(self.boundaries, self.rate, rate, n)
        return Markers(
            self.positions[idx],
            list(self.names),
            rate,
            self.source,
            None if self.labels is None else self.labels[idx],
            list(self.label_names),
            bounds,
        )

    def label_name(self, frame: int) -> str | None:
        if self.labels is None or self.labels[frame] < 0:
            return None
        return self.label_names[self.labels[frame]]


MAX_NOISE_MM = 1000.0  # sensor noise (mm per coordinate) a marker stream may be given


def markers_from_motion(
    motion: Motion,
    noise_mm: float = 0.0,
    dropout: float = 0.0,
    dropout_span_s: float = 0.25,
    swaps: int = 0,
    swap_span_s: float = 0.5,
    seed: int = 0,
) -> Markers:
    """The marker stream a capture system would record of a motion.

    Parameters
    ----------
    motion : Motion
    noise_mm : float
        Standard deviation of Gaussian sensor noise on each coordinate, mm.
    dropout : float in [0, 1)
        Fraction of marker-frames missing. They go missing in spans (a
        marker occluded for a while), each span's length drawn from an
        exponential distribution of mean ``dropout_span_s`` seconds.
    dropout_span_s : float
    swaps : int
        Number of label swaps: two markers on the same or neighbouring
        segments exchange labels for a span of mean ``swap_span_s`` s.
    swap_span_s : float
    seed : int
        Seed of the ``numpy.random.Generator`` that draws the faults.

    Returns
    -------
    Markers
        With the motion's labels and boundaries.
    """
    if not (np.isfinite(noise_mm) and 0 <= noise_mm <= MAX_NOISE_MM):
        raise ValueError(
            f"noise_mm must be in [0, {MAX_NOISE_MM:g}] mm (beyond that no marker says where it is), "
            f"got {noise_mm}"
        )
    if not 0.0 <= dropout < 1.0:
        raise ValueError(f"dropout must be in [0, 1), got {dropout}")
    if swaps < 0:
        raise ValueError(f"swaps must be >= 0, got {swaps}")
    rng = np.random.default_rng(seed)
    pos = marker_positions(motion.qpos)
    if pos.ndim == 2:
        pos = pos[None]
    T, K, _ = pos.shape
    if swaps > T:
        raise ValueError(f"swaps must be at most the motion's {T} frames (one per frame), got {swaps}")
    if noise_mm > 0:
        pos = pos + rng.normal(scale=noise_mm / 1000.0, size=pos.shape)
    if swaps:
        pos = _swap(pos, swaps, max(1, int(round(swap_span_s * motion.rate))), rng)
    if dropout > 0:
        pos[_dropout_mask(T, K, dropout, max(1.0, dropout_span_s * motion.rate), rng)] = np.nan
    return Markers(
        pos,
        marker_names(),
        motion.rate,
        f"markers:{motion.source}",
        None if motion.labels is None else motion.labels.copy(),
        list(motion.label_names),
        None if motion.boundaries is None else motion.boundaries.copy(),
    )


def _dropout_mask(T: int, K: int, fraction: float, mean_span: float, rng: np.random.Generator) -> np.ndarray:
    """(T, K) bool: spans of missing frames per marker covering about ``fraction`` of all."""
    mask = np.zeros((T, K), dtype=bool)
    # spans start at a rate that, with their mean length, covers the fraction in expectation
    p_start = fraction / (mean_span * (1.0 - fraction) + fraction)
    for k in range(K):
        t = 0
        while t < T:
            if rng.random() < p_start:
                n = max(1, int(round(rng.exponential(mean_span))))
                mask[t : t + n, k] = True
                t += n
            t += 1
    return mask


def _swap(pos: np.ndarray, n: int, mean_span: int, rng: np.random.Generator) -> np.ndarray:
    """Exchange the labels of ``n`` random pairs of nearby markers for random spans."""
    out = pos.copy()
    T, K, _ = pos.shape
    d = np.linalg.norm(pos[0][:, None] - pos[0][None], axis=2)
    for _ in range(n):
        a = int(rng.integers(K))
        near = np.argsort(d[a])[1:4]  # one of its three nearest markers
        b = int(rng.choice(near))
        length = max(1, int(round(rng.exponential(mean_span))))
        t0 = int(rng.integers(max(1, T - length)))
        sl = slice(t0, t0 + length)
        out[sl, a], out[sl, b] = pos[sl, b].copy(), pos[sl, a].copy()
    return out
