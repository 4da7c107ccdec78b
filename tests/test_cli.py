"""The command line: one shape for every subcommand, clear errors, and the example scripts run."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

import hhmm_gym
from agents.cli import build_parser, main
from hhmm_gym.learner import IncrementalHHMMLearner

ROOT = Path(__file__).resolve().parents[1]
COMMANDS = ["learn", "generate", "evaluate-generation", "monitor", "train-tracker", "evaluate", "sweep"]


def test_version(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as e:
        main(["--version"])
    assert e.value.code == 0 and capsys.readouterr().out.strip() == f"hhmm-gym {hhmm_gym.__version__}"


@pytest.mark.parametrize("command", COMMANDS)
def test_every_subcommand_has_logging_options_and_shows_defaults(command, capsys) -> None:
    with pytest.raises(SystemExit):
        main([command, "--help"])
    text = capsys.readouterr().out
    assert "-v, --verbose" in text and "-q, --quiet" in text
    if command != "sweep":
        assert "(default: " in text  # filled in by the formatter, not by hand


def test_logging_options_after_the_subcommand_are_kept() -> None:
    p = build_parser()
    assert p.parse_args(["learn", "-v"]).verbose is True
    assert p.parse_args(["-v", "learn"]).verbose is True  # not reset by the subcommand's default
    args = p.parse_args(["learn", "-q"])
    assert args.quiet is True and args.verbose is False
    with pytest.raises(SystemExit):
        p.parse_args(["learn", "-v", "-q"])


def test_a_missing_input_is_one_line_exit_2_and_no_run_folder(tmp_path: Path, capsys) -> None:
    out = tmp_path / "out"
    for args in (
        ["generate", str(tmp_path / "missing"), "--out", str(out)],
        ["evaluate-generation", str(tmp_path / "missing"), "--out", str(out)],
        ["monitor", str(tmp_path / "missing"), "--out", str(out)],
        ["learn", "--source", "amc", str(tmp_path / "missing.amc"), "--out", str(out)],
        ["train-tracker", "--amc", str(tmp_path / "missing.amc"), "--out", str(out)],
    ):
        assert main(args) == 2, args
        err = capsys.readouterr().err.strip()
        assert err.startswith(f"hhmm-gym {args[0]}: error: ") and "\n" not in err, err
        assert "Traceback" not in err
        assert not out.exists(), args


def test_example_on_true_segments_recognises_the_primitives(tmp_path: Path) -> None:
    out = tmp_path / "r.json"
    cmd = [sys.executable, str(ROOT / "scripts" / "example_true_segments.py"), "--json", str(out)]
    subprocess.run(cmd, check=True, capture_output=True, timeout=300)
    report = json.loads(out.read_text())
    assert report["primitives"] == ["AL", "AR", "BL", "BR", "SL", "SR"]
    assert report["test_segments"] == 72 - 6 * 4
    assert report["recognition_accuracy"] >= 0.95


def test_every_json_output_says_its_format_settings_and_packages(tmp_path: Path) -> None:
    run = tmp_path / "learn"
    assert main(["learn", "--markov", "12", "--seed", "2", "--no-video", "-q", "--out", str(run)]) == 0
    gen = tmp_path / "gen"
    assert main(["generate", str(run), "--sequence", "0 1 0", "--no-video", "--out", str(gen)]) == 0
    mon = tmp_path / "mon"
    assert main(["monitor", str(run), "--out", str(mon)]) == 0
    assert (mon / "monitor.png").stat().st_size > 0
    # too short a performance to calibrate the thresholds on: one line, exit 2, no run folder
    assert main(["monitor", str(run), "--calibrate", "--out", str(tmp_path / "cal")]) == 2
    assert not (tmp_path / "cal").exists()
    # a run that watched markers records the faults with its source: monitored on its motion
    markers = tmp_path / "markers"
    assert (
        main(
            ["learn", "--markers", "--markov", "12", "--seed", "2", "--no-video", "-q", "--out", str(markers)]
        )
        == 0
    )
    assert main(["monitor", str(markers), "--out", str(tmp_path / "mm")]) == 0
    assert (tmp_path / "mm" / "monitor.json").is_file()
    # a file for a run that watched the demonstrator: refused, not dropped for the demonstrator
    assert main(["monitor", str(run), "--files", str(run / "report.json"), "--out", str(tmp_path / "f")]) == 2
    assert not (tmp_path / "f").exists()
    for path, kind in (
        (run / "report.json", "hhmm-gym/learn-report"),
        (gen / "sequence.json", "hhmm-gym/generated-sequence"),
        (mon / "monitor.json", "hhmm-gym/monitor"),
    ):
        doc = json.loads(path.read_text())
        assert doc["format"] == kind and doc["version"] == 1, path
        assert doc["packages"]["hhmm-gym"] == hhmm_gym.__version__ and "mujoco" in doc["packages"]
        assert doc["settings"], path
    rep = json.loads((run / "report.json").read_text())
    assert rep["settings"]["source"] == {
        "source": "synthetic",
        "script": "markov",
        "n_primitives": 12,
        "seed": 2,
    }
    assert rep["settings"]["learner"]["library"]["min_exemplars"] == 3
    assert json.loads((gen / "sequence.json").read_text())["settings"]["sequence"] == "0 1 0"
    doc = json.loads((mon / "monitor.json").read_text())
    assert doc["source"]["seed"] == 3  # a new performance: the watched seed + 1
    assert len(doc["segments"]) > 0 and all("score" in r and "flags" in r for r in doc["segments"])


def test_learn_takes_any_learner_setting(tmp_path: Path, capsys) -> None:
    run = tmp_path / "learn"
    args = ["learn", "--markov", "12", "--no-video", "-q", "--out", str(run)]
    assert main([*args, "--set", "library.model=gmm-hmm", "--set", "library.n_mix=3"]) == 0
    lib = json.loads((run / "report.json").read_text())["settings"]["learner"]["library"]
    assert lib["model"] == "gmm-hmm" and lib["n_mix"] == 3
    from hhmm_gym.hmm import GMMHMM

    learner = IncrementalHHMMLearner.load(run / "learner.npz")
    assert all(isinstance(learner.library.model(p), GMMHMM) for p in learner.library.primitives)
    for bad in ("library.model=hmmm", "library.nope=1", "library.n_mix=2,3"):
        out = tmp_path / bad.replace("=", "_")
        assert main([*args[:-1], str(out), "--set", bad]) == 2
        assert "--set" in capsys.readouterr().err and not out.exists()


@pytest.mark.parametrize(
    "setting",
    [
        ["--set", "gamma=2"],
        ["--set", "clip_range=-1"],
        ["--set", "action_filter=5"],
        ["--set", "kp_scale=-1"],
        ["--set", "batch_size=0"],
        ["--set", "n_steps=0"],
        ["--set", "gae_lambda=7"],
        ["--set", "learning_rate=-1"],
        ["--balance", "-1", "2"],
    ],
)
def test_train_tracker_refuses_an_out_of_range_setting_before_it_writes(
    tmp_path: Path, capsys, setting
) -> None:
    """SB3 and the env would refuse these in a worker process (a traceback) or train on them."""
    out = tmp_path / "out"
    amc = Path(__file__).resolve().parents[2] / "shared" / "data" / "cmu" / "13_29.amc"
    if not amc.is_file():
        pytest.skip("no shared CMU data")
    assert main(["train-tracker", "--amc", str(amc), "--steps", "512", *setting, "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("hhmm-gym train-tracker: error: ") and "\n" not in err, err
    name = setting[1].split("=")[0] if setting[0] == "--set" else "balance"
    assert f"TrackerConfig.{name}" in err, err
    assert not out.exists()


def test_log_lines_are_plain_messages_though_dm_control_configured_logging_first(tmp_path: Path) -> None:
    """absl (imported with dm_control) sets the root logger's "LEVEL:name:" format before main runs."""
    learner = ROOT / "policies" / "tracking_fixed" / "learner.npz"
    cmd = [sys.executable, "-m", "agents.cli", "monitor", str(learner), "--out", str(tmp_path / "m")]
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=300, cwd=ROOT)
    assert r.returncode == 0, r.stderr[-1000:]
    lines = [x for x in r.stderr.splitlines() if "segmenter calibrated" in x]
    assert lines and all(x.startswith("segmenter calibrated") for x in lines), r.stderr[-1000:]
