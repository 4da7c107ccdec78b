"""A recording's frame labels as coloured strips, one per labelling, against the true exercises."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..figures import plt, save_figure
from ..metrics import majority_map


def plot_label_strips(
    strips: dict[str, np.ndarray],
    true: np.ndarray,
    names: list[str],
    rate: float,
    path: str | Path,
    title: str = "",
) -> Path:
    """Each labelling of a recording's frames as a strip coloured by the exercise it maps to.

    Parameters
    ----------
    strips : dict of str to ndarray of int, each shape (T,)
        Primitive ids per frame (-1 unknown), by name of the labelling ("per-frame", "final"...);
        each is coloured by its primitives' majority exercise (white: unknown, black: a primitive
        whose frames have no true label), so a frame is right where its colour matches the top strip.
    true : ndarray of int, shape (T,)
        True exercise per frame (-1: none).
    names : list of str
        Exercise names, by label.
    rate : float
        Frames per second (the x axis is in seconds).
    path : str or Path
        The PNG to write.
    title : str
        The figure's title, above the strips.

    Returns
    -------
    Path
        The PNG written, one row per labelling below the true exercise's.
    """
    true = np.asarray(true)
    T = len(true)
    cmap = plt.get_cmap("tab20", max(len(names), 1))
    rows = [("true exercise", true)] + [(k, majority_map(v, true)) for k, v in strips.items()]
    fig, ax = plt.subplots(figsize=(11, 0.5 * len(rows) + 1.3))
    for i, (_, lab) in enumerate(rows):
        rgb = np.ones((1, T, 3))
        known = lab >= 0
        rgb[0, known] = np.asarray(cmap(lab[known] % cmap.N))[:, :3]
        ax.imshow(rgb, aspect="auto", extent=(0, T / rate, i + 0.9, i + 0.1), interpolation="nearest")
    for i, (label, lab) in enumerate(rows[1:], start=1):
        acc = np.mean(lab[true >= 0] == true[true >= 0]) if (true >= 0).any() else float("nan")
        rows[i] = (f"{label} ({acc:.2f})", lab)
    ax.set_yticks(np.arange(len(rows)) + 0.5, [r[0] for r in rows])
    ax.set_ylim(len(rows), 0)
    ax.set_xlim(0, T / rate)
    ax.set_xlabel("time (s)")
    present = sorted(set(true[true >= 0].tolist()))
    handles = [plt.Rectangle((0, 0), 1, 1, color=cmap(j % cmap.N)) for j in present]
    ax.legend(
        handles, [names[j] for j in present], ncol=min(len(present), 7), fontsize=8,
        loc="upper center", bbox_to_anchor=(0.5, -0.3), frameon=False,
    )  # fmt: skip
    ax.set_title(title or "frame labels (colour: the exercise each primitive mostly covers; white: unknown)")
    return save_figure(fig, path)
