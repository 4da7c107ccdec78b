"""The body every motion in hhmm-gym lives on: dm_control's CMU humanoid.

56 hinge joints plus a free root (qpos: x, y, z, quaternion w x y z, then
the hinges). The model is loaded once per process and shared read-only;
anything that steps or poses it gets its own ``MjData``.
"""

from __future__ import annotations

import functools

import mujoco
import numpy as np

N_HINGES = 56
NQ = 7 + N_HINGES
# The rotation dm_control's AMC converter applies to every root orientation
# (90 degrees about x: the AMC frame has y up, MuJoCo has z up).
ROOT_OFFSET_QUAT = np.array([np.sqrt(0.5), np.sqrt(0.5), 0.0, 0.0])


@functools.lru_cache(maxsize=1)
def physics():
    """The dm_control ``Physics`` of the CMU humanoid (cached, do not step it)."""
    from dm_control.suite import humanoid_CMU

    return humanoid_CMU.Physics.from_xml_string(*humanoid_CMU.get_model_and_assets())


def model() -> mujoco.MjModel:
    """The raw ``MjModel`` of the CMU humanoid (shared; do not modify)."""
    return physics().model.ptr


@functools.lru_cache(maxsize=1)
def hinge_names() -> tuple[str, ...]:
    """Names of the 56 hinge joints in qpos order, e.g. ``'lfemurrx'``."""
    m = model()
    names = [m.joint(j).name for j in range(m.njnt)]
    assert names[0] == "root" and len(names) == 1 + N_HINGES
    return tuple(names[1:])


def hinge_index(name: str) -> int:
    """Index of a hinge joint among the 56 (qpos index minus 7)."""
    try:
        return hinge_names().index(name)
    except ValueError:
        raise ValueError(f"unknown joint {name!r}; the CMU humanoid has {', '.join(hinge_names())}") from None


@functools.lru_cache(maxsize=1)
def hinge_ranges() -> np.ndarray:
    """Joint limits of the 56 hinges, shape (56, 2), radians."""
    return model().jnt_range[1:].copy()


def body_positions(qpos: np.ndarray) -> np.ndarray:
    """World positions of every body for a pose, shape (nbody, 3)."""
    m = model()
    d = mujoco.MjData(m)
    d.qpos[:] = qpos
    mujoco.mj_kinematics(m, d)
    return d.xpos.copy()


def body_id(name: str) -> int:
    return int(model().body(name).id)


FOOT_BODIES = ("lfoot", "ltoes", "rfoot", "rtoes")


def foot_geoms(m: mujoco.MjModel) -> np.ndarray:
    """Ids of the collision geoms of both feet and toes (capsules and spheres) in ``m``."""
    bodies = {int(m.body(n).id) for n in FOOT_BODIES}
    return np.array([g for g in range(m.ngeom) if int(m.geom_bodyid[g]) in bodies])


def geom_bottoms(m: mujoco.MjModel, d: mujoco.MjData, g: int) -> list[np.ndarray]:
    """Bottom points of one foot geom: both ends of a capsule (lower end first), a sphere's bottom."""
    c = d.geom_xpos[g] - np.array([0.0, 0.0, float(m.geom_size[g, 0])])
    if m.geom_type[g] == mujoco.mjtGeom.mjGEOM_CAPSULE:
        axis = d.geom_xmat[g].reshape(3, 3)[:, 2] * float(m.geom_size[g, 1])
        return [c - axis, c + axis] if axis[2] > 0 else [c + axis, c - axis]
    if m.geom_type[g] != mujoco.mjtGeom.mjGEOM_SPHERE:
        raise ValueError(f"foot geom {g} is neither a sphere nor a capsule")
    return [c]


def sole_points(m: mujoco.MjModel, d: mujoco.MjData, geoms: np.ndarray) -> np.ndarray:
    """Lowest point of each foot geom after ``mj_kinematics``, shape (len(geoms), 3).

    For a sphere its bottom; for a capsule the bottom of its lower end.
    """
    return np.array([geom_bottoms(m, d, g)[0] for g in geoms])


def foot_points(m: mujoco.MjModel, d: mujoco.MjData, geoms: np.ndarray) -> np.ndarray:
    """Bottom points of the feet after ``mj_kinematics``, shape (n, 3).

    Both ends of every capsule and the bottom of every sphere: a foot lying
    flat touches the floor along the whole capsule, which its lowest point
    alone (:func:`sole_points`) does not show.
    """
    return np.array([p for g in geoms for p in geom_bottoms(m, d, g)])


