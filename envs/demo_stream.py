"""``hhmm_gym/DemoStream-v0``: a MuJoCo humanoid that streams a demonstrator's motion."""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import mujoco
import numpy as np
from gymnasium import spaces

from hhmm_gym.motion import Motion, feature_names, pose_features
from hhmm_gym.motion.c3d import load_c3d
from hhmm_gym.motion.humanoid import model as humanoid_model
from hhmm_gym.motion.ik import MarkerIK
from hhmm_gym.motion.markers import Markers, marker_names, markers_from_motion
from hhmm_gym.validation import check_choice

from .sources import MotionSource, check_options, load_source


class DemoStreamEnv(gym.Env):
    """Watch a demonstrator and predict what they do next.

    The CMU humanoid of dm_control (56 hinges) plays a motion back
    kinematically, one frame per step, at the learner's rate. The agent sees
    the pose features of the current frame and predicts the pose features
    ``horizon`` frames ahead; the reward is the negative mean squared error
    of that prediction. Copying the current frame is the baseline every
    agent should beat (its reward is in ``info``).

    ## Observation space

    ``Box(-inf, inf, (59,), float64)``: the pose features of the current
    frame (``hhmm_gym.motion.feature_names()``), heading-free:

    | index | feature | unit |
    | --- | --- | --- |
    | 0-55 | hinge angles, in the model's joint order (``lfemurrz`` ... ``rthumbrx``) | rad |
    | 56 | ``root_height`` | m |
    | 57 | ``root_roll`` | rad |
    | 58 | ``root_pitch`` | rad |

    Float64 because the learner models these numbers; labels never enter it.

    With ``observation="markers"`` instead: ``Dict(positions=Box(-inf, inf,
    (123,), float64), visible=MultiBinary(41))``: x, y, z of each marker of
    the virtual set in turn (``hhmm_gym.motion.markers.marker_names()``),
    metres, world frame; a marker not seen this frame has ``visible`` 0 and
    position 0. (Flat, as SB3's ``MultiInputPolicy`` expects.) The
    markers are computed from the motion, with the faults the ``marker_*``
    arguments ask for, or read from a C3D file (``source="c3d"``). A
    learner turns them into pose features with
    ``hhmm_gym.motion.ik.MarkerIK.features``.

    ## Action space

    ``Box(-10, 10, (59,), float64)``: the predicted pose features of frame
    ``t + horizon``, in the observation's layout.

    ## Reward

    ``-mean((action - features[t + horizon]) ** 2)`` (rad^2, m^2 for the height).

    ## Starting state

    Frame 0 of the motion (``options={"start": k}`` starts at frame k).

    ## Episode end

    The motion runs out: ``truncated`` once no frame ``horizon`` ahead of the
    next observation exists. Never ``terminated``: the end of a recording is
    not a failure of the agent and not a terminal state of the behaviour,
    so value bootstrapping (SB3 bootstraps on truncation) is right.

    ## Info

    ``frame``, ``time`` (s), and where the source has them ``label`` (the
    true primitive or exercise of the current frame, a name) and
    ``boundary`` (a true primitive boundary falls on it); after a step also
    ``copy_reward``: the reward of predicting the current frame. With a
    ``monitor`` (:class:`hhmm_gym.monitor.ActivityMonitor`), every step feeds
    it the new observation, and ``info["monitor"]`` lists the reports of the
    segments that step let out (usually none; at the episode's end, the rest):
    dicts with ``start``, ``end``, ``primitive``, ``score``, ``flags``, ``z``.

    ## Arguments

    | Parameter | Type | Default | Description |
    | --- | --- | --- | --- |
    | ``source`` | str | ``"synthetic"`` | ``synthetic``, ``amc``, ``motion``, ``c3d``, ``markers`` (below) |
    | ``script`` | str | ``"paper"`` | synthetic demonstrator: the paper's protocol or ``"markov"`` |
    | ``seed`` | int | ``0`` | seed of the synthetic demonstrator |
    | ``n_primitives`` | int | ``100`` | length of a Markov script |
    | ``files`` | list of str | ``None`` | AMC files (labels: ``labels/NAME.txt``), or one C3D file |
    | ``motion`` | Motion | ``None`` | the motion for ``source="motion"`` |
    | ``rate`` | float | ``30.0`` | frames per second (other motions are resampled) |
    | ``horizon`` | int | ``1`` | how many frames ahead the action predicts |
    | ``render_mode`` | str | ``None`` | ``"rgb_array"`` to render |
    | ``width``, ``height`` | int | ``320`` | rendered image size |
    | ``bad_frames`` | str | ``"error"`` | implausible AMC frames refused, or dropped with ``"skip"`` |
    | ``monitor`` | ActivityMonitor | ``None`` | scores the stream against a trained learner (``info``) |
    | ``observation`` | str | ``"features"`` | ``"features"`` or ``"markers"`` |
    | ``markers`` | Markers | ``None`` | the marker stream for ``source="markers"`` |
    | ``marker_noise`` | float | ``0.0`` | sensor noise on the computed markers, mm per coordinate |
    | ``marker_dropout`` | float | ``0.0`` | fraction of marker-frames missing, in spans |
    | ``marker_swaps`` | int | ``0`` | label swaps between nearby markers |
    | ``marker_seed`` | int or None | ``0`` | seed of the marker faults (None: new at each ``reset``) |

    ``source``, ``script``, ``seed``, ``n_primitives``, ``files``, ``motion`` and ``bad_frames``
    make one :class:`~envs.sources.MotionSource` (``env.source``, as ``TrackingEnv`` reads the same
    arguments); a ``MotionSource`` may come as ``source`` in their place.

    With ``source="c3d"`` or ``"markers"`` the true motion is unknown: the
    env solves the whole stream once with the online IK, and that solution
    is the motion the reward and ``render`` use.

    ``reset(options={"motion": m})`` swaps the motion; ``options={"start": k}`` starts at frame k.

    ## Version history

    * v0: first version; the ``monitor`` argument added later (it changes nothing without one), and
      later still ``observation="markers"``, the ``"c3d"`` and ``"markers"`` sources and the
      ``marker_*`` arguments (the default observation is unchanged).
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
        rate: float = 30.0,
        horizon: int = 1,
        render_mode: str | None = None,
        width: int = 320,
        height: int = 320,
        bad_frames: str = "error",
        monitor=None,
        observation: str = "features",
        markers: Markers | None = None,
        marker_noise: float = 0.0,
        marker_dropout: float = 0.0,
        marker_swaps: int = 0,
        marker_seed: int | None = 0,
    ) -> None:
        if int(horizon) < 1:
            raise ValueError(f"horizon must be >= 1, got {horizon}")
        if not (np.isfinite(rate) and rate > 0):
            raise ValueError(f"rate must be a finite number > 0, got {rate}")
        check_choice(render_mode, "render_mode", (None, "rgb_array"))
        self.rate, self.horizon = float(rate), int(horizon)
        self.metadata = {**self.metadata, "render_fps": self.rate}
        self.render_mode = render_mode
        self._size = (width, height)
        self._renderer = None
        check_choice(observation, "observation", ("features", "markers"))
        self.observation = observation
        self.marker_noise = float(marker_noise)  # what the online IK's smoothness prior must expect
        self._faults = {
            "noise_mm": float(marker_noise),
            "dropout": float(marker_dropout),
            "swaps": int(marker_swaps),
            "seed": 0 if marker_seed is None else int(marker_seed),
        }
        # faults fixed per instance (a recorded capture), or new each episode, seeded by reset(seed=...)
        self._faults_per_episode = marker_seed is None
        self.feature_names = feature_names()
        n = len(self.feature_names)
        if observation == "markers":
            k = len(marker_names())
            self.observation_space = spaces.Dict(
                {
                    "positions": spaces.Box(-np.inf, np.inf, (3 * k,), np.float64),
                    "visible": spaces.MultiBinary(k),
                }
            )
        else:
            self.observation_space = spaces.Box(-np.inf, np.inf, (n,), np.float64)
        self.action_space = spaces.Box(-10.0, 10.0, (n,), np.float64)
        self.model = humanoid_model()
        self.data = mujoco.MjData(self.model)
        if source in ("c3d", "markers"):
            stream = self._read_markers(source, files, markers).resample(self.rate)
            solved, _ = MarkerIK(stream.names).solve_stream(stream)
            self.source = None  # a marker stream: the motion is what the online IK makes of it
            self._set_motion(solved)
            self._set_markers(stream)
        else:
            self.source = MotionSource.from_arguments(
                source, script, seed, n_primitives, files, motion, bad_frames
            )
            self._set_motion(self.source.load(self.rate))
            self._set_markers(None)
        self._t = 0
        if monitor is not None and not (hasattr(monitor, "push") and hasattr(monitor, "reset")):
            raise TypeError(
                f"monitor must be an hhmm_gym.monitor.ActivityMonitor, got {type(monitor).__name__}"
            )
        self.monitor = monitor

    @staticmethod
    def _read_markers(source: str, files, markers) -> Markers:
        if source == "c3d":
            if not files or len(files) != 1:
                raise ValueError("source='c3d' needs files=[one C3D file]")
            return load_c3d(files[0])
        if not isinstance(markers, Markers):
            raise ValueError(f"source='markers' needs markers=<Markers>, got {type(markers).__name__}")
        return markers

    def _set_markers(self, stream: Markers | None) -> None:
        """The marker stream of the motion: the one given, or one computed with the faults asked for."""
        self._computed = self.observation == "markers" and stream is None  # (faults and all), not given
        if self.observation != "markers":
            self._markers = None
            return
        if stream is None:
            stream = markers_from_motion(self.motion, **self._faults)
        if stream.names != marker_names():
            raise ValueError("the marker stream must have the marker set's names in its order")
        self._markers = stream.positions
        self._visible = stream.visible

    def _set_motion(self, m: Motion) -> None:
        if m.n_frames <= self.horizon:
            raise ValueError(f"the motion has {m.n_frames} frames; horizon {self.horizon} needs more")
        self.motion = m
        self._features = pose_features(m).values
        bounds = np.zeros(m.n_frames, dtype=bool)
        if m.boundaries is not None:
            bounds[np.asarray(m.boundaries, dtype=int)] = True
        self._boundary = bounds

    @property
    def n_steps(self) -> int:
        """Steps in a full episode from frame 0."""
        return self.motion.n_frames - self.horizon

    def _obs(self):
        if self.observation == "markers":
            t = self._t
            return {
                "positions": np.nan_to_num(self._markers[t], nan=0.0).ravel(),
                "visible": self._visible[t].astype(np.int8),
            }
        return self._features[self._t].copy()

    def _info(self) -> dict[str, Any]:
        t = self._t
        info: dict[str, Any] = {"frame": t, "time": t / self.rate}
        m = self.motion
        if m.labels is not None:
            info["label"] = m.label_name(t)
        if m.boundaries is not None:
            info["boundary"] = bool(self._boundary[t])
        return info

    def _pose(self) -> None:
        self.data.qpos[:] = self.motion.qpos[self._t]
        mujoco.mj_kinematics(self.model, self.data)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        options = check_options(options)
        new = load_source("motion", motion=options["motion"], rate=self.rate) if "motion" in options else None
        n_steps = (new.n_frames if new is not None else self.motion.n_frames) - self.horizon
        start = int(options.get("start", 0))
        if not 0 <= start < n_steps:
            raise ValueError(f"start must be in [0, {n_steps}), got {start}")
        if new is not None:  # only once everything is checked: a refused reset changes nothing
            self._set_motion(new)
        redraw = self._faults_per_episode and (new is not None or self._computed)
        if redraw:  # (a marker stream given or read from C3D stays as it is)
            self._faults["seed"] = int(self.np_random.integers(2**31))
        if new is not None or redraw:
            self._set_markers(None)
        self._t = start
        self._done = False
        self._pose()
        info = self._info()
        if self.monitor is not None:
            self.monitor.reset()
            info["monitor"] = [r.to_dict() for r in self.monitor.push(self._features[self._t])]
        return self._obs(), info

    def step(self, action):
        if getattr(self, "_done", True):
            raise RuntimeError("the episode has ended (or was never started): call reset() before step()")
        a = np.asarray(action, dtype=np.float64)
        if a.shape != self.action_space.shape:
            raise ValueError(
                f"action must have shape {self.action_space.shape} (predicted pose features), got {a.shape}"
            )
        if not np.isfinite(a).all():
            raise ValueError("action contains NaN or inf")
        lo, hi = self.action_space.low, self.action_space.high
        if (a < lo).any() or (a > hi).any():
            i = int(np.flatnonzero((a < lo) | (a > hi))[0])
            raise ValueError(
                f"action[{i}] = {a[i]:.6g} is outside the action space [{lo[i]:g}, {hi[i]:g}] "
                "(pose features in radians and metres)"
            )
        target = self._features[self._t + self.horizon]
        reward = -float(np.mean((a - target) ** 2))
        copy = -float(np.mean((self._features[self._t] - target) ** 2))
        self._t += 1
        self._pose()
        truncated = self._t + self.horizon >= self.motion.n_frames
        self._done = truncated
        info = self._info()
        info["copy_reward"] = copy
        obs = self._obs()
        if self.monitor is not None:
            reports = self.monitor.push(self._features[self._t])
            if truncated:
                reports += self.monitor.flush()
            info["monitor"] = [r.to_dict() for r in reports]
        return obs, reward, False, truncated, info

    def render(self):
        if self.render_mode != "rgb_array":
            return None
        if self._renderer is None:
            from hhmm_gym.motion.render import MotionRenderer

            self._renderer = MotionRenderer(*self._size)
        return self._renderer.render(self.motion.qpos[self._t])

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None
