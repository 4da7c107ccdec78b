"""Foot contacts: feet on the floor held where they are (footskate cleanup).

Just above the usual 400 lines: the stance test, the anchors and the leg fix-up that holds each
foot on its anchor are one procedure, each step reading the last one's output.

Poses rebuilt from pose features (:func:`~hhmm_gym.motion.features_to_qpos`)
carry no global position, so their feet slide while on the floor.
:func:`~hhmm_gym.motion.humanoid.plant_feet` moves the root over the feet,
which holds one foot still but not two feet that move apart (legs changing
angle in a squat, a knee raise, a jumping jack). :func:`pin_feet` does what
character animation does (Kovar, Schreiner and Gleicher, *Footskate
cleanup for motion capture editing*, 2002):

1. **Stance.** A foot is down where its lowest sole point is within
   ``contact`` of the local floor, the lowest foot point within ``window``
   seconds either side: the test of
   :func:`~hhmm_gym.evaluation.motion.foot_sliding`
   (:func:`foot_stance`). Runs of stance frames of a foot are its stance
   intervals (:func:`stance_intervals`).
2. **Root.** The root moves in the floor plane by minus the mean horizontal
   step of the feet down in two consecutive frames (as ``plant_feet``
   does): one foot down then stands still with the legs untouched.
3. **Anchors.** Each stance interval gets an anchor: the mean floor-plane
   position of the foot body over it (the fixed point nearest the foot's
   path), or, where the leg could not reach that at the foot's height in
   some frame of the interval, the reachable point nearest it
   (:func:`reachable_anchor`). The correction of a stance frame is the
   anchor minus where the foot is. Between intervals (the foot in the air) the correction is
   carried by a cubic Hermite curve matching value and velocity at both
   ends, from one interval to the next when the foot is up for at most
   ``2 * blend`` seconds, else fading to nothing and back; before the first
   and after the last interval it fades out, or continues linearly where
   the motion ends sooner. The fix therefore never jumps.
4. **Legs.** Frame by frame, damped least squares IK on each leg's six
   hinges from hip to ankle (femur rz, ry, rx, tibia rx, foot rz, rx; the
   toes hinge does not move the foot) puts the foot body at its corrected
   position at its own height and with its own tilt (its turn about the
   vertical is left free), so the soles stay at their heights and a foot
   on the floor stays on it, lifts no more and sinks no deeper; a weak
   pull towards the input angles keeps the rest of the leg as it was.
   Each frame starts from the last two frames' leg corrections
   extrapolated. Each step is clipped to the joint ranges (a hinge
   already outside its range in the input may stay there, no further
   out); a hinge at a bound that the step pushes outward is taken out of
   the step. The upper body, the root's height and orientation, and the
   toes are never touched.

The stance, and so the feet's heights, are those of the input: a foot that
the metric finds on the floor in two consecutive frames, in one stance
interval, has one anchor there and no slide left but the IK's residual
(``tol``, 0.03 mm). On motion generated from the CMU trials 13_29 and 13_30
the sliding falls from 8-36 cm/s (1-19 after ``plant_feet``) to below
0.1 cm/s, the smoothed jerk rising by under 1%; see ``scripts/bench_contacts.py``.
"""

from __future__ import annotations

import functools
import logging

import mujoco
import numpy as np
from scipy.ndimage import minimum_filter1d

from .humanoid import body_id, foot_tracks, model
from .motion import check_qpos

log = logging.getLogger(__name__)

LEG_JOINTS = (
    ("lfemurrz", "lfemurry", "lfemurrx", "ltibiarx", "lfootrz", "lfootrx"),
    ("rfemurrz", "rfemurry", "rfemurrx", "rtibiarx", "rfootrz", "rfootrx"),
)
"""The hinges that :func:`pin_feet` may change, left leg then right, hip to ankle."""
FEET = ("lfoot", "rfoot")


