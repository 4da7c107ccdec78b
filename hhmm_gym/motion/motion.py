"""The :class:`Motion` type: a joint-space trajectory on the CMU humanoid; :func:`concatenate`."""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .humanoid import NQ

FORMAT_VERSION = 1


def check_labels(
    labels: np.ndarray | None, boundaries: np.ndarray | None, n_frames: int
) -> tuple[np.ndarray | None, np.ndarray | None]:
    """Per-frame labels and boundary frames as int arrays; labels must have one per frame."""
    if labels is not None:
        labels = np.asarray(labels, dtype=int)
        if labels.shape != (n_frames,):
            raise ValueError(f"labels have shape {labels.shape}, expected ({n_frames},)")
    if boundaries is not None:
        boundaries = np.asarray(boundaries, dtype=int)
    return labels, boundaries


def rescale_boundaries(
    boundaries: np.ndarray | None, old: float, new: float, n_new: int
) -> np.ndarray | None:
    """Boundary frames at rate ``old`` moved to rate ``new`` (nearest frame, within ``n_new`` frames)."""
    if boundaries is None:
        return None
    b = np.unique(np.round(boundaries * new / old).astype(int))
    return b[(b >= 0) & (b < n_new)]


def check_qpos(qpos: np.ndarray, nq: int = NQ) -> np.ndarray:
    """``qpos`` as a float array if it is a finite (T, nq) array of frames, else a ValueError.

    Parameters
    ----------
    qpos : array_like, shape (T, nq)
        Joint-space frames.
    nq : int
        Values per frame: the CMU humanoid's 63 with a free root, or a model's ``nq``.

    Returns
    -------
    ndarray, shape (T, nq)
    """
    q = np.asarray(qpos, dtype=float)
    if q.ndim != 2 or q.shape[1] != nq:
        raise ValueError(f"qpos must have shape (T, {nq}), got {q.shape}")
    if not np.all(np.isfinite(q)):
        raise ValueError("qpos contains NaN or inf")
    return q


