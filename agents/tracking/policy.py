"""Policies as files: the pickle-free :class:`NumpyPolicy` (the actor and its observation
normaliser, exported from SB3), the PD-only :class:`ZeroPolicy` baseline, and exporting SB3 models
and checkpoints.

A policy is ``policy.npz`` (weights, float32) + ``policy.json`` (format, version, layout, the
training settings); it loads without torch, pickle or SB3. Beside it, for SB3 users, a run
folder has ``sb3_model.zip`` (SB3's own ``model.save``: ``PPO.load`` it to fine-tune, with its
critic and optimiser) and ``vecnormalize.npz`` (the observation normaliser's statistics, as
arrays); :func:`load_sb3` loads the pair. Loading an SB3 zip unpickles parts of it, as SB3
always does: load only zips you trust (this repository's, your own runs); ``NumpyPolicy`` is the
safe format. SB3's checkpoints (zip and VecNormalize pickle) are for resuming your own run.
"""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import numpy as np

from hhmm_gym.runs import dumps_json
from hhmm_gym.validation import check_numbers

from .config import TrackerConfig, config_from_saved

POLICY_FORMAT = "hhmm-gym-tracking-policy"
POLICY_VERSION = 1


ACTIVATIONS = ("tanh", "relu")  # PPO's hidden layers, SAC's


class NumpyPolicy:
    """The deterministic actor of an exported policy, in numpy.

    Attributes
    ----------
    layers : list of (W, b)
        Hidden layers (tanh for PPO, relu for SAC), then the output layer.
    obs_mean, obs_var : ndarray, shape (n_obs,)
    clip_obs, epsilon : float
    squash : bool
        Apply tanh to the output (SAC).
    """

    def __init__(
        self, layers, obs_mean, obs_var, clip_obs, epsilon, activation="tanh", squash=False, meta=None
    ):
        self.layers, self.obs_mean, self.obs_var = layers, obs_mean, obs_var
        self.clip_obs, self.epsilon, self.activation, self.squash = clip_obs, epsilon, activation, squash
        self.meta = meta or {}
        self._check()

    def _check(self) -> None:
        """Refuse what would act wrongly later: an unknown activation, NaN weights, shapes that do
        not chain from the observation to 56 actions."""
        if self.activation not in ACTIVATIONS:
            raise ValueError(f"activation must be one of {', '.join(ACTIVATIONS)}, got {self.activation!r}")
        if not isinstance(self.squash, (bool, np.bool_)):
            raise ValueError(f"squash must be true or false, got {self.squash!r}")
        check_numbers(self, ("clip_obs", "epsilon"), 0, open_low=True)
        mean, var = np.asarray(self.obs_mean), np.asarray(self.obs_var)
        if mean.ndim != 1 or var.shape != mean.shape:
            raise ValueError(
                f"obs_mean and obs_var must be vectors of one length, got {mean.shape}, {var.shape}"
            )
        if not (np.isfinite(mean).all() and np.isfinite(var).all() and (var >= 0).all()):
            raise ValueError("obs_mean and obs_var must be finite, obs_var >= 0")
        if not self.layers:
            raise ValueError("a policy needs at least one layer")
        width = len(mean)
        for i, (W, b) in enumerate(self.layers):
            W, b = np.asarray(W), np.asarray(b)
            if W.ndim != 2 or W.shape[1] != width or b.shape != (W.shape[0],):
                raise ValueError(
                    f"layer {i}: weights {W.shape} and bias {b.shape} do not take {width} inputs"
                )
            if not (np.isfinite(W).all() and np.isfinite(b).all()):
                raise ValueError(f"layer {i} holds NaN or infinite weights")
            width = W.shape[0]
        if width != 56:
            raise ValueError(f"the last layer gives {width} actions; the humanoid takes 56")

    def normalise(self, obs: np.ndarray) -> np.ndarray:
        """Observations as the network takes them (SB3's ``VecNormalize``), shape as ``obs``."""
        return np.clip(
            (np.asarray(obs, np.float64) - self.obs_mean) / np.sqrt(self.obs_var + self.epsilon),
            -self.clip_obs,
            self.clip_obs,
        )

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        """Actions, shape (..., 56), in [-1, 1]."""
        x = self.normalise(obs)
        for W, b in self.layers[:-1]:
            x = x @ W.T + b
            x = np.tanh(x) if self.activation == "tanh" else np.maximum(x, 0.0)
        W, b = self.layers[-1]
        a = x @ W.T + b
        return np.clip(np.tanh(a) if self.squash else a, -1.0, 1.0).astype(np.float32)

    def predict(
        self,
        observation: np.ndarray,
        state=None,
        episode_start: np.ndarray | None = None,
        deterministic: bool = True,
    ) -> tuple[np.ndarray, None]:
        """SB3's ``predict`` signature, so ``evaluate_policy`` and other SB3 tools take this policy.

        The exported actor is deterministic (the mean action); ``deterministic=False`` is refused
        rather than silently ignored. Returns ``(actions, None)``: no recurrent state.
        """
        if not deterministic:
            raise ValueError(
                "an exported NumpyPolicy is deterministic; call predict(..., deterministic=True)"
            )
        return self(observation), None

    def save(self, folder: str | Path) -> Path:
        folder = Path(folder)
        folder.mkdir(parents=True, exist_ok=True)
        arrays = {"obs_mean": self.obs_mean, "obs_var": self.obs_var}
        for i, (W, b) in enumerate(self.layers):  # float32, as the network was trained
            arrays[f"W{i}"], arrays[f"b{i}"] = W.astype(np.float32), b.astype(np.float32)
        np.savez(folder / "policy.npz", **arrays)
        meta = {
            "format": POLICY_FORMAT,
            "version": POLICY_VERSION,
            "n_layers": len(self.layers),
            "clip_obs": self.clip_obs,
            "epsilon": self.epsilon,
            "activation": self.activation,
            "squash": self.squash,
            **self.meta,
        }
        (folder / "policy.json").write_text(dumps_json(meta, indent=2))
        return folder

    @classmethod
    def load(cls, folder: str | Path) -> NumpyPolicy:
        folder = Path(folder)
        try:
            meta = json.loads((folder / "policy.json").read_text())
            with np.load(folder / "policy.npz", allow_pickle=False) as z:
                layers = [(z[f"W{i}"], z[f"b{i}"]) for i in range(meta["n_layers"])]
                mean, var = z["obs_mean"], z["obs_var"]
        except FileNotFoundError:
            raise FileNotFoundError(
                f"{folder}: no policy.json/policy.npz (train one with hhmm-gym train-tracker)"
            ) from None
        except Exception as exc:
            raise ValueError(f"{folder} does not hold a readable tracking policy: {exc}") from None
        if meta.get("format") != POLICY_FORMAT or meta.get("version") != POLICY_VERSION:
            raise ValueError(
                f"{folder}: policy format {meta.get('format')} v{meta.get('version')} is not "
                f"{POLICY_FORMAT} v{POLICY_VERSION}"
            )
        try:
            return cls(
                layers, mean, var, meta["clip_obs"], meta["epsilon"], meta["activation"], meta["squash"], meta
            )
        except (KeyError, ValueError) as exc:
            raise ValueError(f"{folder} does not hold a usable tracking policy: {exc}") from None


