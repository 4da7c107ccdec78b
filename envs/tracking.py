"""``hhmm_gym/Tracking-v3`` (v2, v1, v0): a simulated CMU humanoid with PD actuators follows a reference.

One module, one environment (as Gymnasium's MuJoCo environments are), above the usual 400 lines
because of its documentation and the balance reflex.
"""

from __future__ import annotations

import functools

import gymnasium as gym
import mujoco
import numpy as np
from gymnasium import spaces

from hhmm_gym.motion import Motion, pose_features
from hhmm_gym.motion.humanoid import sole_height
from hhmm_gym.validation import check_choice

from .falls import DEFAULT_MAX_TORSO_TILT, FALL_RULES, FallRule
from .inverse_dynamics import reference_torques
from .sources import MotionSource, check_options, load_source
from .tracking_errors import body_positions, tracking_errors

END_EFFECTORS = ("lhand", "rhand", "lfoot", "rfoot", "head")
REWARD_WEIGHTS = {"pose": 0.65, "velocity": 0.1, "end_effector": 0.15, "com": 0.1}
REWARD_SCALES = {"pose": 2.0, "velocity": 0.1, "end_effector": 40.0, "com": 10.0}
INTEGRATORS = {
    "euler": mujoco.mjtIntegrator.mjINT_EULER,
    "implicitfast": mujoco.mjtIntegrator.mjINT_IMPLICITFAST,
}


@functools.lru_cache(maxsize=8)
def position_controlled_model(
    kp_scale: float = 1.0,
    damping_ratio: float = 1.0,
    timestep: float | None = None,
    wide_ctrl: bool = False,
    integrator: str = "euler",
) -> mujoco.MjModel:
    """dm_control's CMU humanoid with its 56 torque motors turned into PD position actuators.

    Built with MuJoCo's model-editing API (``MjSpec``) from dm_control's own
    XML. For hinge j with motor gear g_j (the model's torque limit), range
    width r_j, and the body it moves of subtree mass m_j whose centre of
    mass lies l_j from the joint (in the model's zero pose):

    * ``kp_j = kp_scale * 2 g_j / r_j``: with ``kp_scale`` = 1 an error of
      half the joint's range asks for the motor's full torque (the tracking
      env uses 4, an eighth of the range: softer gains leave a policy's
      0.3 rad offsets too little ankle torque to hold the body up);
    * ``kv_j = 2 * damping_ratio * sqrt(kp_j * (m_j l_j^2 + armature_j))``:
      critically damped for the inertia it moves;
    * force limited to ``+/- g_j``; target range = joint range (with
      ``wide_ctrl``, the joint range widened by its width on each side, for
      targets shifted by a feedforward torque: the force limit still holds);
    * ``timestep`` (s) replaces the model's own (0.002 s) when given;
    * ``integrator``: ``"euler"`` (the model's own, Tracking-v0 to v2) or
      ``"implicitfast"`` (v3). MuJoCo's Euler integrates the actuators'
      damping ``kv`` explicitly; at the spine, three light bodies in series,
      ``kv dt`` exceeds what their inertia can take and the motors chatter
      between their torque limits: holding a still standing pose with the
      root fixed, every spine motor is saturated in every step, the spine's
      joint speeds swing with a standard deviation of 2.2 rad/s, and with
      the root free the torso folds. ``implicitfast`` integrates that
      damping implicitly (MuJoCo's advice for position actuators with
      ``kv``): no motor saturates on the still pose, and the fixed-root
      humanoid holds it to 0.0 cm.

    Cached per process (do not modify the returned model).
    """
    from dm_control.suite import humanoid_CMU

    xml, assets = humanoid_CMU.get_model_and_assets()
    base = mujoco.MjModel.from_xml_string(xml, assets)
    data = mujoco.MjData(base)
    mujoco.mj_kinematics(base, data)
    mujoco.mj_comPos(base, data)
    spec = mujoco.MjSpec.from_string(xml, assets)
    for act in spec.actuators:
        j = base.joint(act.target)
        body = j.bodyid[0]
        lo, hi = j.range
        gear = float(act.gear[0])
        anchor = data.xanchor[j.id]
        lever = float(np.linalg.norm(data.subtree_com[body] - anchor))
        inertia = float(base.body_subtreemass[body]) * lever**2 + float(base.dof_armature[j.dofadr[0]])
        kp = kp_scale * 2.0 * gear / (hi - lo)
        kv = 2.0 * damping_ratio * np.sqrt(kp * max(inertia, 1e-4))
        act.set_to_position(kp=kp, kv=kv)
        act.gear[0] = 1.0
        act.ctrllimited = 1
        act.ctrlrange = [lo - (hi - lo), hi + (hi - lo)] if wide_ctrl else [lo, hi]
        act.forcelimited = 1
        act.forcerange = [-gear, gear]
    if timestep is not None:
        spec.option.timestep = float(timestep)
    check_choice(integrator, "integrator", INTEGRATORS, " ('euler': v0-v2, 'implicitfast': v3)")
    spec.option.integrator = INTEGRATORS[integrator]
    return spec.compile()


# Bounds that keep one step() short: frames per second the physics runs whole substeps of, and
# frames of the reference the observation looks ahead (each adds 59 numbers).
MIN_RATE, MAX_RATE = 1.0, 1000.0
MAX_LOOKAHEAD = 300
TERMINATIONS = ("joint", "pose", "fall")


