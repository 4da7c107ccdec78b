"""New motion from what was learned: primitive sequences from the upper HMM, joined smoothly.

Each primitive's trajectory is its HMM's smoothed mean path
(:meth:`~hhmm_gym.hmm.GaussianHMM.generate_mean_trajectory`). Consecutive
primitives are joined without a jump in pose or velocity: the second one is
bent by a cubic Hermite correction over its first ``blend`` frames,

    d(u) = p h(u) + v T g(u),  h = 1 - 3u^2 + 2u^3,  g = u - 2u^2 + u^3,  u = t / T,

where p is the gap in pose and v the gap in velocity at the join (T the
blend length in frames), so the joined path starts where the previous one
ended, moving as it moved, and is back on its own course at u = 1.
Pose features carry no position on the floor, so the joined poses get the
root moved in the floor plane wherever that keeps the feet on the floor from
sliding (:func:`~hhmm_gym.motion.humanoid.plant_feet`).
"""

from __future__ import annotations

import numpy as np

from .motion import Motion, features_to_qpos
from .motion.humanoid import plant_feet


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


def sequence_motion(library, names: list[int], rate: float, blend: int = 10) -> Motion:
    """A Motion performing primitives ``names`` (ids) one after another, joined smoothly.

    Labels: one per frame, the index of the primitive in ``library.primitives`` order.
    """
    trajs, labels = [], []
    for pid in names:
        trajs.append(library.trajectory(pid))
        labels.append(np.full(len(trajs[-1]), pid))
    feats = join(trajs, blend)
    starts = np.cumsum([0] + [len(t) for t in trajs[:-1]])
    label_names = [library.name(p) for p in library.primitives]
    return Motion(
        plant_feet(features_to_qpos(feats)),  # the root moves over the feet, not the feet under it
        rate,
        "generated:" + " ".join(label_names[i] for i in names),
        np.concatenate(labels),
        label_names,
        starts,
    )


def sample_sequence(upper, n: int, rng: np.random.Generator, start: int | None = None) -> list[int]:
    """Primitive ids drawn from the upper HMM (walks stop at untrained rows; see :meth:`UpperHMM.sample`)."""
    return upper.sample(n, random_state=rng, start=start)
