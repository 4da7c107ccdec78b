"""Pictures of the generation report: bigram matrices, trajectory overlays, a strip of frames."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..figures import plt, save_figure
from ..motion import feature_names
from .motion import resample
from .report import ANGLES, GenerationResult

LABELS = {
    "observed": "observed",
    "upper_hmm": "incremental upper HMM",
    "offline_hmm": "offline Baum-Welch HMM",
    "graph": "transition graph",
    "unigram": "unigram",
    "uniform": "uniform",
}


def bigrams_figure(result: GenerationResult, generators: tuple[str, ...] | None = None) -> plt.Figure:
    """The figure of :func:`plot_bigrams` as a Figure (not saved, not closed).

    Parameters
    ----------
    result : GenerationResult
        Its ``bigrams`` (generator -> joint bigram counts), ``names`` (primitive
        names in id order, ``"P3:JumpJack"``) and the report's bigram TVs.
    generators : tuple of str, optional
        Which panels, in order (default: every generator in :data:`LABELS` the
        result has).

    Returns
    -------
    matplotlib.figure.Figure
        Up to three panels a row; the full primitive names on the left column's
        ``current`` axis and under the bottom row's ``next`` axis, the others
        sharing them; one colour bar for ``P(next | current)``. Laid out by
        matplotlib's constrained layout when drawn.
    """
    keys = [k for k in (generators or tuple(LABELS)) if k in result.bigrams]
    if not keys:
        raise ValueError("the result has none of the generators asked for")
    n = len(result.names)
    names = [s.replace(":", " ", 1) for s in result.names]
    cols = min(3, len(keys))
    rows = -(-len(keys) // cols)
    # cells of 0.17 in (room for 7 pt labels), panels at least 2.6 in; the margins hold the names
    side = max(2.6, 0.17 * n)
    label_in = 0.2 + 0.065 * max((len(s) for s in names), default=1)
    fig, axes = plt.subplots(
        rows,
        cols,
        figsize=(cols * (side + 0.35) + label_in + 1.2, rows * (side + 0.75) + label_in + 0.3),
        squeeze=False,
        sharex=True,
        sharey=True,
        layout="constrained",
    )
    size = 7 if n <= 30 else 5
    gens = result.report["sequences"]["generators"]
    for ax, k in zip(axes.flat, keys, strict=False):
        B = result.bigrams[k]
        P = B / np.maximum(B.sum(1, keepdims=True), 1e-300)
        im = ax.imshow(P, vmin=0, vmax=1, cmap="Blues")
        title = LABELS.get(k, k)
        if k in gens:
            title += f"\nbigram TV {gens[k]['bigram_tv']:.3f}"
        ax.set_title(title, fontsize=9)
        ax.set_xticks(range(n), names, rotation=90, fontsize=size)
        ax.set_yticks(range(n), names, fontsize=size)
        ax.tick_params(labelbottom=False, labelleft=False)
    for ax in axes.flat[len(keys) :]:
        ax.set_axis_off()
    for r in range(rows):
        axes[r, 0].tick_params(labelleft=True)
        axes[r, 0].set_ylabel("current", fontsize=9)
    for c in range(cols):
        # the lowest panel drawn in each column carries the names and the "next" label
        r = max(r for r in range(rows) if r * cols + c < len(keys))
        axes[r, c].tick_params(labelbottom=True)
        axes[r, c].set_xlabel("next", fontsize=9)
    fig.colorbar(im, ax=axes.ravel().tolist(), shrink=0.6, aspect=30, label="P(next | current)")
    return fig


def plot_bigrams(
    result: GenerationResult, path: str | Path, generators: tuple[str, ...] | None = None
) -> Path:
    """Observed and generated transition matrices, ``P(next | current)``, side by side.

    Each panel is titled with its bigram total-variation distance to the observed runs.

    Parameters
    ----------
    result : GenerationResult
    path : str or Path
        The PNG to write.
    generators : tuple of str, optional
        Which panels (see :func:`bigrams_figure`).

    Returns
    -------
    Path
    """
    fig = bigrams_figure(result, generators)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_overlays(
    result: GenerationResult, path: str | Path, primitives: int = 4, joints: int = 3, frames: int = 64
) -> Path:
    """Per primitive, a few joints over normalised time: real executions against the generators.

    The joints are the primitive's angles that move most along its generated
    path; real executions are grey, the HMM's mean path blue, the replayed
    medoid exemplar orange, the key-pose path green.
    """
    pids = [p for p, d in result.trajectories.items() if d["real"]][:primitives]
    if not pids:
        raise ValueError("no primitive has real executions to overlay")
    names = feature_names()
    fig, axes = plt.subplots(len(pids), joints, figsize=(3.2 * joints, 2.2 * len(pids)), squeeze=False)
    u = np.linspace(0, 1, frames)
    for row, pid in zip(axes, pids, strict=True):
        d = result.trajectories[pid]
        gen = d["hmm_mean"]
        cols = ANGLES[np.argsort(-np.ptp(gen[:, ANGLES], axis=0))[:joints]]
        for ax, c in zip(row, cols, strict=True):
            for r in d["real"]:
                ax.plot(u, resample(r, frames)[:, c], color="0.6", lw=0.7)
            ax.plot(u, resample(d["replay_medoid"], frames)[:, c], color="tab:orange", lw=1.2, ls="--")
            ax.plot(u, resample(d["key_poses"], frames)[:, c], color="tab:green", lw=1.2, ls=":")
            ax.plot(u, resample(gen, frames)[:, c], color="tab:blue", lw=1.8)
            ax.set_title(f"{result.names[pid]}: {names[c]}", fontsize=8)
            ax.tick_params(labelsize=7)
        row[0].set_ylabel("rad", fontsize=8)
    for ax in axes[-1]:
        ax.set_xlabel("normalised time", fontsize=8)
    held = result.real_from == "held_out"
    axes[0, -1].plot([], [], color="0.6", label="real (held out)" if held else "real (watched, in sample)")
    axes[0, -1].plot([], [], color="tab:blue", label="generated (HMM mean)")
    axes[0, -1].plot([], [], color="tab:orange", ls="--", label="replay medoid")
    axes[0, -1].plot([], [], color="tab:green", ls=":", label="key poses")
    axes[0, -1].legend(fontsize=6, loc="best")
    return save_figure(fig, path)


def save_generated_strip(result: GenerationResult, path: str | Path, size: int = 200) -> Path:
    """A strip of frames of the first generated sequence: near the end of each primitive (up to 8).

    Near its end a primitive has reached the pose it moves to, which tells primitives apart
    better than the middle of the movement does.
    """
    from ..motion.render import save_strip

    m = result.motions[0]
    starts = np.append(m.boundaries, m.n_frames)
    mids = [int(a + 0.9 * (b - a)) for a, b in zip(starts[:-1], starts[1:], strict=True)][:8]
    return save_strip(m, path, frames=mids, size=size)