def check_dynamics(dynamics: bool, root: str, feedforward: bool) -> None:
    """Refuse ``dynamics=True`` unless the root is free and the motors have their feedforward.

    The one check of the rule, for :class:`TrackingEnv` and for the settings that build it
    (``agents.tracking.TrackerConfig``), so that a command refuses the setting before it trains.

    Raises
    ------
    ValueError
        Naming what the option needs and why.
    """
    if dynamics and (root != "free" or not feedforward):
        raise ValueError(
            "dynamics=True (inverse dynamics under the feet's contact) needs root='free' and "
            "feedforward=True: it adds a torque to the motors' feedforward; with the root fixed the "
            "pin carries the body"
        )


def check_balance(balance, name: str = "balance") -> tuple[float, ...] | None:
    """``balance`` as a tuple of gains, or None: the one check of the reflex gains, for
    :class:`TrackingEnv` and the settings that build it (``agents.tracking.TrackerConfig``).

    Raises
    ------
    ValueError
        Unless None, two finite gains >= 0 (k_p, k_d) or four (k_p, k_d, k_p_side, k_d_side).
    """
    if balance is None:
        return None
    gains = tuple(float(v) for v in balance)
    if len(gains) not in (2, 4) or not (np.isfinite(gains).all() and min(gains) >= 0):
        raise ValueError(
            f"{name} must be None, two finite gains >= 0 (k_p, k_d) or four (k_p, k_d, k_p_side, "
            f"k_d_side), got {balance}"
        )
    return gains


# What each earlier version sets in place of TrackingEnv's defaults, which are v3's (the ids
# ``hhmm_gym/Tracking-vN`` register these; v1-v3 also cap episodes at 300 steps).
VERSIONS: dict[str, dict] = {
    "v0": {
        "root": "free",
        "termination": "joint",
        "reachable": False,
        "feedforward": False,
        "fall": "height",
        "integrator": "euler",
    },
    "v1": {"feedforward": False, "fall": "height", "integrator": "euler"},
    "v2": {"fall": "height", "integrator": "euler"},
    "v3": {},
}


def tracking_id(settings: dict) -> str | None:
    """The id of the newest Tracking version whose physics ``settings`` are, or None if none is.

    v1-v3 differ in ``feedforward``, ``fall`` and ``integrator`` (:data:`VERSIONS`); a setting left
    out of ``settings`` is :class:`TrackingEnv`'s default (v3's). v0 (episodes to the end of the
    reference, ending on the mean joint error) is never returned: pick it by its termination.

    Parameters
    ----------
    settings : dict
        ``TrackingEnv`` keyword arguments.

    Returns
    -------
    str or None
        E.g. ``"hhmm_gym/Tracking-v2"`` for ``feedforward=True, fall="height",
        integrator="euler"``; None for a mix no version has (``feedforward=False`` with
        ``integrator="implicitfast"``).
    """
    import inspect

    defaults = {
        k: p.default for k, p in inspect.signature(TrackingEnv.__init__).parameters.items() if k != "self"
    }
    keys = {k for v in ("v1", "v2", "v3") for k in VERSIONS[v]}
    for version in ("v3", "v2", "v1"):
        own = {k: VERSIONS[version].get(k, defaults[k]) for k in keys}
        if all(settings.get(k, defaults[k]) == own[k] for k in keys):
            return f"hhmm_gym/Tracking-{version}"
    return None


