"""Joint torques that make a free-floating humanoid follow a reference, its feet carrying it.

A kinematic reference (joint angles and a root trajectory) says nothing about
forces. With the root pinned, PD motors can follow it and the pin supplies
whatever the body needs. With the root free, nothing but the motors and the
floor acts, and a PD motor supplies gravity's share only from a position
error: the humanoid sags and leans. Model-based whole-body controllers solve
this with inverse dynamics under contact: the generalised forces that
produce the reference's accelerations,

    tau = M(q) qdd + c(q, qd) - tau_passive  (MuJoCo's ``mj_inverse``, contacts off),

split into what the floor can give and what the motors must. The root's six
rows of ``tau`` have no motor, so contact forces at the feet must produce
them: ``J_c,root^T f = tau_root``. Here ``f`` stacks a 3-D force at every
bottom point of a foot or toe geom within ``contact`` of the frame's lowest
foot point (the local floor: a recording's feet hover and sink a few cm;
none is down where the lowest is ``lift`` above the floor), each inside the
friction pyramid (non-negative weights of its four edges: the floor pushes,
it does not pull, and it holds sideways only as far as friction does),
solved by bounded least squares (``scipy.optimize.lsq_linear``) on the root's
equation (weighted first) and the motors' torques, each as a fraction of its
limit: among the forces that carry the body, those that leave the motors
least to do (two feet pushing against each other carry nothing and cost the
legs torque: the plain smallest forces asked hundreds of N m of the hips
where two movements join). The motors then supply the rest, ``tau_joints -
J_c,joints^T f``, a torque per hinge that the env adds to its PD motors
(``TrackingEnv(dynamics=True)``): a feedforward term, computed once per
reference, acting through the motors and within their torque limits; no
force acts on the root. The velocities are central differences smoothed
over 1.5 frames before they are differenced again.

Where the feet cannot produce the root's wrench (no foot down, a centre of
mass outside the support, a push the floor would have to pull for), the
least squares leave a residual: reported per frame, and the motors' share is
then what the best feasible contact forces leave. What the reference asks of
a motor beyond its limit (a deep bow asks 60 N m of the lower back, whose
motor gives 40) the env's torque limit cuts.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass

import mujoco
import numpy as np
from scipy.ndimage import gaussian_filter1d
from scipy.optimize import lsq_linear

from hhmm_gym.motion.humanoid import foot_geoms, geom_bottoms
from hhmm_gym.motion.motion import check_qpos


@dataclass(frozen=True)
class ReferenceTorques:
    """Inverse dynamics of a reference under contact (:func:`reference_torques`).

    Attributes
    ----------
    joints : ndarray, shape (T, nv - 6)
        Motor torque per hinge (N m), in the model's dof order after the root.
    residual : ndarray, shape (T,)
        Norm of the part of the root's wrench the contact forces do not produce
        (N and N m together: 0 where the feet carry the reference exactly).
    support : ndarray, shape (T,)
        Vertical force the floor supplies (N): about the body's weight when standing still.
    points : ndarray of int, shape (T,)
        Foot points taken to be on the floor.
    contact : ndarray, shape (T, nv)
        The generalised force of the contact forces solved for (``J_c^T f``): with the motors'
        torques, what the equation of motion is given (``[0, joints] + contact`` is
        ``M qdd + c - passive`` wherever ``residual`` is 0).
    """

    joints: np.ndarray
    residual: np.ndarray
    support: np.ndarray
    points: np.ndarray
    contact: np.ndarray


def _velocities(
    model: mujoco.MjModel, q: np.ndarray, rate: float, smooth: float
) -> tuple[np.ndarray, np.ndarray]:
    """Velocities and accelerations of a qpos sequence, shapes (T, nv), (T, nv).

    Central differences, the velocities smoothed by a Gaussian of ``smooth`` frames first: a
    second difference of 30 Hz motion is noisy, and a kink where two movements join (a step in
    speed) would ask for an impulse.
    """
    T, nv = len(q), model.nv
    v = np.zeros((T, nv))
    if T < 2:
        return v, np.zeros((T, nv))
    for t in range(T):
        a, b = max(t - 1, 0), min(t + 1, T - 1)
        mujoco.mj_differentiatePos(model, v[t], (b - a) / rate, q[a], q[b])
    if smooth > 0:
        v = gaussian_filter1d(v, smooth, axis=0, mode="nearest")
    return v, np.gradient(v, 1.0 / rate, axis=0)


def _motor_limits(model: mujoco.MjModel) -> np.ndarray:
    """Each non-root dof's motor torque limit (N m; inf for a dof no motor drives), shape (nv - 6,)."""
    lim = np.full(model.nv - 6, np.inf)
    for i in range(model.nu):
        dof = int(model.jnt_dofadr[model.actuator_trnid[i, 0]]) - 6
        gear = abs(float(model.actuator_gear[i, 0]))
        lo, hi = model.actuator_forcerange[i]
        lim[dof] = gear * max(abs(float(lo)), abs(float(hi))) if model.actuator_forcelimited[i] else np.inf
    return lim


