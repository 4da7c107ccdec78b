"""Issue 38's boundary cases, each reproduced as a user met it: run folders that are not a run's,
envs and files that would hang or overflow, and every command's bad input as one line, exit 2."""

from __future__ import annotations

import json
import math
import os
import shutil
import subprocess
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

import envs  # noqa: F401  (registers the ids)
from agents.cli import main
from hhmm_gym.motion import AMCError, load_labels, paper_protocol
from hhmm_gym.motion.c3d import C3DError, load_c3d, save_c3d
from hhmm_gym.motion.markers import markers_from_motion
from hhmm_gym.runs import RUN_MARK, RunFolder, RunFolderError, new_run_dir

ROOT = Path(__file__).resolve().parents[1]
POLICY = ROOT / "policies" / "tracking_fixed"


@pytest.fixture(scope="module")
def learn_run(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("learn") / "run"
    assert main(["learn", "--markov", "3", "--seed", "1", "--no-video", "-q", "--out", str(out)]) == 0
    return out


# ------------------------------------------------------------------------- run folders
def test_overwrite_keeps_a_users_files_that_share_a_runs_names(tmp_path, capsys):
    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / "report.json").write_text('{"my": "report"}')
    (mine / "table_1.png").write_bytes(b"my own table")
    argv = ["learn", "--markov", "3", "--no-video", "--overwrite", "--out", str(mine)]
    assert main(argv) == 2
    assert "not a run's output" in capsys.readouterr().err
    assert (mine / "report.json").read_text() == '{"my": "report"}' and (mine / "table_1.png").exists()
    assert not (mine / RUN_MARK).exists()  # a refused folder is left as it was


def test_a_run_folder_says_it_is_one_and_overwrite_empties_only_that(tmp_path, learn_run):
    mark = json.loads((learn_run / RUN_MARK).read_text())
    assert mark == {"format": "hhmm-gym/run-folder", "version": 1, "command": "learn"}
    copy = tmp_path / "copy"
    shutil.copytree(learn_run, copy)
    with RunFolder(copy, "learn", overwrite=True) as run:
        assert sorted(p.name for p in run.path.iterdir() if p.name != ".hhmm-gym.lock") == [RUN_MARK]


@pytest.mark.parametrize(
    "argv",
    [
        ["generate", str(POLICY / "learner.npz"), "--no-video"],
        ["evaluate", str(POLICY), "--sequences", "1", "--length", "2"],
        ["train-tracker", "--steps", "64"],
    ],
    ids=["generate", "evaluate", "train-tracker"],
)
def test_commands_refuse_a_folder_that_holds_files(argv, learn_run, tmp_path, capsys):
    for existing in (learn_run, tmp_path / "user"):
        if existing.name == "user":
            existing.mkdir()
            (existing / "thesis.tex").write_text("mine")
        before = {p.name: p.stat().st_mtime_ns for p in existing.iterdir()}
        args = [a.replace("{run}", str(learn_run)) for a in argv]
        assert main([*args, "--out", str(existing)]) == 2
        err = capsys.readouterr().err
        assert "already holds files" in err and "\n" not in err.strip()
        assert {p.name: p.stat().st_mtime_ns for p in existing.iterdir()} == before


