"""Generating motion from learned primitives: smooth joins, labels, reproducibility, the CLI."""

from __future__ import annotations

import json

import numpy as np
import pytest

from agents.cli import main
from hhmm_gym.generation import join, sequence_motion
from hhmm_gym.motion import Motion, pose_features
from tests.conftest import watched


def test_join_is_continuous_in_pose_and_velocity(rng):
    t = np.linspace(0, 1, 30)[:, None]
    a = np.hstack([t, t**2])  # ends moving
    b = np.hstack([5 + 0 * t, -t])  # starts far away, moving the other way
    j = join([a, b], blend=10)
    assert j.shape == (60, 2)
    # across the join the step equals the step just before it: no jump in pose or velocity
    np.testing.assert_allclose(j[30] - j[29], a[-1] - a[-2], atol=1e-12)
    # the gap is closed with bounded acceleration (the Hermite curve's, 6|p|/T^2 + 4|v|/T) ...
    p = (a[-1] + (a[-1] - a[-2])) - b[0]
    v = (a[-1] - a[-2]) - (b[1] - b[0])
    acc = np.abs(np.diff(j, 2, axis=0))[28:40]
    assert np.all(
        acc <= 6 * np.abs(p) / 9**2 + 4 * np.abs(v) / 9 + np.abs(np.diff(b, 2, axis=0)).max() + 1e-9
    )
    np.testing.assert_allclose(j[40:], b[10:], atol=1e-12)  # ... and b is back on its own course after it
    with pytest.raises(ValueError):
        join([])


@pytest.fixture(scope="module")
def learner(tmp_path_factory):
    lr = watched(2)
    path = lr.save(tmp_path_factory.mktemp("gen") / "learner.npz")
    return lr, path


def test_sequence_motion_labels_and_smoothness(learner):
    lr, _ = learner
    ids = lr.library.primitives
    m = sequence_motion(lr.library, ids, 30.0)
    starts = list(m.boundaries)
    assert len(starts) == len(ids) and starts[0] == 0
    assert [int(m.labels[s]) for s in starts] == ids
    f = pose_features(m).values
    steps = np.abs(np.diff(f[:, :56], axis=0)).max(axis=1)
    at_joins = steps[np.array(starts[1:]) - 1]
    assert at_joins.max() <= 1.5 * np.percentile(steps, 99)  # joins are no rougher than the primitives


def test_generated_motion_keeps_the_feet_from_sliding(learner):
    from hhmm_gym.motion import features_to_qpos
    from hhmm_gym.motion.humanoid import body_id, body_positions, plant_feet

    lr, _ = learner
    m = sequence_motion(lr.library, lr.library.primitives, 30.0)
    feet = [body_id("lfoot"), body_id("rfoot")]

    def spread(qpos):
        """How far (m) the midpoint of the feet moves over the floor."""
        xy = np.array([body_positions(q)[feet, :2].mean(0) for q in qpos])
        return float(np.ptp(xy, axis=0).max())

    # from features alone the root stays at x = y = 0 and the feet slide as the hips move over them
    sliding = features_to_qpos(pose_features(m).values)
    assert spread(sliding) > 0.02
    # planted: the paper's movements never lift a foot (each foot still moves a few mm against the
    # other: the primitives' mean paths are not exact poses)
    assert spread(m.qpos) < 0.002
    # only the root's place on the floor changes, so the pose features do not
    unplanted = pose_features(Motion(sliding, 30.0)).values
    np.testing.assert_allclose(unplanted, pose_features(m).values, atol=1e-9)
    with pytest.raises(ValueError, match="shape"):
        plant_feet(m.qpos[0])


def test_generate_cli_is_seeded_and_writes_its_files(learner, tmp_path, capsys):
    _, path = learner
    for name in ("a", "b"):
        assert (
            main(
                [
                    "generate",
                    str(path),
                    "--primitives",
                    "8",
                    "--seed",
                    "4",
                    "--no-video",
                    "--out",
                    str(tmp_path / name),
                ]
            )
            == 0
        )
    a, b = (json.loads((tmp_path / n / "sequence.json").read_text()) for n in ("a", "b"))
    same = ("ids", "names", "frames", "starts", "seed")  # the header's time and --out differ
    assert {k: a[k] for k in same} == {k: b[k] for k in same} and len(a["ids"]) >= 2
    ma, mb = Motion.load(tmp_path / "a" / "generated.npz"), Motion.load(tmp_path / "b" / "generated.npz")
    np.testing.assert_array_equal(ma.qpos, mb.qpos)
    main(
        [
            "generate",
            str(path.parent),
            "--sequence",
            "AR AL BL BR",
            "--out",
            str(tmp_path / "c"),
            "--no-video",
        ]
    )
    c = json.loads((tmp_path / "c" / "sequence.json").read_text())
    assert [n.split(":")[-1] for n in c["names"]] == ["AR", "AL", "BL", "BR"]
    assert main(["generate", str(path), "--sequence", "XX", "--out", str(tmp_path / "d")]) == 2
    assert "no primitive 'XX'" in capsys.readouterr().err
    assert not (tmp_path / "d").exists()  # refused before the folder was made
