"""Gymnasium environments of hhmm-gym, registered under the ``hhmm_gym/`` namespace on import.

* ``hhmm_gym/DemoStream-v0`` (:class:`DemoStreamEnv`): a humanoid streams a
  demonstrator's motion; the agent predicts the next pose.
* ``hhmm_gym/Tracking-v1`` (:class:`TrackingEnv`): a simulated humanoid with
  PD actuators follows a reference motion; episodes end on the pose error
  (body positions and joints). ``hhmm_gym/Tracking-v2``: v1 with the
  motors' feedforward on (``feedforward=True``: they damp towards the
  reference's joint speed and hold against the joint springs).
  ``hhmm_gym/Tracking-v3``: v2 with the fall rule of :mod:`envs.falls`
  (``fall="contact"``: with the root free, a body other than the feet on
  the floor, or the torso tilted 0.7 rad from the reference's, is a fall) and
  MuJoCo's implicit-fast integrator (under v2's Euler steps the spine's motors
  chatter between their torque limits).
  ``hhmm_gym/Tracking-v0``: the first version, ending on the mean joint
  error alone.

Gymnasium 1.x loads no plugins on its own: ``import envs`` (or
``gym.make("envs:hhmm_gym/DemoStream-v0")``) registers the ids.
"""

import os

# Headless rendering unless the user chose a backend; must precede importing mujoco.
os.environ.setdefault("MUJOCO_GL", "egl")

import gymnasium as gym  # noqa: E402

from .demo_stream import DemoStreamEnv  # noqa: E402
from .tracking import TrackingEnv  # noqa: E402

__all__ = ["DemoStreamEnv", "TrackingEnv", "register"]


def register() -> None:
    """Register the environment ids (idempotent)."""
    for name, entry, kwargs in (
        ("DemoStream-v0", "envs.demo_stream:DemoStreamEnv", {}),
        ("Tracking-v0", "envs.tracking:TrackingEnv", {}),
        (
            "Tracking-v1",
            "envs.tracking:TrackingEnv",
            {"root": "fixed", "termination": "pose", "reachable": True},
        ),
        (
            "Tracking-v2",
            "envs.tracking:TrackingEnv",
            {"root": "fixed", "termination": "pose", "reachable": True, "feedforward": True},
        ),
        (
            "Tracking-v3",
            "envs.tracking:TrackingEnv",
            {
                "root": "fixed",
                "termination": "pose",
                "reachable": True,
                "feedforward": True,
                "fall": "contact",
                "integrator": "implicitfast",
            },
        ),
    ):
        env_id = f"hhmm_gym/{name}"
        if env_id not in gym.registry:
            limited = ("Tracking-v1", "Tracking-v2", "Tracking-v3")
            steps = 300 if name in limited else None  # 10 s at 30 Hz per episode
            gym.register(id=env_id, entry_point=entry, kwargs=kwargs, max_episode_steps=steps)


register()
