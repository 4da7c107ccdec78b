"""Pose features: what the learner sees of a frame.

Per frame: the 56 hinge angles, the root height, and the root tilt (roll
and pitch of the pelvis relative to upright), all invariant to where the
person stands and which way they face (no global x, y or yaw). Optionally
the finite-difference velocity of each, named ``<name>_vel``. The names
travel with the array, so a plot or a primitive can say which joint moves.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from .humanoid import ROOT_OFFSET_QUAT, hinge_names, hinge_ranges
from .motion import Motion


@dataclass
class Features:
    """A feature array with the name of each column.

    Attributes
    ----------
    values : ndarray, shape (T, F)
    names : list of str, length F
    rate : float
    """

    values: np.ndarray
    names: list[str]
    rate: float

    def column(self, name: str) -> np.ndarray:
        """One named column, shape (T,)."""
        try:
            return self.values[:, self.names.index(name)]
        except ValueError:
            raise ValueError(f"no feature named {name!r}") from None


def quat_to_matrix(q: np.ndarray) -> np.ndarray:
    """Rotation matrices of quaternions (w, x, y, z), each normalised first.

    Hand-written rather than MuJoCo's ``mju_quat2Mat`` (or scipy's
    ``Rotation.as_matrix``), measured (2 shared cores, numpy 2.4,
    MuJoCo 4.0, scipy 1.17):

    * ``mju_quat2Mat`` converts one quaternion per call; a Python loop over
      a motion's frames is ~10x slower than this vectorised formula: 3111
      frames (the paper protocol) 3.0 ms against 0.31 ms, 20000 frames 20
      against 1.7 ms (at one quaternion it is faster, 2.6 against ~55 us).
    * both give other roundings (``mju_quat2Mat`` uses w^2 + x^2 - y^2 - z^2
      where this uses 1 - 2 (y^2 + z^2); half the entries differ in the last
      bit, by at most 1e-15), and the root tilt made from this matrix is a
      feature the learner sees and part of Tracking's observation: with
      scipy's matrices ``hhmm-gym learn`` printed the same figures but 224
      of the 524 arrays of the learner it saved changed (by up to 6e-12); a
      trained policy's observations would change in their last bits.

    ``tests/test_dependency_equivalence.py`` checks it against
    ``mju_quat2Mat`` on random quaternions to 1e-12.

    Parameters
    ----------
    q : ndarray, shape (T, 4)
        Any non-zero length (``mju_quat2Mat`` wants unit ones).

    Returns
    -------
    ndarray, shape (T, 3, 3)
    """
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    return np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
            np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
            np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
        ],
        -2,
    )


# The converter's fixed AMC-to-MuJoCo root offset as a matrix, made once (root_tilt runs per step
# in Tracking's observation).
_ROOT_OFFSET_MATRIX = quat_to_matrix(ROOT_OFFSET_QUAT[None])[0]


def root_tilt(quat: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Roll and pitch of the pelvis relative to upright, independent of heading.

    The root orientation is first taken relative to the converter's fixed
    AMC-to-MuJoCo offset (so an upright person gives zero tilt), then split
    as yaw-pitch-roll about world z, y, x; roll and pitch come from the third
    row of that matrix, which a change of heading leaves unchanged.

    Parameters
    ----------
    quat : ndarray, shape (T, 4)

    Returns
    -------
    roll, pitch : ndarray, shape (T,), radians
    """
    R = quat_to_matrix(quat) @ _ROOT_OFFSET_MATRIX.T
    pitch = np.arcsin(np.clip(-R[:, 2, 0], -1.0, 1.0))
    roll = np.arctan2(R[:, 2, 1], R[:, 2, 2])
    return roll, pitch


def feature_names(velocities: bool = False) -> list[str]:
    """The names :func:`pose_features` gives its columns."""
    names = list(hinge_names()) + ["root_height", "root_roll", "root_pitch"]
    return names + [f"{n}_vel" for n in names] if velocities else names


def pose_features(motion: Motion, velocities: bool = False) -> Features:
    """Pose features of every frame of a motion.

    Parameters
    ----------
    motion : Motion
    velocities : bool
        Append per-second finite-difference velocities (the first frame
        repeats the second's).

    Returns
    -------
    Features
        59 columns (118 with velocities): 56 hinge angles (rad), root
        height (m), root roll and pitch (rad).
    """
    q = motion.qpos
    roll, pitch = root_tilt(q[:, 3:7])
    vals = np.column_stack([q[:, 7:], q[:, 2], roll, pitch])
    if velocities:
        vel = np.zeros_like(vals)
        if len(vals) > 1:
            vel[1:] = np.diff(vals, axis=0) * motion.rate
            vel[0] = vel[1]
        vals = np.hstack([vals, vel])
    return Features(vals, feature_names(velocities), motion.rate)


def features_to_qpos(values: np.ndarray, heading: float = 0.0, clip: bool = True) -> np.ndarray:
    """Poses of the humanoid from pose features: the inverse of :func:`pose_features`.

    The features carry no global position or heading, so the root is put
    at x = y = 0 facing ``heading`` (rad about z; 0 is the converter's
    default facing); hinges are clipped to the model's joint limits unless
    ``clip`` is False (CMU mocap exceeds them now and then).

    Parameters
    ----------
    values : ndarray, shape (T, 59)
        Hinges, root height, root roll, root pitch (velocity columns, if
        present, are ignored).
    heading : float
    clip : bool

    Returns
    -------
    ndarray, shape (T, 63)
        qpos per frame.
    """
    values = np.asarray(values, dtype=np.float64)
    n = len(hinge_names())
    if values.ndim != 2 or values.shape[1] < n + 3:
        raise ValueError(f"expected (T, {n + 3}) pose features, got shape {values.shape}")
    T = len(values)
    roll, pitch = values[:, n + 1], values[:, n + 2]
    cr, sr, cp, sp = np.cos(roll), np.sin(roll), np.cos(pitch), np.sin(pitch)
    ch, sh = np.cos(heading), np.sin(heading)
    Rx = np.zeros((T, 3, 3))
    Rx[:, 0, 0], Rx[:, 1, 1], Rx[:, 1, 2], Rx[:, 2, 1], Rx[:, 2, 2] = 1, cr, -sr, sr, cr
    Ry = np.zeros((T, 3, 3))
    Ry[:, 0, 0], Ry[:, 0, 2], Ry[:, 1, 1], Ry[:, 2, 0], Ry[:, 2, 2] = cp, sp, 1, -sp, cp
    Rz = np.array([[ch, -sh, 0.0], [sh, ch, 0.0], [0.0, 0.0, 1.0]])
    R = Rz[None] @ Ry @ Rx @ _ROOT_OFFSET_MATRIX
    qpos = np.zeros((T, 7 + n))
    qpos[:, 2] = values[:, n]
    qpos[:, 3:7] = [_matrix_to_quat(r) for r in R]
    qpos[:, 7:] = values[:, :n]
    if clip:
        lo, hi = hinge_ranges().T
        qpos[:, 7:] = np.clip(qpos[:, 7:], lo, hi)
    return qpos


def _matrix_to_quat(R: np.ndarray) -> np.ndarray:
    """Unit quaternion (w, x, y, z) of a rotation matrix, w >= 0."""
    q = np.empty(4)
    mujoco.mju_mat2Quat(q, np.ascontiguousarray(R).ravel())
    return q if q[0] >= 0 else -q
