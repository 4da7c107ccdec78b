"""Real CMU mocap on the humanoid: loading, labels, features, resampling."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from hhmm_gym.motion import EXERCISE_NAMES, load_amc, load_cmu_trial, load_labels, pose_features
from hhmm_gym.motion.amc import parse_amc_values

DATA = Path(__file__).resolve().parents[2] / "shared" / "data" / "cmu"
AMC_FRAMES = {"13_29": 4592}
needs_data = pytest.mark.skipif(not DATA.is_dir(), reason=f"CMU data not found at {DATA}")


@needs_data
@pytest.mark.parametrize("trial", ["13_29", "13_30", "14_14"])
def test_trials_load_with_labels_and_features(trial: str) -> None:
    n_amc = len(parse_amc_values(DATA / f"{trial}.amc"))
    n_labels = len((DATA / "labels" / f"{trial}.txt").read_text().split())
    assert n_labels == -(-n_amc // 12)
    full = load_cmu_trial(trial, rate=120.0, data_dir=DATA)
    assert full.n_frames == n_amc and full.rate == 120.0
    assert full.labels is not None and full.labels.shape == (n_amc,)
    np.testing.assert_allclose(np.linalg.norm(full.qpos[:, 3:7], axis=1), 1.0, atol=1e-12)
    m = load_cmu_trial(trial, rate=30.0, data_dir=DATA)
    assert m.n_frames == pytest.approx(n_amc / 4, abs=1)
    assert m.duration == pytest.approx(full.duration, abs=1 / 30)
    f = pose_features(m)
    assert f.values.shape == (m.n_frames, 59)
    assert np.all(np.isfinite(f.values))
    assert f.names[:3] == ["lfemurrz", "lfemurry", "lfemurrx"]
    assert f.names[-3:] == ["root_height", "root_roll", "root_pitch"]
    # Standing humans: the pelvis is 0.7-1.1 m up and nearly upright on average.
    assert 0.7 < np.median(f.column("root_height")) < 1.1
    assert abs(np.median(f.column("root_pitch"))) < 0.3


@needs_data
def test_label_blocks_align_with_amc_frames() -> None:
    raw = np.array((DATA / "labels" / "13_29.txt").read_text().split(), dtype=int)
    labels = load_labels(DATA / "labels" / "13_29.txt", AMC_FRAMES["13_29"])
    assert labels.shape == (4592,)
    # Label block k covers AMC frames 12k+1..12k+12 (1-based), i.e. 12k..12k+11 here.
    for k in (0, 1, 50, 200, len(raw) - 1):
        block = labels[12 * k : 12 * k + 12]
        assert np.all(block == raw[k] - 1)
    assert set(np.unique(labels)) <= set(range(len(EXERCISE_NAMES)))


@needs_data
def test_labels_of_another_length_are_refused(tmp_path: Path) -> None:
    bad = tmp_path / "short.txt"
    bad.write_text("1 1 1\n")
    with pytest.raises(ValueError, match=r"short.txt: 3 labels, but a motion of 4592 AMC frames needs 383"):
        load_amc(DATA / "13_29.amc", labels=bad)


@needs_data
def test_features_ignore_position_and_heading() -> None:
    m = load_cmu_trial("13_30", data_dir=DATA).slice(0, 200)
    moved = m.slice(0, 200)
    yaw = 1.1
    qz = np.array([np.cos(yaw / 2), 0, 0, np.sin(yaw / 2)])
    w1, v1 = qz[0], qz[1:]
    q = moved.qpos[:, 3:7].copy()  # a copy: the next lines overwrite qpos
    w2, v2 = q[:, 0], q[:, 1:]
    moved.qpos[:, 3] = w1 * w2 - v2 @ v1
    moved.qpos[:, 4:7] = w1 * v2 + w2[:, None] * v1 + np.cross(v1, v2)
    moved.qpos[:, 0] += 3.0
    moved.qpos[:, 1] -= 2.0
    assert np.abs(moved.qpos[:, :7] - m.qpos[:, :7]).max() > 0.5  # the body really moved and turned
    np.testing.assert_allclose(pose_features(moved).values, pose_features(m).values, atol=1e-9)


@needs_data
def test_resampling_keeps_duration_and_shape() -> None:
    m = load_cmu_trial("14_14", rate=120.0, data_dir=DATA)
    for rate in (30.0, 24.0, 60.0):
        r = m.resample(rate)
        assert r.duration == pytest.approx(m.duration, abs=1.0 / rate)
        assert r.labels is not None and len(r.labels) == r.n_frames
        np.testing.assert_allclose(np.linalg.norm(r.qpos[:, 3:7], axis=1), 1.0)
    back = m.resample(30.0).resample(120.0)
    assert back.duration == pytest.approx(m.duration, abs=1 / 30)
