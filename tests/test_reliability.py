"""Bad input, faults and interruptions: a clear error at the boundary, and nothing learned lost.

One test (or a few) per item of the red-team report: absurd values, config
validation, source fingerprints, the model loader, run folders, act(),
orphan temporary files, env arguments, atomic observe, signals, the
command line; then a loader fuzz test and kill-and-resume at random points.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
import zipfile
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from agents import IncrementalHHMMLearner
from agents.cli import main
from envs.demo_stream import DemoStreamEnv
from envs.tracking import TrackingEnv
from hhmm_gym.motion import AMCError, load_amc, load_labels, parse_amc_values, pose_features
from hhmm_gym.motion.amc import AMC_BONES, default_data_dir
from hhmm_gym.motion.synthetic import markov_script
from hhmm_gym.persistence import FormatError
from hhmm_gym.primitives import LibraryConfig
from hhmm_gym.runs import LOCK, RunFolder, RunFolderError
from tests.test_learner import same_model

HEADER = "#!OML:ASF test.asf\n:FULLY-SPECIFIED\n:DEGREES\n"
REPO = Path(__file__).resolve().parents[1]


def amc_text(n: int, value=lambda i: 1.5, header: str = HEADER) -> str:
    """An AMC file of n frames; every channel of frame i is ``value(i)``."""
    out = [header]
    for i in range(1, n + 1):
        out.append(f"{i}\n" + "".join(f"{b} " + " ".join([str(value(i))] * k) + "\n" for b, k in AMC_BONES))
    return "".join(out)


def state(lr: IncrementalHHMMLearner) -> tuple:
    return (lr.n_frames, lr.segmenter.n_frames, len(lr.segments), dict(lr.prediction), len(lr._recent))


@pytest.fixture(scope="module")
def frames() -> np.ndarray:
    return pose_features(markov_script(40, seed=3)).values


# ------------------------------------------------------------- 1. absurd values
@pytest.mark.parametrize("bad", [1e30, -1e30, 1e300, 5000.0])
def test_an_absurd_amc_angle_is_refused_naming_frame_and_channel(tmp_path: Path, bad: float) -> None:
    p = tmp_path / "t.amc"
    p.write_text(amc_text(24, lambda i: bad if i == 7 else 1.5))
    with pytest.raises(
        AMCError, match=r"t.amc:\d+: frame 7, root channel \d: .* outside \+-.*--skip-bad-frames"
    ):
        parse_amc_values(p)
    assert parse_amc_values(p, bad_frames="skip").shape == (23, 62)  # that frame dropped, the rest kept
    assert load_amc(p, rate=120.0, labels=False, bad_frames="skip").n_frames == 23


def test_radians_files_are_converted_not_read_as_degrees(tmp_path: Path) -> None:
    deg, rad = tmp_path / "deg.amc", tmp_path / "rad.amc"
    deg.write_text(amc_text(4, lambda i: 30.0))
    rad.write_text(amc_text(4, lambda i: np.radians(30.0), header=HEADER.replace(":DEGREES", ":RADIANS")))
    a, b = parse_amc_values(deg), parse_amc_values(rad)
    np.testing.assert_allclose(b[:, 3:], a[:, 3:])  # angles: radians became degrees
    np.testing.assert_allclose(b[:, :3], np.radians(30.0))  # the root translation is no angle


@pytest.mark.parametrize("bad", [1e30, -1e300, 250.0])
def test_observe_refuses_an_absurd_value_and_changes_nothing(frames: np.ndarray, bad: float) -> None:
    lr = IncrementalHHMMLearner()
    for t in range(300):
        lr.observe(frames[t])
        lr.act(frames[t])
    before = state(lr)
    x = frames[300].copy()
    x[5] = bad
    with pytest.raises(ValueError, match=r"frame 300, feature 5: .* outside \+-100"):
        lr.observe(x)
    assert state(lr) == before
    ref = IncrementalHHMMLearner()
    for t in range(len(frames)):
        ref.observe(frames[t])
        ref.act(frames[t])
    for t in range(300, len(frames)):  # the good frame after it goes on as if the bad one never came
        lr.observe(frames[t])
        lr.act(frames[t])
    same_model(lr, ref)


# ---------------------------------------------------------- 2. config validation
def test_min_exemplars_one_is_refused_at_construction(tmp_path: Path, capsys) -> None:
    with pytest.raises(ValueError, match="min_exemplars must be an integer >= 2"):
        LibraryConfig(min_exemplars=1)
    assert main(["learn", "--min-exemplars", "1", "--out", str(tmp_path / "r")]) == 2
    assert "--min-exemplars must be >= 2" in capsys.readouterr().err
    assert not (tmp_path / "r").exists()


@pytest.mark.parametrize("field,value", [("tightness", float("nan")), ("max_exemplars", 2.5), ("n_iter", 0)])
def test_every_library_field_is_checked(field: str, value) -> None:
    with pytest.raises(ValueError, match=f"LibraryConfig.{field}"):
        LibraryConfig(**{field: value})


@pytest.mark.parametrize(
    "kw",
    [{"rate": 0.0}, {"rate": float("inf")}, {"match_frames": 0}, {"new_state_prob": 1.5}, {"prune": -1.0}],
)
def test_every_learner_field_is_checked(kw: dict) -> None:
    from agents import LearnerConfig

    with pytest.raises(ValueError, match=f"LearnerConfig.{next(iter(kw))}"):
        LearnerConfig(**kw)


# ------------------------------------------------------------ 3. fingerprints
@pytest.fixture
def trial(tmp_path: Path) -> Path:
    """A copy of a real CMU trial (its first 20 s) with its labels, in a folder of its own."""
    src = default_data_dir()
    lines = (src / "13_29.amc").read_text().splitlines(keepends=True)
    head = [i for i, line in enumerate(lines) if line.strip() == "2401"][0]  # frames 1..2400: 20 s
    d = tmp_path / "data"
    (d / "labels").mkdir(parents=True)
    (d / "13_29.amc").write_text("".join(lines[:head]))
    labels = (src / "labels" / "13_29.txt").read_text().split()[:200]
    (d / "labels" / "13_29.txt").write_text(" ".join(labels))
    return d / "13_29.amc"


def test_resume_refuses_a_changed_source(trial: Path, tmp_path: Path, capsys) -> None:
    run = tmp_path / "run"
    assert (
        main(["learn", "--source", "amc", str(trial), "--stop-at", "8", "--no-video", "--out", str(run)]) == 0
    )
    text = trial.read_text()
    trial.write_text(text[: len(text) // 2].rsplit("\n", 60)[0] + "\n")  # truncated mid-stream
    before = sorted(p.name for p in run.iterdir())
    report = (run / "report.json").read_text()
    assert main(["learn", "--resume", str(run), "--no-video"]) == 2
    assert "source of" in capsys.readouterr().err
    assert sorted(p.name for p in run.iterdir()) == before and (run / "report.json").read_text() == report


# ---------------------------------------------------------------- 4. the loader
@pytest.fixture(scope="module")
def saved(tmp_path_factory, frames: np.ndarray) -> Path:
    lr = IncrementalHHMMLearner()
    for t in range(len(frames)):
        lr.observe(frames[t], None)
        lr.act(frames[t])
    assert lr.library.n_primitives >= 1
    return lr.save(tmp_path_factory.mktemp("saved") / "learner.npz")


def rewrite(src: Path, dst: Path, edit) -> Path:
    """Copy a learner file with its JSON tree (and arrays) changed by ``edit(meta, arrays)``."""
    with np.load(src, allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files}
    meta = json.loads(bytes(arrays.pop("__meta__")).decode())
    edit(meta, arrays)
    arrays["__meta__"] = np.frombuffer(json.dumps(meta).encode(), dtype=np.uint8)
    with open(dst, "wb") as f:
        np.savez(f, **arrays)
    return dst


def find(tree, pred):
    """Every dict in the tree for which pred holds."""
    out = []
    if isinstance(tree, dict):
        if pred(tree):
            out.append(tree)
        for v in tree.values():
            out += find(v, pred)
    elif isinstance(tree, list):
        for v in tree:
            out += find(v, pred)
    return out


def _obj(meta, suffix):
    return find(meta["state"], lambda d: str(d.get("__object__", "")).endswith(suffix))


def _set_upper_transmat(value):
    def edit(meta, arrays):
        attrs = _obj(meta, ":UpperHMM")[0]["attrs"]
        key = attrs["transmat_"]["__array__"]
        arrays[key] = value(arrays[key])

    return edit


EDITS = {
    "an unknown attribute": lambda m, a: _obj(m, ":IncrementalHHMMLearner")[0]["attrs"].__setitem__(
        "evil", 1
    ),
    "a method outside the table": lambda m, a: find(m["state"], lambda d: "__method__" in d)[0].__setitem__(
        "__method__", "flush"
    ),
    "no attributes": lambda m, a: _obj(m, ":IncrementalHHMMLearner")[0].__setitem__("attrs", {}),
    "no upper HMM": lambda m, a: _obj(m, ":IncrementalHHMMLearner")[0]["attrs"].pop("upper"),
    "n_frames -5": lambda m, a: _obj(m, ":IncrementalHHMMLearner")[0]["attrs"].__setitem__("n_frames", -5),
    "a NaN transition matrix": _set_upper_transmat(lambda x: np.full_like(x, np.nan)),
    "a (2, 7) transition matrix": _set_upper_transmat(lambda x: np.full((2, 7), 1 / 7)),
    "a string transition matrix": _set_upper_transmat(lambda x: np.array(["a", "b"])),
    "a negative covariance": lambda m, a: a.__setitem__(
        _obj(m, ":GaussianHMM")[0]["attrs"]["covars_"]["__array__"],
        -a[_obj(m, ":GaussianHMM")[0]["attrs"]["covars_"]["__array__"]],
    ),
    "an invalid config": lambda m, a: _obj(m, ":LibraryConfig")[0]["attrs"].__setitem__("min_exemplars", 1),
    "window buffers smaller than their size": lambda m, a: a.__setitem__(
        _obj(m, ":WindowDistanceStream")[0]["attrs"]["_k"]["__array__"], np.zeros((2, 2))
    ),
    "a window size that is not window + horizon": lambda m, a: _obj(m, ":WindowDistanceStream")[0][
        "attrs"
    ].__setitem__("size", 10**6),
}


@pytest.mark.parametrize("what", sorted(EDITS))
def test_the_loader_refuses_a_crafted_file(saved: Path, tmp_path: Path, what: str) -> None:
    bad = rewrite(saved, tmp_path / "bad.npz", EDITS[what])
    with pytest.raises(FormatError):
        IncrementalHHMMLearner.load(bad)


LEARNED = (
    "startprob_",
    "transmat_",
    "means_",
    "covars_",
    "row_counts_",
    "trained_",
    "_y",
    "_k",
    "_r",
    "_self",
)


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.data())
def test_fuzz_mutated_arrays_are_refused_or_load_into_a_sound_model(
    saved: Path, tmp_path: Path, data
) -> None:
    """One learned array of the file mutated: refused cleanly, or a learner whose models pass their checks."""
    with np.load(saved, allow_pickle=False) as z:
        meta = json.loads(bytes(z["__meta__"]).decode())
    keys = sorted(
        {
            d["attrs"][a]["__array__"]
            for d in find(meta["state"], lambda d: "attrs" in d and isinstance(d["attrs"], dict))
            for a in LEARNED
            if isinstance(d["attrs"].get(a), dict) and "__array__" in d["attrs"][a]
        }
    )
    key = data.draw(st.sampled_from(keys))
    how = data.draw(st.sampled_from(["nan", "negate", "huge", "flatten", "drop_row", "zero", "int"]))

    def edit(meta, arrays):
        a = arrays[key]
        if how == "nan" and a.dtype.kind == "f" and a.size:
            a = a.copy()
            a.flat[data.draw(st.integers(0, a.size - 1))] = np.nan
        elif how == "negate":
            a = ~a if a.dtype == bool else -a  # a boolean array (trained_) is flipped
        elif how == "huge":
            a = a * 1e6
        elif how == "flatten":
            a = a.ravel()
        elif how == "drop_row" and len(a):
            a = a[1:]
        elif how == "zero":
            a = np.zeros_like(a)
        elif how == "int":
            a = a.astype(np.int64)
        arrays[key] = a

    bad = rewrite(saved, tmp_path / "fuzz.npz", edit)
    try:
        lr = IncrementalHHMMLearner.load(bad)
    except FormatError:
        return
    # it loaded: every model in it passes its own checks, and scoring a segment gives no NaN
    for p in lr.library.primitives:
        lr.library.model(p)._check_fitted_arrays()
    A = lr.upper.transmat_
    assert np.isfinite(A).all() and (A >= 0).all() and np.allclose(A.sum(1), 1.0)
    seg = np.zeros((30, lr.library.n_features))
    assert not np.isnan(lr.library.score(seg)).any()
    for x in np.zeros((5, lr.segmenter.n_features)):  # the compiled segmenter runs on what was loaded
        lr.observe(x)


# -------------------------------------------------------------- 5. run folders
def test_a_run_folder_holding_a_run_is_refused_unless_overwritten(tmp_path: Path, capsys) -> None:
    out = tmp_path / "run"
    args = ["learn", "--markov", "3", "--seed", "1", "--no-video", "--out", str(out)]
    assert main(args) == 0
    (out / "table_9.png").write_bytes(b"a stale table of an older, longer run")
    assert main(args) == 2
    assert "already holds a run" in capsys.readouterr().err
    assert (out / "table_9.png").exists()
    assert main([*args, "--overwrite"]) == 0
    assert not (out / "table_9.png").exists() and (out / "learner.npz").exists()
    assert not (out / LOCK).exists()


def test_overwrite_removes_only_a_previous_runs_outputs(tmp_path: Path, capsys) -> None:
    home = tmp_path / "home"
    (home / "papers").mkdir(parents=True)
    (home / "notes.txt").write_text("mine")
    assert main(["learn", "--markov", "3", "--no-video", "--overwrite", "--out", str(home)]) == 2
    assert "not a run's output" in capsys.readouterr().err
    assert (home / "notes.txt").read_text() == "mine" and (home / "papers").is_dir()


def test_overwrite_never_empties_a_folder_of_pictures(tmp_path: Path) -> None:
    pics = tmp_path / "Pictures"
    pics.mkdir()
    for name in ("holiday.png", "wedding.mp4", "draft.tmp"):
        (pics / name).write_bytes(b"precious")
    for kw in ({}, {"overwrite": True}):
        with pytest.raises(RunFolderError):
            RunFolder(pics, "learn", **kw)
    assert sorted(p.name for p in pics.iterdir()) == ["draft.tmp", "holiday.png", "wedding.mp4"]


def test_overwrite_checks_the_source_before_removing_anything(tmp_path: Path) -> None:
    out = tmp_path / "run"
    assert main(["learn", "--markov", "3", "--seed", "1", "--no-video", "--out", str(out)]) == 0
    before = sorted(p.name for p in out.iterdir())
    broken = tmp_path / "broken.amc"
    broken.write_text("1\nroot 1 2\n")
    assert (
        main(["learn", "--source", "amc", str(broken), "--overwrite", "--no-video", "--out", str(out)]) == 2
    )
    assert sorted(p.name for p in out.iterdir()) == before


def test_resume_into_another_folder_is_a_new_run_there(tmp_path: Path, capsys) -> None:
    a, b = tmp_path / "a", tmp_path / "b"
    base = ["learn", "--markov", "4", "--seed", "1", "--no-video"]
    assert main([*base, "--out", str(a), "--stop-at", "4"]) == 0
    b.mkdir()
    (b / "report_other.json").write_text("{}")
    assert main(["learn", "--resume", str(a), "--no-video", "--out", str(b)]) == 2
    assert "already holds a run" in capsys.readouterr().err
    (b / "report_other.json").unlink()
    assert main(["learn", "--resume", str(a), "--no-video", "--out", str(b)]) == 0
    assert (b / "learner.npz").exists() and IncrementalHHMMLearner.load(b / "learner.npz").finished


def test_a_live_run_holds_its_folder(tmp_path: Path) -> None:
    holder = subprocess.Popen(
        [
            sys.executable,
            "-c",
            "import time; from hhmm_gym.runs import RunFolder; "
            f"r = RunFolder({str(tmp_path)!r}, 'learn', resume=True); "
            "print('held', flush=True); time.sleep(60)",
        ],
        cwd=REPO,
        stdout=subprocess.PIPE,
        text=True,
    )
    try:
        assert holder.stdout.readline().strip() == "held"
        with pytest.raises(RunFolderError, match=f"in use by another run \\(process {holder.pid}\\)"):
            RunFolder(tmp_path, "learn", resume=True)
    finally:
        holder.kill()
        holder.wait()
    assert (tmp_path / LOCK).exists()  # a killed holder leaves the file, but not the lock
    with RunFolder(tmp_path, "learn", resume=True):
        assert (tmp_path / LOCK).read_text() == str(os.getpid())
    assert not (tmp_path / LOCK).exists()


def test_every_output_has_the_same_file_mode(tmp_path: Path) -> None:
    out = tmp_path / "run"
    old = os.umask(0o022)
    try:
        assert main(["learn", "--markov", "3", "--seed", "1", "--no-video", "--out", str(out)]) == 0
    finally:
        os.umask(old)
    modes = {p.name: p.stat().st_mode & 0o777 for p in out.iterdir()}
    assert set(modes.values()) == {0o644}, modes


# ------------------------------------------------------------------- 6. act()
@pytest.mark.parametrize(
    "obs", [None, "x", np.full(59, np.nan), np.zeros(7), np.zeros((2, 59)), np.full(59, 1e30)]
)
def test_act_refuses_bad_frames_and_keeps_its_scores(frames: np.ndarray, obs) -> None:
    lr = IncrementalHHMMLearner()
    for t in range(200):
        lr.observe(frames[t])
        lr.act(frames[t])
    before = state(lr)
    with pytest.raises(ValueError):
        lr.act(obs)
    lr.observe(frames[200])
    assert np.isfinite(lr.prediction["sse"]) and lr.prediction["n"] == before[3]["n"] + 1


# ----------------------------------------------------------- 7. orphan tmp files
def test_orphan_temporary_files_are_removed_at_start(tmp_path: Path) -> None:
    out = tmp_path / "run"
    assert (
        main(["learn", "--markov", "3", "--seed", "1", "--no-video", "--out", str(out), "--stop-at", "3"])
        == 0
    )
    orphan = out / "learner.npz.abc123.tmp"
    orphan.write_bytes(b"half a zip")
    assert main(["learn", "--resume", str(out), "--no-video"]) == 0
    assert not orphan.exists()


# ---------------------------------------------------------------- 8. env args
@pytest.mark.parametrize(
    "kw",
    [
        {"kp_scale": -1.0},
        {"kp_scale": float("nan")},
        {"action_scale": float("inf")},
        {"max_joint_error": float("nan")},
    ],
)
def test_tracking_refuses_bad_arguments(kw: dict) -> None:
    with pytest.raises(ValueError, match="must be a finite number in"):
        TrackingEnv.at_version("v0", **kw)


def test_demo_stream_edges() -> None:
    env = DemoStreamEnv(source="synthetic", script="markov", n_primitives=2, seed=0)
    obs, _ = env.reset(seed=0)
    with pytest.raises(ValueError, match=r"outside the action space"):
        env.step(np.full(env.action_space.shape, -1e300))
    with pytest.raises(ValueError, match="options must be a dict"):
        env.reset(options=[1, 2])
    env.reset(options={"start": env.n_steps - 1})
    _, _, terminated, truncated, _ = env.step(obs)
    assert truncated and not terminated
    with pytest.raises(RuntimeError, match=r"call reset\(\)"):
        env.step(obs)
    env.reset()
    env.step(obs)  # a reset makes it steppable again


def test_tracking_step_after_termination_is_refused() -> None:
    env = TrackingEnv.at_version(
        "v0", source="synthetic", script="markov", n_primitives=2, seed=0, root="fixed"
    )
    env.reset(seed=0, options={"start": 0})
    done = False
    for _ in range(2000):
        _, _, term, trunc, _ = env.step(np.ones(56))  # full offsets: the error grows until it ends
        if term or trunc:
            done = True
            break
    assert done
    with pytest.raises(RuntimeError, match=r"call reset\(\)"):
        env.step(np.zeros(56))


# ------------------------------------------------------------ 9. atomic observe
def test_an_unhashable_label_is_refused_before_anything_is_stored(frames: np.ndarray) -> None:
    lr, ref = IncrementalHHMMLearner(), IncrementalHHMMLearner()
    for t in range(len(frames)):
        if t == 100:
            with pytest.raises(ValueError, match="label must be a str or None"):
                lr.observe(frames[t], ["not", "hashable"])
        lr.observe(frames[t], "A")
        ref.observe(frames[t], "A")
    assert len(lr.segments) == len(ref.segments) and lr.segments == ref.segments


# ------------------------------------------------------------- 10. signals
def _learn(args: list[str], **kw) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-m", "agents.cli", "learn", *args],
        cwd=REPO,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        **kw,
    )


def _wait_for_checkpoint(out: Path, proc: subprocess.Popen, timeout: float = 90.0) -> None:
    """Until the run has written its first checkpoint: it is streaming."""
    t0 = time.time()
    while not (out / "learner.npz").exists() and time.time() - t0 < timeout and proc.poll() is None:
        time.sleep(0.02)
    assert (out / "learner.npz").exists(), "the run wrote no checkpoint"


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_a_signal_saves_a_checkpoint_and_says_how_to_resume(tmp_path: Path, sig) -> None:
    out = tmp_path / "run"
    args = ["--markov", "400", "--seed", "2", "--no-video", "--checkpoint-every", "1"]
    proc = _learn([*args, "--out", str(out)])
    _wait_for_checkpoint(out, proc)
    proc.send_signal(sig)
    text, _ = proc.communicate(timeout=60)
    assert proc.returncode == 128 + sig, text[-2000:]
    assert f"resume with: hhmm-gym learn --resume {out}" in text
    stopped = IncrementalHHMMLearner.load(out / "learner.npz")
    assert 0 < stopped.n_frames and not stopped.finished
    assert not (out / LOCK).exists()


# ------------------------------------------------------------------ 11. CLI
@pytest.mark.parametrize(
    "args,message",
    [
        (["--markov", "0"], "--markov must be in [1, 5000]"),
        (["--markov", "-5"], "--markov must be in [1, 5000]"),
        (["--checkpoint-every", "inf"], "--checkpoint-every must be a finite"),
        (["--stop-at", "nan"], "--stop-at must be a finite"),
        (["--source", "amc", "missing.amc"], "no such AMC file"),
    ],
)
def test_domain_errors_are_one_line_and_leave_no_run_folder(tmp_path: Path, capsys, args, message) -> None:
    out = tmp_path / "r"
    assert main(["learn", *args, "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert message in err and len(err.splitlines()) == 1 and "Traceback" not in err
    assert not out.exists()


def test_resume_keeps_the_checkpoint_interval(tmp_path: Path) -> None:
    out = tmp_path / "run"
    base = ["learn", "--markov", "6", "--seed", "1", "--no-video"]
    assert main([*base, "--out", str(out), "--stop-at", "5", "--checkpoint-every", "7"]) == 0
    assert IncrementalHHMMLearner.read_extra(out / "learner.npz")["checkpoint_every"] == 7
    assert main(["learn", "--resume", str(out), "--no-video", "--stop-at", "9"]) == 0
    assert IncrementalHHMMLearner.read_extra(out / "learner.npz")["checkpoint_every"] == 7


def test_a_bom_and_non_ascii_comments_are_accepted(tmp_path: Path) -> None:
    p = tmp_path / "t.amc"
    text = amc_text(24).replace("#!OML:ASF test.asf\n", "#!OML:ASF test.asf\n# Aufnahme: Kniebeuge, Müller\n")
    p.write_bytes(b"\xef\xbb\xbf" + text.encode("utf-8"))
    assert parse_amc_values(p).shape == (24, 62)
    bad = tmp_path / "u.amc"
    bad.write_bytes(text.replace("lfoot 1.5", "lfoot 1.5é").encode("utf-8"))
    with pytest.raises(AMCError, match="non-ASCII characters outside a comment"):
        parse_amc_values(bad)


def test_a_binary_labels_file_is_named(tmp_path: Path) -> None:
    p = tmp_path / "labels.txt"
    p.write_bytes(bytes(range(128, 256)))
    with pytest.raises(AMCError, match=r"labels.txt: not a text label file"):
        load_labels(p, 24)


# ---------------------------------------------------- kill and resume anywhere
def test_kill_at_random_points_and_resume_gives_the_uninterrupted_model(tmp_path: Path) -> None:
    args = ["--markov", "250", "--seed", "4", "--no-video", "--checkpoint-every", "5"]
    full = tmp_path / "full"
    assert main(["learn", *args, "--out", str(full)]) == 0
    rng = np.random.default_rng(7)
    for k, delay in enumerate(rng.uniform(0.0, 1.5, size=2)):
        out = tmp_path / f"killed{k}"
        proc = _learn([*args, "--out", str(out)])
        _wait_for_checkpoint(out, proc)
        time.sleep(float(delay))
        assert proc.poll() is None, "the run ended before it could be killed: make the stream longer"
        proc.send_signal(signal.SIGKILL)
        proc.communicate(timeout=30)
        assert (out / LOCK).exists()  # a killed run cannot clean up: the next one takes the lock over
        assert zipfile.is_zipfile(out / "learner.npz")  # never half-written
        killed = IncrementalHHMMLearner.load(out / "learner.npz")
        assert not killed.finished
        assert main(["learn", "--resume", str(out), "--no-video"]) == 0
        assert not list(out.glob("*.tmp")) and not (out / LOCK).exists()
        same_model(
            IncrementalHHMMLearner.load(full / "learner.npz"),
            IncrementalHHMMLearner.load(out / "learner.npz"),
        )


def edited_clip(dst: Path, bone: str, frames: range, edit) -> Path:
    """The first 10 s of CMU trial 13_30 with ``bone``'s line of the given (1-based) frames edited.

    ``edit`` takes the line's tokens (the bone name first) and returns the new tokens.
    """
    lines = (default_data_dir() / "13_30.amc").read_text().splitlines(keepends=True)
    head = [i for i, line in enumerate(lines) if line.strip() == "1201"][0]
    lines, seen = lines[:head], 0
    for i, line in enumerate(lines):
        parts = line.split()
        if parts and parts[0] == bone:
            seen += 1
            if seen in frames:
                lines[i] = " ".join(edit(parts)) + "\n"
    dst.write_text("".join(lines))
    return dst


def test_the_job_refuses_a_bad_amc_frame_then_skips_it_when_asked(tmp_path: Path, capsys) -> None:
    # frame 300's first lower-back angle
    amc = edited_clip(tmp_path / "bad.amc", "lowerback", range(300, 301), lambda p: [p[0], "1e30", *p[2:]])
    out = tmp_path / "run"
    assert main(["learn", "--source", "amc", str(amc), "--no-video", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "frame 300, lowerback channel 1: 1e+30 degrees" in err and "--skip-bad-frames" in err
    assert not out.exists()
    assert (
        main(["learn", "--source", "amc", str(amc), "--no-video", "--out", str(out), "--skip-bad-frames"])
        == 0
    )
    lr = IncrementalHHMMLearner.load(out / "learner.npz")
    assert lr.n_frames == load_amc(amc, labels=False, bad_frames="skip").n_frames > 250
    assert IncrementalHHMMLearner.read_extra(out / "learner.npz")["skip_bad_frames"] is True


def test_two_runs_into_one_folder_the_second_is_refused(tmp_path: Path) -> None:
    out = tmp_path / "run"
    first = _learn(
        ["--markov", "300", "--seed", "5", "--no-video", "--checkpoint-every", "1", "--out", str(out)]
    )
    _wait_for_checkpoint(out, first)
    assert first.poll() is None
    second = _learn(["--markov", "3", "--no-video", "--overwrite", "--out", str(out)])
    text, _ = second.communicate(timeout=60)
    assert second.returncode == 2 and f"in use by another run (process {first.pid})" in text
    first.send_signal(signal.SIGTERM)
    first.communicate(timeout=60)
    assert IncrementalHHMMLearner.load(out / "learner.npz").n_frames > 0  # the first run's work is intact


def test_skip_bad_frames_skips_what_the_learner_refuses_and_resumes_in_place(tmp_path: Path, capsys) -> None:
    """A root 3000 units up passes the AMC bounds but not the learner's (a root height of 76 m)."""
    amc = edited_clip(tmp_path / "high.amc", "root", range(400, 405), lambda p: [p[0], p[1], "3000", *p[3:]])
    out = tmp_path / "run"
    assert main(["learn", "--source", "amc", str(amc), "--no-video", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "not a pose" in err and f"--resume {out} --skip-bad-frames" in err
    stopped = IncrementalHHMMLearner.load(out / "learner.npz")
    assert 0 < stopped.n_frames < 110  # saved as it was before the bad frame
    assert main(["learn", "--resume", str(out), "--skip-bad-frames", "--no-video"]) == 0
    resumed = IncrementalHHMMLearner.load(out / "learner.npz")
    extra = IncrementalHHMMLearner.read_extra(out / "learner.npz")
    n_source = load_amc(amc, labels=False).n_frames
    assert extra["skipped_frames"] and resumed.n_frames == n_source - len(extra["skipped_frames"])
    fresh = tmp_path / "fresh"
    assert (
        main(["learn", "--source", "amc", str(amc), "--skip-bad-frames", "--no-video", "--out", str(fresh)])
        == 0
    )
    same_model(IncrementalHHMMLearner.load(fresh / "learner.npz"), resumed)
    report = json.loads((fresh / "report.json").read_text())
    assert report["skipped_frames"] == len(extra["skipped_frames"])
    # no prediction is scored against a frame other than its own: none for a skipped frame, none
    # for the frame after a skipped run (its prediction was made for the skipped one)
    sk = extra["skipped_frames"]
    runs = sum(1 for i, f in enumerate(sk) if i == 0 or f != sk[i - 1] + 1)
    assert resumed.prediction["n"] == resumed.n_frames - 1 - runs


def test_a_checkpoint_where_a_live_path_switched_before_the_root_loads_and_goes_on(tmp_path: Path) -> None:
    """Markov seed 5, frame 1666: the segmenter's root was forced past a live state's last switch.

    The loader refused that (real) state, so a run stopped there left a checkpoint that would not
    load; the check now accepts it, and the loaded learner goes on as the uninterrupted one.
    """
    m = markov_script(300, seed=5).slice(0, 1800)  # the stream of test_two_runs_into_one_folder
    F = pose_features(m).values
    run = IncrementalHHMMLearner()
    for t in range(1667):
        run.observe(F[t], m.label_name(t))
        run.act(F[t])
    v = run.segmenter._viterbi
    assert v._tau.min() < v._root  # the state this test is about
    run.save(tmp_path / "learner.npz")
    resumed = IncrementalHHMMLearner.load(tmp_path / "learner.npz")
    for t in range(1667, 1800):
        for lr in (run, resumed):
            lr.observe(F[t], m.label_name(t))
            lr.act(F[t])
    same_model(run, resumed)
    assert [s["end"] for s in run.segments] == [s["end"] for s in resumed.segments]


# ------------------------------------------------------- checkpoints by the wall clock
class _Clock:
    """``time`` for agents.commands.learn whose clock moves one second each time it is read."""

    def __init__(self) -> None:
        self.now = 0.0

    def perf_counter(self) -> float:
        self.now += 1.0
        return self.now


@pytest.mark.parametrize(("every", "want"), [(None, "wall"), ("0", 0), ("5", "motion")])
def test_checkpoints_follow_the_wall_clock_unless_seconds_of_motion_are_asked_for(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, every, want
) -> None:
    import agents.commands.learn as learn

    monkeypatch.setattr(learn, "time", _Clock())
    saved: list[int] = []
    real = IncrementalHHMMLearner.save

    def save(self, path, extra=None):
        saved.append(self.n_frames)
        return real(self, path, extra)

    monkeypatch.setattr(IncrementalHHMMLearner, "save", save)
    out = tmp_path / "run"
    args = ["learn", "--markov", "12", "--seed", "1", "--no-video", "--out", str(out)]
    assert main([*args, *([] if every is None else ["--checkpoint-every", every])]) == 0
    n = saved.pop()  # the last save: the end of the stream
    assert n == IncrementalHHMMLearner.load(out / "learner.npz").n_frames
    if want == "wall":  # a frame per second of this clock: a save every WALL_CHECKPOINT frames or so
        gaps = np.diff([0, *saved])
        assert len(saved) >= n // 40 and gaps.min() >= learn.WALL_CHECKPOINT - 2
        assert IncrementalHHMMLearner.read_extra(out / "learner.npz")["checkpoint_every"] is None
    elif want == "motion":  # every 5 s of motion at 30 frames a second, whatever the clock says
        assert saved == list(range(150, n, 150))[: len(saved)] and len(saved) == (n - 1) // 150
    else:
        assert saved == []
