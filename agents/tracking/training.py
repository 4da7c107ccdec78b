"""Training a tracking policy with Stable-Baselines3, as its users do.

``make_vec_env``-style factories over ``SubprocVecEnv``, ``VecNormalize`` for
observations, SB3's ``CheckpointCallback`` (and ``--resume`` from its
checkpoints), the held-out evaluation curve and a progress bar
(:mod:`agents.tracking.callbacks`), and the pickle-free export at the end.
"""

from __future__ import annotations

import logging
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from hhmm_gym.motion import Motion
from hhmm_gym.runs import read_csv

from .config import TrackerConfig, make_env
from .policy import NumpyPolicy, _meta, export, new_model, save_sb3

if TYPE_CHECKING:
    from matplotlib.figure import Figure

log = logging.getLogger(__name__)


def train(
    cfg: TrackerConfig,
    references: list[Motion],
    eval_references: list[Motion],
    out: Path,
    resume: bool = False,
    progress: bool = True,
) -> NumpyPolicy:
    """Train a tracking policy; checkpoints, evaluations, curve CSV/PNG and the export go to ``out``."""
    import torch
    from stable_baselines3 import PPO, SAC
    from stable_baselines3.common.callbacks import CallbackList, CheckpointCallback
    from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv, VecNormalize

    from .callbacks import CurveCallback, ProgressBarCallback

    # One torch thread: the networks are small, and torch's spinning worker threads otherwise take
    # the cores MuJoCo needs (measured on 2 cores: two single-env runs side by side made 80 env
    # steps/s each with torch's default threads, 450 each with one).
    torch.set_num_threads(1)
    cfg.check_tensorboard()
    out.mkdir(parents=True, exist_ok=True)
    ckpt = out / "checkpoints"
    settings = {**cfg.env(), **cfg.rules()}
    fns = [make_env(references, cfg.root, cfg.seed + i, **settings) for i in range(cfg.n_envs)]
    venv = SubprocVecEnv(fns, start_method="forkserver") if cfg.n_envs > 1 else DummyVecEnv(fns)
    # the newest checkpoint whose normaliser was written too (a run killed between the two writes
    # falls back to the pair before)
    found = sorted(ckpt.glob("model_*_steps.zip"), key=lambda p: int(p.stem.split("_")[1])) if resume else []
    last = [p for p in found if (ckpt / f"model_vecnormalize_{p.stem.split('_')[1]}_steps.pkl").exists()]
    if resume and not last:
        log.warning("no checkpoint to resume in %s: training from scratch", ckpt)
    if last:
        steps = last[-1].stem.split("_")[1]
        stats = ckpt / f"model_vecnormalize_{steps}_steps.pkl"
        venv = VecNormalize.load(str(stats), venv)
        algo = PPO if cfg.algo == "ppo" else SAC
        model = algo.load(str(last[-1]), env=venv, device="cpu", tensorboard_log=cfg.tensorboard_log)
        buffer = ckpt / f"model_replay_buffer_{steps}_steps.pkl"
        if cfg.algo == "sac" and buffer.exists():
            model.load_replay_buffer(str(buffer))
        log.info("resuming from %s", last[-1])
    else:
        venv = VecNormalize(venv, norm_obs=True, norm_reward=False, gamma=cfg.gamma)
        model = new_model(cfg, venv)
    curve_path = out / "curve.csv"
    every = max(cfg.checkpoint_every // cfg.n_envs, 1)
    cbs = [
        CheckpointCallback(
            every, str(ckpt), "model", save_vecnormalize=True, save_replay_buffer=cfg.algo == "sac"
        ),
        CurveCallback(cfg, eval_references, out, resume),
    ]
    if progress:
        cbs.append(ProgressBarCallback(cfg.total_steps))
    model.learn(
        cfg.total_steps - model.num_timesteps, callback=CallbackList(cbs), reset_num_timesteps=not last
    )
    model.save(str(ckpt / f"model_{model.num_timesteps}_steps"))
    venv.save(str(ckpt / f"model_vecnormalize_{model.num_timesteps}_steps.pkl"))
    pol = export(model, venv, _meta(cfg, int(model.num_timesteps)))
    pol.save(out)
    save_sb3(model, venv, out)  # the same policy as SB3 itself saves it, for PPO.load and fine-tuning
    venv.close()
    plot_curve(curve_path, out / "curve.png")
    return pol


def plot_curve(csv_path: Path, png: Path) -> Path | None:
    """The held-out validation curve: joint error, episode length and return, and (runs since
    Tracking-v1) body error and the share of frames that look right, against env steps."""
    if not csv_path.exists():
        return None
    from hhmm_gym.figures import save_figure

    records = read_csv(csv_path)
    if not records:
        return None
    col = {name: np.array([float(r[name]) for r in records]) for name in records[0]}
    return save_figure(curve_figure(col), png)


def _steps_label(x: float, _pos: object = None) -> str:
    """Env steps as short tick labels: ``"50k"``, ``"1.2M"``."""
    for scale, unit in ((1e6, "M"), (1e3, "k")):
        if abs(x) >= scale:
            return f"{x / scale:.3g}{unit}"
    return f"{x:.0f}"


def curve_figure(col: dict[str, np.ndarray]) -> Figure:
    """The figure of :func:`plot_curve`, laid out, as a Figure (not saved, not closed).

    Parameters
    ----------
    col : dict of str to ndarray
        The columns of ``curve.csv``: ``steps``, ``mean_joint_error``,
        ``normalised_episode_length``, ``normalised_return`` and (runs since
        Tracking-v1) ``body_error_cm`` and ``looks_right``.

    Returns
    -------
    matplotlib.figure.Figure
        Two or three panels against env steps (ticks as ``50k``, at most six);
        every panel with two curves has a legend naming both.
    """
    from matplotlib.ticker import FuncFormatter, MaxNLocator

    from hhmm_gym.figures import plt

    body = "body_error_cm" in col
    fig, ax = plt.subplots(1, 3 if body else 2, figsize=(15 if body else 10, 3.8))
    steps = col["steps"]
    ax[0].plot(steps, col["mean_joint_error"], "o-")
    ax[0].set_ylabel("mean joint error (rad)")
    ax[0].set_title("joint error", fontsize=10)
    ax[1].plot(steps, col["normalised_episode_length"], "o-", label="normalised episode length")
    ax[1].plot(steps, col["normalised_return"], "s-", label="normalised return")
    ax[1].set_ylabel("normalised (1 = perfect)")
    ax[1].set_title("episode length and return", fontsize=10)
    ax[1].legend(fontsize=8)
    if body:
        err = ax[2].plot(steps, col["body_error_cm"], "o-", color="tab:red", label="body error (left axis)")
        ax[2].set_ylabel("mean body error (cm, root-relative)", color="tab:red")
        twin = ax[2].twinx()
        right = twin.plot(
            steps, col["looks_right"], "s--", color="tab:green", label="frames that look right (right axis)"
        )
        twin.set_ylabel("frames with every body within 10 cm", color="tab:green")
        twin.set_ylim(0, 1)
        # above the panel, where neither curve runs; on the twin so that it is drawn over both
        lines = err + right
        twin.legend(
            lines,
            [ln.get_label() for ln in lines],
            fontsize=8,
            loc="lower center",
            bbox_to_anchor=(0.5, 1.0),
            ncols=2,
            frameon=False,
        )
    for a in ax:
        a.set_xlabel("env steps")
        a.xaxis.set_major_locator(MaxNLocator(nbins=6, integer=True))
        a.xaxis.set_major_formatter(FuncFormatter(_steps_label))
    fig.tight_layout()
    return fig