def support_margin(qpos: np.ndarray, contact: float = 0.01) -> np.ndarray:
    """How far inside the feet's support polygon the centre of mass lies (m).

    The support polygon is the convex hull, in the floor plane, of the foot
    points (:func:`foot_points`) within ``contact`` of the lowest one; the
    margin is the signed distance of the CoM's floor projection to its
    nearest edge: positive inside, negative outside. A statically balanced
    pose has a positive margin.

    Parameters
    ----------
    qpos : ndarray, shape (63,) or (T, 63)
    contact : float
        Height (m) above the lowest foot point that still counts as touching.

    Returns
    -------
    ndarray, shape () or (T,)
    """
    from scipy.spatial import ConvexHull, QhullError

    m = model()
    d = mujoco.MjData(m)
    geoms = foot_geoms(m)
    q = np.asarray(qpos, dtype=float)
    out = np.empty(len(np.atleast_2d(q)))
    for t, row in enumerate(np.atleast_2d(q)):
        d.qpos[:] = row
        mujoco.mj_kinematics(m, d)
        mujoco.mj_comPos(m, d)
        p = foot_points(m, d, geoms)
        p = p[p[:, 2] <= p[:, 2].min() + contact, :2]
        com = d.subtree_com[1, :2]
        try:
            hull = ConvexHull(p)
        except QhullError:  # the feet touch along a line or a point: no area to stand on
            out[t] = -float(np.min(np.linalg.norm(p - com, axis=1)))
            continue
        out[t] = -np.max(hull.equations[:, :2] @ com + hull.equations[:, 2])
    return out.reshape(q.shape[:-1])


def plant_feet(qpos: np.ndarray, contact: float = 0.02) -> np.ndarray:
    """Move the root in the floor plane so that feet on the floor do not slide.

    Poses rebuilt from pose features (:func:`~hhmm_gym.motion.features_to_qpos`)
    have the root at x = y = 0, so when the hips move over the feet (a squat,
    a bow) the feet slide instead. Frame by frame, the feet whose lowest point
    is within ``contact`` (m) of the lowest foot point of the motion in both
    frames are held still: the root moves by minus their mean horizontal
    displacement; with no foot down (a jump) it keeps its own motion.

    Parameters
    ----------
    qpos : ndarray, shape (T, 63)
    contact : float

    Returns
    -------
    ndarray, shape (T, 63)
        A copy with root x and y changed.
    """
    q = np.array(qpos, dtype=float)
    pos, low = foot_tracks(q)
    down = low <= low.min() + contact
    shift = np.zeros((len(q), 2))
    for t in range(1, len(q)):
        both = down[t] & down[t - 1]
        step = (pos[t, both] - pos[t - 1, both]).mean(0) if both.any() else np.zeros(2)
        shift[t] = shift[t - 1] + step
    q[:, :2] -= shift
    return q


def foot_tracks(qpos: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Where the feet are in every frame.

    Parameters
    ----------
    qpos : ndarray, shape (T, 63)

    Returns
    -------
    position : ndarray, shape (T, 2, 2)
        Floor-plane (x, y) position of the left and right foot bodies (m).
    low : ndarray, shape (T, 2)
        Height of the lowest sole point of the left and right foot (and toes), m.
    """
    q = np.asarray(qpos, dtype=float)
    if q.ndim != 2 or q.shape[1] != NQ:
        raise ValueError(f"qpos must have shape (T, {NQ}), got {q.shape}")
    m = model()
    d = mujoco.MjData(m)
    geoms = foot_geoms(m)
    feet = [body_id("lfoot"), body_id("rfoot")]
    owner = np.array([0 if m.body(int(m.geom_bodyid[g])).name.startswith("l") else 1 for g in geoms])
    pos, low = np.empty((len(q), 2, 2)), np.empty((len(q), 2))
    for t, row in enumerate(q):
        d.qpos[:] = row
        mujoco.mj_kinematics(m, d)
        pos[t] = d.xpos[feet, :2]
        z = sole_points(m, d, geoms)[:, 2]
        low[t] = [z[owner == k].min() for k in (0, 1)]
    return pos, low


def sole_height(qpos: np.ndarray, m: mujoco.MjModel | None = None) -> float:
    """Height above the floor (m) of the lowest point of either foot.

    Parameters
    ----------
    qpos : ndarray, shape (63,) or (T, 63)
        A pose, or a motion: then the lowest point over all its frames.
    m : MjModel, optional
        A model with the CMU humanoid's feet (default: :func:`model`).
    """
    m = model() if m is None else m
    d = mujoco.MjData(m)
    geoms = foot_geoms(m)
    low = np.inf
    for q in np.atleast_2d(qpos):
        d.qpos[:] = q
        mujoco.mj_kinematics(m, d)
        low = min(low, float(sole_points(m, d, geoms)[:, 2].min()))
    return low
