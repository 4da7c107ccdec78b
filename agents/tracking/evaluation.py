"""Running a policy on Tracking-v1 over references: the tracking figures of ``hhmm-gym evaluate``."""

from __future__ import annotations

import numpy as np

from hhmm_gym.motion import Motion

# per-step errors averaged over every step of every episode: (info key, report key, unit factor)
ERRORS = (
    ("joint_error", "mean_joint_error", 1.0),
    ("body_error", "body_error_cm", 100.0),
    ("body_error_global", "body_error_global_cm", 100.0),
    ("root_position_error", "root_position_error_cm", 100.0),
    ("root_orientation_error", "root_orientation_error_deg", 180.0 / np.pi),
    ("looks_right", "looks_right", 1.0),
)


def evaluate(
    policy,
    references: list[Motion],
    root: str,
    episodes: int | None = None,
    start: int = 0,
    record: bool = False,
    progress: str | None = None,
    **env,
) -> dict:
    """Run a policy from the first frame of each reference; its tracking figures.

    ``policy``: a callable from an observation to an action; one with
    ``bind(env)`` and ``reset()`` (a model-based controller,
    :class:`~agents.tracking.mpc.SamplingMPC`) is bound to the env and reset
    after each ``env.reset``.

    ``env``: :class:`~envs.TrackingEnv` arguments, with Tracking-v1's rules
    by default (``termination="pose"``, ``max_pose_error=0.05``,
    ``reachable=True``: every figure here is measured under them;
    ``termination="joint"`` for v0's). Give the settings the policy was
    trained with, ``balance``, ``kp_scale``, ``action_filter``, ``feedforward``
    (:func:`~agents.tracking.config.env_settings` reads them from a policy's
    metadata). ``progress``: a progress bar over the episodes with this description.

    Returns
    -------
    dict
        Over every step of every episode: ``mean_joint_error`` (rad),
        ``body_error_cm`` (mean distance of a body from the reference's,
        root-relative), ``body_error_global_cm``, ``root_position_error_cm``,
        ``root_orientation_error_deg``, ``looks_right`` (fraction of frames
        with every body within 10 cm of the reference, root-relative); and
        ``normalised_episode_length`` (steps survived / steps possible: the
        fraction of the sequence reached, to read beside every average, which
        is over the frames reached), ``looks_right_of_sequence`` (frames that
        look right / frames of the sequence: frames not reached count as
        wrong), ``fall_reasons`` (per episode, ``""`` when it did not fall,
        :mod:`envs.falls`), ``applied_force_max`` (the largest
        ``qfrc_applied`` or ``xfrc_applied`` entry of any step: 0, no force
        acts but the motors'),
        ``normalised_return`` (return / steps possible; 1 is perfect
        tracking), ``falls``, ``terminated`` (episodes ended early: a fall or
        the pose error past the limit), per-episode lists (``episode_lengths``,
        ``episode_steps``, ``episode_returns``), and with
        ``record`` the executed qpos of each episode (``executed``, each
        (steps + 1, 63)), the reference as the env tracked it
        (``tracked_references``, each (T, 63): on the floor, clipped to the
        joint ranges) and its errors per step (``step_errors``: per
        episode a dict of the keys above, each a list over steps).
    """
    from envs import TrackingEnv

    env = TrackingEnv.at_version("v1", references=references, root=root, **env)
    if hasattr(policy, "bind"):  # a model-based controller (SamplingMPC) plans in this env
        policy.bind(env)
    sums = {k: [] for _, k, _ in ERRORS}
    lengths, returns, falls, ended, executed, step_errors, tracked = [], [], 0, 0, [], [], []
    whole, reasons, applied, steps_taken = [], [], 0.0, []
    n = len(references) if episodes is None else min(episodes, len(references))
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=n, desc=progress, unit="sequence", leave=False)
    for i in range(n):
        obs, _ = env.reset(seed=i, options={"reference": i, "start": start})
        if hasattr(policy, "bind"):
            policy.reset()
        possible = env.last_frame - start
        ret, steps, qs, right = 0.0, 0, [env.data.qpos.copy()], 0.0
        while True:
            obs, r, term, trunc, info = env.step(policy(obs))
            ret += r
            steps += 1
            right += info["looks_right"]
            applied = max(
                applied,
                float(np.abs(env.data.qfrc_applied).max()),
                float(np.abs(env.data.xfrc_applied).max()),
            )
            for key, name, scale in ERRORS:
                sums[name].append(info[key] * scale)
            if record:
                qs.append(env.data.qpos.copy())
            if term or trunc:
                falls += int(info["fell"])
                ended += int(term)
                reasons.append(info["fall_reason"])
                break
        lengths.append(steps / possible)
        steps_taken.append(steps)
        whole.append(right / possible)
        returns.append(ret / possible)
        if record:
            executed.append(np.array(qs))
            tracked.append(env.reference_qpos)
            step_errors.append({name: v[-steps:] for name, v in sums.items()})
        if bar is not None:
            bar.update()
    if bar is not None:
        bar.close()
    res = {
        **{name: float(np.mean(v)) for name, v in sums.items()},
        "normalised_episode_length": float(np.mean(lengths)),
        "looks_right_of_sequence": float(np.mean(whole)),
        "normalised_return": float(np.mean(returns)),
        "falls": falls,
        "terminated": ended,
        "episodes": n,
        "termination": env.termination,
        "max_pose_error": env.max_pose_error,
        "fall": env.fall_rule.rule,
        "fall_reasons": reasons,
        "applied_force_max": applied,
        "episode_lengths": lengths,
        "episode_steps": steps_taken,
        "episode_returns": returns,
    }
    if record:
        res["executed"] = executed
        res["tracked_references"] = tracked
        res["step_errors"] = step_errors
    return res


