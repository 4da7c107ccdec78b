"""Markers, online IK and C3D: the front end of the paper's Fig. 1, with real MuJoCo and ezc3d."""

from __future__ import annotations

import json
from pathlib import Path

import mujoco
import numpy as np
import pytest

from agents.cli import main
from envs import DemoStreamEnv
from hhmm_gym.motion import Motion, paper_protocol, pose_features
from hhmm_gym.motion.c3d import C3DError, load_c3d, save_c3d
from hhmm_gym.motion.humanoid import body_positions, hinge_names, model
from hhmm_gym.motion.ik import IKConfig, MarkerIK
from hhmm_gym.motion.markers import (
    MARKER_SET,
    Markers,
    marker_model,
    marker_names,
    marker_positions,
    markers_from_motion,
)

DETERMINED = [i for i, n in enumerate(hinge_names()) if "fingers" not in n]


@pytest.fixture(scope="module")
def paper_slice() -> Motion:
    return paper_protocol(0).slice(300, 600)


def rms(est: Motion, truth: Motion) -> float:
    return float(np.sqrt(np.mean((est.qpos[:, 7:] - truth.qpos[:, 7:])[:, DETERMINED] ** 2)))


def test_marker_model_is_the_humanoid_with_one_site_per_marker() -> None:
    m, base = marker_model(), model()
    assert (m.nq, m.nv, m.nbody) == (base.nq, base.nv, base.nbody)
    assert len(MARKER_SET) == len(marker_names()) == 41
    assert len(set(marker_names())) == 41
    q = paper_protocol(0).qpos[400]
    d = mujoco.MjData(m)
    d.qpos[:] = q
    mujoco.mj_kinematics(m, d)
    assert np.allclose(d.xpos, body_positions(q))  # same bodies in the same places
    # every marker sits on its body: off its joint centre, within a bone length of it
    pos = marker_positions(q)
    for k, p in enumerate(MARKER_SET):
        dist = np.linalg.norm(pos[k] - d.xpos[m.body(p.body).id])
        assert 0.02 < dist < 0.5, (p.name, dist)
    # left and right markers mirror each other in the reference pose: the set is symmetric except RBAK
    ref = np.zeros(m.nq)
    ref[2], ref[3:7] = 1.0, [np.sqrt(0.5), np.sqrt(0.5), 0, 0]
    at = dict(zip(marker_names(), marker_positions(ref), strict=True))
    assert np.allclose(at["LKNE"] * [-1, 1, 1], at["RKNE"], atol=0.01)
    assert not np.allclose(at["LTHI"] * [-1, 1, 1], at["RTHI"], atol=0.01)  # asymmetric on purpose


def test_ik_recovers_a_known_motion_from_its_own_markers(paper_slice: Motion) -> None:
    est, frames = MarkerIK().solve_stream(markers_from_motion(paper_slice))
    assert rms(est, paper_slice) < 0.01
    assert max(f.residual_mm for f in frames) < 1.0
    # the root too: position within a millimetre
    assert np.abs(est.qpos[:, :3] - paper_slice.qpos[:, :3]).max() < 1e-3
    lo, hi = model().jnt_range[1:].T
    assert (est.qpos[:, 7:] >= lo - 1e-9).all() and (est.qpos[:, 7:] <= hi + 1e-9).all()


def test_ik_cold_start_from_any_heading() -> None:
    """A person facing another way, standing elsewhere: the rigid root fit finds them."""
    m = paper_protocol(0).slice(0, 30)
    q = m.qpos.copy()
    yaw = np.array([np.cos(1.2), 0, 0, np.sin(1.2)])
    for t in range(len(q)):
        mujoco.mju_mulQuat(q[t, 3:7], yaw, m.qpos[t, 3:7].copy())
    q[:, :2] += [2.0, -1.5]
    moved = Motion(q, m.rate)
    est, _ = MarkerIK().solve_stream(markers_from_motion(moved))
    assert rms(est, moved) < 0.01
    assert np.abs(est.qpos[:, :3] - q[:, :3]).max() < 2e-3


