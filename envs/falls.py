"""When the simulated humanoid has fallen: the fall rules of :class:`~envs.tracking.TrackingEnv`.

Two rules, chosen with ``TrackingEnv(fall=...)``:

* ``"height"`` (Tracking-v0 to v2): the pelvis is below half the reference's pelvis height.
* ``"contact"`` (Tracking-v3), as DeepMimic and dm_control's reference-pose tracking end an
  episode: the height rule, or a body other than the feet and toes touches the floor, or the torso
  (the thorax) is tilted more than ``max_torso_tilt`` (rad) from the reference's torso. The height
  rule alone let a humanoid folded 46 degrees at the waist go on, its pelvis still high.

The torso's tilt is the angle between the thorax's up axis (its y axis, vertical in the standing
pose) and the reference's at the same frame, so a bow in the reference is no fall, and a turn of
the torso about its own axis is no tilt.
"""

from __future__ import annotations

import math

import mujoco
import numpy as np

from hhmm_gym.validation import check_choice

FALL_RULES = ("height", "contact")
# bodies whose contact with the floor is standing, not falling
FEET = ("lfoot", "ltoes", "rfoot", "rtoes")
TORSO = "thorax"
DEFAULT_MAX_TORSO_TILT = 0.7  # rad, 40 degrees


class FallRule:
    """The fall test for one model.

    Parameters
    ----------
    model : mujoco.MjModel
        dm_control's CMU humanoid (bodies named as in its XML, a geom named ``floor``).
    rule : str
        ``"height"`` or ``"contact"`` (module docstring).
    max_torso_tilt : float
        Rad, in (0, pi]: the torso's tilt from the reference's that is a fall (``"contact"``).
    """

    def __init__(self, model: mujoco.MjModel, rule: str = "height", max_torso_tilt: float = 0.7) -> None:
        check_choice(rule, "fall", FALL_RULES)
        if isinstance(max_torso_tilt, bool) or not isinstance(max_torso_tilt, (int, float, np.number)):
            raise TypeError(f"max_torso_tilt must be a number, got {type(max_torso_tilt).__name__}")
        if not (math.isfinite(max_torso_tilt) and 0.0 < max_torso_tilt <= math.pi):
            raise ValueError(f"max_torso_tilt must be an angle in (0, pi] rad, got {max_torso_tilt}")
        self.rule, self.max_torso_tilt = rule, float(max_torso_tilt)
        self.floor = model.geom("floor").id
        feet = {model.body(n).id for n in FEET}
        # per geom: may it touch the floor without a fall
        self._allowed = np.array([model.geom_bodyid[g] in feet for g in range(model.ngeom)])
        self.torso = model.body(TORSO).id

    def torso_up(self, data: mujoco.MjData) -> np.ndarray:
        """The thorax's up axis in the world frame after ``mj_kinematics``, shape (3,)."""
        return data.xmat[self.torso].reshape(3, 3)[:, 1].copy()

    def torso_tilt(self, data: mujoco.MjData, ref_up: np.ndarray) -> float:
        """Angle (rad) between the torso's up axis and the reference's ``ref_up`` (shape (3,))."""
        c = float(np.dot(self.torso_up(data), ref_up))
        return math.acos(min(1.0, max(-1.0, c)))

    def floor_contact(self, data: mujoco.MjData) -> str | None:
        """The name of a body other than the feet touching the floor, or None (after a step)."""
        n = data.ncon
        if n == 0:
            return None
        geoms = data.contact.geom[:n]
        for g1, g2 in geoms:
            other = g2 if g1 == self.floor else g1 if g2 == self.floor else None
            if other is not None and not self._allowed[other]:
                return mujoco.mj_id2name(data.model, mujoco.mjtObj.mjOBJ_BODY, data.model.geom_bodyid[other])
        return None

    def check(
        self, data: mujoco.MjData, ref_height: float, ref_up: np.ndarray, contacts: bool = True
    ) -> tuple[str, float]:
        """Whether the humanoid in ``data`` has fallen, and the torso's tilt.

        Parameters
        ----------
        data : mujoco.MjData
            After the physics step (positions and contacts current).
        ref_height : float
            The reference's pelvis height at this frame (m).
        ref_up : ndarray, shape (3,)
            The reference's torso up axis at this frame.
        contacts : bool
            Read the contacts (False for a pose set by hand, whose contacts were not computed).

        Returns
        -------
        reason : str
            ``""`` (no fall), ``"height"``, ``"torso"`` or ``"contact:<body>"``.
        tilt : float
            The torso's tilt from the reference's (rad).
        """
        tilt = self.torso_tilt(data, ref_up)
        if data.qpos[2] < 0.5 * ref_height:
            return "height", tilt
        if self.rule == "contact":
            if tilt > self.max_torso_tilt:
                return "torso", tilt
            body = self.floor_contact(data) if contacts else None
            if body is not None:
                return f"contact:{body}", tilt
        return "", tilt
