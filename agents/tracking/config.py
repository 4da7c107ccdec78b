"""Tracking settings: :class:`TrackerConfig` (the trainer's hyperparameters), the env a policy was
trained in (:func:`env_settings`, :func:`policy_env`), and the factory of Tracking environments (the
version whose physics the settings are) for SB3's vectorised envs (:func:`make_env`)."""

from __future__ import annotations

from dataclasses import asdict, dataclass, field

from envs.falls import FALL_RULES
from envs.tracking import INTEGRATORS, TERMINATIONS, check_balance, check_dynamics, tracking_id
from hhmm_gym.motion import Motion
from hhmm_gym.validation import check_choice, check_number, check_numbers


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
    ``kp_scale``, ``action_filter``, ``feedforward``: the env's PD gain
    scale, action low-pass and motor feedforward (the reference's joint
    speed and the joint springs, :class:`~envs.TrackingEnv`); a policy is
    only valid with the env settings it was trained with, and
    :func:`env_settings` reads them back. ``termination``,
    ``max_pose_error``, ``reachable``: what ends a training episode and
    whether references are clipped to the joint ranges; Tracking-v1's (pose
    error, clipped, 300-step episodes) by default, on Tracking-v2 with
    ``feedforward`` (the default) and v1 without, Tracking-v0 (episodes
    end on the mean joint error or a fall, to the end of the reference)
    with ``termination="joint"``. ``fall``: what a fall is with the root
    free (:mod:`envs.falls`): ``"height"`` (Tracking-v2's, the default, what the
    committed policies trained under) or ``"contact"`` (Tracking-v3's: a body
    other than the feet on the floor, or the torso tilted past 0.7 rad from
    the reference's). ``integrator``: MuJoCo's, ``"euler"`` (v2's, what the
    committed PPO policies trained under) or ``"implicitfast"`` (v3's: under
    Euler steps the spine's motors chatter). :func:`config_from_saved` gives runs saved
    before these existed the v0 settings they trained with. ``ent_coef``: the
    entropy bonus (None: the algorithm's default, 0 for PPO and "auto" for
    SAC). ``tensorboard_log``: a folder for SB3's TensorBoard logs (needs
    the ``train`` extra: ``pip install -e '.[train]'``).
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
    feedforward: bool = True
    dynamics: bool = False
    termination: str = "pose"
    max_pose_error: float = 0.05
    reachable: bool = True
    fall: str = "height"
    integrator: str = "euler"
    ent_coef: float | None = None
    tensorboard_log: str | None = None

    def __post_init__(self) -> None:
        check_choice(self.root, "root", ("fixed", "free"))
        check_choice(self.algo, "algo", ("ppo", "sac"))
        check_choice(self.termination, "termination", TERMINATIONS, " (envs.TrackingEnv)")
        check_choice(self.integrator, "integrator", INTEGRATORS, " ('euler': v0-v2, 'implicitfast': v3)")
        check_choice(self.fall, "fall", FALL_RULES, " ('height': v0-v2, 'contact': v3)")
        check_dynamics(self.dynamics, self.root, self.feedforward)
        # SB3 and the env would refuse these only in a worker process, or train on without a word
        check_numbers(self, ("total_steps", "n_envs", "n_steps", "n_epochs", "eval_every"), 1, integer=True)
        check_numbers(self, ("eval_episodes", "checkpoint_every"), 1, integer=True)
        check_numbers(self, ("batch_size",), 2, integer=True)
        check_numbers(self, ("seed",), 0, integer=True)
        check_numbers(self, ("learning_rate", "clip_range"), 0, open_low=True)
        check_numbers(self, ("kp_scale", "max_pose_error"), 0, 1e6, open_low=True)  # as TrackingEnv's
        check_numbers(self, ("gamma",), 0, 1, open_low=True)
        check_numbers(self, ("gae_lambda",), 0, 1)
        check_numbers(self, ("action_filter",), 0, 1, open_high=True)
        check_numbers(self, ("log_std_init",), -20, 2)
        if self.ent_coef is not None:
            check_number(self.ent_coef, "TrackerConfig.ent_coef", 0)
        check_balance(self.balance, "TrackerConfig.balance")
        if not self.net or any(int(n) < 1 for n in self.net):
            raise ValueError(f"net must be a list of layer widths >= 1, got {self.net!r}")

    def to_dict(self) -> dict:
        return asdict(self)

    def env(self) -> dict:
        """The physics settings of this run's env (``balance``, ``kp_scale``, ``action_filter``,
        ``feedforward``, ``integrator``)."""
        return env_settings({"config": self.to_dict()})

    def rules(self) -> dict:
        """What ends this run's episodes and what they track (``termination``, ``max_pose_error``,
        ``reachable``), for its training envs and its validation episodes alike."""
        return {
            "termination": self.termination,
            "max_pose_error": self.max_pose_error,
            "reachable": self.reachable,
            "fall": self.fall,
        }

    def check_tensorboard(self) -> None:
        """Raise ValueError when ``tensorboard_log`` is set and TensorBoard is not installed."""
        import importlib.util

        if self.tensorboard_log and importlib.util.find_spec("tensorboard") is None:
            raise ValueError(
                "tensorboard_log needs TensorBoard: pip install -c constraints.txt -e '.[train]' (or leave "
                "tensorboard_log unset)"
            )


def config_from_saved(saved: dict) -> TrackerConfig:
    """The TrackerConfig of a saved run's ``config.json`` (or a policy's ``config``).

    Runs saved before Tracking-v1 trained on v0: their episodes ended on the
    mean joint error, with raw references; that is what they get back. Runs
    saved before the motors' feedforward trained without it.
    """
    fields = {k: v for k, v in saved.items() if k in TrackerConfig.__dataclass_fields__}
    if "termination" not in fields:
        fields.update(termination="joint", reachable=False)
    fields.setdefault("feedforward", False)
    return TrackerConfig(**fields)


def env_settings(meta: dict) -> dict:
    """The env's physics settings a policy was trained with, from its ``policy.json`` (or a run's config).

    Policies from before these were recorded ran with ``kp_scale`` 1, no reflex, no feedforward and
    MuJoCo's Euler integrator.
    """
    cfg = meta.get("config", {})
    return {
        "balance": cfg.get("balance"),
        "kp_scale": float(cfg.get("kp_scale", 1.0)),
        "action_filter": float(cfg.get("action_filter", 0.0)),
        "feedforward": bool(cfg.get("feedforward", False)),
        "integrator": str(cfg.get("integrator", "euler")),
        "dynamics": bool(cfg.get("dynamics", False)),
    }


def policy_env(meta: dict) -> tuple[str, dict]:
    """The env a policy was trained in: its Tracking id and every setting, from its ``policy.json``.

    ``gym.make(env_id, references=..., **kwargs)`` rebuilds it: the physics (:func:`env_settings`),
    the rules that ended its training episodes (``termination``, ``max_pose_error``,
    ``reachable``, ``fall``) and the root, under :func:`make_env`'s choice of id. Policies saved
    before a setting was recorded get what they trained with (:func:`config_from_saved`); a
    distilled student (its ``policy.json`` names its ``teacher``) acted in whole sequences
    (``termination="fall"``, no step limit: ``Tracking-v0``'s id with v3's physics).

    Parameters
    ----------
    meta : dict
        A policy's ``policy.json`` (``NumpyPolicy.meta``).

    Returns
    -------
    env_id : str
        E.g. ``"hhmm_gym/Tracking-v2"`` for the committed fixed-root PPO policy
        (``policies/tracking_fixed``).
    kwargs : dict
        ``TrackingEnv`` keyword arguments, ``root`` included.
    """
    saved = {**meta.get("config", {}), "root": meta.get("root", "fixed")}
    if "teacher" in meta:  # distilled in whole sequences (distill.tracking_env), whatever older files say
        saved["termination"] = "fall"
    cfg = config_from_saved(saved)
    kwargs = {"root": cfg.root, **env_settings(meta), **cfg.rules()}
    return _env_id(kwargs), kwargs


def _env_id(settings: dict) -> str:
    """:func:`make_env`'s choice of id for ``TrackingEnv`` keyword arguments ``settings``."""
    if settings["termination"] != "pose":
        return "hhmm_gym/Tracking-v0"
    fallback = "hhmm_gym/Tracking-v3" if settings["feedforward"] else "hhmm_gym/Tracking-v1"
    return tracking_id(settings) or fallback


#: ``make_env``'s settings of ``TrackingEnv`` where a caller gives none: Tracking-v1's
#: (``env_settings`` gives a saved policy's).
MAKE_ENV_DEFAULTS: dict = {
    "balance": None,
    "kp_scale": 4.0,
    "action_filter": 0.0,
    "termination": "pose",
    "max_pose_error": 0.05,
    "reachable": True,
    "feedforward": False,
    "fall": "height",
    "integrator": "euler",
    "dynamics": False,
}


def make_env(references: list[Motion], root: str, seed: int, **settings):
    """A picklable factory of the Tracking env over ``references``, for SubprocVecEnv.

    The id is the version whose physics the settings are (:func:`envs.tracking.tracking_id`):
    ``Tracking-v1`` without the feedforward (:data:`MAKE_ENV_DEFAULTS`), ``Tracking-v2`` with
    it, v0's fall rule and Euler steps (``TrackerConfig``'s defaults, what
    ``policies/tracking_fixed`` trained on), ``Tracking-v3`` with the contact fall rule and
    implicit-fast steps; a mix no version has is ``Tracking-v3`` (``Tracking-v1`` without the
    feedforward) with those settings over it. Any termination but ``"pose"`` gives
    ``Tracking-v0`` (no step limit: episodes run to the end of the reference or to a fall), as a
    run trained on v0's rule had. The settings are chosen, so Gymnasium's warning that an older
    version is out of date is not shown.

    Parameters
    ----------
    references : list of Motion
        The sequences to track.
    root : {"fixed", "free"}
        The pelvis pinned or free.
    seed : int
        The env's first ``reset`` seed.
    **settings
        ``TrackingEnv``'s keyword arguments named in :data:`MAKE_ENV_DEFAULTS`, over those defaults.
    """
    unknown = sorted(set(settings) - set(MAKE_ENV_DEFAULTS))
    if unknown:
        raise TypeError(f"make_env got unknown settings {unknown}; it takes {sorted(MAKE_ENV_DEFAULTS)}")
    settings = {**MAKE_ENV_DEFAULTS, **settings}
    env_id = _env_id(settings)

    def _make():
        import warnings

        import gymnasium as gym
        from gymnasium.wrappers import RecordEpisodeStatistics

        import envs  # noqa: F401

        with warnings.catch_warnings():  # the version was chosen for its physics, not left behind
            warnings.filterwarnings("ignore", message=".*is out of date.*")
            env = gym.make(env_id, references=references, root=root, **settings)
        env = RecordEpisodeStatistics(env)
        env.reset(seed=seed)
        return env

    return _make