def export(model, vecnorm, meta: dict) -> NumpyPolicy:
    """The actor of an SB3 PPO or SAC model and its observation normaliser, as a :class:`NumpyPolicy`."""
    sd = {k: v.detach().cpu().numpy().astype(np.float64) for k, v in model.policy.state_dict().items()}
    if "action_net.weight" in sd:  # PPO
        prefix, act, squash = "mlp_extractor.policy_net.", "tanh", False
        idx = sorted({int(k.split(".")[2]) for k in sd if k.startswith(prefix)})
        layers = [(sd[f"{prefix}{i}.weight"], sd[f"{prefix}{i}.bias"]) for i in idx]
        layers.append((sd["action_net.weight"], sd["action_net.bias"]))
    else:  # SAC
        prefix, act, squash = "actor.latent_pi.", "relu", True
        idx = sorted({int(k.split(".")[2]) for k in sd if k.startswith(prefix)})
        layers = [(sd[f"{prefix}{i}.weight"], sd[f"{prefix}{i}.bias"]) for i in idx]
        layers.append((sd["actor.mu.weight"], sd["actor.mu.bias"]))
    rms = vecnorm.obs_rms
    return NumpyPolicy(
        layers,
        rms.mean.astype(np.float64),
        rms.var.astype(np.float64),
        float(vecnorm.clip_obs),
        float(vecnorm.epsilon),
        act,
        squash,
        meta,
    )