@functools.lru_cache(maxsize=1)
def leg_length() -> float:
    """Hip-to-ankle distance (m) of the CMU humanoid's leg, knee straight (both legs are alike)."""
    m = model()
    d = mujoco.MjData(m)
    d.qpos[3] = 1.0
    mujoco.mj_kinematics(m, d)
    return float(np.linalg.norm(d.xpos[body_id("lfoot")] - d.xanchor[int(m.joint("lfemurrz").id)]))


def foot_stance(
    pos: np.ndarray,
    low: np.ndarray,
    rate: float,
    contact: float = 0.02,
    window: float = 2.0,
    max_speed: float | None = None,
    max_floor: float | None = None,
) -> np.ndarray:
    """Which foot is on the floor in which frame.

    Parameters
    ----------
    pos : ndarray, shape (T, 2, 2)
        Floor-plane position of the left and right foot bodies (m), as
        :func:`~hhmm_gym.motion.humanoid.foot_tracks` gives.
    low : ndarray, shape (T, 2)
        Height of each foot's lowest sole point (m).
    rate : float
        Frames per second.
    contact : float
        Height (m) above the local floor that still counts as on it.
    window : float
        The local floor is the lowest foot point within this many seconds
        either side (as in :func:`~hhmm_gym.evaluation.motion.foot_sliding`).
    max_speed : float, optional
        Also require the foot body's horizontal speed (m/s, central
        differences) to be at most this: a foot dragged fast along the floor
        is stepping, not standing. None: no speed test (the metric's rule).
    max_floor : float, optional
        Highest local floor (m) that is a floor: where the local floor lies
        higher, no foot is down (a motion lifted off the ground). None: every
        local floor counts (the metric's rule).

    Returns
    -------
    ndarray of bool, shape (T, 2)
    """
    half = max(1, int(round(window * rate)))
    floor = minimum_filter1d(low.min(axis=1), 2 * half + 1, mode="nearest")
    down = low <= floor[:, None] + contact
    if max_floor is not None:
        down &= (floor <= max_floor)[:, None]
    if max_speed is not None and len(pos) >= 2:
        speed = np.linalg.norm(np.gradient(pos, axis=0), axis=2) * rate
        down &= speed <= max_speed
    return down


def stance_intervals(down: np.ndarray) -> list[tuple[int, int]]:
    """Runs of True in a boolean vector, as ``(start, stop)`` pairs (stop exclusive)."""
    d = np.concatenate([[False], np.asarray(down, dtype=bool), [False]])
    edges = np.flatnonzero(np.diff(d.astype(np.int8)))
    return [(int(a), int(b)) for a, b in zip(edges[::2], edges[1::2], strict=True)]


def _hermite(p0: np.ndarray, m0: np.ndarray, p1: np.ndarray, m1: np.ndarray, n: int) -> np.ndarray:
    """Cubic Hermite curve over ``n`` steps, values at steps 1 .. n - 1, shape (n - 1, 2).

    ``m0`` and ``m1`` are the end velocities per step.
    """
    u = (np.arange(1, n) / n)[:, None]
    h00, h10 = 2 * u**3 - 3 * u**2 + 1, u**3 - 2 * u**2 + u
    h01, h11 = -2 * u**3 + 3 * u**2, u**3 - u**2
    return h00 * p0 + h10 * (n * m0) + h01 * p1 + h11 * (n * m1)


