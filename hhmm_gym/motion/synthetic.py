"""A procedural demonstrator on the CMU humanoid, with exact ground truth.

Above the usual 400 lines: the key poses, the balancing poser and the scripts share the poser's
state and constants.

Real users start here before they have mocap. Each primitive moves the body
from one key pose to another with minimum-jerk timing
(``s(u) = 10u^3 - 15u^4 + 6u^5``); primitives come in go/return pairs
(arm raise / arm lower, ...), and idle spans hold the neutral stance with a
slight sway. Human variability comes from a seeded ``numpy.random.Generator``:
duration (+/-20%), amplitude (+/-10%), posture offsets that change between
repetitions (upper body only), and sensor noise. The feet stay planted:
after posing the joints, the root is moved so that the feet (on average;
the standing left foot during knee raises) stay where they were in the
neutral stance.

The demonstrator balances like a person: in every frame the legs lean over
the planted, flat feet (hips and ankles turn by the same angle, the ankle
strategy) so that the centre of mass is just in front of the ankles
(:data:`BALANCE_AHEAD`), inside the support polygon
(:func:`~hhmm_gym.motion.humanoid.support_margin`). The bow and the squat
lean the upper body forward at the hips (a pelvis pitch, not a bent spine)
and the squat reaches the arms out, as people do, because the ankles alone
cannot bring a squat's hips over the feet. A physics controller tracking the
motion then does not have to fight the reference to stay up. The poses are
also kept within what the model's motors can hold: its spine motors give
40 N m, which holds the trunk leant forward by only about 0.3 rad, so the
bow leans 0.5 rad (the trunk of a tracking humanoid sags a little in it) and
the squat is a half squat (thighs 1 rad forward, the pelvis 19 cm lower).
Sideways balance is left as posed: standing on one foot (the knee raise)
the centre of mass stays between the feet, because the model's ankles
cannot roll, so the standing leg cannot lean sideways with its foot flat.

Two scripts: :func:`paper_protocol` (Section IV of Kulić et al.) and
:func:`markov_script` (primitives drawn from a given Markov chain).
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from .humanoid import (
    NQ,
    ROOT_OFFSET_QUAT,
    body_id,
    hinge_index,
    hinge_names,
    hinge_ranges,
    model,
    sole_height,
)
from .motion import Motion

# Joint offsets (rad) from the zero pose of the model that give a relaxed
# upright stance: arms down by the sides, feet under the hips and flat on
# the floor (at zero ankle angle the model's feet point down, heels 3.6 cm
# up: a stance on the toes that no physical humanoid can hold).
NEUTRAL = {
    "rhumerusrz": -1.3, "lhumerusrz": 1.3, "rradiusrx": 0.2, "lradiusrx": 0.2,
    "rfemurrz": 0.3, "lfemurrz": -0.3, "rfootrx": -0.19, "lfootrx": -0.19,
}  # fmt: skip
# Not a joint: the pitch of the pelvis (rad, forward), by which a key pose leans at the hips.
PELVIS_PITCH = "pelvis_pitch"
# Key poses, as changes from NEUTRAL.
KEY_POSES = {
    "neutral": {},
    "arms_forward": {"rhumerusrx": 1.5, "lhumerusrx": 1.5, "rradiusrx": -0.15, "lradiusrx": -0.15},
    "bowed": {"pelvis_pitch": 0.5, "lowerneckrx": 0.2},
    "squat": {"rfemurrx": -1.0, "lfemurrx": -1.0, "rtibiarx": 1.4, "ltibiarx": 1.4,
              "rfootrx": -0.4, "lfootrx": -0.4, "rhumerusrx": 1.5, "lhumerusrx": 1.5,
              "rradiusrx": -0.15, "lradiusrx": -0.15, "pelvis_pitch": 0.3},
    "arms_side": {"rhumerusrz": 1.2, "lhumerusrz": -1.2},
    "knee_up": {"rfemurrx": -1.4, "rtibiarx": 1.6, "rfootrx": 0.3},
    "twisted_left": {"lowerbackry": 0.35, "upperbackry": 0.25, "thoraxry": 0.2},
}  # fmt: skip


@dataclass(frozen=True)
class PrimitiveSpec:
    """One motion primitive of the synthetic demonstrator."""

    name: str
    description: str
    start: str
    end: str
    duration: float  # seconds, before variability


# Each movement goes out of neutral to a key pose and back, as two primitives of the same length:
# (key pose, (name, description) going out, (name, description) coming back, seconds each way).
_MOVEMENTS = [
    ("arms_forward", ("AR", "arms raise (forward, to shoulder height)"), ("AL", "arms lower"), 1.2),
    ("bowed", ("BL", "bow down"), ("BR", "bow raise"), 1.4),
    ("squat", ("SL", "squat lower"), ("SR", "squat raise"), 1.5),
    ("arms_side", ("SAR", "side arm raise"), ("SAL", "side arm lower"), 1.2),
    ("knee_up", ("KR", "right knee raise"), ("KL", "right knee lower"), 1.0),
    ("twisted_left", ("TL", "twist to the left"), ("TR", "twist back to the front"), 1.1),
]
PRIMITIVES: dict[str, PrimitiveSpec] = {
    spec.name: spec
    for pose, out, back, seconds in _MOVEMENTS
    for spec in (
        PrimitiveSpec(*out, "neutral", pose, seconds),
        PrimitiveSpec(*back, pose, "neutral", seconds),
    )
}
IDLE = "idle"
LABEL_NAMES = [*PRIMITIVES, IDLE]


def _pose_vector(name: str, amplitude: float = 1.0) -> np.ndarray:
    """Posture (57,) of a key pose, its change from neutral scaled by amplitude.

    The 56 hinge angles, then the pelvis pitch (:data:`PELVIS_PITCH`, rad,
    forward positive), with the hip pitches given relative to an upright
    pelvis (see :meth:`_Poser.qpos`).
    """
    if name not in KEY_POSES:
        raise ValueError(f"unknown key pose {name!r}; known: {', '.join(KEY_POSES)}")
    h = np.zeros(57)
    for joint, v in NEUTRAL.items():
        h[hinge_index(joint)] = v
    for joint, v in KEY_POSES[name].items():
        h[56 if joint == PELVIS_PITCH else hinge_index(joint)] += amplitude * v
    return h


def _min_jerk(n: int) -> np.ndarray:
    u = (np.arange(1, n + 1)) / n
    return 10 * u**3 - 15 * u**4 + 6 * u**5


# How far (m) in front of the ankles the demonstrator keeps its centre of mass. A person stands
# with it a few cm ahead of the ankles; the CMU humanoid's ankle motors give 20 N m each, so the
# further ahead, the more of that a tracking controller spends just holding the pose still.
BALANCE_AHEAD = 0.01


class _Poser:
    """Turns hinge angles into full qpos with the supporting foot planted."""

    def __init__(self) -> None:
        self.m = model()
        self.d = mujoco.MjData(self.m)
        self.feet = [body_id("lfoot"), body_id("rfoot")]
        self.ranges = hinge_ranges()
        # Leaning the legs by a over the feet: hips +a, ankles -a (parallel axes, so the feet stay flat).
        self.hips = [hinge_index("lfemurrx"), hinge_index("rfemurrx")]
        self.ankles = [hinge_index("lfootrx"), hinge_index("rfootrx")]
        neutral = _pose_vector("neutral")
        feet = self._fk(neutral, np.zeros(3))
        # World positions of both feet in the neutral stance, soles on the floor.
        q = np.concatenate([np.zeros(3), ROOT_OFFSET_QUAT, self._hinges(neutral)])
        self.anchor = feet - np.array([0.0, 0.0, sole_height(q)])
        # Where the CoM goes along the facing direction (-y in the world): BALANCE_AHEAD in front of
        # the ankles, 3-4 cm inside the heels, so the ankles hold the body with little torque.
        self.d.qpos[:] = self.qpos(neutral)
        mujoco.mj_kinematics(self.m, self.d)
        self.target = float(-self.d.xpos[self.feet, 1].mean()) + BALANCE_AHEAD

    def _com_ahead(self, posture: np.ndarray, a: float, support: str) -> tuple[np.ndarray, float]:
        """qpos with the legs leant by ``a`` and how far (m) its CoM lies ahead of :attr:`target`."""
        h = posture.copy()
        h[self.hips] += a
        h[self.ankles] -= a
        q = self.qpos(h, support)
        self.d.qpos[:] = q
        mujoco.mj_kinematics(self.m, self.d)
        mujoco.mj_comPos(self.m, self.d)
        return q, float(-self.d.subtree_com[1, 1]) - self.target

    def balanced(
        self, posture: np.ndarray, support: str = "both", lean: float = 0.0
    ) -> tuple[np.ndarray, float]:
        """Lean the legs over the planted feet so the CoM is :data:`BALANCE_AHEAD` in front of the ankles.

        The ankle strategy of human balance: hips and ankles turn by the same
        angle ``a`` in opposite directions (their axes are parallel), which
        tilts the legs about the flat feet and carries the body above them
        forward or back (the pelvis keeps its orientation). ``a``
        is found by the secant method (a few forward-kinematics calls per
        frame, warm-started from the previous frame's) and kept within the
        joint limits; the sideways balance is left as posed.

        Parameters
        ----------
        posture : ndarray, shape (57,)
            Hinge angles and pelvis pitch, as :func:`_pose_vector` gives.
        support : {"both", "left"}
        lean : float
            Starting guess for ``a`` (rad).

        Returns
        -------
        qpos : ndarray, shape (63,)
        lean : float
            The ``a`` used.
        """
        # the hips and ankles as posed, before any clipping, so that the lean never pushes one of
        # them into its limit (then the other would turn alone and tilt the feet)
        hinges = self._hinges(posture, clip=False)
        lo = max(float(np.max(self.ranges[self.hips, 0] - hinges[self.hips])),
                 float(np.max(hinges[self.ankles] - self.ranges[self.ankles, 1])))  # fmt: skip
        hi = min(float(np.min(self.ranges[self.hips, 1] - hinges[self.hips])),
                 float(np.min(hinges[self.ankles] - self.ranges[self.ankles, 0])))  # fmt: skip
        if lo > hi:  # posed outside the limits already: no room to lean
            lo = hi = 0.0
        a0 = float(np.clip(lean, lo, hi))
        q0, f0 = self._com_ahead(posture, a0, support)
        a1 = float(np.clip(a0 + (0.02 if a0 + 0.02 <= hi else -0.02), lo, hi))
        if a1 == a0:
            return q0, a0
        q1, f1 = self._com_ahead(posture, a1, support)
        for _ in range(4):
            if abs(f1) < 1e-3 or f1 == f0:
                break
            a0, f0, a1 = a1, f1, float(np.clip(a1 - f1 * (a1 - a0) / (f1 - f0), lo, hi))
            if a1 == a0:
                break
            q1, f1 = self._com_ahead(posture, a1, support)
        return q1, a1

    def _hinges(self, posture: np.ndarray, clip: bool = True) -> np.ndarray:
        """The 56 hinge angles of a posture: hips turned back by the pelvis pitch, within the limits."""
        h = np.array(posture[:56], dtype=float)
        h[self.hips] -= posture[56]
        return np.clip(h, self.ranges[:, 0], self.ranges[:, 1]) if clip else h

    def _root_quat(self, posture: np.ndarray) -> np.ndarray:
        q = np.empty(4)
        half = 0.5 * float(posture[56])
        mujoco.mju_mulQuat(q, np.array([np.cos(half), np.sin(half), 0.0, 0.0]), ROOT_OFFSET_QUAT)
        return q

    def _fk(self, posture: np.ndarray, root: np.ndarray) -> np.ndarray:
        self.d.qpos[:3] = root
        self.d.qpos[3:7] = self._root_quat(posture)
        self.d.qpos[7:] = self._hinges(posture)
        mujoco.mj_kinematics(self.m, self.d)
        return self.d.xpos[self.feet].copy()

    def qpos(self, posture: np.ndarray, support: str = "both") -> np.ndarray:
        """Full qpos with the supporting foot (or both feet, on average) where they stood.

        ``posture`` (57,): hinge angles and pelvis pitch. The pelvis pitches
        forward about the world's left-right axis and the hip pitches turn
        back by as much, so a pelvis pitch leans the upper body at the hips
        and leaves the legs nearly as they were (the hip pitch axes are
        within 0.04 rad of that axis).
        """
        feet = self._fk(posture, np.zeros(3))
        if support == "left":
            root = self.anchor[0] - feet[0]
        else:
            root = self.anchor.mean(0) - feet.mean(0)
            root[2] = self.anchor[:, 2].min() - feet[:, 2].min()
        q = np.empty(NQ)
        q[:3] = root
        q[3:7] = self._root_quat(posture)
        q[7:] = self._hinges(posture)
        return q


# 1 for joints above the pelvis, 0 for the legs (whose offsets would move the feet).
# (The pelvis pitch, last, does not vary either.)
_UPPER_BODY = np.array(
    [0.0 if n[1:].startswith(("femur", "tibia", "foot", "toes")) else 1.0 for n in hinge_names()] + [0.0]
)


def generate(
    sequence: list[str],
    rng: np.random.Generator,
    rate: float = 30.0,
    idle_duration: tuple[float, float] = (1.0, 2.0),
    noise: float = 0.005,
    source: str = "synthetic",
) -> Motion:
    """Perform a sequence of primitives (and ``"idle"`` spans).

    Parameters
    ----------
    sequence : list of str
        Primitive names from :data:`PRIMITIVES` or ``"idle"``. Each
        primitive must start in the pose the previous one ended in.
    rng : numpy.random.Generator
    rate : float
        Frames per second.
    idle_duration : (float, float)
        Range of an idle span's duration in seconds.
    noise : float
        Standard deviation of the sensor noise on every hinge angle (rad).

    Returns
    -------
    Motion
        With per-frame labels (index into :data:`LABEL_NAMES`) and the
        start frame of every primitive and idle span as boundaries.
    """
    poser = _Poser()
    pose_name = "neutral"
    current = _pose_vector("neutral")
    frames: list[np.ndarray] = []
    labels: list[int] = []
    bounds: list[int] = []
    supports: list[str] = []
    for i, name in enumerate(sequence):
        if name == IDLE:
            if pose_name != "neutral":
                raise ValueError(f"sequence[{i}]: idle must start from the neutral stance, not {pose_name!r}")
            n = max(2, int(round(rng.uniform(*idle_duration) * rate)))
            t = np.arange(n) / rate
            sway = np.zeros((n, 57))
            for joint, amp in (("lowerbackrx", 0.015), ("lowerbackrz", 0.01), ("headrx", 0.02)):
                f, ph = rng.uniform(0.2, 0.5), rng.uniform(0, 2 * np.pi)
                sway[:, hinge_index(joint)] = amp * np.sin(2 * np.pi * f * t + ph) - amp * np.sin(ph)
            seg = current + sway
        else:
            if name not in PRIMITIVES:
                raise ValueError(
                    f"sequence[{i}]: unknown primitive {name!r}; known: {', '.join(LABEL_NAMES)}"
                )
            spec = PRIMITIVES[name]
            if spec.start != pose_name:
                raise ValueError(
                    f"sequence[{i}]: {name} ({spec.description}) starts from {spec.start!r} but the "
                    f"previous primitive ended in {pose_name!r}"
                )
            n = max(4, int(round(spec.duration * rng.uniform(0.8, 1.2) * rate)))
            amp = rng.uniform(0.9, 1.1)
            # posture varies; stance (and the pelvis pitch, last) does not
            offsets = np.append(rng.normal(0.0, 0.02, 56), 0.0) * _UPPER_BODY
            target = _pose_vector(spec.end, amp) + offsets
            seg = current + _min_jerk(n)[:, None] * (target - current)
            pose_name = spec.end
        bounds.append(len(frames))
        knee = name != IDLE and "knee_up" in (PRIMITIVES[name].start, PRIMITIVES[name].end)
        supports.extend(["left" if knee else "both"] * len(seg))
        frames.extend(seg)
        labels.extend([LABEL_NAMES.index(name)] * len(seg))
        current = seg[-1]
    if not frames:
        raise ValueError("the sequence is empty: give at least one primitive or idle span")
    qpos = np.empty((len(frames), NQ))
    lean = 0.0
    for t, (h, sup) in enumerate(zip(frames, supports, strict=True)):
        qpos[t], lean = poser.balanced(h, sup, lean)
    # Sensor noise: what a motion-capture pipeline measures, not what the body does.
    qpos[:, 7:] += rng.normal(0.0, noise, (len(qpos), 56))
    lo, hi = poser.ranges.T
    qpos[:, 7:] = np.clip(qpos[:, 7:], lo, hi)
    return Motion(qpos, rate, source, np.array(labels), list(LABEL_NAMES), np.array(bounds))


def paper_protocol_sequence() -> list[str]:
    """The demonstration of Kulić et al., Section IV, as primitive names.

    Arm raise/lower 8 times; bow 7 times then 3 more (10 in a row); a pause;
    arm raise/lower 4 times; squat lower/raise 14 times (6-8 to learn the
    primitives, then the 13-primitive recognised sequence of the paper).
    """
    return (
        [IDLE]
        + ["AR", "AL"] * 8
        + ["BL", "BR"] * 7
        + ["BL", "BR"] * 3
        + [IDLE]
        + ["AR", "AL"] * 4
        + ["SL", "SR"] * 14
        + [IDLE]
    )


def paper_protocol(seed: int | np.random.Generator = 0, rate: float = 30.0) -> Motion:
    """The paper's protocol performed by the synthetic demonstrator (~2.5 min)."""
    rng = np.random.default_rng(seed)
    return generate(paper_protocol_sequence(), rng, rate=rate, source="synthetic:paper")


def default_markov_chain() -> tuple[np.ndarray, list[str]]:
    """A ground-truth Markov chain over all 12 primitives and idle.

    Every "go" primitive is followed by its return; after a return the
    demonstrator repeats the same exercise with probability 0.6, switches
    to another with 0.3 (spread evenly) and rests (idle) with 0.1; after
    idle any exercise starts with equal probability.

    Returns
    -------
    transmat : ndarray, shape (13, 13)
    names : list of str
        :data:`LABEL_NAMES` order.
    """
    names = list(LABEL_NAMES)
    n = len(names)
    P = np.zeros((n, n))
    goes = [p for p in PRIMITIVES.values() if p.start == "neutral"]
    for g in goes:
        ret = next(r for r in PRIMITIVES.values() if r.start == g.end and r.end == "neutral")
        P[names.index(g.name), names.index(ret.name)] = 1.0
        row = names.index(ret.name)
        for other in goes:
            P[row, names.index(other.name)] = 0.6 if other is g else 0.3 / (len(goes) - 1)
        P[row, names.index(IDLE)] = 0.1
    for g in goes:
        P[names.index(IDLE), names.index(g.name)] = 1.0 / len(goes)
    return P, names


def markov_sequence(
    transmat: np.ndarray, names: list[str], n_primitives: int, rng: np.random.Generator, start: str = IDLE
) -> list[str]:
    """Draw ``n_primitives`` primitive names from a Markov chain.

    Raises
    ------
    ValueError
        If the matrix is not square stochastic over ``names``, a name is
        unknown, or the chain allows a transition between primitives whose
        poses do not meet (e.g. AR straight after AR).
    """
    P = np.asarray(transmat, dtype=float)
    if P.shape != (len(names), len(names)):
        raise ValueError(f"transmat has shape {P.shape}, expected ({len(names)}, {len(names)}) for the names")
    if np.any(P < 0) or not np.allclose(P.sum(1), 1.0):
        raise ValueError("transmat must be non-negative with rows summing to 1")
    for nm in names:
        if nm != IDLE and nm not in PRIMITIVES:
            raise ValueError(f"unknown primitive {nm!r}; known: {', '.join(LABEL_NAMES)}")

    def ends(nm: str) -> str:
        return "neutral" if nm == IDLE else PRIMITIVES[nm].end

    def starts(nm: str) -> str:
        return "neutral" if nm == IDLE else PRIMITIVES[nm].start

    for i, a in enumerate(names):
        for j, b in enumerate(names):
            if P[i, j] > 0 and ends(a) != starts(b):
                raise ValueError(
                    f"the chain allows {a} -> {b}, but {a} ends in {ends(a)!r} and {b} starts from "
                    f"{starts(b)!r}"
                )
    if start not in names:
        raise ValueError(f"start {start!r} is not one of the chain's names")
    seq, state = [], names.index(start)
    for _ in range(int(n_primitives)):
        state = int(rng.choice(len(names), p=P[state]))
        seq.append(names[state])
    return seq


def markov_script(
    n_primitives: int = 200,
    seed: int | np.random.Generator = 0,
    transmat: np.ndarray | None = None,
    names: list[str] | None = None,
    rate: float = 30.0,
) -> Motion:
    """A demonstration whose primitive order follows a Markov chain.

    Parameters
    ----------
    n_primitives : int
    seed : int or Generator
    transmat, names : optional
        The chain; :func:`default_markov_chain` when absent.
    rate : float

    Returns
    -------
    Motion
        Starting from an idle span, then the drawn primitives.
    """
    rng = np.random.default_rng(seed)
    if transmat is None:
        transmat, names = default_markov_chain()
    if names is None:
        raise ValueError("give the names of the chain's states with transmat")
    seq = [IDLE] + markov_sequence(transmat, names, n_primitives, rng, start=IDLE)
    # The chain may end mid-pair: finish the last exercise so the pose returns to neutral.
    last = seq[-1]
    if last != IDLE and PRIMITIVES[last].end != "neutral":
        seq.append(next(p.name for p in PRIMITIVES.values() if p.start == PRIMITIVES[last].end))
    return generate(seq, rng, rate=rate, source="synthetic:markov")
