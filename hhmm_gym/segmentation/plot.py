"""A picture of a segmentation: feature channels, found boundaries, true labels as bands."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..figures import plt, save_figure
from .stages import Segment


def plot_segmentation(
    values: np.ndarray,
    names: list[str],
    rate: float,
    segments: list[Segment],
    path: str | Path,
    labels: np.ndarray | None = None,
    label_names: list[str] | None = None,
    channels: int | list[str] = 6,
    title: str = "",
) -> Path:
    """Draw channels over time with boundaries and (optionally) the true labels.

    Parameters
    ----------
    values : ndarray, shape (T, F)
        The recording's features, one row per frame.
    names : list of str, length F
        A name per feature column.
    rate : float
        Frames per second (the x axis is in seconds).
    segments : list of Segment
        Drawn as vertical lines at their starts; idle ones hatched.
    path : str or Path
        The PNG to write.
    labels : ndarray of int, shape (T,), optional
        True labels per frame, drawn as a coloured band.
    label_names : list of str, optional
        The labels' names, for the legend.
    channels : int or list of str
        The channel names to draw, or how many of the most variable ones.
    title : str
        Above the plot.

    Returns
    -------
    Path
        ``path``.
    """
    values = np.asarray(values)
    T = len(values)
    if isinstance(channels, int):
        idx = list(np.argsort(values.std(axis=0))[::-1][:channels])
    else:
        idx = [names.index(c) for c in channels]
    t = np.arange(T) / rate
    fig, ax = plt.subplots(figsize=(14, 4.2))
    if labels is not None:
        cmap = plt.get_cmap("tab20")
        lab = np.asarray(labels)
        starts = np.r_[0, np.flatnonzero(lab[1:] != lab[:-1]) + 1]
        ends = np.r_[starts[1:], T]
        seen: set[int] = set()
        for a, b in zip(starts, ends, strict=True):
            k = int(lab[a])
            name = label_names[k] if label_names and 0 <= k < len(label_names) else str(k)
            ax.axvspan(
                a / rate, b / rate, color=cmap(k % 20), alpha=0.25, lw=0, label=None if k in seen else name
            )
            seen.add(k)
    for i in idx:
        ax.plot(t, values[:, i], lw=0.9, label=names[i])
    for s in segments:
        if s.idle:
            ax.axvspan(s.start / rate, s.end / rate, color="0.5", alpha=0.25, hatch="//", fill=False, lw=0)
        if s.start > 0:
            ax.axvline(s.start / rate, color="k", lw=0.7, alpha=0.8)
    ax.set_xlim(0, T / rate)
    ax.set_xlabel("time (s)")
    ax.set_ylabel("rad / m")
    n_idle = sum(s.idle for s in segments)
    ax.set_title(title or f"{len(segments)} segments ({n_idle} idle): black lines are found boundaries")
    ax.legend(loc="upper left", bbox_to_anchor=(1.0, 1.0), fontsize=7, frameon=False)
    return save_figure(fig, path)
