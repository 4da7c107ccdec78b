"""A picture of the primitive tree."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

from ..figures import plt, save_figure

if TYPE_CHECKING:
    from .library import PrimitiveLibrary


def plot_tree(lib: PrimitiveLibrary, path: str | Path, title: str = "") -> Path:
    """Draw the tree: one box per node with its id, majority true label and exemplar count.

    Returns
    -------
    Path
        The PNG written.
    """
    pos: dict[int, tuple[float, float]] = {}
    counter = [0]

    def place(nid: int, depth: int) -> float:
        kids = lib.nodes_[nid].children
        if not kids:
            x = float(counter[0])
            counter[0] += 1
        else:
            xs = [place(c, depth + 1) for c in kids]
            x = sum(xs) / len(xs)
        pos[nid] = (x, -depth)
        return x

    place(-1, 0)
    width = max(4.0, 1.3 * counter[0] + 1)
    fig, ax = plt.subplots(figsize=(width, 1.6 + 1.3 * (1 - min(y for _, y in pos.values()))))
    for nid, (x, y) in pos.items():
        node = lib.nodes_[nid]
        for c in node.children:
            cx, cy = pos[c]
            ax.plot([x, cx], [y, cy], color="0.5", lw=1, zorder=1)
        if node.is_root:
            text, color = f"root\n{len(node.exemplars)} unknown", "0.85"
        else:
            lab = node.majority_label()
            text = f"P{nid}" + (f"\n{lab}" if lab else "") + f"\nn={len(node.exemplars)}"
            color = "#9ecae1" if not node.children else "#c6dbef"
        ax.text(
            x,
            y,
            text,
            ha="center",
            va="center",
            fontsize=8,
            zorder=2,
            bbox={"boxstyle": "round", "fc": color, "ec": "0.3"},
        )
    ax.set_xlim(-0.8, counter[0] - 0.2)
    ax.set_ylim(min(y for _, y in pos.values()) - 0.6, 0.6)
    ax.axis("off")
    ax.set_title(title or f"{lib.n_primitives} primitives")
    return save_figure(fig, path)
