"""The transition table in the layout of the paper's Tables I-IV, as text and as a heatmap."""

from __future__ import annotations

from collections.abc import Sequence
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


def axis_labels(names: Sequence[str], ids: Sequence[int] | None = None) -> list[str]:
    """Tick labels that name each state with its primitive id: ``"P3 JumpJack"``.

    Parameters
    ----------
    names : sequence of str
        The states' names, e.g. the majority labels ``"JumpJack"`` (several
        primitives may share one) or the library's ``"P3:JumpJack"``.
    ids : sequence of int, optional
        The primitive each state is (default: its position). After a merge an
        earlier table's rows can name the same primitive twice.

    Returns
    -------
    list of str
        ``"P{id} {name}"``; a name that already starts with its id
        (``"P3"``, ``"P3:JumpJack"``) is kept, with the colon as a space.
    """
    ids = range(len(names)) if ids is None else ids
    if len(ids) != len(names):
        raise ValueError(f"{len(ids)} ids for {len(names)} names")
    out = []
    for pid, name in zip(ids, names, strict=True):
        tag = f"P{int(pid)}"
        if name == tag or name.startswith(tag + ":"):
            out.append(name.replace(":", " ", 1))
        else:
            out.append(f"{tag} {name}")
    return out


def table_figure(
    transmat: np.ndarray,
    names: Sequence[str],
    trained: np.ndarray | None = None,
    title: str = "",
    ids: Sequence[int] | None = None,
) -> plt.Figure:
    """The heatmap of :func:`plot_table`, laid out, as a Figure (not saved, not closed).

    Parameters
    ----------
    transmat : ndarray, shape (N, N)
        Rows = from, columns = to.
    names : sequence of str, length N
    trained : ndarray of bool, shape (N,), optional
        Rows not trained are hatched grey and print NT.
    title : str
    ids : sequence of int, length N, optional
        The primitive id of each row and column (default: its position); the
        axes name states ``"P{id} {name}"``.

    Returns
    -------
    matplotlib.figure.Figure
    """
    labels = axis_labels(names, ids)
    N = len(labels)
    # cells of 0.6 in: room for a two-decimal value at 8 pt; the margins hold the labels
    longest = max((len(s) for s in labels), default=1)
    side = 0.6 * max(N, 2)
    margin = 0.8 + 0.075 * longest  # 8-9 pt tick labels: about 0.075 in a character
    fig, ax = plt.subplots(figsize=(side + margin + 1.4, side + 0.7 * margin + 1.0))
    data = np.array(transmat, dtype=float)
    mask = np.zeros(N, dtype=bool) if trained is None else ~np.asarray(trained, dtype=bool)
    shown = np.where(mask[:, None], np.nan, data)
    im = ax.imshow(shown, vmin=0, vmax=1, cmap="viridis")
    size = 8 if N <= 20 else 7
    for i in range(N):
        for j in range(N):
            if mask[i]:
                ax.text(j, i, "NT", ha="center", va="center", fontsize=size, color="0.3")
            else:
                v = data[i, j]
                colour = "w" if v < 0.6 else "k"
                ax.text(j, i, f"{v:.2f}", ha="center", va="center", fontsize=size, color=colour)
        if mask[i]:
            ax.add_patch(plt.Rectangle((-0.5, i - 0.5), N, 1, fill=False, hatch="//", ec="0.6", lw=0))
    ax.set_xticks(range(N), labels, rotation=45 if N > 4 else 0, ha="right" if N > 4 else "center",
                  rotation_mode="anchor", fontsize=9)  # fmt: skip
    ax.set_yticks(range(N), labels, fontsize=9)
    ax.set_xlabel("to")
    ax.set_ylabel("from")
    ax.set_title(title)
    fig.colorbar(im, ax=ax, fraction=0.046, pad=0.04, label="P(to | from)")
    fig.tight_layout()
    return fig


def plot_table(
    transmat: np.ndarray,
    names: list[str],
    path: str | Path,
    trained: np.ndarray | None = None,
    title: str = "",
    ids: Sequence[int] | None = None,
) -> Path:
    """A heatmap of the transition table, NT rows hatched grey; returns the PNG path.

    Parameters
    ----------
    transmat : ndarray, shape (N, N)
    names : list of str, length N
    path : str or Path
        The PNG to write.
    trained : ndarray of bool, shape (N,), optional
    title : str
    ids : sequence of int, length N, optional
        The primitive id of each state (default: its position), shown on the
        axes beside its name, so that primitives sharing a label stay apart.

    Returns
    -------
    Path
    """
    return save_figure(table_figure(transmat, names, trained, title, ids), path)
