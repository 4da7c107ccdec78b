"""How far the simulated humanoid is from its reference: the errors Tracking-v1 ends episodes on and reports.

The measures follow the motion-imitation literature: dm_control's
``locomotion/tasks/reference_pose/tracking.py`` (its termination error: the
mean of the mean absolute body-position error, per coordinate in metres,
and the mean absolute joint error in radians), MoCapAct and CoMic (body
positions global and relative to the root), DeepMimic (end effectors).
"""

from __future__ import annotations

import math

import mujoco
import numpy as np

# Within this many metres of the reference, root-relative, a body "looks right".
LOOKS_RIGHT_M = 0.10


def body_positions(model: mujoco.MjModel, data: mujoco.MjData) -> tuple[np.ndarray, np.ndarray]:
    """Every body's position (the world body left out), after ``mj_kinematics``.

    Returns
    -------
    world : ndarray, shape (B, 3)
        Global positions, m.
    local : ndarray, shape (B, 3)
        Relative to the pelvis, in the pelvis frame (body 1 is the root): a
        bend at the waist moves the upper body here, a drift of the whole
        body does not.
    """
    world = data.xpos[1:].copy()
    R = data.xmat[1].reshape(3, 3)
    return world, (world - world[0]) @ R


def quat_angle(a: np.ndarray, b: np.ndarray) -> float:
    """Angle of the rotation between two quaternions, rad, in [0, pi]: MuJoCo's ``mju_subQuat``.

    The norm of ``mju_subQuat(a, b)`` (the rotation vector of ``b^-1 a``,
    ``mju_quat2Vel``: ``2 atan2(|v|, w)`` wrapped to [-pi, pi]), so ``q``
    and ``-q`` are the same rotation, and neither quaternion need be of
    unit length. It replaced ``2 arccos(|a . b| / (|a| |b|))``, measured
    (2 shared cores, MuJoCo 4.0): 3.8 us a call against 9.6 us (once per
    step of Tracking); on 100000 random pairs the two agree to 1.3e-14 rad,
    on 4350 steps of Tracking-v1 (free and fixed root) to 1.5e-13 rad; below
    1e-3 rad the arccos lost precision (errors up to 6e-8 rad near 0) where
    this keeps ~4e-16. With the root pinned, a root orientation error the
    arccos rounded to exactly 0 now reads ~1e-16 rad where the two
    quaternions differ in their last bits (mean over 4000 steps 5e-17 deg).
    ``tests/test_dependency_equivalence.py`` checks both.

    Parameters
    ----------
    a, b : ndarray, shape (4,)
        Quaternions (w, x, y, z).

    Returns
    -------
    float
    """
    r = np.empty(3)
    qa, qb = np.ascontiguousarray(a, dtype=np.float64), np.ascontiguousarray(b, dtype=np.float64)
    mujoco.mju_subQuat(r, qa, qb)
    return math.hypot(r[0], r[1], r[2])


def tracking_errors(
    qpos: np.ndarray,
    world: np.ndarray,
    local: np.ndarray,
    ref_qpos: np.ndarray,
    ref_world: np.ndarray,
    ref_local: np.ndarray,
) -> dict[str, float]:
    """The tracking errors of one frame.

    Parameters
    ----------
    qpos, ref_qpos : ndarray, shape (63,)
        The humanoid's and the reference's: root position (3), root quaternion (4), 56 hinges.
    world, local, ref_world, ref_local : ndarray, shape (B, 3)
        Body positions from :func:`body_positions`, the humanoid's and the reference's.

    Returns
    -------
    dict
        ``joint_error`` (mean |dq|, rad); ``body_error`` (mean over bodies of
        the distance, root-relative, m); ``body_error_global`` (the same in
        the world frame, m); ``max_body_error`` (the largest root-relative
        distance, m); ``root_position_error`` (m); ``root_orientation_error``
        (rad); ``termination_error`` (dm_control's: 0.5 mean |dx| over bodies
        and coordinates, global, m + 0.5 ``joint_error``); ``looks_right``
        (1.0 if every body is within 10 cm of the reference, root-relative, else 0.0).
    """
    joint = float(np.mean(np.abs(qpos[7:] - ref_qpos[7:])))
    rel = np.linalg.norm(local - ref_local, axis=1)
    glob = world - ref_world
    return {
        "joint_error": joint,
        "body_error": float(np.mean(rel)),
        "body_error_global": float(np.mean(np.linalg.norm(glob, axis=1))),
        "max_body_error": float(np.max(rel)),
        "root_position_error": float(np.linalg.norm(qpos[:3] - ref_qpos[:3])),
        "root_orientation_error": quat_angle(qpos[3:7], ref_qpos[3:7]),
        "termination_error": 0.5 * float(np.mean(np.abs(glob))) + 0.5 * joint,
        "looks_right": float(np.max(rel) <= LOOKS_RIGHT_M),
    }
