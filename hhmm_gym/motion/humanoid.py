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
