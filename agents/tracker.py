"""A Stable-Baselines3 tracking policy for ``Tracking-v0``: training, a pickle-free export, evaluation.

Training uses SB3 as its users do (``make_vec_env`` with ``SubprocVecEnv``,
``VecNormalize`` for observations, callbacks for checkpoints and evaluation).
The trained policy is exported as ``policy.npz`` + ``policy.json``: the
weights of the actor network and the observation normaliser, read back by
:class:`NumpyPolicy` without torch, pickle or SB3. The SB3 checkpoints in
``checkpoints/`` (SB3's own zip and VecNormalize pickle) are only for
resuming your own training run; never load them from someone else.
"""

from __future__ import annotations

import csv
import json
import logging
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from hhmm_gym.motion import Motion

log = logging.getLogger(__name__)
POLICY_FORMAT = "hhmm-gym-tracking-policy"
POLICY_VERSION = 1


@dataclass(frozen=True)
class TrackerConfig:
    """Hyperparameters of ``hhmm-gym train-tracker`` (defaults that learn on a 2-core CPU).

    PPO with 2 x 256 tanh layers for actor and critic, 2 environments x 1024
    steps per rollout, batch 256, 5 epochs, learning rate 3e-4, gamma 0.95
    (tracking rewards are dense and short-horizon), GAE 0.95, clip 0.2,
    initial log std -1 (actions start small around the PD targets), and
    normalised observations (not rewards: they already lie in [0, 1]).
    ``balance``: the env's balance reflex gains ``(k_p, k_d)`` at the ankles,
    optionally with ``(k_p_side, k_d_side)`` at the hips (None: off); with it
    the policy learns a residual on top of the reflex. For such a residual
    (free root) use gamma 0.99, log_std_init -2 and learning_rate 1e-4: with
    the defaults the exploration noise knocks the humanoid over and PPO makes
    the reflex worse (measured in ``results/README.md``).
    ``kp_scale``, ``action_filter``: the env's PD gain scale and action
    low-pass (a policy is only valid with the env settings it was trained
    with; :func:`env_settings` reads them back).
    """

    root: str = "fixed"
    algo: str = "ppo"
    total_steps: int = 200_000
    n_envs: int = 2
    n_steps: int = 1024
    batch_size: int = 256
    n_epochs: int = 5
    learning_rate: float = 3e-4
    gamma: float = 0.95
    gae_lambda: float = 0.95
    clip_range: float = 0.2
    log_std_init: float = -1.0
    net: list[int] = field(default_factory=lambda: [256, 256])
    eval_every: int = 20_000
    eval_episodes: int = 4
    checkpoint_every: int = 20_000
    seed: int = 0
    balance: list[float] | None = None
    kp_scale: float = 4.0
    action_filter: float = 0.0

    def to_dict(self) -> dict:
        return asdict(self)

    def env(self) -> dict:
        """The Tracking-v0 settings of this run (``balance``, ``kp_scale``, ``action_filter``)."""
        return env_settings({"config": self.to_dict()})


def env_settings(meta: dict) -> dict:
    """The Tracking-v0 settings a policy was trained with, from its ``policy.json`` (or a run's config).

    Policies from before these were recorded ran with ``kp_scale`` 1 and no reflex.
    """
    cfg = meta.get("config", {})
    return {
        "balance": cfg.get("balance"),
        "kp_scale": float(cfg.get("kp_scale", 1.0)),
        "action_filter": float(cfg.get("action_filter", 0.0)),
    }


