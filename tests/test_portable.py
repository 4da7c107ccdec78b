"""What a fresh clone on another machine needs: no machine's paths in committed files, committed
policies that carry their learner, SB3's own loading documented and working, strict JSON."""

from __future__ import annotations

import json
import re
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from agents.cli import main
from agents.commands.options import JobError
from hhmm_gym.runs import dumps_json

ROOT = Path(__file__).resolve().parents[1]
POLICY = ROOT / "policies" / "tracking_fixed"
# an absolute path: a root folder of some machine, a home folder, or this checkout's own location
ABSOLUTE = re.compile(
    r"(?<![\w.~/-])/(?:work|root|home|tmp|Users|opt|usr/local|mnt|var|srv|private|data|scratch)/[\w.-]+"
)


def _committed_text_files() -> list[Path]:
    names = subprocess.run(["git", "ls-files", "-z"], cwd=ROOT, capture_output=True, check=True).stdout.split(
        b"\0"
    )
    out = []
    for n in names:
        p = ROOT / n.decode()
        if n and p.is_file() and b"\0" not in p.read_bytes()[:4096]:
            out.append(p)
    return out


def test_no_committed_text_file_names_an_absolute_path():
    if not (ROOT / ".git").exists():
        pytest.skip("not a git checkout")
    own = {str(ROOT), str(ROOT.parent)}
    found = []
    for p in _committed_text_files():
        text = p.read_text(errors="replace")
        for line_no, line in enumerate(text.splitlines(), 1):
            if line.startswith("#!"):  # an interpreter line (#!/usr/bin/env bash) names the system's
                continue
            hits = ABSOLUTE.findall(line) + [o for o in own if o in line]
            if hits:
                found.append(f"{p.relative_to(ROOT)}:{line_no}: {hits[0]}")
    assert not found, "committed files name absolute paths:\n" + "\n".join(found[:20])


def test_the_absolute_path_check_catches_what_broke_a_fresh_clone():
    root = "/"  # the examples are built, so that this file names no path itself
    assert ABSOLUTE.search('"learner": "' + root + 'work/main/runs/bench/learn"')
    assert ABSOLUTE.search('"data": "' + root + 'home/someone/shared/data/cmu"')
    assert not ABSOLUTE.search('"data": "../shared/data/cmu"')
    assert not ABSOLUTE.search("see docs/tracking.md and runs/learn-<time>/")


def test_the_committed_policy_carries_its_learner():
    meta = json.loads((POLICY / "policy.json").read_text())
    assert meta["learner"] == "learner.npz" and (POLICY / meta["learner"]).is_file()
    from agents.commands.train_tracker import training_sets

    # the committed learner is the one the policy was trained with: it draws the recorded sequences
    train, held = training_sets(str(POLICY / "learner.npz"), len(meta["training_sequences"]), 8, 0)
    assert [[int(m.labels[b]) for b in m.boundaries] for m in train] == meta["training_sequences"]
    assert [[int(m.labels[b]) for b in m.boundaries] for m in held] == meta["validation_sequences"]


