"""Motion-level measures of generation: does generated motion look like the person's?

Distances between two executions of a movement (pose-feature arrays of
shape (T, F), possibly of different lengths):

- :func:`normalised_distance`: both resampled to the same number of frames,
  then the root-mean-square difference (rad for joint angles);
- :func:`dtw_distance`: dynamic time warping with the symmetric step
  pattern (a diagonal step costs twice), normalised by ``n + m``, so it is a
  mean per-frame RMS difference along the best alignment; it forgives a
  movement done faster or slower in parts, which the first does not.

:func:`range_of_motion` says how large a movement is, so that a generated
path that averages a movement away (executions cut at different phases of a
cycle) shows as a range ratio well below 1.

Properties of a whole motion (qpos arrays of shape (T, 63), or features):

- :func:`jerk`: RMS third derivative of the hinge angles (rad/s^3), raw and smoothed;
- :func:`limit_violations`: how far hinge angles go outside the humanoid's joint limits;
- :func:`foot_sliding`: horizontal speed of a foot while it is on the floor (cm/s), and how
  often and how high the body is off it;
- :func:`join_continuity`: the size of the acceleration at primitive joins
  against its typical size elsewhere (1: a join cannot be seen in the motion).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from scipy.ndimage import gaussian_filter1d, minimum_filter1d

from ..motion.humanoid import foot_tracks, hinge_ranges
from ..validation import as_float_array, check_finite


def _check(x: np.ndarray, name: str) -> np.ndarray:
    a = as_float_array(x, name, ndim=2, expect="(T, F) with T >= 2")
    if len(a) < 2:
        raise ValueError(f"{name} must be (T, F) with T >= 2, got shape {a.shape}")
    check_finite(a, name)
    return a


def resample(x: np.ndarray, n: int) -> np.ndarray:
    """Linear resampling of a (T, F) array to (n, F) over the same span (T >= 2, n >= 2)."""
    x = _check(x, "x")
    if int(n) < 2:
        raise ValueError(f"resample to at least 2 frames, got {n}")
    t = np.linspace(0.0, len(x) - 1.0, int(n))
    i = np.minimum(np.floor(t).astype(int), len(x) - 2)
    w = (t - i)[:, None]
    return (1 - w) * x[i] + w * x[i + 1]


def normalised_distance(a: np.ndarray, b: np.ndarray, n: int = 64) -> float:
    """RMS difference of two executions after resampling both to ``n`` frames."""
    a, b = _check(a, "a"), _check(b, "b")
    if a.shape[1] != b.shape[1]:
        raise ValueError(f"executions with {a.shape[1]} and {b.shape[1]} features cannot be compared")
    return float(np.sqrt(np.mean((resample(a, n) - resample(b, n)) ** 2)))


def dtw_distance(a: np.ndarray, b: np.ndarray, max_frames: int = 64) -> float:
    """Time-warped RMS difference per frame (symmetric DTW, normalised by ``n + m``).

    Executions longer than ``max_frames`` are resampled to it first (a
    primitive at 30 Hz is 1-5 s: little is lost, and the cost stays small).
    """
    a, b = _check(a, "a"), _check(b, "b")
    if a.shape[1] != b.shape[1]:
        raise ValueError(f"executions with {a.shape[1]} and {b.shape[1]} features cannot be compared")
    if max_frames < 2:
        raise ValueError(f"max_frames must be >= 2, got {max_frames}")
    if len(a) > max_frames:
        a = resample(a, max_frames)
    if len(b) > max_frames:
        b = resample(b, max_frames)
    cost = np.sqrt(((a[:, None, :] - b[None, :, :]) ** 2).mean(axis=2))  # (n, m) RMS over features
    n, m = cost.shape
    D = np.full((n + 1, m + 1), np.inf)
    D[0, 0] = 0.0
    # anti-diagonals: every cell of one depends only on the two before it
    for k in range(2, n + m + 1):
        i = np.arange(max(1, k - m), min(n, k - 1) + 1)
        j = k - i
        c = cost[i - 1, j - 1]
        D[i, j] = np.minimum(np.minimum(D[i - 1, j] + c, D[i, j - 1] + c), D[i - 1, j - 1] + 2 * c)
    return float(D[n, m] / (n + m))


def jerk(qpos: np.ndarray, rate: float, smooth: float = 0.0) -> float:
    """RMS jerk of the hinge angles (rad/s^3) of a (T, 63) motion (T >= 4).

    With ``smooth`` > 0 the angles are first smoothed with a Gaussian of that
    many frames (standard deviation): measurement noise, which dominates the
    raw jerk of a recording, is then mostly gone and the movement's own jerk remains.
    """
    q = _check(qpos, "qpos")
    if len(q) < 4 or q.shape[1] != 63:
        raise ValueError(f"jerk needs (T >= 4, 63) poses of the CMU humanoid, got shape {q.shape}")
    h = q[:, 7:]
    if smooth > 0:
        h = gaussian_filter1d(h, smooth, axis=0, mode="nearest")
    return float(np.sqrt(np.mean((np.diff(h, 3, axis=0) * rate**3) ** 2)))


def limit_violations(hinges: np.ndarray, tol: float = 1e-6) -> dict[str, float]:
    """How hinge angles (T, 56) break the humanoid's joint limits.

    Returns
    -------
    dict
        ``fraction`` of (frame, joint) values outside the limits by more
        than ``tol``, ``frames`` (fraction of frames with any), ``max_excess``
        (rad) and ``mean_excess`` (rad, over the values outside).
    """
    h = _check(hinges, "hinges")
    lo, hi = hinge_ranges().T
    if h.shape[1] != len(lo):
        raise ValueError(f"expected {len(lo)} hinge angles per frame, got {h.shape[1]}")
    excess = np.maximum(lo - h, 0.0) + np.maximum(h - hi, 0.0)
    out = excess > tol
    return {
        "fraction": float(out.mean()),
        "frames": float(out.any(1).mean()),
        "max_excess": float(excess.max()),
        "mean_excess": float(excess[out].mean()) if out.any() else 0.0,
    }


def foot_sliding(
    qpos: np.ndarray, rate: float, contact: float = 0.02, window: float = 2.0
) -> dict[str, float]:
    """Horizontal speed of feet on the floor.

    A foot is on the floor in a frame when its lowest sole point is within
    ``contact`` (m) of the local floor: the lowest foot point within
    ``window`` seconds either side (so recordings joined one after another,
    each with its own floor height, are judged each on its own); its slide
    between two frames where it is on the floor in both is the horizontal
    distance its body moved.

    Returns
    -------
    dict
        ``cm_per_s`` (mean sliding speed over stance frames), ``cm_per_frame``,
        ``stance_fraction`` (of foot-frames on the floor), ``p95_cm_per_s``,
        ``airborne_fraction`` (frames with neither foot on the local floor: a
        jump, or a body bobbing above it) and ``p95_clearance_cm`` (the lower
        sole's height above the local floor). Both are against the local
        floor, so a body held at one height above z = 0 reads 0 on them.
    """
    q = _check(qpos, "qpos")
    if q.shape[1] != 63:
        raise ValueError(f"qpos must be (T, 63) poses of the CMU humanoid, got shape {q.shape}")
    pos, low = foot_tracks(q)
    half = max(1, int(round(window * rate)))
    floor = minimum_filter1d(low.min(axis=1), 2 * half + 1, mode="nearest")
    down = low <= floor[:, None] + contact
    both = down[1:] & down[:-1]  # (T-1, 2)
    step = np.linalg.norm(np.diff(pos, axis=0), axis=2)  # (T-1, 2) metres
    s = step[both] * 100.0
    return {
        "cm_per_s": float(s.mean() * rate) if len(s) else 0.0,
        "cm_per_frame": float(s.mean()) if len(s) else 0.0,
        "stance_fraction": float(down.mean()),
        "p95_cm_per_s": float(np.percentile(s, 95) * rate) if len(s) else 0.0,
        "airborne_fraction": float((~down.any(axis=1)).mean()),
        "p95_clearance_cm": float(np.percentile(low.min(axis=1) - floor, 95) * 100.0),
    }


def join_continuity(features: np.ndarray, joins: Sequence[int], rate: float) -> dict[str, float]:
    """Acceleration at joins against elsewhere.

    Parameters
    ----------
    features : ndarray, shape (T, F)
    joins : list of int
        First frames of the primitives after the first.
    rate : float
        Frames per second.

    Returns
    -------
    dict
        ``join_acceleration``: the mean over joins of the largest RMS
        acceleration (over features, rad/s^2 for angles) in the three frames
        around a join; ``elsewhere``: the mean RMS acceleration over the
        other frames; ``ratio``: the two divided (about 1 for a join that
        cannot be seen in the motion, much larger for a jump in pose or
        velocity); ``joins``: how many.
    """
    x = _check(features, "features")
    acc = np.sqrt(np.mean(np.diff(x, 2, axis=0) ** 2, axis=1)) * rate**2  # acc[t] is at frame t + 1
    js = [int(j) for j in joins if 2 <= j <= len(x) - 2]
    if not js:
        return {
            "join_acceleration": float("nan"),
            "elsewhere": float("nan"),
            "ratio": float("nan"),
            "joins": 0,
        }
    near = np.zeros(len(acc), dtype=bool)
    for j in js:
        near[j - 2 : j + 1] = True
    at = float(np.mean([acc[j - 2 : j + 1].max() for j in js]))
    base = float(acc[~near].mean()) if (~near).any() else float("nan")
    return {"join_acceleration": at, "elsewhere": base, "ratio": at / max(base, 1e-12), "joins": len(js)}


def range_of_motion(x: np.ndarray) -> float:
    """Size of a movement: the norm over features of each feature's range (max - min) over the frames."""
    return float(np.linalg.norm(np.ptp(_check(x, "x"), axis=0)))


def medoid(executions: Sequence[np.ndarray], n: int = 64) -> int:
    """Index of the execution with the smallest summed distance to the others."""
    if not executions:
        raise ValueError("no executions")
    R = np.stack([resample(e, n) for e in executions])
    D = np.sqrt(((R[:, None] - R[None]) ** 2).mean(axis=(2, 3)))
    return int(np.argmin(D.sum(1)))


def key_pose_path(executions: Sequence[np.ndarray], n_frames: int, keys: int = 3) -> np.ndarray:
    """Baseline: ``keys`` key poses of the mean execution, linearly interpolated over ``n_frames``.

    The executions are resampled to a common length and averaged; the key
    poses are that mean at evenly spaced phases (start, middle, end for 3).
    """
    mean = np.mean([resample(e, 64) for e in executions], axis=0)
    key = resample(mean, keys)
    return resample(key, n_frames)
