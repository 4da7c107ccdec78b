"""An SB3 policy distilled from the model-predictive tracker: behaviour cloning with DAgger relabelling.

MoCapAct's recipe, at the size of two CPU cores: the teacher
(:class:`~agents.tracking.mpc.SamplingMPC`) tracks the training sequences;
an SB3 PPO actor (the student) is fitted to the teacher's actions on the
states visited; then, for each further round, the student acts (with
probability 1 - beta, beta halving every round; the teacher otherwise) and
the teacher labels every state the student visits (DAgger, Ross et al.
2011), and the student is fitted again on everything gathered. Observations
are normalised with the statistics of the gathered states (what SB3's
``VecNormalize`` holds), and the result is saved as SB3 saves a model, so
``PPO.load`` opens it and ``model.learn`` can fine-tune it.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, replace

import numpy as np

from hhmm_gym.motion import Motion
from hhmm_gym.validation import check_number, check_numbers

from .config import TrackerConfig
from .mpc import MPCConfig, SamplingMPC

log = logging.getLogger("hhmm_gym")

CLIP_OBS, EPSILON = 10.0, 1e-8  # VecNormalize's defaults


@dataclass
class DistillConfig:
    """``rounds`` of gathering (the first with the teacher alone), ``epochs`` of fitting per round
    (Adam, ``learning_rate``, batches of ``batch_size``), the student's ``net``, ``seed``."""

    rounds: int = 3
    epochs: int = 40
    batch_size: int = 256
    learning_rate: float = 1e-3
    net: tuple[int, ...] = (256, 256)
    seed: int = 0

    def __post_init__(self) -> None:
        check_numbers(self, ("rounds", "epochs", "batch_size"), 1, integer=True)
        check_number(self.learning_rate, "learning_rate", 0, open_low=True)


def tracker_config(mpc: MPCConfig, net: tuple[int, ...] = (256, 256), seed: int = 0) -> TrackerConfig:
    """The :class:`TrackerConfig` a distilled student records: Tracking-v3's env, the teacher's reflex,
    whole sequences (:func:`tracking_env`'s rules)."""
    return TrackerConfig(
        root="free",
        termination="fall",
        balance=list(mpc.reflex),
        feedforward=True,
        fall="contact",
        integrator="implicitfast",
        dynamics=mpc.dynamics,
        net=list(net),
        seed=seed,
    )


def tracking_env(references: list[Motion], mpc: MPCConfig):
    """The env teacher and student act in: Tracking-v3, root free, its reflex, whole sequences."""
    from envs import TrackingEnv

    return TrackingEnv(
        references=references,
        root="free",
        balance=tuple(mpc.reflex),
        feedforward=True,
        integrator="implicitfast",
        fall="contact",
        termination="fall",
        reachable=True,
        dynamics=mpc.dynamics,
    )


def gather(env, n: int, teacher: SamplingMPC, student, beta: float, rng: np.random.Generator) -> tuple:
    """One pass over the ``n`` references of ``env`` from their first frame; the teacher labels every state.

    Returns
    -------
    obs : ndarray, shape (N, n_obs)
    actions : ndarray, shape (N, 56)
        The teacher's action at each of those states.
    reached : list of float
        The fraction of each sequence reached.
    """
    obs_all, act_all, reached = [], [], []
    for i in range(n):
        obs, _ = env.reset(seed=i, options={"reference": i, "start": 0})
        teacher.reset()
        steps = 0
        while True:
            label = teacher(obs)
            obs_all.append(obs)
            act_all.append(label)
            act = label if student is None or rng.random() < beta else student(obs)
            obs, _, term, trunc, _ = env.step(act)
            steps += 1
            if term or trunc:
                break
        reached.append(steps / env.last_frame)
    return np.array(obs_all), np.array(act_all), reached


