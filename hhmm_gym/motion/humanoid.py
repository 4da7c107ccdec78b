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


def sole_points(m: mujoco.MjModel, d: mujoco.MjData, geoms: np.ndarray) -> np.ndarray:
    """Lowest point of each foot geom after ``mj_kinematics``, shape (len(geoms), 3).

    For a sphere its bottom; for a capsule the bottom of its lower end.
    """
    out = np.empty((len(geoms), 3))
    for k, g in enumerate(geoms):
        c = d.geom_xpos[g].copy()
        r = float(m.geom_size[g, 0])
        if m.geom_type[g] == mujoco.mjtGeom.mjGEOM_CAPSULE:
            axis = d.geom_xmat[g].reshape(3, 3)[:, 2] * float(m.geom_size[g, 1])
            c = c - axis if axis[2] > 0 else c + axis
        elif m.geom_type[g] != mujoco.mjtGeom.mjGEOM_SPHERE:
            raise ValueError(f"foot geom {g} is neither a sphere nor a capsule")
        c[2] -= r
        out[k] = c
    return out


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