def blend_corrections(corr: np.ndarray, down: np.ndarray, blend: int) -> np.ndarray:
    """Carry per-frame corrections of stance frames smoothly through the frames between.

    Parameters
    ----------
    corr : ndarray, shape (T, D)
        The correction of each stance frame (other rows are ignored).
    down : ndarray of bool, shape (T,)
    blend : int
        Frames over which a correction fades in or out; two intervals at
        most ``2 * blend`` frames apart are bridged directly.

    Returns
    -------
    ndarray, shape (T, D)
        Equal to ``corr`` on stance frames, zero far from any, continuous
        in value and velocity (per frame) at every stance interval's ends.
    """
    corr = np.asarray(corr, dtype=float)
    down = np.asarray(down, dtype=bool)
    if corr.ndim != 2 or down.shape != (len(corr),):
        raise ValueError(f"corr must have shape (T, D) and down (T,), got {corr.shape} and {down.shape}")
    T = len(corr)
    out = np.zeros_like(corr)
    runs = stance_intervals(down)
    if not runs:
        return out
    B = max(1, int(blend))
    vel = []
    for a, b in runs:
        out[a:b] = corr[a:b]
        va = corr[a + 1] - corr[a] if b - a >= 2 else np.zeros(corr.shape[1])
        vb = corr[b - 1] - corr[b - 2] if b - a >= 2 else np.zeros(corr.shape[1])
        vel.append((va, vb))
    zero = np.zeros(corr.shape[1])
    # before the first interval and after the last
    a0, (va0, _) = runs[0][0], vel[0]
    if a0 > 0:
        if a0 <= B:
            out[:a0] = corr[a0] - va0 * np.arange(a0, 0, -1)[:, None]
        else:
            out[a0 - B - 1 : a0] = np.vstack([[zero], _hermite(zero, zero, corr[a0], va0, B + 1)])
    b1, (_, vb1) = runs[-1][1], vel[-1]
    if b1 < T:
        if T - b1 <= B:
            out[b1:] = corr[b1 - 1] + vb1 * np.arange(1, T - b1 + 1)[:, None]
        else:
            out[b1 : b1 + B + 1] = np.vstack([_hermite(corr[b1 - 1], vb1, zero, zero, B + 1), [zero]])
    # between intervals
    for k in range(len(runs) - 1):
        e, s = runs[k][1] - 1, runs[k + 1][0]  # last stance frame, next first stance frame
        (_, ve), (vs, _) = vel[k], vel[k + 1]
        if s - e - 1 <= 2 * B:
            out[e + 1 : s] = _hermite(corr[e], ve, corr[s], vs, s - e)
        else:
            out[e + 1 : e + B + 2] = np.vstack([_hermite(corr[e], ve, zero, zero, B + 1), [zero]])
            out[s - B - 1 : s] = np.vstack([[zero], _hermite(zero, zero, corr[s], vs, B + 1)])
    return out


def reachable_anchor(target: np.ndarray, hips: np.ndarray, radii: np.ndarray) -> np.ndarray:
    """The point nearest ``target`` within ``radii[t]`` of ``hips[t]`` for every t (floor plane).

    Parameters
    ----------
    target : ndarray, shape (2,)
    hips : ndarray, shape (n, 2)
    radii : ndarray, shape (n,)

    Returns
    -------
    ndarray, shape (2,)
        Where the disks have no common point, the point that exceeds them
        least (the largest excess over the frames made smallest).
    """
    target = np.asarray(target, dtype=float)
    if np.all(np.linalg.norm(target - hips, axis=1) <= radii):
        return target.copy()
    from scipy.optimize import minimize

    res = minimize(
        lambda a: float(np.sum((a - target) ** 2)),
        target,
        jac=lambda a: 2 * (a - target),
        method="SLSQP",
        constraints=[
            {
                "type": "ineq",
                "fun": lambda a: radii**2 - np.sum((a - hips) ** 2, axis=1),
                "jac": lambda a: -2 * (a - hips),
            }
        ],
        options={"maxiter": 100, "ftol": 1e-12},
    )
    a = res.x
    if np.max(np.linalg.norm(a - hips, axis=1) - radii) <= 1e-4:
        return a
    # no common point: least largest excess, (a, s) minimising s with |a - h_t| - r_t <= s
    x0 = np.append(target, np.max(np.linalg.norm(target - hips, axis=1) - radii))
    res = minimize(
        lambda x: float(x[2]),
        x0,
        jac=lambda x: np.array([0.0, 0.0, 1.0]),
        method="SLSQP",
        constraints=[
            {"type": "ineq", "fun": lambda x: x[2] - (np.linalg.norm(x[:2] - hips, axis=1) - radii)}
        ],
        options={"maxiter": 200, "ftol": 1e-12},
    )
    log.debug(
        "pin_feet: an anchor out of the leg's reach in %d frames (by %.1f mm)", len(hips), 1e3 * res.x[2]
    )
    return res.x[:2]


