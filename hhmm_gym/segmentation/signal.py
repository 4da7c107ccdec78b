"""What the segmenter computes from the frames: velocity, delay embedding, speed.

Array versions for a whole recording; :class:`~hhmm_gym.segmentation.OnlineSegmenter`
computes the same quantities frame by frame with the same formulas.
"""

from __future__ import annotations

import numpy as np

from .config import FrameSettings


def velocity(x: np.ndarray, lag: int, rate: float) -> np.ndarray:
    """Backward-difference velocity over ``lag`` frames, per second.

    Parameters
    ----------
    x : ndarray, shape (T, D)
        Pose features, one row per frame.
    lag : int
        Frames between the two poses differenced (>= 1).
    rate : float
        Frames per second, so that the velocity is per second.

    Returns
    -------
    ndarray, shape (T, D)
        ``(x_t - x_{t-lag}) * rate / lag``; zero for ``t < lag``.
    """
    v = np.zeros_like(x, dtype=np.float64)
    v[lag:] = (x[lag:] - x[:-lag]) * (rate / lag)
    return v


def compress(v: np.ndarray, speed_scale: float | None) -> np.ndarray:
    """``v / (|v|_rms + s0)``: the direction of movement, fading out below the speed ``s0``.

    Slow, small movements (a twist of the trunk) then weigh as much as fast,
    large ones (an arm swing), which a fixed kernel width could not give both.
    None leaves the velocity as it is.

    Parameters
    ----------
    v : ndarray, shape (T, D) or (D,)
        Velocities, one row per frame (or one frame's).
    speed_scale : float or None
        ``s0``, in the velocity's units.
    """
    if speed_scale is None:
        return v
    s = np.sqrt(np.mean(v * v, axis=-1, keepdims=True))
    return v / (s + speed_scale)


def segmenter_signal(
    x: np.ndarray, fs: FrameSettings, rate: float, position_weight: float, speed_scale: float | None = None
) -> np.ndarray:
    """The per-frame vector that is delay-embedded: (compressed) velocity, optionally with weighted pose.

    Returns
    -------
    ndarray, shape (T, D) or (T, 2 D)
    """
    v = compress(velocity(x, fs.velocity_lag, rate), speed_scale)
    return np.hstack([position_weight * x, v]) if position_weight > 0 else v


def delay_embed(z: np.ndarray, fs: FrameSettings) -> np.ndarray:
    """Delay-embedded vectors ``[z_t, z_{t-lag}, ..., z_{t-(m-1) lag}]``.

    Returns
    -------
    ndarray, shape (T - fs.first_embedded, m * D)
        Row i belongs to frame ``fs.first_embedded + i``.
    """
    T, f0 = len(z), fs.first_embedded
    cols = [z[f0 - j * fs.embed_lag : T - j * fs.embed_lag] for j in range(fs.embed_dim)]
    return np.hstack(cols)


def speed_between(x_hi: np.ndarray, x_lo: np.ndarray, span: int, rate: float) -> float:
    """RMS over features of the velocity ``(x_hi - x_lo) / (span / rate)``; 0 for span 0."""
    if span <= 0:
        return 0.0
    v = (x_hi - x_lo) * (rate / span)
    return float(np.sqrt(np.mean(v * v)))


def speed(x: np.ndarray, half: int, rate: float) -> np.ndarray:
    """Joint speed from the centred difference over ``half`` frames each side.

    ``u_t = rms((x_{t+h} - x_{t-h}) rate / 2h)``, the span truncated at the
    ends. Sensor noise enters divided by the span, so a still person reads
    near zero; a turning point reads near zero too, but only briefly.

    Parameters
    ----------
    x : ndarray, shape (T, D)
        Pose features, one row per frame.
    half : int
        ``h``, frames on each side of ``t``.
    rate : float
        Frames per second.

    Returns
    -------
    ndarray, shape (T,)
        ``u_t``, RMS over the features, per second.
    """
    T = len(x)
    g = np.arange(T)
    lo, hi = np.maximum(0, g - half), np.minimum(T - 1, g + half)
    span = hi - lo
    out = np.zeros(T)
    ok = span > 0
    # speed_between for every frame at once: the same operations, row by row (bitwise, tested)
    v = (x[hi[ok]] - x[lo[ok]]) * (rate / span[ok])[:, None]
    out[ok] = np.sqrt(np.mean(v * v, axis=1))
    return out


def snap_to_minimum(b: int, speed: np.ndarray, reach: int, lo: int = 0) -> int:
    """The frame of least smoothed speed within ``reach`` of ``b`` (ties: the nearest).

    Parameters
    ----------
    b : int
        Boundary frame.
    speed : ndarray, shape (T,)
        Smoothed speed, known at least up to ``b + reach``.
    reach : int
    lo : int
        Earliest frame allowed.
    """
    a, z = max(lo, b - reach), min(len(speed), b + reach + 1)
    if a >= z:
        return b
    seg = speed[a:z]
    cand = np.flatnonzero(seg == seg.min()) + a
    return int(cand[np.argmin(np.abs(cand - b))])
