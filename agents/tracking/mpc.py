"""Model-predictive tracking for the free-root humanoid: predictive sampling with ``mujoco.rollout``.

No learning: at every control step (the env's rate, 30 Hz) the controller
plans with MuJoCo itself, on the env's own model (PD + feedforward motors,
the same torque limits), and acts only through the env's action (offsets
to the PD targets); no force acts on the root or any body but the motors'.

The plan is a sequence of PD-target offsets over ``horizon`` frames,
around the nominal of PD + feedforward + the env's balance reflex (the
reflex is part of the env: ``TrackingEnv(balance=...)``):

1. draw ``samples`` plans: the last best plan shifted by a frame, zero
   offsets (the nominal), and the shifted plan plus smooth Gaussian noise
   (linear between three knots, ``sigma`` action units, on the leg and spine
   joints: the ones balance moves);
2. roll each out from the simulator's current state, a frame at a time
   (``mujoco.rollout`` on ``threads`` threads), with the balance reflex
   computed from each rollout's own state at every frame, as the env will
   (so the rollouts are closed loop where the env is);
3. score each frame: the squared body-position error against the reference
   (world frame and root-relative, mean over bodies) + ``w_tilt`` x the
   pelvis's and the thorax's tilt from the reference's (1 - cosine of their
   up axes) + ``w_capture`` x the squared capture-point error (the centre of
   mass's offset from the ankles plus its velocity over sqrt(g / h),
   forward and sideways, against the reference's) + 100 for a frame whose
   pelvis is below 0.6 of the reference's height + ``w_effort`` x the mean
   squared offset (a pull towards the nominal);
4. act with the first frame of the cheapest plan.

The planning model is the env's with the joint springs removed (the
feedforward cancels them in the env) and ``substeps`` physics steps per
frame (the env takes 17); both use MuJoCo's implicit-fast integrator
(Tracking-v3), under which a coarser step keeps the same motion (the
Euler steps of v0-v2 make the spine's motors chatter). Measured figures
and their commands: ``docs/tracking.md``.
"""

from __future__ import annotations

import copy
import math
from dataclasses import asdict, dataclass, field

import mujoco
import mujoco.rollout
import numpy as np

from hhmm_gym.validation import check_numbers

SPEC = mujoco.mjtState.mjSTATE_FULLPHYSICS
PLANNED = ("femur", "tibia", "foot", "back", "thorax")  # joint names the noise moves
FALLEN_COST = 100.0