def _root_shift(pos: np.ndarray, down: np.ndarray) -> np.ndarray:
    """Floor-plane root shift (T, 2) that holds still the mean of the feet down in consecutive frames."""
    both = down[1:] & down[:-1]  # (T-1, 2)
    step = np.diff(pos, axis=0)  # (T-1, 2, 2)
    n = both.sum(1)
    mean = (step * both[:, :, None]).sum(1) / np.maximum(n, 1)[:, None]
    return np.vstack([np.zeros((1, 2)), -np.cumsum(mean, axis=0)])


def _tilt_error(R: np.ndarray, R_target: np.ndarray) -> tuple[float, float]:
    """World x and y components of the (small-angle) rotation vector taking ``R`` to ``R_target``.

    The rotation vector is ``0.5 * vee(M - M^T)`` with ``M = R_target R^T``
    (the sum over columns of ``0.5 * r_i x r_target_i``); its z component, a
    turn about the vertical, moves no sole point up or down and is left free.
    """
    M = R_target @ R.T
    return 0.5 * (M[2, 1] - M[1, 2]), 0.5 * (M[0, 2] - M[2, 0])


def _leg_step(
    J: np.ndarray,
    e: np.ndarray,
    x: np.ndarray,
    x0: np.ndarray,
    lo: np.ndarray,
    hi: np.ndarray,
    mu: float,
    reg: float,
) -> np.ndarray:
    """One regularised Gauss-Newton step of a leg's hinges, bounds respected (the new angles).

    Minimises ``|J dq - e|^2 + reg |dq|^2 + mu |x + dq - x0|^2``; a hinge at
    a bound that the step pushes outward is held there and the step solved
    again without it (at most twice); the result is clipped to the bounds.
    """
    A = J.T @ J
    A.flat[:: A.shape[0] + 1] += reg + mu
    g = J.T @ e - mu * (x - x0)
    dq = np.linalg.solve(A, g)
    for _ in range(2):
        stuck = ((x <= lo) & (dq < 0)) | ((x >= hi) & (dq > 0))
        if not stuck.any():
            break
        free = ~stuck
        dq = np.zeros_like(dq)
        dq[free] = np.linalg.solve(A[free][:, free], g[free])
    return np.minimum(np.maximum(x + dq, lo), hi)