def _extra_jump(est: Motion, truth: Motion) -> float:
    """Largest frame-to-frame hinge change beyond the true one (rad)."""
    return float(
        (np.abs(np.diff(est.qpos[:, 7:], axis=0)) - np.abs(np.diff(truth.qpos[:, 7:], axis=0))).max()
    )


@pytest.mark.parametrize("faults", [{"dropout": 0.15}, {"swaps": 6}, {"noise_mm": 2.0}])
def test_dropouts_swaps_and_noise_give_no_nan_and_no_jump(paper_slice: Motion, faults: dict) -> None:
    faulty = markers_from_motion(paper_slice, seed=4, **faults)
    est, frames = MarkerIK(config=IKConfig(noise_mm=max(0.5, faults.get("noise_mm", 0)))).solve_stream(faulty)
    assert np.isfinite(est.qpos).all()
    assert _extra_jump(est, paper_slice) < 0.2
    assert rms(est, paper_slice) < 0.03
    if "swaps" in faults:
        assert sum(f.relabelled for f in frames) > 0  # the swapped labels were given back


def test_all_faults_at_once_give_no_nan(paper_slice: Motion) -> None:
    """Noise, 15% dropouts and swaps together: finite poses and a bounded error.

    Known limit, measured: when a hand loses two of its markers while a
    swap is under way, the forearm's twist is held by one marker 3 cm off
    its axis and can turn by up to 1.8 rad for a frame or two (seed 4,
    frame 243); the RMS over the whole stream stays small.
    """
    faulty = markers_from_motion(paper_slice, noise_mm=2.0, dropout=0.15, swaps=6, seed=4)
    assert 0.08 < 1 - faulty.visible.mean() < 0.25
    est, frames = MarkerIK(config=IKConfig(noise_mm=2.0)).solve_stream(faulty)
    assert np.isfinite(est.qpos).all()
    assert rms(est, paper_slice) < 0.06
    assert not any(f.held for f in frames)


def test_a_frame_with_too_few_markers_keeps_the_last_pose(paper_slice: Motion) -> None:
    mk = markers_from_motion(paper_slice.slice(0, 20))
    pos = mk.positions.copy()
    pos[10, 8:] = np.nan  # eight markers left of 41
    ik = MarkerIK()
    out = [ik.solve(p) for p in pos]
    assert out[10].held and out[10].n_visible == 8 and np.isnan(out[10].residual_mm)
    assert np.array_equal(out[10].qpos, out[9].qpos)
    assert not out[11].held and np.isfinite(out[11].qpos).all()


def test_ik_refuses_bad_frames_and_labels() -> None:
    ik = MarkerIK()
    with pytest.raises(ValueError, match=r"shape \(41, 3\)"):
        ik.solve(np.zeros((40, 3)))
    with pytest.raises(ValueError, match="inf"):
        ik.solve(np.full((41, 3), np.inf))
    with pytest.raises(ValueError, match="unknown marker label"):
        MarkerIK(["LASI", "NOSE"])
    with pytest.raises(ValueError, match="min_markers"):
        IKConfig(min_markers=2)
    with pytest.raises(ValueError, match="NaN"):
        Markers(np.full((3, 2, 3), np.inf), ["LASI", "RASI"], 30.0)


def test_ik_on_a_subset_of_markers_in_another_order(paper_slice: Motion) -> None:
    """A file labels fewer markers, in its own order: the IK takes them by name."""
    full = markers_from_motion(paper_slice.slice(0, 60))
    names = marker_names()[::-1][:-3]  # reversed, three head markers left out
    idx = [marker_names().index(n) for n in names]
    sub = Markers(full.positions[:, idx], names, full.rate)
    est, _ = MarkerIK(names).solve_stream(sub)
    assert rms(est, paper_slice.slice(0, 60)) < 0.03


