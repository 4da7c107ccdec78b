"""The transition table in the layout of the paper's Tables I-IV, as text and as a heatmap."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..figures import plt, save_figure


def format_table(
    transmat: np.ndarray, names: list[str], trained: np.ndarray | None = None, digits: int = 3
) -> str:
    """Rows = from, columns = to; rows not trained print NT.

    Parameters
    ----------
    transmat : ndarray, shape (N, N)
    names : list of str, length N
    trained : ndarray of bool, shape (N,), optional
    """
    N = len(names)
    w = max(6, digits + 3, *(len(n) for n in names))
    lines = [f"{'State':<{w}}" + "".join(f"{n:>{w + 1}}" for n in names)]
    for i in range(N):
        if trained is not None and not trained[i]:
            cells = "".join(f"{'NT':>{w + 1}}" for _ in range(N))
        else:
            cells = "".join(f"{transmat[i, j]:>{w + 1}.{digits}f}" for j in range(N))
        lines.append(f"{names[i]:<{w}}" + cells)
    return "\n".join(lines)


def plot_table(
    transmat: np.ndarray,
    names: list[str],
    path: str | Path,
    trained: np.ndarray | None = None,
    title: str = "",
) -> Path:
    """A heatmap of the transition table, NT rows hatched grey; returns the PNG path."""
    N = len(names)
    fig, ax = plt.subplots(figsize=(1.0 + 0.75 * N, 0.8 + 0.7 * N))
    data = np.array(transmat, dtype=float)
    mask = np.zeros(N, dtype=bool) if trained is None else ~np.asarray(trained)
    shown = np.where(mask[:, None], np.nan, data)
    im = ax.imshow(shown, vmin=0, vmax=1, cmap="viridis")
    for i in range(N):
        for j in range(N):
            if mask[i]:
                ax.text(j, i, "NT", ha="center", va="center", fontsize=8, color="0.3")
            else:
                v = data[i, j]
                ax.text(j, i, f"{v:.2f}", ha="center", va="center", fontsize=8, color="w" if v < 0.6 else "k")
        if mask[i]:
            ax.add_patch(plt.Rectangle((-0.5, i - 0.5), N, 1, fill=False, hatch="//", ec="0.6", lw=0))
    ax.set_xticks(range(N), names, rotation=45 if N > 8 else 0)
    ax.set_yticks(range(N), names)
    ax.set_xlabel("to")
    ax.set_ylabel("from")
    ax.set_title(title)
    fig.colorbar(im, ax=ax, fraction=0.046, pad=0.04)
    return save_figure(fig, path)