def save_sb3(model, vecnorm, folder: str | Path) -> tuple[Path, Path]:
    """Write ``sb3_model.zip`` (SB3's ``model.save``) and ``vecnormalize.npz`` (the normaliser's arrays)."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    zip_path = folder / "sb3_model.zip"
    model.save(str(zip_path))
    rms = vecnorm.obs_rms
    stats = folder / "vecnormalize.npz"
    np.savez(
        stats,
        mean=rms.mean,
        var=rms.var,
        count=np.array(rms.count, dtype=np.float64),
        clip_obs=np.array(vecnorm.clip_obs, dtype=np.float64),
        epsilon=np.array(vecnorm.epsilon, dtype=np.float64),
        gamma=np.array(vecnorm.gamma, dtype=np.float64),
    )
    return zip_path, stats


def new_model(cfg: TrackerConfig, venv):
    """An untrained SB3 model (PPO or SAC, ``cfg.algo``) with the settings of ``cfg`` on ``venv``."""
    from stable_baselines3 import PPO, SAC

    kw = dict(
        policy_kwargs=dict(
            net_arch=dict(pi=cfg.net, vf=cfg.net) if cfg.algo == "ppo" else cfg.net,
            log_std_init=cfg.log_std_init,
        ),
        learning_rate=cfg.learning_rate,
        gamma=cfg.gamma,
        seed=cfg.seed,
        device="cpu",
        verbose=0,
        tensorboard_log=cfg.tensorboard_log,
    )
    if cfg.ent_coef is not None:
        kw["ent_coef"] = cfg.ent_coef
    if cfg.algo == "ppo":
        return PPO(
            "MlpPolicy",
            venv,
            n_steps=cfg.n_steps,
            batch_size=cfg.batch_size,
            n_epochs=cfg.n_epochs,
            gae_lambda=cfg.gae_lambda,
            clip_range=cfg.clip_range,
            **kw,
        )
    if cfg.algo == "sac":
        kw["policy_kwargs"].pop("log_std_init")
        return SAC("MlpPolicy", venv, batch_size=cfg.batch_size, **kw)
    raise ValueError(f"algo must be 'ppo' or 'sac', got {cfg.algo!r}")


def to_sb3(policy: NumpyPolicy, folder: str | Path) -> tuple[Path, Path]:
    """Write an exported PPO policy as ``sb3_model.zip`` + ``vecnormalize.npz`` in ``folder``.

    For a policy exported before SB3 zips were kept: a PPO model of the
    policy's own settings (``policy.json``) whose actor is the exported one,
    so ``PPO.load`` gives the same deterministic actions. The export has no
    critic, optimiser state or action spread, so the critic starts untrained
    and the log std at the configured ``log_std_init``: fine-tuning starts by
    learning a value function.

    Parameters
    ----------
    policy : NumpyPolicy
        A PPO export (tanh layers, no squash).
    folder : path

    Returns
    -------
    zip_path, stats_path : Path
    """
    import gymnasium as gym
    import torch
    from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

    if policy.squash or policy.activation != "tanh":
        raise ValueError("to_sb3 converts PPO exports (tanh layers, no squash); this one is SAC's")
    cfg = config_from_saved({**policy.meta.get("config", {}), "algo": "ppo"})
    n_obs, n_act = len(policy.obs_mean), len(policy.layers[-1][1])
    hidden = [len(b) for _, b in policy.layers[:-1]]
    obs_space = gym.spaces.Box(-np.inf, np.inf, (n_obs,), np.float32)
    act_space = gym.spaces.Box(-1.0, 1.0, (n_act,), np.float32)
    venv = DummyVecEnv([lambda: _spaces_only(obs_space, act_space)])
    model = new_model(replace(cfg, net=hidden), venv)
    sd = model.policy.state_dict()
    for i, (W, b) in enumerate(policy.layers[:-1]):
        sd[f"mlp_extractor.policy_net.{2 * i}.weight"] = torch.as_tensor(W, dtype=torch.float32)
        sd[f"mlp_extractor.policy_net.{2 * i}.bias"] = torch.as_tensor(b, dtype=torch.float32)
    W, b = policy.layers[-1]
    sd["action_net.weight"] = torch.as_tensor(W, dtype=torch.float32)
    sd["action_net.bias"] = torch.as_tensor(b, dtype=torch.float32)
    model.policy.load_state_dict(sd)
    vecnorm = VecNormalize(
        venv, training=False, norm_obs=True, norm_reward=False, clip_obs=policy.clip_obs,
        gamma=cfg.gamma, epsilon=policy.epsilon,
    )  # fmt: skip
    vecnorm.obs_rms.mean, vecnorm.obs_rms.var = policy.obs_mean.copy(), policy.obs_var.copy()
    # the statistics stand for every observation of training (one per step): with VecNormalize's
    # fresh count (1e-4) the first fine-tuning step would all but replace them
    vecnorm.obs_rms.count = float(policy.meta.get("steps") or 1e6)
    return save_sb3(model, vecnorm, folder)


def load_vecnormalize(path: str | Path, venv, training: bool = False):
    """SB3's ``VecNormalize`` around ``venv`` with the statistics of a ``vecnormalize.npz``.

    What ``VecNormalize.load(path, venv)`` does for SB3's own pickle, from the
    project's npz (arrays only: loading it runs no code). ``VecNormalize.load``
    itself cannot read the npz: it unpickles.

    Parameters
    ----------
    path : path
        A ``vecnormalize.npz`` written by :func:`save_sb3` (keys ``mean``, ``var``, ``count``,
        ``clip_obs``, ``epsilon``, ``gamma``).
    venv : VecEnv
    training : bool
        Whether the normaliser goes on updating its statistics.

    Returns
    -------
    VecNormalize
        Observations normalised as in training; rewards not.
    """
    from stable_baselines3.common.vec_env import VecNormalize

    with np.load(path, allow_pickle=False) as z:
        vecnorm = VecNormalize(
            venv, training=training, norm_obs=True, norm_reward=False, clip_obs=float(z["clip_obs"]),
            gamma=float(z["gamma"]), epsilon=float(z["epsilon"]),
        )  # fmt: skip
        vecnorm.obs_rms.mean, vecnorm.obs_rms.var = z["mean"].copy(), z["var"].copy()
        vecnorm.obs_rms.count = float(z["count"])
    return vecnorm


def load_sb3(folder: str | Path, venv=None, training: bool = False):
    """The SB3 model of a policy folder, and its observation normaliser around ``venv``.

    Parameters
    ----------
    folder : path
        A train-tracker run folder (or a committed policy) with ``sb3_model.zip`` and ``vecnormalize.npz``.
    venv : VecEnv, optional
        Wrapped in a ``VecNormalize`` with the saved statistics (observations only, as in training)
        and set as the model's env: ``model.learn(...)`` then fine-tunes.
    training : bool
        Whether the normaliser goes on updating its statistics (True to fine-tune).

    Returns
    -------
    model : PPO or SAC
    vecnorm : VecNormalize or None
        None without ``venv``.
    """
    from stable_baselines3 import PPO, SAC

    folder = Path(folder)
    zip_path, stats = folder / "sb3_model.zip", folder / "vecnormalize.npz"
    if not zip_path.exists() or not stats.exists():
        raise FileNotFoundError(
            f"{folder}: no sb3_model.zip and vecnormalize.npz (policies trained since issue 18 have them)"
        )
    algo = PPO if json.loads((folder / "policy.json").read_text()).get("algo", "ppo") == "ppo" else SAC
    if venv is None:
        return algo.load(str(zip_path), device="cpu"), None
    vecnorm = load_vecnormalize(stats, venv, training=training)
    # load with the env (not set_env): the model may have been trained with another number of workers
    return algo.load(str(zip_path), env=vecnorm, device="cpu"), vecnorm


def _meta(cfg: TrackerConfig, steps: int) -> dict:
    """What a policy's ``policy.json`` records besides its weights."""
    import mujoco
    import stable_baselines3

    return {
        "root": cfg.root,
        "algo": cfg.algo,
        "steps": steps,
        "config": cfg.to_dict(),
        "mujoco": mujoco.__version__,
        "stable_baselines3": stable_baselines3.__version__,
    }


