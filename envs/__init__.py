"""Gymnasium environments of hhmm-gym, registered under the ``hhmm_gym/`` namespace on import.

* ``hhmm_gym/DemoStream-v0`` (:class:`DemoStreamEnv`): a humanoid streams a
  demonstrator's motion; the agent predicts the next pose.
* ``hhmm_gym/Tracking-v0`` (:class:`TrackingEnv`): a simulated humanoid with
  PD actuators follows a reference motion.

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
    for name, entry in (
        ("DemoStream-v0", "envs.demo_stream:DemoStreamEnv"),
        ("Tracking-v0", "envs.tracking:TrackingEnv"),
    ):
        env_id = f"hhmm_gym/{name}"
        if env_id not in gym.registry:
            gym.register(id=env_id, entry_point=entry)


register()