class TrackingEnv(gym.Env):
    """Follow a reference motion with the simulated CMU humanoid.

    Physics: dm_control's CMU humanoid (56 hinges, free root) with PD
    position actuators (:func:`position_controlled_model`), stepped at
    ``substeps`` MuJoCo steps per control step so that control runs at the
    reference's rate. The policy adds offsets to the PD targets around the
    next reference pose.

    ## Action space

    ``Box(-1, 1, (56,), float32)``, one entry per hinge in qpos order: PD target of hinge j =
    ``reference_j(t + 1) + action_scale * a_j`` (``action_scale`` = 0.3 rad
    by default), clipped to the joint's range.

    ## Observation space

    ``Box(-inf, inf, (56 + 56 + 10 + 59 K + 1,), float32)`` (K = ``lookahead``, default 3):

    | part | size | what |
    | --- | --- | --- |
    | joint angles | 56 | rad |
    | joint velocities | 56 | rad/s |
    | root height | 1 | m |
    | gravity in the pelvis frame | 3 | the root's orientation without heading |
    | root linear velocity, pelvis frame | 3 | m/s |
    | root angular velocity, pelvis frame | 3 | rad/s |
    | reference pose features, next K frames | 59 K | minus the current pose features |
    | phase | 1 | frame / last frame of the reference |

    No global x, y or heading.

    ## Reward

    DeepMimic-style (Peng et al. 2018), each term in ``info["reward_terms"]``:
    ``0.65 exp(-2 sum (q - q*)^2) + 0.1 exp(-0.1 sum (dq - dq*)^2)
    + 0.15 exp(-40 sum |e - e*|^2) + 0.1 exp(-10 |c - c*|^2)``, with q the
    56 hinge angles, dq their velocities, e the hands, feet and head relative
    to the pelvis, c the centre of mass (world); starred: the reference.

    ## Starting state

    Each reference is first moved up or down (once, the same for all its
    frames) so that its lowest sole point touches the floor, and with
    ``reachable`` (v1) its hinge angles are clipped to the joint ranges: CMU
    recordings exceed them in every frame (13_29: the wrist twists by 0.2
    rad on average), so the raw reference is a pose no controller can reach
    and the humanoid started in it is pushed out by the joint limits.
    Reference state initialisation: a random frame of the reference (from
    the env's seeded generator), the humanoid set to its pose and velocity;
    ``options={"start": k}`` picks frame k.

    ## Episode end

    * ``terminated`` (``termination="pose"``, v1): the pose error passes
      ``max_pose_error`` (0.05), or (``root="free"``) the pelvis drops below
      half its reference height: a fall. The pose error is dm_control's
      reference-pose termination error, 0.5 x the mean absolute
      body-position error (every body, each coordinate, world frame, m) +
      0.5 x the mean absolute joint error (rad). dm_control ends at 0.3;
      here 0.05, because a humanoid standing folded 70-90 degrees at the
      waist (lowerbackrx 0.79, upperbackrx 0.47 rad) scores only 0.082,
      while the PD actuators alone, root fixed, track the paper protocol
      at 0.012-0.016 on average (at most 0.035; free, with the balance
      reflex, they pass 0.05 within 1-2 s).
    * ``terminated`` (``termination="joint"``, v0): the mean absolute
      joint-angle error exceeds ``max_joint_error`` (0.6 rad), or the fall.
    * ``terminated`` (``termination="fall"``): a fall only, so that an
      episode runs the whole sequence unless the humanoid falls (what
      "whole sequences" are measured under).
    * What a fall is (``root="free"`` only), :mod:`envs.falls`: with
      ``fall="height"`` (v0-v2) the pelvis below half its reference height;
      with ``fall="contact"`` (v3) also a body other than the feet touching
      the floor, or the torso (thorax) tilted more than ``max_torso_tilt``
      (0.7 rad) from the reference's torso. ``info["fall_reason"]`` says
      which (``""``, ``"height"``, ``"torso"``, ``"contact:<body>"``).
      (The folded humanoid above has a mean joint error of 0.02 rad: v0 lets it go on.)
    * ``truncated``: the reference runs out (K frames must remain ahead).

    ## Info

    Every step: ``frame``, ``time``, ``fell``, ``reward_terms`` (dict) and
    the same flat as ``reward_pose``, ``reward_velocity``,
    ``reward_end_effector``, ``reward_com``; ``mean_joint_error`` (rad), and
    the errors of :func:`~envs.tracking_errors.tracking_errors`:
    ``joint_error``, ``body_error`` (root-relative, m), ``body_error_global``,
    ``max_body_error``, ``root_position_error``, ``root_orientation_error``,
    ``termination_error`` and ``looks_right`` (every body within 10 cm, root-relative);
    ``fall_reason`` and ``torso_tilt`` (rad, the thorax's up axis against the reference's).

    ## Arguments

    | Parameter | Type | Default | Description |
    | --- | --- | --- | --- |
    | ``source``, ``script``, ``seed`` | | as DemoStream-v0 | where the reference comes from |
    | ``n_primitives``, ``files``, ``motion``, ``bad_frames`` | | as DemoStream-v0 | (the same) |
    | ``references`` | list of Motion | ``None`` | one drawn at each reset (``options={"reference": i}``) |
    | ``root`` | str | ``"fixed"`` (v0: ``"free"``) | ``"free"``, or ``"fixed"`` (pelvis on the reference) |
    | ``rate`` | float | ``30.0`` | control steps per second |
    | ``lookahead`` | int | ``3`` | reference frames ahead in the observation |
    | ``action_scale`` | float | ``0.3`` | rad of PD-target offset per unit of action |
    | ``kp_scale`` | float | ``4.0`` | factor on the model's actuator gains |
    | ``termination`` | str | ``"pose"`` (v0: ``"joint"``) | what ends an episode (above) |
    | ``max_pose_error`` | float | ``0.05`` | pose error that ends an episode (``"pose"``) |
    | ``max_joint_error`` | float | ``0.6`` | mean joint error (rad) that ends an episode (``"joint"``) |
    | ``fall`` | str | ``"contact"`` (v0-v2: ``"height"``) | what a fall is (above) |
    | ``integrator`` | str | ``"implicitfast"`` (v0-v2: ``"euler"``) | MuJoCo's integrator |
    | ``max_torso_tilt`` | float | ``0.7`` | rad of torso tilt that is a fall (``fall="contact"``) |
    | ``reachable`` | bool | ``True`` (v0: ``False``) | clip the reference's hinges to the joint ranges |
    | ``balance`` | tuple of float | ``None`` | balance reflex gains, 2 or 4 (below) |
    | ``action_filter`` | float | ``0.0`` | low-pass on the action offsets (below) |
    | ``feedforward`` | bool | ``True`` (v0, v1: ``False``) | motors follow the reference's speed (below) |
    | ``dynamics`` | bool | ``False`` | root free: motors add the reference's inverse dynamics (below) |
    | ``render_mode`` | str | ``None`` | ``"rgb_array"`` to render |
    | ``width``, ``height`` | int | ``320`` | rendered image size |

    The defaults are the current version's, Tracking-v3's; :data:`VERSIONS` holds what each
    earlier version sets instead, and ``TrackingEnv.at_version("v0", ...)`` makes one unwrapped
    (``gym.make("hhmm_gym/Tracking-v0")`` the same, wrapped). The source arguments make one
    :class:`~envs.sources.MotionSource` (``env.source``), which may also come as ``source``.

    ``reset(options={"motion": m})`` tracks another motion.

    ``balance``: None (default) or ``(k_p, k_d)``, an ankle-strategy balance
    reflex (the way people stand still: lean at the ankles against the
    centre of mass drifting): ``k_p * e + k_d * v`` is added to the
    action of both ankle pitch hinges (lfootrx, rfootrx) before clipping,
    with e how far (m) the centre of mass is ahead of where the reference
    has it relative to the feet (its forward offset from the midpoint of
    the ankles minus the reference's), and v how much faster (m/s) it moves
    forward than the reference's, both along the pelvis heading. Four gains
    ``(k_p, k_d, k_p_side, k_d_side)`` add the same sideways, in the floor
    plane perpendicular to the heading, to both hip rolls (lfemurrz,
    rfemurrz): the model's ankles cannot roll, so sideways balance is the
    hips' job. With ``(45, 8, 30, 3)`` the PD actuators alone keep the free
    humanoid up through most generated sequences (with the ankles alone it
    soon tips over sideways); a policy then learns a residual on top of it.

    ``action_filter``: f in [0, 1), the offsets the motors get are
    ``f * previous + (1 - f) * action`` (0: unfiltered). PPO policies
    tend to jitter (joint speed many times the reference's); a filter keeps
    that out of the executed motion. The filtered offsets are not part of
    the observation, so with a filter the policy sees only part of the state.

    ``feedforward``: each motor's PD torque ``kp (q* - q) - kv q'`` becomes
    ``kp (q* - q) + kv (q*' - q') + k_s (q - q_s)``, within the same torque
    limit: the derivative term damps towards the reference's joint speed
    ``q*'`` (the reference's step from this frame to the next, times the
    rate) instead of
    towards standing still, and the motor holds against the joint's passive
    spring (stiffness ``k_s`` up to 30 N m/rad in dm_control's humanoid, rest
    angle ``q_s``), which plain PD leaves to the position error. Without it
    the PD targets lag every movement and sag wherever the springs pull
    (fixed root, PD alone: episodes end at 0.62 of a held-out sequence under
    v1; with it, all end complete, `docs/tracking.md`). It is done by
    shifting each actuator's target by the feedforward torque over ``kp`` at
    every physics substep (the model's target range is widened for it).

    ``dynamics`` (root free, with ``feedforward``): the feedforward torque is
    ``kv q*' + tau*`` instead, ``tau*`` the motors' share of the reference's
    inverse dynamics with the feet carrying the body
    (:func:`envs.inverse_dynamics.reference_torques`: the torques that give
    the reference's accelerations while contact forces at the feet, pushing
    and never pulling, produce what the root needs; springs and damping at
    the reference's pose included), the mean of the frame's and the next
    one's. Computed once per reference (about 0.15 s for 11 s); the motors'
    torque limits still hold, and no force acts on the root. Plain PD
    supplies gravity's share only from a position error, so the free
    humanoid sags and leans; with it, PD + feedforward + reflex tracks 8
    held-out generated sequences to 2.2 cm over the frames reached instead
    of 7.0 (``docs/tracking.md``).

    ## Version history

    * v3: v2 with ``fall="contact"``: with the root free, a body other than
      the feet on the floor or the torso tilted past 0.7 rad from the
      reference's is a fall (v2 let a humanoid folded 46 degrees at the
      waist go on); and ``integrator="implicitfast"``: under v2's Euler
      steps the spine's motors chatter between their torque limits
      (:func:`position_controlled_model`).
    * v2: v1 with ``feedforward=True`` (the motors damp towards the
      reference's joint speed and hold against the joint springs); the
      CLI's ``train-tracker`` trains on it by default.
    * v1: episodes end on the pose error (``termination="pose"``, body
      positions and joints, as dm_control's reference-pose tracking does),
      not on the mean joint error alone; per-step errors and flat
      ``reward_*`` terms in ``info``; registered with ``root="fixed"`` (the
      CLI's default), ``reachable=True`` (references clipped to the joint
      ranges) and ``max_episode_steps=300`` (10 s at 30 Hz).
      With the root free, v1 computes the reward, the balance reflex and the
      observation from body positions after the last physics substep; v0
      (``termination="joint"``) still reads them one substep old, and
      steps exactly as it did.
    * v0: first version (unreleased; before hhmm-gym 0.1.0 it gained the
      floor shift of references, ``kp_scale`` 4 instead of 1, ``balance``
      (relative to the reference's balance, with an optional sideways part)
      and ``action_filter``; policies record the settings they need).
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 30}

    def __init__(
        self,
        source: str | MotionSource = "synthetic",
        script: str = "paper",
        seed: int = 0,
        n_primitives: int = 100,
        files: list[str] | None = None,
        motion: Motion | None = None,
        references: list[Motion] | None = None,
        root: str = "fixed",
        rate: float = 30.0,
        lookahead: int = 3,
        action_scale: float = 0.3,
        kp_scale: float = 4.0,
        max_joint_error: float = 0.6,
        termination: str = "pose",
        max_pose_error: float = 0.05,
        fall: str = "contact",
        max_torso_tilt: float = DEFAULT_MAX_TORSO_TILT,
        integrator: str = "implicitfast",
        reachable: bool = True,
        balance: tuple[float, float] | None = None,
        action_filter: float = 0.0,
        feedforward: bool = True,
        dynamics: bool = False,
        render_mode: str | None = None,
        width: int = 320,
        height: int = 320,
        bad_frames: str = "error",
    ) -> None:
        check_choice(root, "root", ("free", "fixed"))
        check_choice(render_mode, "render_mode", (None, "rgb_array"))
        check_choice(
            termination, "termination", TERMINATIONS, " ('joint': v0, 'pose': v1, 'fall': whole sequences)"
        )
        check_choice(fall, "fall", FALL_RULES, " ('height': v0-v2, 'contact': v3)")
        for name, v in (
            ("lookahead", lookahead),
            ("rate", rate),
            ("action_scale", action_scale),
            ("kp_scale", kp_scale),
            ("max_joint_error", max_joint_error),
            ("max_pose_error", max_pose_error),
            ("action_filter", action_filter),
        ):
            if isinstance(v, bool) or not isinstance(v, (int, float, np.integer, np.floating)):
                raise TypeError(f"{name} must be a number, got {type(v).__name__} {v!r}")
        if int(lookahead) != lookahead or not 1 <= lookahead <= MAX_LOOKAHEAD:
            raise ValueError(
                f"lookahead must be a whole number of frames in [1, {MAX_LOOKAHEAD}], got {lookahead}"
            )
        if not (np.isfinite(rate) and MIN_RATE <= rate <= MAX_RATE):
            raise ValueError(
                f"rate must be in [{MIN_RATE}, {MAX_RATE}] frames per second (the physics runs whole "
                f"substeps per frame), got {rate}"
            )
        for name, v in (
            ("action_scale", action_scale),
            ("kp_scale", kp_scale),
            ("max_joint_error", max_joint_error),
            ("max_pose_error", max_pose_error),
        ):
            if not (np.isfinite(v) and 0 < v <= 1e6):
                raise ValueError(f"{name} must be a finite number in (0, 1e6], got {v}")
        self.root, self.rate, self.lookahead = root, float(rate), int(lookahead)
        self.action_scale, self.max_joint_error = float(action_scale), float(max_joint_error)
        self.termination, self.max_pose_error = termination, float(max_pose_error)
        self.reachable = bool(reachable)
        self.render_mode = render_mode
        self.metadata = {**self.metadata, "render_fps": self.rate}
        self.balance = check_balance(balance)
        if not 0.0 <= float(action_filter) < 1.0:
            raise ValueError(f"action_filter must be in [0, 1), got {action_filter}")
        self.action_filter = float(action_filter)
        self._filtered = np.zeros(56)
        base = position_controlled_model(float(kp_scale)).opt.timestep
        # whole substeps per frame, the physics step shortened so they add up to exactly one frame
        self.substeps = max(1, int(round(1.0 / (self.rate * base))))
        self.model_timestep = 1.0 / (self.rate * self.substeps)
        self.feedforward = bool(feedforward)
        self.dynamics = bool(dynamics)
        check_dynamics(self.dynamics, root, self.feedforward)
        self.integrator = integrator  # checked by position_controlled_model below
        self.model = position_controlled_model(
            float(kp_scale), 1.0, self.model_timestep, self.feedforward, integrator
        )
        self.data = mujoco.MjData(self.model)
        self._scratch = mujoco.MjData(self.model)
        self.fall_rule = FallRule(self.model, fall, max_torso_tilt)
        self._lo, self._hi = self.model.jnt_range[1:].T.copy()
        # actuator i drives hinge _hinge[i] (the XML lists actuators in another order than joints)
        self._hinge = self.model.jnt_qposadr[self.model.actuator_trnid[:, 0]] - 7
        # feedforward, per actuator: its hinge's spring stiffness and rest angle, kp and kv
        joint = self.model.actuator_trnid[:, 0]
        self._ff_spring = self.model.jnt_stiffness[joint].copy()
        self._ff_rest = self.model.qpos_spring[7:][self._hinge].copy()
        self._ff_kp = self.model.actuator_gainprm[:, 0].copy()
        self._ff_kv = -self.model.actuator_biasprm[:, 2].copy()
        self._ee = np.array([self.model.body(n).id for n in END_EFFECTORS])
        self._ankles = np.array([self.model.body(n).id for n in ("lfoot", "rfoot")])
        names = [self.model.joint(j).name for j in range(1, self.model.njnt)]
        self._ankle_pitch = np.array([names.index("lfootrx"), names.index("rfootrx")])
        self._hip_roll = np.array([names.index("lfemurrz"), names.index("rfemurrz")])
        self._size = (width, height)
        self._renderer = None
        n_obs = 56 + 56 + 10 + 59 * self.lookahead + 1
        self.observation_space = spaces.Box(-np.inf, np.inf, (n_obs,), np.float32)
        self.action_space = spaces.Box(-1.0, 1.0, (56,), np.float32)
        self.source = MotionSource.from_arguments(
            source, script, seed, n_primitives, files, motion, bad_frames
        )
        self.set_reference(references if references else self.source.load(self.rate))
        self._packs = self._next_packs
        self._use(0)
        self._t = 0

    @classmethod
    def at_version(cls, version: str, **kwargs) -> TrackingEnv:
        """The env as ``hhmm_gym/Tracking-<version>`` has it, unwrapped; ``kwargs`` override.

        Parameters
        ----------
        version : {"v0", "v1", "v2", "v3"}
        **kwargs
            Any argument of the class.
        """
        if version not in VERSIONS:
            raise ValueError(f"unknown version {version!r}; choose one of {', '.join(VERSIONS)}")
        return cls(**{**VERSIONS[version], **kwargs})

    # ---------------------------------------------------------------- reference
    def set_reference(self, motion: Motion | list[Motion]) -> None:
        """Use new reference motion(s), resampled to the env's rate; takes effect at the next reset.

        With several, each reset draws one (from the env's seeded generator).
        """
        motions = list(motion) if isinstance(motion, (list, tuple)) else [motion]
        if not motions:
            raise ValueError("give at least one reference motion")
        self._next_packs = [self._prepare(m) for m in motions]

    def _prepare(self, motion: Motion) -> dict:
        m = load_source("motion", motion=motion, rate=self.rate)
        if m.n_frames < self.lookahead + 2:
            raise ValueError(
                f"the reference has {m.n_frames} frames; lookahead {self.lookahead} needs at least "
                f"{self.lookahead + 2}"
            )
        T = m.n_frames
        q = m.qpos.copy()
        q[:, 3:7] /= np.linalg.norm(q[:, 3:7], axis=1, keepdims=True)
        if self.reachable:  # a pose past the joint limits cannot be tracked, only approached
            q[:, 7:] = np.clip(q[:, 7:], self._lo, self._hi)
        # put the lowest sole point (over all frames) on the floor, one shift for the whole motion so
        # that jumps stay jumps: feet floating above the floor or sunk into it would make the
        # humanoid drop or pop at the start
        q[:, 2] -= sole_height(q, self.model)
        m = Motion(
            q, m.rate, m.source, m.labels, m.label_names, m.boundaries
        )  # features from the shifted poses
        qvel = np.zeros((T, self.model.nv))
        for t in range(T - 1):
            mujoco.mj_differentiatePos(self.model, qvel[t], 1.0 / self.rate, q[t], q[t + 1])
        qvel[-1] = qvel[-2]
        d = mujoco.MjData(self.model)
        ee = np.zeros((T, len(self._ee), 3))
        com = np.zeros((T, 3))
        # the balance reflex's reference: the CoM's offset from the ankles, forward and to the side
        lean, rate = np.zeros((T, 2)), np.zeros((T, 2))
        world = np.zeros((T, self.model.nbody - 1, 3))
        torso_up, pelvis_up = np.zeros((T, 3)), np.zeros((T, 3))
        local = np.zeros_like(world)
        for t in range(T):
            d.qpos[:] = q[t]
            mujoco.mj_kinematics(self.model, d)
            mujoco.mj_comPos(self.model, d)
            world[t], local[t] = body_positions(self.model, d)
            ee[t] = d.xpos[self._ee] - d.xpos[1]
            com[t] = d.subtree_com[1]
            torso_up[t] = self.fall_rule.torso_up(d)
            pelvis_up[t] = d.xmat[1].reshape(3, 3)[:, 1]
            heading = pelvis_heading(d.xmat[1])
            axes = np.stack([heading, [-heading[1], heading[0], 0.0]])
            lean[t] = axes @ (com[t] - d.xpos[self._ankles].mean(0))
            if t > 0:
                rate[t - 1] = axes @ (com[t] - com[t - 1]) * self.rate
        rate[-1] = rate[-2]
        # the motors' share of the reference's inverse dynamics, the feet carrying the root (per actuator)
        torque = reference_torques(self.model, q, self.rate).joints[:, self._hinge] if self.dynamics else None
        return {
            "torque": torque,
            "motion": m, "q": q, "qvel": qvel, "ee": ee, "com": com, "feat": pose_features(m).values,
            "lean": lean, "lean_rate": rate, "world": world, "local": local, "torso_up": torso_up,
            "pelvis_up": pelvis_up,
        }  # fmt: skip

    def _use(self, i: int) -> None:
        pk = self._packs[i]
        self.reference = pk["motion"]
        self._ref_q, self._ref_qvel, self._ref_ee, self._ref_com = pk["q"], pk["qvel"], pk["ee"], pk["com"]
        self._ref_feat = pk["feat"]
        self._ref_lean, self._ref_lean_rate = pk["lean"], pk["lean_rate"]
        self._ref_world, self._ref_local = pk["world"], pk["local"]
        self._ref_torso_up, self._ref_pelvis_up = pk["torso_up"], pk["pelvis_up"]
        self._ref_torque = pk["torque"]
        self._last = self.reference.n_frames - 1 - self.lookahead
        self.reference_index = i

    def frame_torque(self, t: int) -> np.ndarray:
        """The feedforward torque per actuator (N m) over the step from reference frame ``t`` to ``t + 1``:
        the mean of the two frames' inverse-dynamics torques (``dynamics=True``), shape (nu,)."""
        tau = self._ref_torque
        return 0.5 * (tau[t] + tau[min(t + 1, len(tau) - 1)])

    # ----------------------------------------------------------------------- api
    @property
    def reference_qpos(self) -> np.ndarray:
        """The reference as this episode tracks it, shape (T, 63): on the floor, and clipped to the
        joint ranges with ``reachable`` (a copy)."""
        return self._ref_q.copy()

    @property
    def last_frame(self) -> int:
        """The last reference frame an episode can reach (``lookahead`` frames must remain ahead of it)."""
        return self._last

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        options = check_options(options)
        packs = [self._prepare(options["motion"])] if "motion" in options else self._next_packs
        if "reference" in options:
            i = int(options["reference"])
            if not 0 <= i < len(packs):
                raise ValueError(f"reference must be in [0, {len(packs)}), got {i}")
        else:
            i = int(self.np_random.integers(len(packs))) if len(packs) > 1 else 0
        last = packs[i]["motion"].n_frames - 1 - self.lookahead
        if "start" in options and not 0 <= int(options["start"]) < last:
            raise ValueError(f"start must be in [0, {last}), got {options['start']}")
        self._packs = self._next_packs = packs  # only now: a refused reset changes nothing
        self._use(i)
        if "start" in options:
            start = int(options["start"])
        else:
            start = int(self.np_random.integers(0, self._last))
        self._t = start
        self._done = False
        self._filtered = np.zeros(56)
        mujoco.mj_resetData(self.model, self.data)
        self.data.qpos[:] = self._ref_q[start]
        self.data.qvel[:] = self._ref_qvel[start]
        self.data.ctrl[:] = self._ref_q[start, 7:][self._hinge]
        mujoco.mj_forward(self.model, self.data)
        return self._obs(), {"frame": start, "time": start / self.rate, "reference": self.reference_index}

    def step(self, action):
        if getattr(self, "_done", True):
            raise RuntimeError("the episode has ended (or was never started): call reset() before step()")
        a = np.asarray(action, dtype=np.float64)
        if a.shape != (56,):
            raise ValueError(f"action must have shape (56,) (one offset per hinge), got {a.shape}")
        if not np.isfinite(a).all():
            raise ValueError("action contains NaN or inf")
        a = np.clip(a, -1.0, 1.0)
        if self.action_filter > 0.0:  # first-order low-pass: a policy's jitter does not reach the motors
            self._filtered = self.action_filter * self._filtered + (1.0 - self.action_filter) * a
            a = self._filtered
        if self.balance is not None:
            a = a.copy()
            forward, side = self._reflex()
            a[self._ankle_pitch] += forward
            a[self._hip_roll] += side
            a = np.clip(a, -1.0, 1.0)
        t1 = self._t + 1
        target = np.clip(self._ref_q[t1, 7:] + self.action_scale * a, self._lo, self._hi)
        self.data.ctrl[:] = target[self._hinge]
        if self.feedforward:
            pd_target = self.data.ctrl.copy()
            speed = ((self._ref_q[t1, 7:] - self._ref_q[self._t, 7:]) * self.rate)[self._hinge]
            if self.dynamics:  # the reference's own torques over this frame, springs included
                torque = self._ff_kv * speed + self.frame_torque(self._t)
                self.data.ctrl[:] = pd_target + torque / self._ff_kp
        for k in range(self.substeps):
            if self.root == "fixed":
                w = (k + 1) / self.substeps
                self._pin_root(self._t, w)
            if self.feedforward and not self.dynamics:
                spring = self._ff_spring * (self.data.qpos[7:][self._hinge] - self._ff_rest)
                self.data.ctrl[:] = pd_target + (self._ff_kv * speed + spring) / self._ff_kp
            mujoco.mj_step(self.model, self.data)
        if self.root == "fixed":
            self._pin_root(self._t, 1.0)
        if self.root == "fixed" or self.termination == "pose":
            # v1: positions after the last substep for the reward, reflex and observation (v0 read
            # them one substep old with the root free, and steps on exactly as it did)
            mujoco.mj_kinematics(self.model, self.data)
        self._t = t1
        terms, err = self._reward_terms()
        reward = float(sum(REWARD_WEIGHTS[k] * v for k, v in terms.items()))
        errors = self.tracking_errors()
        reason, tilt = self.fall_rule.check(self.data, self._ref_q[t1, 2], self._ref_torso_up[t1])
        if self.root != "free":
            reason = ""  # a pinned pelvis cannot fall (a hand may touch the floor in a squat)
        fell = bool(reason)
        terminated = bool(self.ends_on_error(errors) or fell)
        truncated = bool(not terminated and self._t >= self._last)
        self._done = terminated or truncated
        info = {
            "frame": self._t,
            "time": self._t / self.rate,
            "reward_terms": terms,
            **{f"reward_{k}": v for k, v in terms.items()},
            "mean_joint_error": err,
            **errors,
            "fell": fell,
            "fall_reason": reason,
            "torso_tilt": tilt,
        }
        return self._obs(), reward, terminated, truncated, info

    def tracking_errors(self) -> dict[str, float]:
        """The errors of the humanoid's current pose against the reference's at this frame.

        :func:`~envs.tracking_errors.tracking_errors` (joint, body positions
        root-relative and global, root, dm_control's termination error, looks right).
        """
        return self.pose_errors(self.data.qpos, self._t)  # on a copy: the simulation is untouched

    def pose_errors(self, qpos: np.ndarray, t: int) -> dict[str, float]:
        """The errors of any pose against the reference's frame ``t``; the simulation is untouched.

        Parameters
        ----------
        qpos : ndarray, shape (63,)
        t : int
            A frame of the reference as this episode tracks it.

        Returns
        -------
        dict
            As :meth:`tracking_errors`.
        """
        d = self._scratch
        d.qpos[:] = qpos
        mujoco.mj_kinematics(self.model, d)
        world, local = body_positions(self.model, d)
        return tracking_errors(qpos, world, local, self._ref_q[t], self._ref_world[t], self._ref_local[t])

    def ends_on_error(self, errors: dict[str, float]) -> bool:
        """Whether these errors (:meth:`pose_errors`) end an episode by ``termination``'s rule.

        ``"pose"``: the pose error past ``max_pose_error``; ``"joint"``: the mean
        joint error past ``max_joint_error``; ``"fall"``: never (only a fall does).
        """
        if self.termination == "pose":
            return bool(errors["termination_error"] > self.max_pose_error)
        if self.termination == "joint":
            return bool(errors["joint_error"] > self.max_joint_error)
        return False

    def pose_fall(self, qpos: np.ndarray, t: int) -> str:
        """The fall rule's kinematic part on a pose set by hand: ``""``, ``"height"`` or ``"torso"``.

        Contacts need a physics step, so they are not read.
        """
        d = self._scratch
        d.qpos[:] = qpos
        mujoco.mj_kinematics(self.model, d)
        return self.fall_rule.check(d, self._ref_q[t, 2], self._ref_torso_up[t], contacts=False)[0]

    def _reflex(self) -> tuple[float, float]:
        """The balance reflex's actions at this step: for the ankle pitches and for the hip rolls."""
        return self.reflex_actions(*self.lean_error(self.data, self._t))

    def lean_error(
        self, data: mujoco.MjData, t: int, model: mujoco.MjModel | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """The centre of mass's lean against the reference's at frame ``t``: what the reflex acts on.

        Offsets: of the centre of mass from the midpoint of the ankles,
        forward (along the pelvis's forward axis, z in the CMU model, in the
        floor plane) and to the side (perpendicular to it in the floor plane);
        rates: the centre of mass's velocity along the same axes.

        Parameters
        ----------
        data : mujoco.MjData
            With positions and ``cvel`` current (after a step, or ``mj_kinematics``,
            ``mj_comPos`` and ``mj_comVel``); ``mj_subtreeVel`` is run on it here.
        t : int
            A frame of the reference as this episode tracks it.
        model : mujoco.MjModel, optional
            ``data``'s model, if not the env's (a planner's copy).

        Returns
        -------
        e, v : ndarray, shape (2,)
            Offset (m) and rate (m/s) errors, forward and sideways.
        """
        d = data
        mujoco.mj_subtreeVel(self.model if model is None else model, d)
        heading = pelvis_heading(d.xmat[1])
        side = np.array([-heading[1], heading[0], 0.0])
        offset = d.subtree_com[1] - d.xpos[self._ankles].mean(0)
        e = np.array([offset @ heading, offset @ side]) - self._ref_lean[t]
        v = np.array([d.subtree_linvel[1] @ heading, d.subtree_linvel[1] @ side]) - self._ref_lean_rate[t]
        return e, v

    def reflex_actions(self, e: np.ndarray, v: np.ndarray) -> tuple[float, float]:
        """The balance reflex's actions for a lean error (:meth:`lean_error`): ankle pitches, hip rolls.

        Each is k_p x the offset error + k_d x its rate; two gains: forward only.
        """
        g = self.balance
        forward = g[0] * e[0] + g[1] * v[0]
        sideways = g[2] * e[1] + g[3] * v[1] if len(g) == 4 else 0.0
        return float(forward), float(sideways)

    def _pin_root(self, t: int, w: float) -> None:
        """Put the pelvis where the reference has it between frames t and t + 1 (fraction w)."""
        q0, q1 = self._ref_q[t, :7], self._ref_q[t + 1, :7]
        self.data.qpos[:3] = (1 - w) * q0[:3] + w * q1[:3]
        quat = (1 - w) * q0[3:] + w * (q1[3:] if np.dot(q0[3:], q1[3:]) >= 0 else -q1[3:])
        self.data.qpos[3:7] = quat / np.linalg.norm(quat)  # normalised lerp: frames are close
        self.data.qvel[:6] = self._ref_qvel[t, :6]

    def _reward_terms(self) -> tuple[dict[str, float], float]:
        d, t = self.data, self._t
        mujoco.mj_comPos(self.model, d)
        dq = d.qpos[7:] - self._ref_q[t, 7:]
        dv = d.qvel[6:] - self._ref_qvel[t, 6:]
        de = (d.xpos[self._ee] - d.xpos[1]) - self._ref_ee[t]
        dc = d.subtree_com[1] - self._ref_com[t]
        terms = {
            "pose": float(np.exp(-REWARD_SCALES["pose"] * np.sum(dq * dq))),
            "velocity": float(np.exp(-REWARD_SCALES["velocity"] * np.sum(dv * dv))),
            "end_effector": float(np.exp(-REWARD_SCALES["end_effector"] * np.sum(de * de))),
            "com": float(np.exp(-REWARD_SCALES["com"] * np.sum(dc * dc))),
        }
        return terms, float(np.mean(np.abs(dq)))

    def _obs(self) -> np.ndarray:
        d, t = self.data, self._t
        R = d.xmat[1].reshape(3, 3)
        grav = R.T @ np.array([0.0, 0.0, -1.0])
        lin = R.T @ d.qvel[:3]
        ang = d.qvel[3:6]  # free-joint angular velocity is already in the body frame
        cur = np.concatenate([d.qpos[7:], [d.qpos[2]], _tilt(d.qpos[3:7])])
        ref = (self._ref_feat[t + 1 : t + 1 + self.lookahead] - cur).ravel()
        phase = [t / max(self.reference.n_frames - 1, 1)]
        obs = np.concatenate([d.qpos[7:], d.qvel[6:], [d.qpos[2]], grav, lin, ang, ref, phase])
        return obs.astype(np.float32)

    def render(self):
        if self.render_mode != "rgb_array":
            return None
        if self._renderer is None:
            self._renderer = mujoco.Renderer(self.model, self._size[1], self._size[0])
            self._camera = mujoco.MjvCamera()
            self._camera.distance, self._camera.azimuth, self._camera.elevation = 3.2, 120.0, -10.0
        self._camera.lookat[:] = [self.data.qpos[0], self.data.qpos[1], 0.8]
        self._renderer.update_scene(self.data, self._camera)
        return self._renderer.render()

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None


def pelvis_heading(xmat: np.ndarray) -> np.ndarray:
    """The pelvis's forward axis (z in the CMU model) in the floor plane, unit length, shape (3,)."""
    h = np.asarray(xmat).reshape(3, 3)[:, 2].copy()
    h[2] = 0.0
    return h / max(float(np.linalg.norm(h)), 1e-9)


def _tilt(quat: np.ndarray) -> np.ndarray:
    from hhmm_gym.motion.features import root_tilt

    roll, pitch = root_tilt(np.asarray(quat)[None])
    return np.array([roll[0], pitch[0]])
