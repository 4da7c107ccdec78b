"""Headless rendering of motions on the CMU humanoid: PNG strips and MP4s.

Uses MuJoCo's offscreen renderer; set ``MUJOCO_GL=egl`` (the default this
module sets when nothing is chosen) to render without a display.
"""

from __future__ import annotations

import os
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

import mujoco  # noqa: E402
import numpy as np  # noqa: E402

from .humanoid import model  # noqa: E402
from .motion import Motion  # noqa: E402


class MotionRenderer:
    """Renders poses of the humanoid from a camera that follows the pelvis.

    Parameters
    ----------
    width, height : int
        Image size in pixels.
    distance : float
        Camera distance from the pelvis (m).
    azimuth, elevation : float
        Camera angles (degrees); the default looks at the front of a
        demonstrator facing -y.
    """

    def __init__(
        self, width: int = 320, height: int = 320, distance: float = 3.2, azimuth: float = 120.0,
        elevation: float = -10.0,
    ) -> None:  # fmt: skip
        self.model = model()
        self.data = mujoco.MjData(self.model)
        self.renderer = mujoco.Renderer(self.model, height, width)
        self.camera = mujoco.MjvCamera()
        self.camera.distance = distance
        self.camera.azimuth = azimuth
        self.camera.elevation = elevation

    def render(self, qpos: np.ndarray) -> np.ndarray:
        """One image of a pose.

        Parameters
        ----------
        qpos : ndarray, shape (63,)

        Returns
        -------
        ndarray of uint8, shape (height, width, 3)
        """
        self.data.qpos[:] = qpos
        mujoco.mj_forward(self.model, self.data)
        self.camera.lookat[:] = [qpos[0], qpos[1], 0.8]
        self.renderer.update_scene(self.data, self.camera)
        return self.renderer.render().copy()

    def close(self) -> None:
        self.renderer.close()

    def __enter__(self) -> MotionRenderer:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def save_strip(
    motion: Motion, path: str | Path, n_frames: int = 6, frames: list[int] | None = None, size: int = 240
) -> Path:
    """Write a PNG strip of key frames of a motion, each captioned with its time and label.

    Parameters
    ----------
    motion : Motion
    path : str or Path
    n_frames : int
        Evenly spaced frames, unless ``frames`` lists them.
    size : int
        Pixel size of each square tile.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    idx = frames if frames is not None else np.linspace(0, motion.n_frames - 1, n_frames).astype(int).tolist()
    with MotionRenderer(size, size) as r:
        imgs = [r.render(motion.qpos[i]) for i in idx]
    fig, axes = plt.subplots(1, len(idx), figsize=(2.2 * len(idx), 2.5))
    for ax, i, img in zip(np.atleast_1d(axes), idx, imgs, strict=True):
        ax.imshow(img)
        ax.set_axis_off()
        label = motion.label_name(i)
        ax.set_title(f"{i / motion.rate:.1f} s" + (f"\n{label}" if label else ""), fontsize=9)
    width = int(2.2 * len(idx) * 11)  # about the characters the figure's width holds at 10 pt
    title = motion.source if len(motion.source) <= width else motion.source[: width - 3] + "..."
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def save_video(motion: Motion, path: str | Path, size: int = 320, max_seconds: float | None = None) -> Path:
    """Write an MP4 of a motion at its own frame rate (imageio-ffmpeg).

    Parameters
    ----------
    motion : Motion
    path : str or Path
    size : int
        Square frame size in pixels (a multiple of 16 suits most players).
    max_seconds : float, optional
        Only the first seconds.
    """
    import imageio.v2 as imageio

    n = motion.n_frames if max_seconds is None else min(motion.n_frames, int(max_seconds * motion.rate))
    path = Path(path)
    with MotionRenderer(size, size) as r, imageio.get_writer(path, fps=motion.rate, macro_block_size=16) as w:
        for i in range(n):
            w.append_data(r.render(motion.qpos[i]))
    return path
