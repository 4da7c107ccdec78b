"""SB3 callbacks of ``hhmm-gym train-tracker``: the held-out evaluation curve (with the best policy
so far) and a tqdm progress bar. Imported by :func:`agents.tracking.training.train` only, since it
needs Stable-Baselines3 (and torch) at import."""

from __future__ import annotations

import csv
import logging
from pathlib import Path

import numpy as np
from stable_baselines3.common.callbacks import BaseCallback

from hhmm_gym.motion import Motion
from hhmm_gym.runs import csv_header, read_csv

from .config import TrackerConfig
from .evaluation import evaluate
from .policy import _meta, export, save_sb3

log = logging.getLogger(__name__)
CURVE_COLUMNS = [
    "steps",
    "mean_joint_error",
    "normalised_episode_length",
    "normalised_return",
    "body_error_cm",
    "looks_right",
]


def curve_columns(path: Path) -> list[str]:
    """The column names of an existing ``curve.csv`` (after its format line, if it has one)."""
    lines = [ln for ln in path.read_text().splitlines() if not ln.startswith("#")]
    return lines[0].split(",") if lines else list(CURVE_COLUMNS)


class CurveCallback(BaseCallback):
    """Evaluates the deterministic policy every ``cfg.eval_every`` steps on held-out references.

    Appends a row to ``curve.csv`` each time, and writes the best policy so far (normalised
    return) to ``best/``. On resume the best return of the curve so far is the one to beat.

    Parameters
    ----------
    cfg : TrackerConfig
    eval_references : list of Motion
        Sequences not trained on.
    out : Path
        The run folder.
    resume : bool
    """

    def __init__(self, cfg: TrackerConfig, eval_references: list[Motion], out: Path, resume: bool) -> None:
        super().__init__()
        self.cfg, self.eval_references, self.out = cfg, eval_references, out
        self.curve_path = out / "curve.csv"
        self.best = -np.inf
        if resume and self.curve_path.exists() and (out / "best" / "policy.npz").exists():
            rows = read_csv(self.curve_path)
            self.best = max((float(r["normalised_return"]) for r in rows), default=-np.inf)

    def _on_step(self) -> bool:
        cfg = self.cfg
        if self.num_timesteps % cfg.eval_every >= cfg.n_envs:
            return True
        pol = export(self.model, self.training_env, {})
        res = evaluate(
            pol,
            self.eval_references,
            cfg.root,
            episodes=cfg.eval_episodes,
            **cfg.env(),
            **cfg.rules(),
        )
        new = not self.curve_path.exists()
        # a run resumed from before the body columns keeps its own columns
        cols = CURVE_COLUMNS if new else curve_columns(self.curve_path)
        with open(self.curve_path, "a", newline="") as f:
            w = csv.writer(f)
            if new:
                f.write(csv_header("curve.csv"))
                w.writerow(cols)
            w.writerow([self.num_timesteps, *(res[k] for k in cols[1:])])
        if res["normalised_return"] > self.best:  # the best so far on the held-out sequences
            self.best = res["normalised_return"]
            meta = _meta(cfg, int(self.num_timesteps))
            export(self.model, self.training_env, meta).save(self.out / "best")
            save_sb3(self.model, self.training_env, self.out / "best")
        log.info(
            "%d steps: joint error %.3f rad, episode length %.2f",
            self.num_timesteps,
            res["mean_joint_error"],
            res["normalised_episode_length"],
        )
        return True


class ProgressBarCallback(BaseCallback):
    """A tqdm progress bar over environment steps (SB3's own needs the optional ``rich``)."""

    def __init__(self, total_steps: int) -> None:
        super().__init__()
        self.total_steps = int(total_steps)

    def _on_training_start(self) -> None:
        from tqdm import tqdm

        self.bar = tqdm(
            total=self.total_steps, initial=self.model.num_timesteps, unit="step", desc="training"
        )

    def _on_step(self) -> bool:
        self.bar.update(self.training_env.num_envs)
        return True

    def _on_training_end(self) -> None:
        self.bar.close()
