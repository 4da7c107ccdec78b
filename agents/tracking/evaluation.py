"""Running a policy on Tracking-v0 over references: the tracking figures of ``hhmm-gym evaluate``."""

from __future__ import annotations

import numpy as np

from hhmm_gym.motion import Motion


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
    """Run a policy from the first frame of each reference; its tracking figures.

    ``balance``, ``kp_scale``, ``action_filter``: the env settings the policy
    was trained with (:func:`~agents.tracking.config.env_settings` reads them from a policy's metadata).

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
        possible = env.last_frame - start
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