def test_a_policy_naming_a_learner_that_is_not_here_says_what_to_pass(tmp_path, capsys):
    folder = tmp_path / "policy"
    folder.mkdir()
    for f in ("policy.npz", "policy.json"):
        shutil.copy(POLICY / f, folder / f)
    meta = json.loads((folder / "policy.json").read_text())
    meta["learner"] = "/nowhere/runs/bench/learn"  # as policies trained before the copy recorded it
    (folder / "policy.json").write_text(json.dumps(meta))
    out = tmp_path / "eval"
    assert main(["evaluate", str(folder), "--sequences", "1", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "--learner" in err and "/nowhere/runs/bench/learn" in err and "Traceback" not in err
    assert not out.exists()
    from agents.commands.evaluate import policy_learner

    with pytest.raises(JobError, match="pass --learner"):
        policy_learner(folder, "learner.npz")  # relative, and not in the folder either


def test_the_sb3_loading_recipe_in_policies_readme_runs():
    code = (ROOT / "policies" / "README.md").read_text().split("```python\n", 1)[1].split("```", 1)[0]
    r = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr[-2000:]
    cm = float(re.search(r"body error after 1 s: ([\d.]+) cm", r.stdout).group(1))
    assert cm < 5.0  # the policy runs with its normaliser: it follows the reference


def test_load_vecnormalize_gives_the_statistics_sb3_would_use():
    import gymnasium as gym
    from stable_baselines3.common.vec_env import DummyVecEnv

    from agents.tracking import load_vecnormalize

    z = np.load(POLICY / "vecnormalize.npz")
    space = gym.spaces.Box(-np.inf, np.inf, z["mean"].shape, np.float32)

    class Spaces(gym.Env):
        observation_space, action_space = space, gym.spaces.Box(-1, 1, (56,), np.float32)

    vn = load_vecnormalize(POLICY / "vecnormalize.npz", DummyVecEnv([Spaces]))
    obs = np.linspace(-3, 3, z["mean"].size, dtype=np.float32)[None]
    want = np.clip((obs - z["mean"]) / np.sqrt(z["var"] + z["epsilon"]), -z["clip_obs"], z["clip_obs"])
    np.testing.assert_allclose(vn.normalize_obs(obs), want, rtol=1e-5, atol=1e-5)
    assert not vn.training and not vn.norm_reward


def test_json_outputs_are_strict_json():
    text = dumps_json(
        {"a": float("nan"), "b": [np.float64("inf"), np.int64(3)], "c": np.array([1.5, np.nan])}
    )
    assert "NaN" not in text and "Infinity" not in text
    assert json.loads(text) == {"a": None, "b": [None, 3], "c": [1.5, None]}


# ------------------------------------------------------------ CLI holes a new user hit
BAD_OPTIONS = [
    (["train-tracker", "--envs", "0"], "--envs"),
    (["train-tracker", "--steps", "-5"], "--steps"),
    (["train-tracker", "--references", "0"], "--references"),
    (["train-tracker", "--seed", "-1"], "--seed"),
    (["evaluate", str(POLICY), "--sequences", "0"], "--sequences"),
    (["evaluate", str(POLICY), "--seed", "-1"], "--seed"),
    (["evaluate", str(POLICY), "--repeats", "-1"], "--repeats"),
    (["generate", str(POLICY / "learner.npz"), "--blend", "-3"], "--blend"),
    (["generate", str(POLICY / "learner.npz"), "--seed", "-1"], "--seed"),
    (["generate", str(POLICY / "learner.npz"), "--primitives", "0"], "--primitives"),
    (["evaluate-generation", str(POLICY / "learner.npz"), "--seed", "-1"], "--seed"),
    (["evaluate-generation", str(POLICY / "learner.npz"), "--repeats", "0"], "--repeats"),
    (["monitor", str(POLICY / "learner.npz"), "--seed", "-1"], "--seed"),
    (["monitor", str(POLICY / "learner.npz"), "--false-alarm", "2"], "--false-alarm"),
    (["monitor", str(POLICY / "learner.npz"), "--false-alarm", "0.05"], "give --calibrate too"),
    (["monitor", str(POLICY / "learner.npz"), "--calibrate-files", "x.amc"], "give --calibrate too"),
    (["train-tracker", "--set", "gamma=0.9", "--set", "gamma=0.99"], "--set gamma is given twice"),
    (["sweep", "--set", "library.tightness=0.5", "--set", "library.tightness=0.6"], "given twice"),
    (["learn", "--seed", "-1"], "--seed"),
    (["sweep", "--set", "library.min_exemplars=3", "--seed", "-1"], "--seed"),
]


@pytest.mark.parametrize(
    ("argv", "option"), BAD_OPTIONS, ids=[" ".join(a[:1] + a[2:]) for a, _ in BAD_OPTIONS]
)
def test_a_bad_option_is_refused_naming_it_with_no_run_folder(argv, option, tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    out = tmp_path / "out"
    assert main([*argv, "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert option in err and "\n" not in err and "Traceback" not in err, err
    assert not out.exists() and not (tmp_path / "runs").exists()


def test_a_directory_given_as_an_amc_file_is_named_a_directory(tmp_path, capsys):
    folder = tmp_path / "take.amc"
    folder.mkdir()
    for argv in (
        ["learn", "--source", "amc", str(folder)],
        ["train-tracker", "--amc", str(folder)],
    ):
        assert main([*argv, "--out", str(tmp_path / "out")]) == 2
        err = capsys.readouterr().err
        assert "is a directory" in err and str(folder) in err, err
    assert not (tmp_path / "out").exists()


def test_the_default_cmu_folder_is_found_relative_to_the_working_directory(monkeypatch):
    from agents.cli import build_parser

    monkeypatch.chdir(ROOT)
    args = build_parser().parse_args(["sweep", "--set", "library.min_exemplars=3"])
    assert args.data is None  # resolved when the sweep runs, so --help works without the data
    from hhmm_gym.motion.amc import default_data_dir

    try:
        found = default_data_dir()
    except FileNotFoundError:
        pytest.skip("no ../shared/data/cmu")
    assert not found.is_absolute() or not (ROOT.parent / "shared" / "data" / "cmu").is_dir()