@pytest.mark.parametrize("command", ["monitor", "evaluate-generation"])
def test_commands_without_resume_or_overwrite_do_not_offer_them(command, learn_run, tmp_path, capsys):
    out = tmp_path / "taken"
    out.mkdir()
    (out / "notes.txt").write_text("mine")
    assert main([command, str(learn_run), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "already holds" in err and "--overwrite" not in err and "--resume" not in err


def test_out_below_a_file_or_where_no_folder_can_be_made_is_one_line(tmp_path, capsys):
    (tmp_path / "afile").write_text("x")
    for factory in (lambda p: new_run_dir(p, "x"), lambda p: RunFolder(p, "x")):
        with pytest.raises(RunFolderError, match="is a file, not a folder"):
            factory(tmp_path / "afile" / "run")
    assert main(["generate", str(POLICY / "learner.npz"), "--out", str(tmp_path / "afile" / "run")]) == 2
    assert "is a file" in capsys.readouterr().err
    locked = tmp_path / "locked"
    locked.mkdir(mode=0o500)
    if os.geteuid() != 0:  # root may write anywhere: there the refusal is made by the OS below
        with pytest.raises(RunFolderError, match="permission denied"):
            new_run_dir(locked / "run", "x")


def test_a_folder_the_os_will_not_make_is_one_line(tmp_path, monkeypatch, capsys):
    def refuse(self, *args, **kwargs):  # what mkdir raises in a folder the user cannot write
        raise PermissionError(13, "Permission denied", str(self))

    monkeypatch.setattr(Path, "mkdir", refuse)
    with pytest.raises(RunFolderError, match="permission denied"):
        new_run_dir(tmp_path / "run", "x")
    assert main(["generate", str(POLICY / "learner.npz"), "--out", str(tmp_path / "run")]) == 2
    err = capsys.readouterr().err
    assert "permission denied" in err and "Traceback" not in err


# --------------------------------------------------------------- envs and files that hung
@pytest.mark.parametrize(
    ("kwargs", "error", "match"),
    [
        ({"rate": 1e-300}, ValueError, "rate must be in"),
        ({"rate": math.inf}, ValueError, "rate must be in"),
        ({"lookahead": 10**9}, ValueError, "lookahead"),
        ({"lookahead": 2.5}, ValueError, "lookahead"),
        ({"kp_scale": "4"}, TypeError, "kp_scale must be a number"),
        ({"action_scale": True}, TypeError, "action_scale must be a number"),
    ],
)
def test_tracking_refuses_settings_that_would_hang_or_overflow(kwargs, error, match):
    with pytest.raises(error, match=match):
        gym.make("hhmm_gym/Tracking-v2", **kwargs)


def _c3d(tmp_path: Path, name: str = "take.c3d", rate: float = 60.0, labels: bool = True) -> Path:
    m = paper_protocol(seed=0).slice(0, 150)
    mk = markers_from_motion(m)
    mk.rate = rate
    if not labels:
        mk.labels = None
    return save_c3d(mk, tmp_path / name)


def test_a_c3d_with_an_absurd_rate_is_refused_at_once(tmp_path):
    path = _c3d(tmp_path, rate=0.001)
    with pytest.raises(C3DError, match="POINT:RATE"):
        load_c3d(path)


def test_a_truncated_c3d_is_an_error_not_its_first_frames(tmp_path):
    path = _c3d(tmp_path)
    assert load_c3d(path).n_frames == 150
    data = path.read_bytes()
    cut = tmp_path / "cut.c3d"
    cut.write_bytes(data[: len(data) // 2])
    with pytest.raises(C3DError, match="truncated"):
        load_c3d(cut)


def test_c3d_frame_labels_without_their_names_are_ignored_with_a_warning(tmp_path, caplog):
    import ezc3d

    path = _c3d(tmp_path, labels=False)
    c = ezc3d.c3d(str(path))
    c.add_parameter("HHMM_GYM", "FRAME_LABELS", ["0:1 150:end"])
    c.write(str(path))
    mk = load_c3d(path)
    assert mk.labels is None and "LABEL_NAMES" in caplog.text


def test_a_label_file_with_a_huge_number_is_an_error_naming_it(tmp_path):
    f = tmp_path / "labels.txt"
    f.write_text("1 2 " + "9" * 23 + "\n")
    with pytest.raises(AMCError, match="is not an exercise number"):
        load_labels(f, 36)


def test_marker_faults_beyond_sense_are_refused_at_once():
    m = paper_protocol(seed=0).slice(0, 60)
    with pytest.raises(ValueError, match="swaps must be at most"):
        markers_from_motion(m, swaps=10**9)
    with pytest.raises(ValueError, match="noise_mm must be in"):
        markers_from_motion(m, noise_mm=1e300)


# ------------------------------------------------------------------------- policies
@pytest.mark.parametrize(
    ("change", "match"),
    [
        (lambda meta, z: meta.update(activation="gelu"), "activation must be one of"),
        (lambda meta, z: z.update(W0=np.full_like(z["W0"], np.nan)), "NaN or infinite"),
        (lambda meta, z: z.update(b1=z["b1"][:-1]), "do not take"),
        (lambda meta, z: meta.update(clip_obs=-1), "clip_obs"),
    ],
    ids=["activation", "nan", "shape", "clip"],
)
def test_a_broken_policy_is_refused_at_load(change, match, tmp_path):
    from agents.tracking import NumpyPolicy

    folder = tmp_path / "policy"
    folder.mkdir()
    meta = json.loads((POLICY / "policy.json").read_text())
    z = dict(np.load(POLICY / "policy.npz"))
    change(meta, z)
    (folder / "policy.json").write_text(json.dumps(meta))
    np.savez(folder / "policy.npz", **z)
    with pytest.raises(ValueError, match=match):
        NumpyPolicy.load(folder)


# ------------------------------------------------- every command's bad input, in a new process
BAD = [
    ["learn", "--markov", "100000", "--stop-at", "1"],
    ["learn", "--markers", "--marker-swaps", "1000000000"],
    ["learn", "--markers", "--marker-noise", "1e300"],
    ["learn", "--source", "amc", "."],
    ["learn", "--resume", "."],
    ["generate", "."],
    ["generate", str(POLICY / "policy.json")],
    ["evaluate-generation", "."],
    ["monitor", "."],
    ["train-tracker", "--envs", "0"],
    ["train-tracker", "--learner", "."],
    ["evaluate", "."],
    ["evaluate", str(POLICY), "--learner", "."],
    ["sweep"],
    ["sweep", "--set", "library.nothing=1"],
]


def test_every_commands_bad_input_is_one_line_and_exit_2_in_a_new_process(tmp_path):
    """What a user's shell sees: no traceback, status 2, at once (each well under the timeout)."""
    for argv in BAD:
        r = subprocess.run(
            [sys.executable, "-m", "agents.cli", *argv, "--out", str(tmp_path / "out")],
            cwd=tmp_path, capture_output=True, text=True, timeout=120,
        )  # fmt: skip
        err = r.stderr.strip()
        assert r.returncode == 2, (argv, r.returncode, err[-500:])
        assert "Traceback" not in err, (argv, err[-2000:])
        assert len([ln for ln in err.splitlines() if "error" in ln]) == 1, (argv, err)
        assert not (tmp_path / "out").exists(), argv


@pytest.mark.parametrize(
    "edit",
    [
        lambda x: x.update(source_args=None),
        lambda x: x.pop("source_args"),
        lambda x: x.update(skipped_frames=5),
        lambda x: x.update(source_frame="12"),
        lambda x: x.update(checkpoint_every=float("nan")),
    ],
    ids=["source-null", "source-missing", "skipped-int", "frame-text", "every-nan"],
)
def test_resume_refuses_run_metadata_it_could_not_have_written(edit, tmp_path, capsys):
    import zipfile

    run = tmp_path / "run"
    assert (
        main(
            ["learn", "--markov", "4", "--seed", "1", "--no-video", "-q", "--stop-at", "4", "--out", str(run)]
        )
        == 0
    )
    capsys.readouterr()  # the first run's own output
    ckpt = run / "learner.npz"
    with zipfile.ZipFile(ckpt) as z:
        members = {n: z.read(n) for n in z.namelist()}
    meta = json.loads(np.load(ckpt)["__meta__"].tobytes().decode())
    edit(meta["extra"])
    import io

    buf = io.BytesIO()
    np.save(buf, np.frombuffer(json.dumps(meta).encode(), dtype=np.uint8))
    members["__meta__.npy"] = buf.getvalue()
    with zipfile.ZipFile(ckpt, "w") as z:
        for n, data in members.items():
            z.writestr(n, data)
    before = (run / "report.json").read_bytes()
    assert main(["learn", "--resume", str(run), "--no-video"]) == 2
    err = capsys.readouterr().err
    assert "run metadata" in err and "Traceback" not in err and len(err.strip().splitlines()) == 1, err
    assert (run / "report.json").read_bytes() == before