@dataclass
class MPCConfig:
    """Settings of :class:`SamplingMPC` (module docstring).

    ``samples`` plans of ``horizon`` frames each, noise ``sigma`` (action
    units, x the env's 0.3 rad), ``substeps`` planning physics steps per
    frame, cost weights ``w_tilt`` and ``w_capture``, the balance reflex's
    gains ``reflex`` (the env must have the same), ``threads`` for
    ``mujoco.rollout``, ``seed`` of the noise, ``dynamics``: the env's motors
    add the reference's inverse dynamics (``TrackingEnv(dynamics=True)``; the
    env must have the same). The defaults reached the
    most of 8 held-out sequences among the settings measured
    (``docs/tracking.md``): a long horizon (0.8 s) on a coarse planning step
    mattered more than more plans.
    """

    samples: int = 16
    horizon: int = 24
    sigma: float = 0.3
    substeps: int = 2
    w_tilt: float = 5.0
    w_capture: float = 5.0
    w_effort: float = 0.0
    reflex: list[float] = field(default_factory=lambda: [45.0, 8.0, 30.0, 3.0])
    threads: int = 2
    seed: int = 0
    dynamics: bool = False

    def __post_init__(self) -> None:
        for name in ("samples", "horizon", "substeps", "threads"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 1:
                raise ValueError(f"{name} must be a whole number >= 1, got {v!r}")
        if self.samples < 2:
            raise ValueError(
                f"samples must be at least 2 (the shifted plan and the nominal), got {self.samples}"
            )
        check_numbers(self, ("sigma", "w_tilt", "w_capture", "w_effort"), 0)
        if len(self.reflex) != 4 or not np.isfinite(self.reflex).all():
            raise ValueError(
                f"reflex must be four finite gains (k_p, k_d, k_p_side, k_d_side), got {self.reflex}"
            )
        self.reflex = [float(g) for g in self.reflex]
        if not isinstance(self.dynamics, (bool, np.bool_)):
            raise ValueError(f"dynamics must be True or False, got {self.dynamics!r}")
        self.dynamics = bool(self.dynamics)

    def to_dict(self) -> dict:
        return asdict(self)


class SamplingMPC:
    """Predictive-sampling tracking on a :class:`~envs.TrackingEnv`; call it as a policy: ``mpc(obs)``.

    Bind it to the env it acts in (:meth:`bind`) and call :meth:`reset` after
    each ``env.reset``; :func:`~agents.tracking.evaluation.evaluate` does
    both. The env must have the root free, the motors' feedforward, MuJoCo's
    implicit-fast integrator and the config's balance reflex (what
    ``gym.make("hhmm_gym/Tracking-v3", root="free", balance=(45, 8, 30, 3))`` gives).

    Parameters
    ----------
    config : MPCConfig, optional
    """

    def __init__(self, config: MPCConfig | None = None) -> None:
        self.config = config or MPCConfig()
        self.env = None
        self.rng = np.random.default_rng(self.config.seed)

    def bind(self, env) -> SamplingMPC:
        """Plan for ``env`` (a TrackingEnv, or a wrapper of one); returns self."""
        env = getattr(env, "unwrapped", env)
        c = self.config
        wrong = []
        if env.root != "free":
            wrong.append("root='free'")
        if not env.feedforward:
            wrong.append("feedforward=True")
        if env.integrator != "implicitfast":
            wrong.append("integrator='implicitfast'")
        if env.balance is None or list(env.balance) != list(c.reflex):
            wrong.append(f"balance={tuple(c.reflex)}")
        if env.dynamics != c.dynamics:
            wrong.append(f"dynamics={c.dynamics}")
        if wrong:
            raise ValueError(
                "SamplingMPC plans for Tracking-v3 with the root free and its balance reflex: make the env "
                "with " + ", ".join(wrong)
            )
        self.env, m = env, env.model
        self.model = copy.deepcopy(m)
        if not env.dynamics:  # the feedforward cancels the springs in the env (its inverse dynamics hold
            self.model.jnt_stiffness[:] = 0.0  # against them at the reference's pose: they stay)
        self.model.opt.timestep = 1.0 / (env.rate * c.substeps)
        self.datas = [mujoco.MjData(self.model) for _ in range(c.threads)]
        self.roller = mujoco.rollout.Rollout(nthread=c.threads)
        self.scratch = mujoco.MjData(self.model)
        self.thorax = m.body("thorax").id
        names = [m.joint(j).name for j in range(1, m.njnt)]
        self.mask = np.array([any(k in n for k in PLANNED) for n in names], float)
        self.state = np.empty(mujoco.mj_stateSize(m, SPEC))
        self.reset()
        return self

    def reset(self) -> None:
        """Start an episode (after ``env.reset``): the plan is the nominal, the reference's tilts are read."""
        env = self.env
        if env is None:
            raise RuntimeError("bind the controller to its env first: SamplingMPC(config).bind(env)")
        self.ref_up = np.stack([env._ref_pelvis_up, env._ref_torso_up], axis=1)  # (T, 2, 3)
        self.plan = np.zeros((self.config.horizon, 56))

    def _look(self, state: np.ndarray, t: int) -> tuple[float, float, float]:
        """The reflex's forward and sideways actions at ``state``; its cost against reference frame ``t``."""
        env, m, d = self.env, self.model, self.scratch
        mujoco.mj_setState(m, d, state, SPEC)
        mujoco.mj_kinematics(m, d)
        mujoco.mj_comPos(m, d)
        mujoco.mj_comVel(m, d)
        e, v = env.lean_error(d, t, m)
        world = d.xpos[1:]
        local = (world - world[0]) @ d.xmat[1].reshape(3, 3)
        body = np.mean(np.sum((world - env._ref_world[t]) ** 2, 1))
        body += np.mean(np.sum((local - env._ref_local[t]) ** 2, 1))
        tilt = 2.0 - d.xmat[1].reshape(3, 3)[:, 1] @ self.ref_up[t, 0]
        tilt -= d.xmat[self.thorax].reshape(3, 3)[:, 1] @ self.ref_up[t, 1]
        capture = e + v / math.sqrt(9.81 / max(float(d.subtree_com[1, 2]), 0.3))
        fallen = FALLEN_COST if d.qpos[2] < 0.6 * env._ref_q[t, 2] else 0.0
        c = self.config
        cost = body + c.w_tilt * tilt + c.w_capture * float(capture @ capture) + fallen
        return (*env.reflex_actions(e, v), float(cost))

    def costs(self, plans: np.ndarray) -> np.ndarray:
        """The cost of each plan from the env's current state (:meth:`rollout`'s first output)."""
        return self.rollout(plans)[0]

    def rollout(self, plans: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Roll each plan out from the env's current state on the planning model; the env is untouched.

        Parameters
        ----------
        plans : ndarray, shape (N, H, 56)
            PD-target offsets (action units) per frame, before the reflex.

        Returns
        -------
        cost : ndarray, shape (N,)
        qpos : ndarray, shape (N, H, 63)
            The humanoid's pose at the end of each planned frame.
        """
        env, c = self.env, self.config
        q, last, t = env._ref_q, env._ref_q.shape[0] - 1, env._t
        mujoco.mj_getState(env.model, env.data, self.state, SPEC)
        states = np.repeat(self.state[None], len(plans), 0)
        reflex = np.tile(self._look(self.state, t)[:2], (len(plans), 1))
        cost = np.zeros(len(plans))
        poses = np.empty((len(plans), plans.shape[1], env.model.nq))
        for k in range(plans.shape[1]):
            t0, t1 = min(t + k, last), min(t + k + 1, last)
            a = plans[:, k].copy()
            a[:, env._ankle_pitch] += reflex[:, :1]
            a[:, env._hip_roll] += reflex[:, 1:]
            a = np.clip(a, -1.0, 1.0)
            target = np.clip(q[t1, 7:] + env.action_scale * a, env._lo, env._hi)[:, env._hinge]
            speed = ((q[t1, 7:] - q[t0, 7:]) * env.rate)[env._hinge]
            torque = env._ff_kv * speed + (env.frame_torque(t0) if env.dynamics else 0.0)
            ctrl = np.repeat((target + torque / env._ff_kp)[:, None], c.substeps, axis=1)
            out, _ = self.roller.rollout(self.model, self.datas, states, ctrl)
            states = out[:, -1].copy()
            poses[:, k] = states[:, 1 : 1 + env.model.nq]  # a full-physics state: time, qpos, qvel, ...
            cost += c.w_effort * np.mean(plans[:, k] ** 2, axis=1)
            for i in range(len(plans)):
                f, s, ci = self._look(states[i], t1)
                reflex[i] = f, s
                cost[i] += ci
        return cost, poses

    def __call__(self, obs: np.ndarray | None = None) -> np.ndarray:
        """The action for the env's current state, shape (56,), float32 (``obs`` is not needed)."""
        if self.env is None:
            raise RuntimeError("bind the controller to its env first: SamplingMPC(config).bind(env)")
        c = self.config
        shifted = np.concatenate([self.plan[1:], self.plan[-1:]])
        knots = c.sigma * self.rng.standard_normal((c.samples, 3, 56)) * self.mask
        w = np.linspace(0.0, 2.0, c.horizon)
        j = np.minimum(w.astype(int), 1)
        f = (w - j)[None, :, None]
        plans = np.clip(shifted[None] + (1 - f) * knots[:, j] + f * knots[:, j + 1], -1.0, 1.0)
        plans[0], plans[1] = shifted, 0.0
        self.plan = plans[int(np.argmin(self.costs(plans)))]
        return self.plan[0].astype(np.float32)