def frozen_pose(references: list[Motion], root: str, start: int = 0, **env) -> dict:
    """The do-nothing baseline: the reference's first pose held still, scored by :func:`evaluate`'s rules.

    No physics: the pose of frame ``start`` is compared with every later
    frame as the env tracks the reference (on the floor, clipped to the joint
    ranges), and an "episode" ends where the env's rule would end it on that
    pose: ``termination="pose"``, the pose error past ``max_pose_error``;
    ``"joint"``, the mean joint error past ``max_joint_error``; and, with the
    root free, the kinematic part of the fall rule (the pelvis's height and,
    with ``fall="contact"``, the torso's tilt from the reference's). Much of a
    generated sequence is standing, so this lasts a good part of it: a
    tracker must beat it to be tracking.

    Returns
    -------
    dict
        The keys of :func:`evaluate` that a pose without physics has
        (the errors, ``looks_right``, ``normalised_episode_length``,
        ``looks_right_of_sequence``, ``falls``, ``terminated``, ``episodes``,
        ``episode_lengths``).
    """
    from envs import TrackingEnv

    env = TrackingEnv.at_version("v1", references=references, root=root, **env)
    sums = {k: [] for _, k, _ in ERRORS}
    lengths, whole, falls, ended = [], [], 0, 0
    for i in range(len(references)):
        env.reset(seed=i, options={"reference": i, "start": start})
        held = env.reference_qpos[start]
        possible = env.last_frame - start
        steps, right = 0, 0.0
        for t in range(start + 1, env.last_frame + 1):
            info = env.pose_errors(held, t)
            steps += 1
            right += info["looks_right"]
            for key, name, scale in ERRORS:
                sums[name].append(info[key] * scale)
            fell = root == "free" and bool(env.pose_fall(held, t))
            if fell or env.ends_on_error(info):
                falls += int(fell)
                ended += 1
                break
        lengths.append(steps / possible)
        whole.append(right / possible)
    return {
        **{name: float(np.mean(v)) for name, v in sums.items()},
        "normalised_episode_length": float(np.mean(lengths)),
        "looks_right_of_sequence": float(np.mean(whole)),
        "falls": falls,
        "terminated": ended,
        "episodes": len(references),
        "termination": env.termination,
        "episode_lengths": lengths,
    }


#: Figures :func:`perturbed_spread` gives the spread of (``evaluate``'s keys).
SPREAD_KEYS = ("normalised_episode_length", "looks_right_of_sequence", "body_error_global_cm", "falls")


def perturbed(policy, scale: float, seed: int):
    """``policy`` with Gaussian noise of standard deviation ``scale`` added to every action.

    A float32 export and the SB3 model it came from differ by about 1e-7 per action entry; with
    the root free that is enough to move where a fall comes, so a figure of one run is one draw.

    Parameters
    ----------
    policy : callable
        An observation to an action in [-1, 1] (not a planner that binds to its env).
    scale : float
        Standard deviation of the noise per action entry (>= 0).
    seed : int
        Seed of the noise (``numpy.random.default_rng``).
    """
    if hasattr(policy, "bind"):
        raise TypeError("perturbed takes a policy (observation -> action), not a planner bound to its env")
    if not (np.isfinite(scale) and scale >= 0):
        raise ValueError(f"scale must be a finite number >= 0, got {scale}")
    rng = np.random.default_rng(seed)

    def act(obs: np.ndarray) -> np.ndarray:
        a = np.asarray(policy(obs), dtype=np.float32)
        return np.clip(a + rng.normal(0.0, scale, a.shape).astype(np.float32), -1.0, 1.0)

    return act


def perturbed_spread(
    policy, references: list[Motion], root: str, repeats: int, scale: float = 1e-6, **env
) -> dict:
    """The figures of ``repeats`` runs of ``policy`` with its actions perturbed by ``scale``.

    Parameters
    ----------
    policy : callable
    references : list of Motion
    root : {"fixed", "free"}
    repeats : int
        Runs, each with its own noise seed (0, 1, ...).
    scale : float
        The noise's standard deviation per action entry (:func:`perturbed`).
    **env
        :func:`evaluate`'s env arguments.

    Returns
    -------
    dict
        ``scale``, ``repeats`` and, for each of :data:`SPREAD_KEYS`, ``{"runs": [...], "mean", "min",
        "max"}`` over the runs.
    """
    if int(repeats) < 1:
        raise ValueError(f"repeats must be >= 1, got {repeats}")
    runs = [evaluate(perturbed(policy, scale, k), references, root, **env) for k in range(int(repeats))]
    out: dict = {"scale": float(scale), "repeats": int(repeats)}
    for key in SPREAD_KEYS:
        v = [float(r[key]) for r in runs]
        out[key] = {"runs": v, "mean": float(np.mean(v)), "min": min(v), "max": max(v)}
    return out