def make_env(
    references: list[Motion],
    root: str,
    seed: int,
    balance: list[float] | None = None,
    kp_scale: float = 4.0,
    action_filter: float = 0.0,
):
    """A picklable factory of ``Tracking-v0`` over ``references`` (for SubprocVecEnv)."""

    def _make():
        import gymnasium as gym
        from gymnasium.wrappers import RecordEpisodeStatistics

        import envs  # noqa: F401

        env = gym.make(
            "hhmm_gym/Tracking-v0",
            references=references,
            root=root,
            balance=balance,
            kp_scale=kp_scale,
            action_filter=action_filter,
        )
        env = RecordEpisodeStatistics(env)
        env.reset(seed=seed)
        return env

    return _make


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

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        """Actions, shape (..., 56), in [-1, 1]."""
        x = np.clip(
            (np.asarray(obs, np.float64) - self.obs_mean) / np.sqrt(self.obs_var + self.epsilon),
            -self.clip_obs,
            self.clip_obs,
        )
        for W, b in self.layers[:-1]:
            x = x @ W.T + b
            x = np.tanh(x) if self.activation == "tanh" else np.maximum(x, 0.0)
        W, b = self.layers[-1]
        a = x @ W.T + b
        return np.clip(np.tanh(a) if self.squash else a, -1.0, 1.0).astype(np.float32)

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
        (folder / "policy.json").write_text(json.dumps(meta, indent=2))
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
        return cls(
            layers, mean, var, meta["clip_obs"], meta["epsilon"], meta["activation"], meta["squash"], meta
        )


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
    from stable_baselines3.common.callbacks import BaseCallback, CallbackList, CheckpointCallback
    from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv, VecNormalize

    # One torch thread: the networks are small, and torch's spinning worker threads otherwise take
    # the cores MuJoCo needs (measured on 2 cores: two single-env runs side by side made 80 env
    # steps/s each with torch's default threads, 450 each with one).
    torch.set_num_threads(1)
    out.mkdir(parents=True, exist_ok=True)
    ckpt = out / "checkpoints"
    fns = [make_env(references, cfg.root, cfg.seed + i, **cfg.env()) for i in range(cfg.n_envs)]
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
        model = algo.load(str(last[-1]), env=venv, device="cpu")
        buffer = ckpt / f"model_replay_buffer_{steps}_steps.pkl"
        if cfg.algo == "sac" and buffer.exists():
            model.load_replay_buffer(str(buffer))
        log.info("resuming from %s", last[-1])
    else:
        venv = VecNormalize(venv, norm_obs=True, norm_reward=False, gamma=cfg.gamma)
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
        )
        if cfg.algo == "ppo":
            model = PPO(
                "MlpPolicy",
                venv,
                n_steps=cfg.n_steps,
                batch_size=cfg.batch_size,
                n_epochs=cfg.n_epochs,
                gae_lambda=cfg.gae_lambda,
                clip_range=cfg.clip_range,
                **kw,
            )
        elif cfg.algo == "sac":
            kw["policy_kwargs"].pop("log_std_init")
            model = SAC("MlpPolicy", venv, batch_size=cfg.batch_size, **kw)
        else:
            raise ValueError(f"algo must be 'ppo' or 'sac', got {cfg.algo!r}")
    curve_path = out / "curve.csv"

    class Curve(BaseCallback):
        """Evaluates the deterministic policy every ``eval_every`` steps; writes curve.csv.

        The best policy so far (normalised return on the held-out sequences) goes to ``best/``.
        """

        best = -np.inf  # on resume: the best return in the curve so far, whose policy is in best/
        if resume and curve_path.exists() and (out / "best" / "policy.npz").exists():
            rows = csv.DictReader(curve_path.read_text().splitlines())
            best = max((float(r["normalised_return"]) for r in rows), default=-np.inf)

        def _on_step(self) -> bool:
            if self.num_timesteps % cfg.eval_every < cfg.n_envs:
                pol = export(self.model, self.training_env, {})
                res = evaluate(pol, eval_references, cfg.root, episodes=cfg.eval_episodes, **cfg.env())
                new = not curve_path.exists()
                with open(curve_path, "a", newline="") as f:
                    w = csv.writer(f)
                    if new:
                        w.writerow(
                            ["steps", "mean_joint_error", "normalised_episode_length", "normalised_return"]
                        )
                    w.writerow(
                        [
                            self.num_timesteps,
                            res["mean_joint_error"],
                            res["normalised_episode_length"],
                            res["normalised_return"],
                        ]
                    )
                if res["normalised_return"] > self.best:  # the best so far on the held-out sequences
                    self.best = res["normalised_return"]
                    export(self.model, self.training_env, _meta(cfg, int(self.num_timesteps))).save(
                        out / "best"
                    )
                log.info(
                    "%d steps: joint error %.3f rad, episode length %.2f",
                    self.num_timesteps,
                    res["mean_joint_error"],
                    res["normalised_episode_length"],
                )
            return True

    class Bar(BaseCallback):
        """A tqdm progress bar over environment steps (SB3's own needs the optional rich)."""

        def _on_training_start(self) -> None:
            from tqdm import tqdm

            self.bar = tqdm(
                total=cfg.total_steps, initial=self.model.num_timesteps, unit="step", desc="training"
            )

        def _on_step(self) -> bool:
            self.bar.update(self.training_env.num_envs)
            return True

        def _on_training_end(self) -> None:
            self.bar.close()

    every = max(cfg.checkpoint_every // cfg.n_envs, 1)
    cbs = [
        CheckpointCallback(
            every, str(ckpt), "model", save_vecnormalize=True, save_replay_buffer=cfg.algo == "sac"
        ),
        Curve(),
    ]
    if progress:
        cbs.append(Bar())
    model.learn(
        cfg.total_steps - model.num_timesteps, callback=CallbackList(cbs), reset_num_timesteps=not last
    )
    model.save(str(ckpt / f"model_{model.num_timesteps}_steps"))
    venv.save(str(ckpt / f"model_vecnormalize_{model.num_timesteps}_steps.pkl"))
    pol = export(model, venv, _meta(cfg, int(model.num_timesteps)))
    pol.save(out)
    venv.close()
    plot_curve(curve_path, out / "curve.png")
    return pol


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
    cfg = TrackerConfig(**{k: v for k, v in saved.items() if k in TrackerConfig.__dataclass_fields__})
    zip_path = run / "checkpoints" / f"model_{steps}_steps.zip"
    stats = run / "checkpoints" / f"model_vecnormalize_{steps}_steps.pkl"
    if not zip_path.exists() or not stats.exists():
        have = sorted(int(p.stem.split("_")[1]) for p in (run / "checkpoints").glob("model_*_steps.zip"))
        raise FileNotFoundError(f"no complete checkpoint of {steps} steps in {run}; there are {have}")
    model = (PPO if cfg.algo == "ppo" else SAC).load(str(zip_path), device="cpu")
    dummy = DummyVecEnv([lambda: _spaces_only(model.observation_space, model.action_space)])
    return export(model, VecNormalize.load(str(stats), dummy), _meta(cfg, steps))


def _spaces_only(observation_space, action_space):
    """A Gymnasium env that only has spaces, for loading a VecNormalize without building Tracking-v0."""
    import gymnasium as gym

    class SpacesOnly(gym.Env):
        def __init__(self):
            self.observation_space, self.action_space = observation_space, action_space

    return SpacesOnly()


def plot_curve(csv_path: Path, png: Path) -> Path | None:
    if not csv_path.exists():
        return None
    from hhmm_gym.figures import plt, save_figure

    rows = np.array([[float(v) for v in r] for r in list(csv.reader(open(csv_path)))[1:]])
    if len(rows) == 0:
        return None
    fig, ax = plt.subplots(1, 2, figsize=(10, 3.5))
    ax[0].plot(rows[:, 0], rows[:, 1], "o-")
    ax[0].set_xlabel("env steps")
    ax[0].set_ylabel("mean joint error (rad)")
    ax[1].plot(rows[:, 0], rows[:, 2], "o-", label="normalised episode length")
    ax[1].plot(rows[:, 0], rows[:, 3], "s-", label="normalised return")
    ax[1].set_xlabel("env steps")
    ax[1].legend()
    return save_figure(fig, png)


def evaluate(
    policy,
    references: list[Motion],
    root: str,
    episodes: int | None = None,
    start: int = 0,
    record: bool = False,
    balance: list[float] | None = None,
    kp_scale: float = 4.0,
    action_filter: float = 0.0,
) -> dict:
    """Run a policy from the first frame of each reference; the figures of issue #9.

    ``balance``, ``kp_scale``, ``action_filter``: the env settings the policy
    was trained with (:func:`env_settings` reads them from a policy's metadata).

    Returns
    -------
    dict
        ``mean_joint_error`` (rad, over all steps), ``normalised_episode_length``
        (steps survived / steps possible), ``normalised_return`` (return /
        steps possible; 1 is perfect tracking), ``falls``, ``terminated``
        (episodes ended early: a fall or a joint error past the limit), per-episode lists,
        and with ``record`` the executed qpos of each episode.
    """
    from envs import TrackingEnv

    env = TrackingEnv(
        references=references, root=root, balance=balance, kp_scale=kp_scale, action_filter=action_filter
    )
    errs, lengths, returns, falls, ended, executed = [], [], [], 0, 0, []
    n = len(references) if episodes is None else min(episodes, len(references))
    for i in range(n):
        obs, _ = env.reset(seed=i, options={"reference": i, "start": start})
        possible = env._last - start
        ret, steps, ep_err, qs = 0.0, 0, [], [env.data.qpos.copy()]
        while True:
            obs, r, term, trunc, info = env.step(policy(obs))
            ret += r
            steps += 1
            ep_err.append(info["mean_joint_error"])
            if record:
                qs.append(env.data.qpos.copy())
            if term or trunc:
                falls += int(info["fell"])
                ended += int(term)
                break
        errs += ep_err
        lengths.append(steps / possible)
        returns.append(ret / possible)
        if record:
            executed.append(np.array(qs))
    res = {
        "mean_joint_error": float(np.mean(errs)),
        "normalised_episode_length": float(np.mean(lengths)),
        "normalised_return": float(np.mean(returns)),
        "falls": falls,
        "terminated": ended,
        "episodes": n,
        "episode_lengths": lengths,
        "episode_returns": returns,
    }
    if record:
        res["executed"] = executed
    return res


class ZeroPolicy:
    """The PD targets alone (no offsets): the baseline every tracking policy must beat."""

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        return np.zeros(56, np.float32)


def edit_distance(a: list, b: list) -> int:
    """Levenshtein distance between two sequences."""
    d = list(range(len(b) + 1))
    for i, x in enumerate(a, start=1):
        prev, d[0] = d[0], i
        for j, y in enumerate(b, start=1):
            prev, d[j] = d[j], min(d[j] + 1, d[j - 1] + 1, prev + (x != y))
    return d[-1]


def sequence_accuracy(library, references: list[Motion], executed: list[np.ndarray]) -> float:
    """Mean over episodes of 1 - edit distance / length between intended and recognised primitives."""
    accs = []
    for m, q in zip(references, executed, strict=True):
        intended = [int(m.labels[s]) for s in m.boundaries]
        got = recognised_sequence(library, q, m.rate)
        accs.append(max(0.0, 1 - edit_distance(got, intended) / len(intended)))
    return float(np.mean(accs))


def recognised_sequence(library, qpos: np.ndarray, rate: float) -> list[int]:
    """Primitives the library recognises in an executed motion (segmented offline; unknown ones dropped)."""
    from hhmm_gym.motion import pose_features
    from hhmm_gym.segmentation import segment_offline

    segs, _ = segment_offline(pose_features(Motion(qpos, rate)).values, rate)
    out = []
    for s in segs:
        if not s.idle and s.n_frames >= library.config.min_frames:
            pid = library.recognise(s.frames)[0]
            if pid is not None:
                out.append(pid)
    return out
