"""Online inverse kinematics: labelled marker frames -> humanoid joint angles.

:class:`MarkerIK` solves one frame at a time, as frames arrive, by damped
least squares (Levenberg-Marquardt) on MuJoCo's site Jacobians
(``mj_jacSite``) of the marker model (:func:`~hhmm_gym.motion.markers.marker_model`):

* **Objective.** Sum over visible markers of w_k |x_k(q) - m_k|^2, plus
  mu (from ``noise_mm`` and ``joint_step``) |q - q_prev|^2 over the hinges (the last frame's solution),
  which keeps joints that the markers do not pin down (the split of a bend
  between the three spine joints, say) where they were instead of letting
  them wander.
* **Warm start.** Each frame starts from the last frame's solution and
  takes a few iterations; the first frame (or the first after a reset)
  starts from the reference pose, with the root fitted to the markers
  rigidly (Kabsch), and takes up to ``first_iterations``.
* **Joint limits.** Every step is clipped to the model's hinge ranges.
* **Robustness.** A marker that lies much nearer another marker's
  predicted place than its own (the model's markers of the last two
  frames, extrapolated at constant velocity) gets that marker's label
  back when that marker, seen too, lies likewise near its place: the
  swapped pair is exchanged. A
  marker whose residual still exceeds ``robust_scale_m`` is down-weighted
  (Huber weights, iteratively reweighted), so that a mislabelled marker
  pulls little. A missing (NaN) marker drops out of
  the objective. A frame with fewer than ``min_markers`` visible markers
  keeps the last pose, and the frame's :class:`IKFrame` says it was held.

The step is dq = -(J^T W J + (lambda + mu) I)^{-1} (J^T W r + mu (q - q_prev)),
applied with ``mj_integratePos`` (the root's quaternion stays a unit one);
lambda grows tenfold when a step does not lower the cost and shrinks when
it does.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field

import mujoco
import numpy as np

from ..validation import check_numbers
from .features import pose_features
from .humanoid import NQ, ROOT_OFFSET_QUAT, hinge_index
from .markers import Markers, marker_model, marker_names, marker_site_ids
from .motion import Motion

log = logging.getLogger(__name__)
_PELVIS = ("LASI", "RASI", "LPSI", "RPSI")
CMU_REST = {"lfingersrx": float(np.deg2rad(7.12502)), "rfingersrx": float(np.deg2rad(7.12502))}
"""Rest angles of the CMU skeleton: every CMU AMC file holds the fingers at 7.12502 degrees."""


@dataclass
class IKConfig:
    """Settings of :class:`MarkerIK`.

    Attributes
    ----------
    iterations : int
        Levenberg-Marquardt iterations per frame after the first.
    first_iterations : int
        Iterations for the first frame (a cold start).
    damping : float
        Initial Levenberg-Marquardt damping lambda (m^2 per rad^2).
    noise_mm : float
        Expected marker noise (standard deviation per coordinate, mm); 0.5
        is a well-calibrated optical system.
    joint_step : float
        Expected change of a hinge between frames (rad). Together they set
        the smoothness weight mu = (noise / joint_step)^2 (m^2 per rad^2) of
        |q - q_prev|^2, as a maximum a posteriori estimate with Gaussian
        marker noise and a random-walk pose prior would: noisier markers
        lean more on the last frame.
    tolerance : float
        Stop a frame's iterations once the step's largest component is
        below this (rad or m).
    robust_scale_m : float
        Residual (m) beyond which a marker's weight falls as
        ``robust_scale_m / residual`` (Huber).
    min_markers : int
        Fewest visible markers that a frame is solved from; with fewer the
        last pose is kept.
    rest_weight : float
        Weight of |q - q_rest|^2 over the hinges (m^2 per rad^2): a weak
        pull toward the rest pose, which settles what no marker determines
        (the fingers; how a twist of the neck is shared between its three
        joints) instead of leaving it to drift.
    rest : dict of str to float
        Rest angles (rad) of hinges that are not zero at rest; default
        :data:`CMU_REST`, the CMU skeleton's fixed finger flexion.
    """

    iterations: int = 6
    first_iterations: int = 300
    damping: float = 1e-4
    noise_mm: float = 0.5
    joint_step: float = 0.1
    tolerance: float = 1e-5
    robust_scale_m: float = 0.02
    min_markers: int = 12
    rest_weight: float = 1e-5
    rest: dict[str, float] = field(default_factory=lambda: dict(CMU_REST))

    def __post_init__(self) -> None:
        if self.iterations < 1 or self.first_iterations < 1:
            raise ValueError("iterations and first_iterations must be >= 1")
        check_numbers(
            self,
            ("damping", "noise_mm", "joint_step", "tolerance", "robust_scale_m", "rest_weight"),
            0,
            open_low=True,
        )
        if self.min_markers < 4:
            raise ValueError(f"min_markers must be >= 4 (a rigid root needs three), got {self.min_markers}")

    @property
    def smoothness(self) -> float:
        """mu = (noise_mm / 1000 / joint_step)^2, m^2 per rad^2."""
        return (self.noise_mm / 1000.0 / self.joint_step) ** 2


@dataclass
class IKFrame:
    """What :meth:`MarkerIK.solve` did with one frame.

    Attributes
    ----------
    qpos : ndarray, shape (63,)
    residual_mm : float
        RMS distance between the visible markers and the model's, mm
        (NaN for a held frame).
    n_visible : int
    held : bool
        Too few markers: the last pose was kept.
    iterations : int
    relabelled : int
        Mislabelled markers given their labels back (:meth:`MarkerIK.solve`).
    """

    qpos: np.ndarray
    residual_mm: float
    n_visible: int
    held: bool
    iterations: int
    relabelled: int = 0


class MarkerIK:
    """Frame-by-frame IK from labelled markers to CMU-humanoid poses.

    Parameters
    ----------
    names : list of str, optional
        The labels of the incoming markers, in the order of each frame's
        rows (default: :func:`~hhmm_gym.motion.markers.marker_names`). Any
        subset of the marker set, in any order; a name outside the set is
        refused.
    config : IKConfig, optional
    """

    def __init__(self, names: list[str] | None = None, config: IKConfig | None = None) -> None:
        self.config = config or IKConfig()
        known = marker_names()
        self.names = list(known if names is None else names)
        unknown = [n for n in self.names if n not in known]
        if unknown:
            raise ValueError(f"unknown marker label(s) {unknown[:5]}; the marker set has {', '.join(known)}")
        self.model = marker_model()
        self.data = mujoco.MjData(self.model)
        all_ids = marker_site_ids()
        self._sites = np.array([all_ids[known.index(n)] for n in self.names])
        self._lo, self._hi = self.model.jnt_range[1:].T
        self._jac = np.zeros((3, self.model.nv))
        self._pelvis = [self.names.index(n) for n in _PELVIS if n in self.names]
        self._rest = np.zeros(NQ - 7)
        for name, value in self.config.rest.items():
            self._rest[hinge_index(name)] = value
        self.reset()

    def reset(self) -> None:
        """Forget the last pose: the next frame is solved from a cold start."""
        self._q: np.ndarray | None = None
        self.last: IKFrame | None = None
        self._seen: list[np.ndarray] = []  # the model's markers in the last two solved frames

    @property
    def pose(self) -> np.ndarray | None:
        """The last solution, shape (63,), or None before the first frame."""
        return None if self._q is None else self._q.copy()

    # ------------------------------------------------------------------ core
    def _markers(self, q: np.ndarray, sites: np.ndarray) -> np.ndarray:
        self.data.qpos[:] = q
        mujoco.mj_kinematics(self.model, self.data)
        return self.data.site_xpos[sites]

    def _jacobian(self, sites: np.ndarray) -> np.ndarray:
        mujoco.mj_comPos(self.model, self.data)
        J = np.empty((3 * len(sites), self.model.nv))
        for i, s in enumerate(sites):
            mujoco.mj_jacSite(self.model, self.data, self._jac, None, int(s))
            J[3 * i : 3 * i + 3] = self._jac
        return J

    def _cost(self, q: np.ndarray, prev: np.ndarray, target: np.ndarray, sites: np.ndarray, w):
        r = self._markers(q, sites) - target
        return float(np.sum(w * np.sum(r * r, axis=1)) + self._prior(q, prev))

    def _prior(self, q: np.ndarray, prev: np.ndarray) -> float:
        c = self.config
        return c.smoothness * float(np.sum((q - prev)[7:] ** 2)) + c.rest_weight * float(
            np.sum((q[7:] - self._rest) ** 2)
        )

    def _cold_start(self, target: np.ndarray, vis: np.ndarray) -> np.ndarray:
        """The reference pose with its root rigidly fitted to the markers seen."""
        q = np.zeros(NQ)
        q[2] = 1.0
        q[3:7] = ROOT_OFFSET_QUAT
        q[7:] = self._rest
        idx = [i for i in self._pelvis if vis[i]]
        if len(idx) < 3:
            idx = list(np.flatnonzero(vis))
        ref = self._markers(q, self._sites[idx]).copy()
        R, t = _kabsch(ref, target[idx])
        root = R @ q[:3] + t
        rq = np.empty(4)
        mujoco.mju_mat2Quat(rq, R.ravel())
        out = q.copy()
        out[:3] = root
        mujoco.mju_mulQuat(out[3:7], rq, q[3:7])
        return out

    def solve(self, frame: np.ndarray) -> IKFrame:
        """The pose for one marker frame, warm-started from the last.

        Parameters
        ----------
        frame : ndarray, shape (K, 3)
            Marker positions (m) in ``names`` order; NaN rows are missing.

        Returns
        -------
        IKFrame
        """
        x = np.asarray(frame, dtype=float)
        if x.shape != (len(self.names), 3):
            raise ValueError(f"a marker frame must have shape ({len(self.names)}, 3), got {x.shape}")
        if np.isinf(x).any():
            raise ValueError("a marker frame contains inf; mark a missing marker with NaN")
        vis = ~np.isnan(x).any(axis=1)
        n_vis = int(vis.sum())
        cfg = self.config
        if n_vis < cfg.min_markers:
            if self._q is None:
                q = np.zeros(NQ)
                q[2], q[3:7], q[7:] = 1.0, ROOT_OFFSET_QUAT, self._rest
                self._q = q
            log.debug("IK: %d markers visible (< %d): the last pose is kept", n_vis, cfg.min_markers)
            return IKFrame(self._q.copy(), float("nan"), n_vis, True, 0)
        cold = self._q is None
        relabelled = 0
        if self._seen:
            x, relabelled = self._unswap(x, vis)
            vis = ~np.isnan(x).any(axis=1)
        q = self._cold_start(x, vis) if cold else self._q.copy()
        prev = q.copy()
        sites, target = self._sites[vis], x[vis]
        n_iter = cfg.first_iterations if cold else cfg.iterations
        mu = np.zeros(self.model.nv)
        mu[6:] = cfg.smoothness + cfg.rest_weight
        lam = cfg.damping
        dq = np.zeros(self.model.nv)
        it = 0
        w = np.ones(n_vis)
        cost = None
        for it in range(1, n_iter + 1):  # noqa: B007 (the count is reported after the loop)
            r = self._markers(q, sites) - target
            e = np.linalg.norm(r, axis=1)
            w = np.where(e > cfg.robust_scale_m, cfg.robust_scale_m / np.maximum(e, 1e-12), 1.0)
            cost = float(np.sum(w * e * e)) + self._prior(q, prev)
            J = self._jacobian(sites)
            W = np.repeat(w, 3)
            JtW = J.T * W
            H = JtW @ J
            g = JtW @ r.ravel()
            g[6:] += cfg.smoothness * (q - prev)[7:] + cfg.rest_weight * (q[7:] - self._rest)
            while True:
                A = H + np.diag(mu + lam)
                dq = -np.linalg.solve(A, g)
                trial = q.copy()
                mujoco.mj_integratePos(self.model, trial, dq, 1.0)
                trial[7:] = np.clip(trial[7:], self._lo, self._hi)
                new = self._cost(trial, prev, target, sites, w)
                if new <= cost or lam > 1e6:
                    break
                lam *= 10.0
            if new <= cost:
                q = trial
                lam = max(lam / 10.0, 1e-9)
            if np.max(np.abs(dq)) < cfg.tolerance:
                break
        self._q = q
        model_markers = self._markers(q, self._sites).copy()
        self._seen = (self._seen + [model_markers])[-2:]
        res = np.linalg.norm(model_markers[vis] - target, axis=1)
        return IKFrame(q.copy(), float(np.sqrt(np.mean(res**2)) * 1000.0), n_vis, False, it, relabelled)

    def _unswap(self, x: np.ndarray, vis: np.ndarray) -> tuple[np.ndarray, int]:
        """Give mislabelled markers their labels back, by where each marker should be.

        The prediction extrapolates the model's markers of the last two
        solved frames at constant velocity. An observed marker that lies
        more than ``robust_scale_m`` from its own predicted place and at
        most half as far from another marker's carries that other marker's
        label: a visible pair of such
        markers is exchanged when each is the other's nearest prediction.

        Returns
        -------
        x : ndarray, shape (K, 3)
        n : int
            Markers relabelled.
        """
        pred = self._seen[-1] if len(self._seen) == 1 else 2.0 * self._seen[-1] - self._seen[-2]
        obs = np.flatnonzero(vis)
        D = np.linalg.norm(x[obs][:, None] - pred[None], axis=2)  # observed marker -> every predicted place
        own = D[np.arange(len(obs)), obs]
        nearest = np.argmin(D, axis=1)
        wrong = (
            (nearest != obs)
            & (own > self.config.robust_scale_m)
            & (D[np.arange(len(obs)), nearest] < 0.5 * own)
        )
        if not wrong.any():
            return x, 0
        out = x.copy()
        row = {int(k): a for a, k in enumerate(obs)}
        n, done = 0, set()
        for a in np.flatnonzero(wrong):
            i, j = int(obs[a]), int(nearest[a])
            if i in done or j in done:
                continue
            # both seen, each where the other should be: a swap. (A marker near an unseen
            # one's place is left alone: moving it there misfired more often than it helped.)
            if j in row and int(nearest[row[j]]) == i:
                out[[i, j]] = x[[j, i]]
                done |= {i, j}
                n += 2
        if n:
            log.debug("IK: %d mislabelled marker(s) given their labels back", n)
        return out, n

    def features(self, frame) -> np.ndarray:
        """Solve one frame and return its pose features: the learner's front end for markers.

        Parameters
        ----------
        frame : ndarray, shape (K, 3), or dict
            Marker positions with NaN rows for missing markers, or a
            ``DemoStream-v0(observation="markers")`` observation (``positions``,
            flat x, y, z per marker, and ``visible``).

        Returns
        -------
        ndarray, shape (59,)
            :func:`~hhmm_gym.motion.pose_features` of the solved pose; the
            frame's :class:`IKFrame` is in :attr:`last`.
        """
        if isinstance(frame, dict):
            pos = np.array(frame["positions"], dtype=float).reshape(-1, 3)
            vis = np.asarray(frame["visible"]).astype(bool)
            if vis.shape != (len(pos),):
                raise ValueError(f"'visible' must have shape ({len(pos)},), got {vis.shape}")
            pos[~vis] = np.nan
        else:
            pos = frame
        self.last = self.solve(pos)
        return pose_features(Motion(self.last.qpos[None], 30.0)).values[0]

    # -------------------------------------------------------------- streams
    def solve_stream(self, markers: Markers, progress: bool = False) -> tuple[Motion, list[IKFrame]]:
        """Solve every frame of a marker stream in order, as it would arrive.

        Parameters
        ----------
        markers : Markers
            Its ``names`` must be those this solver was made for.
        progress : bool
            Show a progress bar.

        Returns
        -------
        motion : Motion
            The poses, with the stream's rate, labels and boundaries.
        frames : list of IKFrame
        """
        if list(markers.names) != self.names:
            raise ValueError(
                "the stream's marker names differ from this solver's; make MarkerIK(markers.names)"
            )
        it = range(markers.n_frames)
        if progress:
            from tqdm.auto import tqdm

            it = tqdm(it, unit="frame", desc="inverse kinematics")
        frames = [self.solve(markers.positions[t]) for t in it]
        held = sum(f.held for f in frames)
        if held:
            log.warning(
                "IK: %d of %d frames had fewer than %d markers and kept the last pose",
                held,
                len(frames),
                self.config.min_markers,
            )
        motion = Motion(
            np.array([f.qpos for f in frames]),
            markers.rate,
            f"ik:{markers.source}",
            markers.labels,
            list(markers.label_names),
            markers.boundaries,
        )
        return motion, frames


def _kabsch(a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Kabsch: the rotation R and translation t minimising sum |R a_i + t - b_i|^2.

    The SVD of the cross-covariance of the centred points, its last axis
    flipped where that would give a reflection (so R is a proper rotation);
    t carries a's centroid onto b's.

    Kept rather than scipy's ``Rotation.align_vectors(b - cb, a - ca)``,
    which gives the same rotation (measured, scipy 1.17: to 3e-13 on
    2000 noisy sets of 3 points, 2e-14 on 4 to 41, and a proper rotation
    for mirrored points too; ``tests/test_dependency_equivalence.py``
    checks it to 1e-12) but through a quaternion, so not to the last bit:
    swapped into the cold start, the IK of the 3111-frame paper protocol
    moved by up to 1.1e-6 rad (clean markers; 1.8e-9 with 5 mm noise and
    10% dropouts), and ``hhmm-gym learn --markers --marker-noise 5
    --marker-dropout 0.1`` printed the same figures but 566 of the 688
    arrays of the learner it saved changed (by up to 7e-6). It is also 3.4x
    slower a call (252 against 75 us), once per cold start.

    Parameters
    ----------
    a, b : ndarray, shape (n, 3)
        Corresponding points, n >= 3 not on one line.

    Returns
    -------
    R : ndarray, shape (3, 3)
    t : ndarray, shape (3,)
    """
    ca, cb = a.mean(0), b.mean(0)
    U, _, Vt = np.linalg.svd((a - ca).T @ (b - cb))
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(Vt.T @ U.T))])
    R = Vt.T @ D @ U.T
    return R, cb - R @ ca