def export_checkpoint(run: str | Path, steps: int) -> NumpyPolicy:
    """Export the SB3 checkpoint of ``steps`` in a train-tracker run folder as a :class:`NumpyPolicy`.

    Reads SB3's zip and VecNormalize pickle: only for your own runs.
    """
    from stable_baselines3 import PPO, SAC
    from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

    run = Path(run)
    saved = json.loads((run / "config.json").read_text())
    cfg = config_from_saved(saved)
    zip_path = run / "checkpoints" / f"model_{steps}_steps.zip"
    stats = run / "checkpoints" / f"model_vecnormalize_{steps}_steps.pkl"
    if not zip_path.exists() or not stats.exists():
        have = sorted(int(p.stem.split("_")[1]) for p in (run / "checkpoints").glob("model_*_steps.zip"))
        raise FileNotFoundError(f"no complete checkpoint of {steps} steps in {run}; there are {have}")
    model = (PPO if cfg.algo == "ppo" else SAC).load(str(zip_path), device="cpu")
    dummy = DummyVecEnv([lambda: _spaces_only(model.observation_space, model.action_space)])
    return export(model, VecNormalize.load(str(stats), dummy), _meta(cfg, steps))


def _spaces_only(observation_space, action_space):
    """A Gymnasium env that only has spaces, for loading a VecNormalize without building Tracking-v1."""
    import gymnasium as gym

    class SpacesOnly(gym.Env):
        def __init__(self):
            self.observation_space, self.action_space = observation_space, action_space

    return SpacesOnly()


class ZeroPolicy:
    """The PD targets alone (no offsets): the baseline every tracking policy must beat."""

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        return np.zeros(56, np.float32)