@dataclass
class Motion:
    """A joint-space trajectory of the CMU humanoid.

    Attributes
    ----------
    qpos : ndarray, shape (T, 63)
        Root position (3), root quaternion w x y z (4), 56 hinge angles (rad).
    rate : float
        Frames per second.
    source : str
        Where it came from (a file name, ``"synthetic:paper"``, ...).
    labels : ndarray of int, shape (T,), optional
        Per-frame integer labels (index into ``label_names``; -1 = none).
    label_names : list of str
        Name of each label value.
    boundaries : ndarray of int, optional
        Known boundary frames: frame indices where a new primitive starts.
    """

    qpos: np.ndarray
    rate: float
    source: str = ""
    labels: np.ndarray | None = None
    label_names: list[str] = field(default_factory=list)
    boundaries: np.ndarray | None = None

    def __post_init__(self) -> None:
        self.qpos = check_qpos(self.qpos)
        if len(self.qpos) == 0:
            raise ValueError("a Motion needs at least one frame")
        if not self.rate > 0:
            raise ValueError(f"rate must be > 0 frames per second, got {self.rate}")
        self.rate = float(self.rate)
        self.labels, self.boundaries = check_labels(self.labels, self.boundaries, len(self.qpos))

    @property
    def n_frames(self) -> int:
        return len(self.qpos)

    @property
    def duration(self) -> float:
        """Seconds covered: n_frames / rate."""
        return self.n_frames / self.rate

    @property
    def times(self) -> np.ndarray:
        """Time of each frame in seconds, shape (T,)."""
        return np.arange(self.n_frames) / self.rate

    def label_name(self, frame: int) -> str | None:
        if self.labels is None or self.labels[frame] < 0:
            return None
        return self.label_names[self.labels[frame]]

    def resample(self, rate: float) -> Motion:
        """The same motion at another frame rate.

        Joint angles and root position are interpolated linearly, the root
        quaternion by normalised linear interpolation (sign-aligned), labels
        by nearest frame; the duration ``n_frames / rate`` is kept.

        Parameters
        ----------
        rate : float

        Returns
        -------
        Motion
        """
        if not rate > 0:
            raise ValueError(f"rate must be > 0, got {rate}")
        n_new = max(1, int(round(self.duration * rate)))
        # Frame i covers [i, i+1) / rate: sample the new frames at their own starts.
        t_old = self.times
        t_new = np.arange(n_new) / rate
        q = self.qpos.copy()
        quat = q[:, 3:7]
        # Align quaternion signs so interpolation takes the short way round.
        flips = np.cumprod(np.where(np.sum(quat[1:] * quat[:-1], axis=1) < 0, -1.0, 1.0))
        quat[1:] *= flips[:, None]
        new = np.stack([np.interp(t_new, t_old, q[:, k]) for k in range(NQ)], axis=1)
        new[:, 3:7] /= np.linalg.norm(new[:, 3:7], axis=1, keepdims=True)
        idx = np.clip(np.round(t_new * self.rate).astype(int), 0, self.n_frames - 1)
        labels = None if self.labels is None else self.labels[idx]
        bounds = rescale_boundaries(self.boundaries, self.rate, rate, n_new)
        return Motion(new, rate, self.source, labels, list(self.label_names), bounds)

    def slice(self, start: int, stop: int) -> Motion:
        """Frames ``start:stop`` as a new Motion (a copy; boundaries shifted)."""
        q = self.qpos[start:stop].copy()
        labels = None if self.labels is None else self.labels[start:stop].copy()
        bounds = None
        if self.boundaries is not None:
            b = self.boundaries
            bounds = b[(b >= start) & (b < stop)] - start
        return Motion(q, self.rate, self.source, labels, list(self.label_names), bounds)

    # ----------------------------------------------------------- persistence
    def save(self, path: str | Path) -> Path:
        """Write to ``.npz`` (arrays) with JSON metadata; no pickle.

        Parameters
        ----------
        path : str or Path

        Returns
        -------
        Path
            The file written.
        """
        path = Path(path)
        meta = {
            "format": "hhmm-gym-motion",
            "version": FORMAT_VERSION,
            "rate": self.rate,
            "source": self.source,
            "label_names": self.label_names,
        }
        arrays = {"qpos": self.qpos, "meta": np.array(json.dumps(meta))}
        if self.labels is not None:
            arrays["labels"] = self.labels
        if self.boundaries is not None:
            arrays["boundaries"] = self.boundaries
        with open(path, "wb") as f:
            np.savez_compressed(f, **arrays)
        return path

    @classmethod
    def load(cls, path: str | Path) -> Motion:
        """Read a file written by :meth:`save`.

        Raises
        ------
        ValueError
            If the file is not a readable hhmm-gym motion file, or is of a
            newer format version.
        """
        path = Path(path)
        if not path.is_file():
            raise FileNotFoundError(f"{path}: no such motion file")
        try:
            with np.load(path, allow_pickle=False) as z:
                meta = json.loads(str(z["meta"]))
                qpos = z["qpos"]
                labels = z["labels"] if "labels" in z else None
                bounds = z["boundaries"] if "boundaries" in z else None
        except Exception as exc:  # zip, key or JSON errors all mean a broken file
            raise ValueError(f"{path}: not a readable hhmm-gym motion file ({exc})") from None
        if meta.get("format") != "hhmm-gym-motion":
            raise ValueError(f"{path}: not an hhmm-gym motion file")
        if int(meta.get("version", 0)) > FORMAT_VERSION:
            raise ValueError(
                f"{path}: motion format version {meta['version']} is newer than this hhmm-gym "
                f"reads ({FORMAT_VERSION}); upgrade hhmm-gym"
            )
        return cls(
            qpos, meta["rate"], meta.get("source", ""), labels, list(meta.get("label_names", [])), bounds
        )


def concatenate(parts: list[Motion]) -> Motion:
    """Motions one after another (labels merged by name, boundaries at every join).

    Parameters
    ----------
    parts : list of Motion
        At the same rate.

    Returns
    -------
    Motion
        ``sum(p.n_frames)`` frames; labels missing in a part are -1 there.
    """
    if not parts:
        raise ValueError("nothing to concatenate: give at least one Motion")
    if any(abs(p.rate - parts[0].rate) > 1e-9 for p in parts):
        raise ValueError(
            f"motions at different rates ({sorted({p.rate for p in parts})}); resample them first"
        )
    names: list[str] = []
    labels, bounds = [], []
    offset = 0
    for p in parts:
        if p.labels is not None:
            idx = [
                names.index(n) if n in names else (names.append(n) or len(names) - 1) for n in p.label_names
            ]
            lab = np.where(p.labels >= 0, np.asarray(idx)[np.maximum(p.labels, 0)], -1)
        else:
            lab = np.full(p.n_frames, -1)
        labels.append(lab)
        b = p.boundaries if p.boundaries is not None else np.zeros(0, dtype=int)
        bounds.append(np.r_[0, b] + offset if offset else np.r_[b])
        offset += p.n_frames
    qpos = np.concatenate([p.qpos for p in parts])
    return Motion(
        qpos,
        parts[0].rate,
        "+".join(p.source for p in parts),
        np.concatenate(labels),
        names,
        np.unique(np.concatenate(bounds)).astype(int),
    )
