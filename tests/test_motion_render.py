"""Headless rendering on EGL: a known pose gives a real picture."""

from __future__ import annotations

from pathlib import Path

import imageio.v2 as imageio
import numpy as np

from hhmm_gym.motion import paper_protocol
from hhmm_gym.motion.render import MotionRenderer, save_strip, save_video


def test_rendered_pose_is_not_blank(tmp_path: Path) -> None:
    m = paper_protocol(seed=0).slice(0, 40)
    with MotionRenderer(160, 160) as r:
        img = r.render(m.qpos[10])
    assert img.shape == (160, 160, 3) and img.dtype == np.uint8
    assert img.std() > 10
    # The body is orange-tan (red > green > blue) and fills part of the centre.
    centre = img[30:130, 55:105].astype(int)
    body = (centre[..., 0] > centre[..., 2] + 40) & (centre[..., 1] > centre[..., 2])
    assert 0.05 < body.mean() < 0.9
    strip = save_strip(m, tmp_path / "s.png", n_frames=3, size=96)
    assert imageio.imread(strip).shape[2] in (3, 4)
    video = save_video(m, tmp_path / "v.mp4", size=96, max_seconds=0.5)
    frames = imageio.mimread(video)
    assert len(frames) == 15 and np.asarray(frames[0]).std() > 10
