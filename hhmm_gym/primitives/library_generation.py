"""Motion from a primitive: its HMM's mean trajectory, as a humanoid motion.

A part of :class:`~hhmm_gym.primitives.PrimitiveLibrary`, which combines one class per job;
the methods read and change the library's tree, settings and caches.
"""

from __future__ import annotations

import numpy as np

from ..motion import Motion, features_to_qpos
from ..motion.humanoid import plant_feet


class _Generation:
    """The generation part of :class:`~hhmm_gym.primitives.PrimitiveLibrary`."""

    # ---------------------------------------------------------------- generation
    def trajectory(self, pid: int, n_frames: int | None = None) -> np.ndarray:
        """The pose-feature path of a primitive: its HMM's smoothed mean trajectory.

        Parameters
        ----------
        pid : int
        n_frames : int, optional
            Default: the mean length of the primitive's exemplars (at least 2).

        Returns
        -------
        ndarray, shape (n_frames, K)
            Pose features (the model's velocity columns, if any, dropped).
        """
        model = self.model(pid)
        if n_frames is None:
            n_frames = max(2, int(round(np.mean([len(e.frames) for e in self.nodes_[pid].exemplars]))))
        return self.pose_frames(model.generate_mean_trajectory(n_frames))

    def generate(self, pid: int, n_frames: int | None = None, duration: float | None = None) -> Motion:
        """A joint-space trajectory that performs a primitive.

        Parameters
        ----------
        pid : int
        n_frames : int, optional
        duration : float, optional
            Seconds (at the library's rate). Default: the mean length of the
            primitive's exemplars.

        Returns
        -------
        Motion
            Through the state means of the primitive's HMM, smoothed
            (:meth:`GaussianHMM.generate_mean_trajectory`), turned into poses
            of the humanoid (starting at the origin, facing the default way,
            feet on the floor kept from sliding: :func:`~hhmm_gym.motion.humanoid.plant_feet`).
        """
        if n_frames is None and duration is not None:
            n_frames = max(2, int(round(duration * self.rate)))
        feats = self.trajectory(pid, n_frames)
        qpos = plant_feet(features_to_qpos(feats))
        name = self.name(pid)
        return Motion(qpos, self.rate, f"primitive:{name}", np.zeros(len(feats), int), [name])
