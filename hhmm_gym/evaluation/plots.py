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


def plot_bigrams(
    result: GenerationResult, path: str | Path, generators: tuple[str, ...] | None = None
) -> Path:
    """Observed and generated transition matrices, ``P(next | current)``, side by side.

    Each panel is titled with its bigram total-variation distance to the observed runs.
    """
    keys = [k for k in (generators or tuple(LABELS)) if k in result.bigrams]
    n = len(result.names)
    fig, axes = plt.subplots(1, len(keys), figsize=(3.1 * len(keys), 3.3), squeeze=False)
    gens = result.report["sequences"]["generators"]
    for ax, k in zip(axes[0], keys, strict=True):
        B = result.bigrams[k]
        rows = B / np.maximum(B.sum(1, keepdims=True), 1e-300)
        ax.imshow(rows, vmin=0, vmax=1, cmap="Blues")
        title = LABELS.get(k, k)
        if k in gens:
            title += f"\nbigram TV {gens[k]['bigram_tv']:.3f}"
        ax.set_title(title, fontsize=9)
        ax.set_xticks(range(n), result.names, rotation=90, fontsize=6)
        ax.set_yticks(range(n), result.names, fontsize=6)
        ax.set_xlabel("next", fontsize=8)
    axes[0, 0].set_ylabel("current", fontsize=8)
    return save_figure(fig, path)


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