def pin_feet(
    qpos: np.ndarray,
    rate: float,
    contact: float = 0.02,
    window: float = 2.0,
    iters: int = 20,
    blend: float = 0.25,
    damping: float = 0.01,
    rot_weight: float = 0.1,
    tol: float = 3e-5,
    posture: float = 1e-4,
    max_speed: float | None = None,
    max_floor: float | None = None,
    move_root: bool = True,
    reach: float = 0.995,
) -> np.ndarray:
    """Hold feet on the floor where they are: root in the floor plane, then leg IK.

    See the module docstring for the algorithm.

    Parameters
    ----------
    qpos : ndarray, shape (T, 63)
        Poses of the CMU humanoid.
    rate : float
        Frames per second.
    contact, window : float
        The stance test (m, s): as :func:`~hhmm_gym.evaluation.motion.foot_sliding`'s.
    iters : int
        Most damped-least-squares iterations per frame (each frame starts
        from the last two frames' leg corrections, extrapolated).
    blend : float
        Seconds over which a correction fades in before a stance interval
        and out after it (in the frames where that foot is in the air).
    damping : float
        Damping lambda (m per rad) of each least-squares step (see ``posture``).
    rot_weight : float
        Metres per radian of foot orientation error (about a sole point's
        lever arm, so 0.1: 1 rad weighs as much as 10 cm).
    tol : float
        Stop a frame's iterations once every foot is within this (m, and
        ``tol / rot_weight`` rad) of its target, or the step is below 1e-5 rad.
    posture : float
        Weight (m^2 per rad^2) of the leg hinges' distance from their input
        angles: each step minimises ``|J dq - e|^2 + lambda^2 |dq|^2 +
        posture |q + dq - q_in|^2`` (``e``: the foot's position error and
        ``rot_weight`` times its tilt error), which holds still what the
        feet do not pin down (the thigh turning about its own axis against
        the foot's yaw) instead of letting it drift.
    max_speed, max_floor : float, optional
        Extra stance tests, see :func:`foot_stance`. Default: none (exactly
        the metric's stance).
    reach : float
        An anchor is put where each leg reaches it, at the foot's height, in
        every frame of its interval with the hip-to-ankle distance at most
        this fraction of the straight leg's (0.995: the knee bent about 11
        degrees; a leg straighter than that in the input may stay so): the
        point nearest the interval's mean foot position with that reach
        (:func:`reachable_anchor`).
    move_root : bool
        Whether step 2 (the root moving over the feet) is done; without it
        the legs alone hold the feet, which is only right for motion whose
        root already travels (a recording).

    Returns
    -------
    ndarray, shape (T, 63)
        A copy with root x, y and the twelve hinges of :data:`LEG_JOINTS`
        changed; equal to ``qpos`` where no foot needs holding.

    Raises
    ------
    ValueError
        If ``qpos`` is not (T, 63) or not finite, or a setting is out of range.
    """
    q0 = check_qpos(qpos)
    if rate <= 0 or contact < 0 or window <= 0 or blend < 0 or damping < 0 or rot_weight <= 0:
        raise ValueError(
            "rate, window and rot_weight must be > 0, contact, blend and damping >= 0; got "
            f"rate={rate}, window={window}, rot_weight={rot_weight}, contact={contact}, "
            f"blend={blend}, damping={damping}"
        )
    if not 0 < reach <= 1:
        raise ValueError(f"reach must be in (0, 1], got {reach}")
    if int(iters) != iters or iters < 1:
        raise ValueError(f"iters must be a whole number >= 1, got {iters}")
    T = len(q0)
    out = q0.copy()
    if T < 2:
        return out
    pos, low = foot_tracks(q0)
    down = foot_stance(pos, low, rate, contact, window, max_speed, max_floor)
    if move_root:
        out[:, :2] += _root_shift(pos, down)

    m = model()
    d = mujoco.MjData(m)
    feet = np.array([body_id(n) for n in FEET])
    jnt = [[int(m.joint(n).id) for n in leg] for leg in LEG_JOINTS]
    hips = np.array([j[0] for j in jnt])
    qadr = [m.jnt_qposadr[j] for j in jnt]
    dadr = [m.jnt_dofadr[j] for j in jnt]
    # (6, 2) each; all leg hinges of the CMU humanoid are limited, an unlimited one would get (-inf, inf)
    rng = [np.where(m.jnt_limited[j, None].astype(bool), m.jnt_range[j], [-np.inf, np.inf]) for j in jnt]
    # each foot body where it is (after the root shift) and how it is turned, and the hips
    xpos, xmat, xhip = np.empty((T, 2, 3)), np.empty((T, 2, 3, 3)), np.empty((T, 2, 3))
    for t in range(T):
        d.qpos[:] = out[t]
        mujoco.mj_kinematics(m, d)
        xpos[t], xmat[t], xhip[t] = d.xpos[feet], d.xmat[feet].reshape(2, 3, 3), d.xanchor[hips]
    # how far from the hip (floor plane) a foot at its own height can go: the leg at most `reach` straight
    long = reach * leg_length()
    dz = xpos[:, :, 2] - xhip[:, :, 2]
    radius = np.maximum(
        np.sqrt(np.maximum(long**2 - dz**2, 0.0)), np.linalg.norm(xpos[:, :, :2] - xhip[:, :, :2], axis=2)
    )

    # floor-plane correction of each foot: anchor minus position, carried between intervals
    B = int(round(blend * rate))
    corr = np.zeros((T, 2, 2))
    for f in range(2):
        c = np.zeros((T, 2))
        for a, b in stance_intervals(down[:, f]):
            p = xpos[a:b, f, :2]
            c[a:b] = reachable_anchor(p.mean(0), xhip[a:b, f, :2], radius[a:b, f]) - p
        corr[:, f] = blend_corrections(c, down[:, f], B)
    active = np.abs(corr).max(axis=2) > 1e-9  # (T, 2)
    if not active.any():
        log.debug("pin_feet: no foot to hold in %d frames", T)
        return out
    xpos[:, :, :2] += corr  # the targets
    jacp, jacr = np.zeros((3, m.nv)), np.zeros((3, m.nv))
    lam2 = damping**2
    tol_rot = tol / rot_weight

    # bounds: the joint ranges, widened to take in an input angle already outside them
    adr = np.array(qadr)  # (2, 6)
    lo = np.minimum(np.array([r[:, 0] for r in rng])[None], q0[:, adr])  # (T, 2, 6)
    hi = np.maximum(np.array([r[:, 1] for r in rng])[None], q0[:, adr])
    J = np.zeros((5, 6))
    delta = np.zeros((T, 2, 6))  # each frame's leg correction; the last two give the next's first guess
    worst, n_iter = 0.0, 0
    for t in np.flatnonzero(active.any(1)):
        legs = [f for f in range(2) if active[t, f]]
        q = out[t].copy()
        for f in legs:
            guess = 2 * delta[t - 1, f] - delta[t - 2, f] if t >= 2 else delta[t - 1, f]
            q[adr[f]] = np.clip(q[adr[f]] + guess, lo[t, f], hi[t, f])
        for _ in range(int(iters)):
            d.qpos[:] = q
            mujoco.mj_kinematics(m, d)
            mujoco.mj_comPos(m, d)
            done = True
            for f in legs:
                ep = xpos[t, f] - d.xpos[feet[f]]
                ex, ey = _tilt_error(d.xmat[feet[f]].reshape(3, 3), xmat[t, f])
                if max(abs(ep[0]), abs(ep[1]), abs(ep[2])) <= tol and max(abs(ex), abs(ey)) <= tol_rot:
                    continue
                mujoco.mj_jacBody(m, d, jacp, jacr, feet[f])
                J[:3] = jacp[:, dadr[f]]
                J[3:] = rot_weight * jacr[:2, dadr[f]]
                e = np.array([ep[0], ep[1], ep[2], rot_weight * ex, rot_weight * ey])
                x = q[adr[f]]
                new = _leg_step(J, e, x, out[t, adr[f]], lo[t, f], hi[t, f], posture, lam2)
                done &= bool(np.abs(new - x).max() < 1e-5)
                q[adr[f]] = new
            n_iter += 1
            if done:
                break
        d.qpos[:] = q
        mujoco.mj_kinematics(m, d)
        worst = max(worst, float(np.abs(d.xpos[feet[legs]] - xpos[t, legs]).max()))
        delta[t, legs] = q[adr[legs]] - out[t, adr[legs]]
        out[t] = q
    log.debug(
        "pin_feet: %d frames, %d foot-frames held, %.1f iterations a frame, worst residual %.2f mm",
        T,
        int(active.sum()),
        n_iter / max(1, int(active.any(1).sum())),
        1e3 * worst,
    )
    return out