def test_c3d_round_trip_keeps_points_gaps_rate_and_labels(tmp_path: Path, paper_slice: Motion) -> None:
    mk = markers_from_motion(paper_slice, noise_mm=1.0, dropout=0.1, seed=2)
    path = save_c3d(mk, tmp_path / "take.c3d")
    back = load_c3d(path)
    assert back.names == mk.names and back.rate == mk.rate
    assert np.array_equal(np.isnan(back.positions), np.isnan(mk.positions))
    assert np.nanmax(np.abs(back.positions - mk.positions)) < 1e-6  # float32 in mm
    assert np.array_equal(back.labels, mk.labels) and back.label_names == mk.label_names


def test_c3d_with_vicon_prefixes_extra_points_and_missing_markers(tmp_path: Path) -> None:
    import ezc3d

    mk = markers_from_motion(paper_protocol(0).slice(0, 10))
    keep = [n for n in marker_names() if n != "LTOE"]
    c = ezc3d.c3d()
    c["parameters"]["POINT"]["RATE"]["value"] = [120.0]
    c["parameters"]["POINT"]["LABELS"]["value"] = [f"Subject1:{n}" for n in keep] + ["*42"]
    c["parameters"]["POINT"]["UNITS"]["value"] = ["m"]
    pts = np.ones((4, len(keep) + 1, 10))
    pts[:3, : len(keep)] = np.transpose(mk.positions[:, [marker_names().index(n) for n in keep]], (2, 1, 0))
    c["data"]["points"] = pts
    c.write(str(tmp_path / "vicon.c3d"))
    back = load_c3d(tmp_path / "vicon.c3d")
    assert back.rate == 120.0 and back.names == marker_names()
    k = marker_names().index("LTOE")
    assert np.isnan(back.positions[:, k]).all()
    other = [i for i in range(41) if i != k]
    assert np.allclose(back.positions[:, other], mk.positions[:, other], atol=1e-6)
    assert back.resample(30.0).n_frames == 2  # 10 frames at 120 Hz, every fourth


def test_c3d_bad_files_say_what_is_wrong(tmp_path: Path) -> None:
    import ezc3d

    with pytest.raises(FileNotFoundError):
        load_c3d(tmp_path / "nope.c3d")
    (tmp_path / "empty.c3d").write_bytes(b"")
    with pytest.raises(C3DError, match="empty"):
        load_c3d(tmp_path / "empty.c3d")
    (tmp_path / "junk.c3d").write_bytes(b"not a c3d file at all" * 20)
    with pytest.raises(C3DError, match="not a readable C3D"):
        load_c3d(tmp_path / "junk.c3d")
    c = ezc3d.c3d()
    c["parameters"]["POINT"]["RATE"]["value"] = [100.0]
    c["parameters"]["POINT"]["LABELS"]["value"] = ["FOO", "BAR"]
    c["data"]["points"] = np.ones((4, 2, 5))
    c.write(str(tmp_path / "other.c3d"))
    with pytest.raises(C3DError, match="relabel"):
        load_c3d(tmp_path / "other.c3d")


def test_demo_stream_markers_pass_gymnasium_and_sb3_checks() -> None:
    from gymnasium.utils.env_checker import check_env
    from stable_baselines3.common.env_checker import check_env as sb3_check_env

    env = DemoStreamEnv(observation="markers", marker_noise=2.0, marker_dropout=0.1)
    check_env(env, skip_render_check=True)
    sb3_check_env(env, warn=False)
    obs, _ = env.reset()
    assert obs["positions"].shape == (123,) and obs["visible"].shape == (41,)
    assert 0 < obs["visible"].sum() <= 41
    with pytest.raises(ValueError, match="observation"):
        DemoStreamEnv(observation="pixels")


def test_marker_faults_are_fixed_per_env_or_drawn_at_each_reset() -> None:
    """marker_seed=None: new faults each episode from reset's seed, as a vector env's copies need."""
    motion = paper_protocol(0).slice(0, 120)
    faults = {"observation": "markers", "marker_noise": 5.0, "marker_dropout": 0.1}

    def first(env, seed):
        obs, _ = env.reset(seed=seed)
        return obs["positions"].copy(), obs["visible"].copy()

    fixed = DemoStreamEnv(source="motion", motion=motion, **faults)
    np.testing.assert_array_equal(first(fixed, 1)[0], first(fixed, 2)[0])  # one capture, replayed
    fresh = DemoStreamEnv(source="motion", motion=motion, marker_seed=None, **faults)
    a, b, again = first(fresh, 1), first(fresh, 2), first(fresh, 1)
    assert not np.array_equal(a[0], b[0])
    np.testing.assert_array_equal(a[0], again[0])
    np.testing.assert_array_equal(a[1], again[1])


