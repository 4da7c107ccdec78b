"""How the library sees a segment: the observation its primitives model.

Each frame's pose and its direction of movement (:meth:`observation`), with the hand, wrist,
finger, toe, neck and head angles scaled by ``LibraryConfig.extremity_weight``.

A part of :class:`~hhmm_gym.primitives.PrimitiveLibrary`, which combines one class per job;
the methods read and change the library's tree, settings and caches.
"""

from __future__ import annotations

import numpy as np

from ..validation import as_float_array, check_finite
from .common import _POSE_NAMES, _extremity_weights


class _Encoding:
    """The encoding part of :class:`~hhmm_gym.primitives.PrimitiveLibrary`."""

    # --------------------------------------------------------------- recognition
    def _frames(self, segment) -> tuple[np.ndarray, bool]:
        frames = getattr(segment, "frames", segment)
        idle = bool(getattr(segment, "idle", False))
        x = as_float_array(
            frames, "segment", ndim=2, expect="(T, K) frames", width=self.n_features,
            unit="features per frame", hint="use the same feature extractor for every segment", copy=False,
        )  # fmt: skip
        check_finite(x, "segment", advice="repair or drop those frames before observing")
        return x, idle

    def observation(self, frames) -> np.ndarray:
        """A segment as the primitive HMMs observe it.

        Parameters
        ----------
        frames : ndarray, shape (T, K)
            Pose features of one segment, ``K`` the library's ``n_features``; checked for shape
            and finiteness.

        Returns
        -------
        ndarray, shape (T, K) or (T, 2K)
            The pose features, then (with ``direction_scale`` > 0) the
            direction of movement times ``direction_scale``:
            ``v_t / (|v_t| + direction_speed sqrt(K))``, with ``v_t`` the
            central difference over ``velocity_window`` (one-sided at the
            segment's ends).
        """
        x, _ = self._frames(frames)
        return self._augment(x)

    def pose_weights(self, n_columns: int) -> np.ndarray | None:
        """The scale of each pose column in the models (``LibraryConfig.extremity_weight``), shape (K,).

        None where every column keeps its scale: a weight of 1, or frames
        that are not the humanoid's pose features (with or without velocities).
        """
        w = self.config.extremity_weight
        return None if w == 1 or n_columns not in _POSE_NAMES else _extremity_weights(n_columns, w)

    def pose_frames(self, z: np.ndarray) -> np.ndarray:
        """Model-space frames (an exemplar's, a trajectory's), shape (T, >= K), as pose features (T, K)."""
        K = self.n_features or z.shape[1]
        x = z[:, :K]
        w = self.pose_weights(K)
        return x if w is None else x / w

    def _augment(self, x: np.ndarray) -> np.ndarray:
        cfg = self.config
        w = self.pose_weights(x.shape[1])
        if w is not None:
            x = x * w
        if cfg.direction_scale == 0:
            return x
        T, K = x.shape
        if T < 2:
            return np.hstack([x, np.zeros_like(x)])
        span = max(1, int(round(cfg.velocity_window * self.rate / 2)))
        t = np.arange(T)
        a, b = np.maximum(t - span, 0), np.minimum(t + span, T - 1)
        v = (x[b] - x[a]) * (self.rate / (b - a))[:, None]
        norm = np.linalg.norm(v, axis=1, keepdims=True) + cfg.direction_speed * np.sqrt(K)
        return np.hstack([x, v * (cfg.direction_scale / norm)])