def fit(model, obs: np.ndarray, actions: np.ndarray, mean: np.ndarray, var: np.ndarray, cfg: DistillConfig,
        rng: np.random.Generator) -> float:  # fmt: skip
    """Fit the PPO actor's mean action to ``actions`` (MSE) on normalised ``obs``; the last epoch's loss."""
    import torch

    x = np.clip((obs - mean) / np.sqrt(var + EPSILON), -CLIP_OBS, CLIP_OBS).astype(np.float32)
    X, Y = torch.as_tensor(x), torch.as_tensor(actions.astype(np.float32))
    pol = model.policy
    params = list(pol.mlp_extractor.policy_net.parameters()) + list(pol.action_net.parameters())
    opt = torch.optim.Adam(params, lr=cfg.learning_rate)
    torch.manual_seed(int(rng.integers(2**31)))
    loss = float("nan")
    for _ in range(cfg.epochs):
        order = rng.permutation(len(X))
        total = 0.0
        for k in range(0, len(X), cfg.batch_size):
            b = order[k : k + cfg.batch_size]
            features = pol.extract_features(X[b], pol.pi_features_extractor)
            pred = pol.action_net(pol.mlp_extractor.forward_actor(features))
            batch_loss = torch.mean((pred - Y[b]) ** 2)
            opt.zero_grad()
            batch_loss.backward()
            opt.step()
            total += batch_loss.item() * len(b)
        loss = total / len(X)
    return loss


def distill(references: list[Motion], mpc: MPCConfig | None = None, cfg: DistillConfig | None = None,
            progress: bool = False) -> tuple:  # fmt: skip
    """Distil the model-predictive tracker into an SB3 PPO policy on ``references``.

    Parameters
    ----------
    references : list of Motion
        The training sequences.
    mpc : MPCConfig, optional
        The teacher's settings.
    cfg : DistillConfig, optional
    progress : bool
        A progress bar over the rounds.

    Returns
    -------
    model : stable_baselines3.PPO
        The student (its actor fitted; critic untrained).
    vecnorm : stable_baselines3.common.vec_env.VecNormalize
        The observation normaliser, with the gathered states' statistics.
    history : list of dict
        Per round: ``samples`` gathered so far, ``beta``, ``reached`` (the
        fraction of each sequence reached in that round's pass), ``loss`` (the
        fit's mean squared error on everything gathered, per action entry) and
        ``label_variance`` (the labels' mean variance: the loss of predicting
        their mean).
    """
    from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

    from .policy import _spaces_only, export, new_model

    mpc, cfg = mpc or MPCConfig(), cfg or DistillConfig()
    rng = np.random.default_rng(cfg.seed)
    env = tracking_env(references, mpc)
    teacher = SamplingMPC(replace(mpc, seed=cfg.seed)).bind(env)
    tcfg = tracker_config(mpc, cfg.net, cfg.seed)
    venv = DummyVecEnv([lambda: _spaces_only(env.observation_space, env.action_space)])
    model = new_model(tcfg, venv)
    vecnorm = VecNormalize(venv, training=False, norm_obs=True, norm_reward=False, clip_obs=CLIP_OBS)
    obs_all, act_all, history, student = [], [], [], None
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=cfg.rounds, desc="distil", unit="round", leave=False)
    for r in range(cfg.rounds):
        beta = 1.0 if r == 0 else 0.5**r
        obs, act, reached = gather(env, len(references), teacher, student, beta, rng)
        obs_all.append(obs)
        act_all.append(act)
        X, Y = np.concatenate(obs_all), np.concatenate(act_all)
        mean, var = X.mean(0).astype(np.float64), X.var(0).astype(np.float64)
        loss = fit(model, X, Y, mean, var, cfg, rng)
        vecnorm.obs_rms.mean, vecnorm.obs_rms.var, vecnorm.obs_rms.count = mean, var, float(len(X))
        student = export(model, vecnorm, {})
        spread = float(np.mean(Y.var(0)))  # what predicting the mean label would score
        history.append(
            {
                "round": r,
                "samples": len(X),
                "beta": beta,
                "reached": reached,
                "loss": loss,
                "label_variance": spread,
            }
        )
        log.info("distil round %d: %d samples, reached %.3f, loss %.4f", r, len(X), np.mean(reached), loss)
        if bar is not None:
            bar.update()
    if bar is not None:
        bar.close()
    return model, vecnorm, history