def test_demo_stream_markers_through_the_ik_give_the_pose_features() -> None:
    env = DemoStreamEnv(observation="markers")
    obs, _ = env.reset()
    ik = MarkerIK()
    err = []
    for _ in range(60):
        f = ik.features(obs)
        err.append(np.abs(f - env._features[env._t])[DETERMINED].max())
        obs, *_ = env.step(np.clip(f, -10, 10))
    assert max(err[1:]) < 0.05


def test_demo_stream_plays_a_c3d_file(tmp_path: Path) -> None:
    m = paper_protocol(0).slice(0, 90)
    save_c3d(markers_from_motion(m), tmp_path / "take.c3d")
    env = DemoStreamEnv(source="c3d", files=[str(tmp_path / "take.c3d")], observation="markers")
    assert env.motion.n_frames == 90
    assert rms(env.motion, m) < 0.01  # its motion is the IK solution of the file
    assert env.reset()[1]["label"] == m.label_name(0)


def test_learning_from_markers_finds_the_six_paper_primitives(tmp_path: Path) -> None:
    run = tmp_path / "run"
    assert main(["learn", "--markers", "--no-video", "-q", "--out", str(run)]) == 0
    rep = json.loads((run / "report.json").read_text())
    names = sorted(p.split(":")[-1] for p in rep["primitives"])
    assert names == ["AL", "AR", "BL", "BR", "SL", "SR"]
    assert rep["final"]["strict_many_to_one_accuracy"] > 0.9
    assert rep["settings"]["source"]["observation"] == "markers"


def test_marker_faults_without_markers_are_refused(tmp_path: Path, capsys) -> None:
    assert main(["learn", "--marker-noise", "3", "--out", str(tmp_path / "r")]) == 2
    assert "need --markers" in capsys.readouterr().err
    assert not (tmp_path / "r").exists()


def test_features_of_ik_match_pose_features_on_clean_markers(paper_slice: Motion) -> None:
    mk = markers_from_motion(paper_slice.slice(0, 5))
    ik = MarkerIK()
    f = np.array([ik.features(p) for p in mk.positions])
    want = pose_features(paper_slice.slice(0, 5)).values
    assert np.abs(f - want)[:, DETERMINED].max() < 0.03


def test_the_streams_marker_noise_reaches_the_online_ik(tmp_path: Path, monkeypatch) -> None:
    import agents.commands.learn
    from hhmm_gym.runs import read_csv

    made: list[IKConfig] = []

    class Recording(MarkerIK):  # the real IK, remembering its settings
        def __init__(self, names=None, config=None) -> None:
            super().__init__(names, config)
            made.append(self.config)

    monkeypatch.setattr(agents.commands.learn, "MarkerIK", Recording)
    run = tmp_path / "run"
    argv = ["learn", "--markers", "--marker-noise", "5", "--marker-dropout", "0.1", "--stop-at", "22"]
    assert main([*argv, "--no-video", "-q", "--out", str(run)]) == 0
    assert [c.noise_mm for c in made] == [5.0]  # the smoothness prior expects the stream's noise
    rep = json.loads((run / "report.json").read_text())
    assert {"AR", "AL"} <= {p.split(":")[-1] for p in rep["primitives"]}
    counts: dict[str, dict[str, int]] = {}
    for r in read_csv(run / "assignments.csv"):
        if r["primitive"] != "-1" and r["label"] in ("AR", "AL"):
            c = counts.setdefault(r["primitive"], {})
            c[r["label"]] = c.get(r["label"], 0) + 1
    for c in counts.values():  # each arm primitive holds one arm
        if sum(c.values()) > 30:
            assert max(c.values()) / sum(c.values()) > 0.9, counts
