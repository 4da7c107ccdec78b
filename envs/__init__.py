"""Gymnasium environments of hhmm-gym, registered under the ``hhmm_gym/`` namespace on import.

* ``hhmm_gym/DemoStream-v0`` (:class:`DemoStreamEnv`): a humanoid streams a
  demonstrator's motion; the agent predicts the next pose.
* ``hhmm_gym/Tracking-v3`` (:class:`TrackingEnv`, whose defaults are v3's): a
  simulated humanoid with PD actuators follows a reference motion; episodes
  end on the pose error (body positions and joints) or a fall (with the root
  free, a body other than the feet on the floor, or the torso tilted 0.7 rad
  from the reference's, :mod:`envs.falls`); the motors' feedforward is on
  (they damp towards the reference's joint speed and hold against the joint
  springs) and MuJoCo's implicit-fast integrator steps it (under Euler
  steps the spine's motors chatter between their torque limits).
* The earlier versions, kept as they were (``VERSIONS`` holds what each
  sets): ``hhmm_gym/Tracking-v2``, v3 with v0's fall rule (the pelvis
  dropping) and Euler steps; ``hhmm_gym/Tracking-v1``, v2 without the
  feedforward; ``hhmm_gym/Tracking-v0``, the first version, root free,
  ending on the mean joint error, with raw references and no step limit.

Gymnasium 1.x loads no plugins on its own: ``import envs`` (or
``gym.make("envs:hhmm_gym/DemoStream-v0")``) registers the ids.
"""

import os

# Headless rendering unless the user chose a backend; must precede importing mujoco.
os.environ.setdefault("MUJOCO_GL", "egl")

import gymnasium as gym  # noqa: E402

from .demo_stream import DemoStreamEnv  # noqa: E402
from .sources import MotionSource  # noqa: E402
from .tracking import VERSIONS, TrackingEnv  # noqa: E402

__all__ = ["VERSIONS", "DemoStreamEnv", "MotionSource", "TrackingEnv", "register"]


def register() -> None:
    """Register the environment ids (idempotent)."""
    if "hhmm_gym/DemoStream-v0" not in gym.registry:
        gym.register(id="hhmm_gym/DemoStream-v0", entry_point="envs.demo_stream:DemoStreamEnv")
    for version, kwargs in VERSIONS.items():
        env_id = f"hhmm_gym/Tracking-{version}"
        if env_id not in gym.registry:
            steps = None if version == "v0" else 300  # 10 s at 30 Hz per episode from v1 on
            gym.register(
                id=env_id, entry_point="envs.tracking:TrackingEnv", kwargs=kwargs, max_episode_steps=steps
            )


register()