def reference_torques(
    model: mujoco.MjModel,
    qpos: np.ndarray,
    rate: float,
    contact: float = 0.02,
    lift: float = 0.05,
    friction: float | None = None,
    ridge: float = 1e-4,
    smooth: float = 1.5,
    root_weight: float = 10.0,
) -> ReferenceTorques:
    """The motor torques that make the free-floating body follow ``qpos``, the feet carrying it.

    Parameters
    ----------
    model : MjModel
        The humanoid with a free root (the env's model: its masses, springs, damping and armature).
    qpos : ndarray, shape (T, nq)
        The reference, on the floor (its lowest sole point at height 0).
    rate : float
        Frames per second of ``qpos``: velocities and accelerations are its central differences.
    contact : float
        Height (m) of a foot point above the frame's lowest foot point that still counts as
        standing on the floor with it. The lowest point is the local floor (a recording's feet
        hover and sink a few cm: the simulated body stands on them all the same) ...
    lift : float
        ... unless it is more than this (m) above the floor: then no foot is down (a jump).
    friction : float, optional
        Friction coefficient: each point's force lies in the pyramid ``|f_x|, |f_y| <= mu f_z``
        (written as non-negative weights of its four edges). Default: the feet's own
        (``geom_friction``, 0.7 for the CMU humanoid).
    ridge : float
        Weight of the forces' squared norm (per N^2): among equally good forces, the smallest.
    smooth : float
        Width (frames) of the Gaussian that smooths the velocities before they are differenced.
    root_weight : float
        Weight of the root's equation (per N or N m of residual) against the motors' torques
        (each as a fraction of its limit): the feet carry the body first, and among the forces
        that do, those that leave the motors the least to do (not two feet pushing
        against each other, which costs the legs torque and carries nothing).

    Returns
    -------
    ReferenceTorques
    """
    q = check_qpos(qpos, model.nq)
    if not (np.isfinite(rate) and rate > 0):
        raise ValueError(f"rate must be a positive number of frames per second, got {rate}")
    m = copy.deepcopy(model)
    m.opt.disableflags |= int(mujoco.mjtDisableBit.mjDSBL_CONSTRAINT)  # the floor's share is solved below
    d = mujoco.MjData(m)
    vel, acc = _velocities(m, q, rate, smooth)
    limit = _motor_limits(m)
    scale = np.where(np.isfinite(limit), 1.0 / limit, 0.0)
    geoms = foot_geoms(m)
    mu = float(m.geom_friction[geoms, 0].max()) if friction is None else float(friction)
    if not (np.isfinite(mu) and mu >= 0):
        raise ValueError(f"friction must be a finite number >= 0, got {friction}")
    edges = np.array([[mu, 0.0, 1.0], [-mu, 0.0, 1.0], [0.0, mu, 1.0], [0.0, -mu, 1.0]]).T  # (3, 4)
    T, nv = len(q), m.nv
    joints, residual = np.zeros((T, nv - 6)), np.zeros(T)
    support, points = np.zeros(T), np.zeros(T, dtype=int)
    floor = np.zeros((T, nv))
    jacp = np.zeros((3, nv))
    for t in range(T):
        d.qpos[:], d.qvel[:], d.qacc[:] = q[t], vel[t], acc[t]
        mujoco.mj_inverse(m, d)
        tau = d.qfrc_inverse.copy()
        bottoms = [(p, int(m.geom_bodyid[g])) for g in geoms for p in geom_bottoms(m, d, g)]
        low = min(p[2] for p, _ in bottoms)
        cols = []  # J^T E of each foot point down: its edge forces' generalised forces, (nv, 4)
        if low <= lift:
            for p, body in bottoms:
                if p[2] <= low + contact:
                    mujoco.mj_jac(m, d, jacp, None, p, body)
                    cols.append(jacp.T @ edges)
        points[t] = len(cols)
        if not cols:  # in the air: nothing to carry the root; the motors do what they can
            joints[t] = tau[6:]
            residual[t] = float(np.linalg.norm(tau[:6]))
            continue
        J = np.concatenate(cols, axis=1)  # (nv, 4n)
        n = J.shape[1]
        A = np.vstack([root_weight * J[:6], scale[:, None] * J[6:], np.sqrt(ridge) * np.eye(n)])
        b = np.concatenate([root_weight * tau[:6], scale * tau[6:], np.zeros(n)])
        w = lsq_linear(A, b, bounds=(0.0, np.inf), method="bvls").x  # the floor pushes, within friction
        floor[t] = J @ w
        joints[t] = tau[6:] - floor[t, 6:]
        residual[t] = float(np.linalg.norm(floor[t, :6] - tau[:6]))
        support[t] = float(w.sum())  # each edge has a vertical component of 1
    return ReferenceTorques(joints, residual, support, points, floor)
