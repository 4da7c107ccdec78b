"""The learner agent and the main job: end to end, save/load, kill-and-resume, bad files."""

from __future__ import annotations

import json
import zipfile

import numpy as np
import pytest

from agents import IncrementalHHMMLearner, LearnerConfig
from agents.cli import main
from hhmm_gym.motion import markov_script, paper_protocol, pose_features
from hhmm_gym.persistence import FormatError
from hhmm_gym.primitives import LibraryConfig
from hhmm_gym.runs import read_csv


@pytest.fixture(scope="module")
def stream():
    m = paper_protocol(1).slice(0, 1500)  # arm raises and bows, ~50 s
    return m, pose_features(m).values


def run(F, m, learner=None, start=0, stop=None):
    learner = learner or IncrementalHHMMLearner()
    for t in range(start, len(F) if stop is None else stop):
        learner.observe(F[t], m.label_name(t))
        learner.act(F[t])
    if stop is None:
        learner.flush()
    return learner


def same_model(a: IncrementalHHMMLearner, b: IncrementalHHMMLearner) -> None:
    assert a.n_frames == b.n_frames and a.segments == b.segments
    np.testing.assert_array_equal(a.upper.transmat_, b.upper.transmat_)
    np.testing.assert_array_equal(a.upper.row_counts_, b.upper.row_counts_)
    assert a.library.primitives == b.library.primitives
    for p in a.library.primitives:
        np.testing.assert_array_equal(a.library.model(p).means_, b.library.model(p).means_)
        np.testing.assert_array_equal(a.library.model(p).covars_, b.library.model(p).covars_)
    assert a.prediction == b.prediction


@pytest.fixture(scope="module")
def learned(stream):
    m, F = stream
    return run(F, m)


def test_learner_forms_primitives_and_learns_their_order(learned):
    names = [n.split(":")[-1] for n in learned.primitive_names()]
    assert sorted(names) == ["AL", "AR", "BL", "BR"]
    A, trained = learned.upper.transmat_, learned.upper.trained_
    idx = {n: i for i, n in enumerate(names)}
    assert trained.all()
    for a, b in (("AR", "AL"), ("AL", "AR"), ("BL", "BR"), ("BR", "BL")):
        assert A[idx[a], idx[b]] > 0.9
    p = learned.prediction
    assert p["n"] == 1499 and p["sse"] < p["copy_sse"]  # better than copying the frame
    assert p["sse"] < p["velocity_sse"]  # and the primitives add to the observed step


def test_save_load_round_trips_exactly(learned, tmp_path):
    path = learned.save(tmp_path / "l.npz", extra={"note": "x"})
    back = IncrementalHHMMLearner.load(path)
    same_model(learned, back)
    assert IncrementalHHMMLearner.read_extra(path)["note"] == "x"
    assert learned.save(tmp_path / "new" / "folder" / "l.npz").is_file()  # its folders made
    with pytest.raises(NotADirectoryError, match="a part of that path is a file, not a folder"):
        learned.save(path / "l.npz")  # under the file just written
    assert (
        back.library.recognise(learned.history[20]).primitive
        == learned.library.recognise(learned.history[20]).primitive
    )


@pytest.mark.parametrize("kill_at", [100, 700, 1320])
def test_kill_and_resume_gives_the_same_model(stream, learned, kill_at, tmp_path):
    m, F = stream
    first = run(F, m, stop=kill_at)
    first.save(tmp_path / "ckpt.npz")
    del first  # the process dies; only the checkpoint is left
    resumed = run(F, m, learner=IncrementalHHMMLearner.load(tmp_path / "ckpt.npz"), start=kill_at)
    same_model(learned, resumed)


def test_bad_files_are_refused(learned, tmp_path):
    good = learned.save(tmp_path / "good.npz")
    raw = good.read_bytes()
    (tmp_path / "trunc.npz").write_bytes(raw[: len(raw) // 2])
    with pytest.raises(FormatError, match="corrupt or truncated"):
        IncrementalHHMMLearner.load(tmp_path / "trunc.npz")
    (tmp_path / "empty.npz").write_bytes(b"")
    with pytest.raises(FormatError):
        IncrementalHHMMLearner.load(tmp_path / "empty.npz")
    with pytest.raises(FileNotFoundError):
        IncrementalHHMMLearner.load(tmp_path / "missing.npz")
    # a newer format version, and a file that asks for a class outside the allow-list
    with zipfile.ZipFile(good) as z:
        meta = json.loads(z.read("__meta__.npy")[128:].decode(errors="ignore").strip("\x00 \n"))
    for change, match in (({"version": 99}, "version 99"), ({"format": "other"}, "not 'hhmm-gym-learner'")):
        bad = {**meta, **change}
        arrays = dict(np.load(good, allow_pickle=False))
        arrays["__meta__"] = np.frombuffer(json.dumps(bad).encode(), dtype=np.uint8)
        np.savez(tmp_path / "bad.npz", **arrays)
        with pytest.raises(FormatError, match=match):
            IncrementalHHMMLearner.load(tmp_path / "bad.npz")
    evil = {**meta, "state": {"__object__": "os:system", "ref": 0, "attrs": {}}}
    arrays["__meta__"] = np.frombuffer(json.dumps(evil).encode(), dtype=np.uint8)
    np.savez(tmp_path / "evil.npz", **arrays)
    with pytest.raises(FormatError, match="does not load"):
        IncrementalHHMMLearner.load(tmp_path / "evil.npz")


def test_a_bad_frame_loses_nothing(stream):
    m, F = stream
    lr = IncrementalHHMMLearner()
    for t in range(200):
        lr.observe(F[t])
    with pytest.raises(ValueError, match="NaN"):
        lr.observe(np.full(59, np.nan))
    assert lr.n_frames == 200
    lr.observe(F[200])
    assert lr.n_frames == 201


def test_the_main_job_writes_its_run_folder(tmp_path, capsys):
    out = tmp_path / "run"
    rc = main(
        [
            "learn",
            "--markov",
            "24",
            "--seed",
            "3",
            "--min-exemplars",
            "4",
            "--no-video",
            "--out",
            str(out),
            "--checkpoint-every",
            "5",
        ]
    )
    assert rc == 0
    for f in ("learner.npz", "report.json", "assignments.csv", "tree.png", "segmentation.png"):
        assert (out / f).is_file(), f
    rep = json.loads((out / "report.json").read_text())
    assert (
        rep["n_primitives"] >= 1 and np.isfinite(rep["many_to_one_accuracy"]) and np.isfinite(rep["hamming"])
    )
    assert rep["prediction"]["mse"] > 0 and rep["realtime_factor"] > 1
    assert (out / "assignments.csv").read_text().startswith("# format: hhmm-gym/assignments, version: 2\n")
    rows = read_csv(out / "assignments.csv")
    assert len(rows) == rep["frames"] and rows[0].keys() == {
        "frame",
        "source_frame",
        "time_s",
        "segment",
        "primitive",
        "frame_primitive",
        "label",
    }
    # the per-frame labels name primitives the library has, from the first one's forming on
    per_frame = [int(r["frame_primitive"]) for r in rows]
    assert max(per_frame) < rep["n_primitives"] and per_frame[-1] >= 0 and per_frame[0] == -1
    text = capsys.readouterr().out
    assert "primitives:" in text and "many-to-one accuracy" in text and "per-frame online labels" in text
    assert 0 <= rep["per_frame"]["strict_many_to_one_accuracy"] <= 1


def test_the_main_job_resumes_from_its_checkpoint(tmp_path):
    full, part = tmp_path / "full", tmp_path / "part"
    args = ["learn", "--markov", "16", "--seed", "5", "--min-exemplars", "4", "--no-video"]
    main([*args, "--out", str(full)])
    main([*args, "--out", str(part), "--stop-at", "9"])
    main(["learn", "--resume", str(part), "--no-video"])
    same_model(
        IncrementalHHMMLearner.load(full / "learner.npz"), IncrementalHHMMLearner.load(part / "learner.npz")
    )


def test_config_reaches_every_stage():
    cfg = LearnerConfig(library=LibraryConfig(min_exemplars=3), rate=60.0)
    lr = IncrementalHHMMLearner(cfg)
    assert lr.library.config.min_exemplars == 3 and lr.segmenter.rate == 60.0
    m = markov_script(3, seed=0)
    assert lr.act(pose_features(m).values[0]).shape == (59,)


def test_act_before_observe_and_resume_at_the_last_frame(tmp_path):
    lr = IncrementalHHMMLearner()
    x = np.zeros(59)
    np.testing.assert_array_equal(lr.act(x), x)
    lr.observe(x)  # no crash: there was nothing to score
    full, part = tmp_path / "full", tmp_path / "part"
    args = ["learn", "--markov", "3", "--seed", "1", "--no-video"]
    main([*args, "--out", str(full)])
    total = IncrementalHHMMLearner.load(full / "learner.npz").n_frames
    main([*args, "--out", str(part), "--stop-at", str((total - 1) / 30.0)])
    main(["learn", "--resume", str(part), "--no-video"])
    same_model(
        IncrementalHHMMLearner.load(full / "learner.npz"), IncrementalHHMMLearner.load(part / "learner.npz")
    )


def _as_older_file(tmp_path, edit):
    """A learner file (600 frames of the paper protocol) with its JSON tree changed by ``edit``."""
    from tests.conftest import watched

    lr = watched(0, n_frames=600)
    with np.load(lr.save(tmp_path / "learner.npz")) as z:
        arrays = {k: z[k] for k in z.files}
    meta = edit(json.loads(bytes(arrays["__meta__"]).decode()))
    arrays["__meta__"] = np.frombuffer(json.dumps(meta).encode(), dtype=np.uint8)
    np.savez(tmp_path / "old.npz", **arrays)
    return lr, tmp_path / "old.npz"


def test_a_learner_saved_before_the_learner_moved_into_hhmm_gym_loads(tmp_path):
    """Files written when the learner lived in ``hhmm_gym.learner`` name its classes there (and
    call the library's tree ``nodes``, now ``nodes_``)."""

    def moved(meta):
        text = json.dumps(meta)
        assert "hhmm_gym.learner:IncrementalHHMMLearner" in text and '"nodes_": ' in text
        text = text.replace("hhmm_gym.learner:", "hhmm_gym.learner:").replace('"nodes_": ', '"nodes": ')
        return json.loads(text)

    lr, old = _as_older_file(tmp_path, moved)
    back = IncrementalHHMMLearner.load(old)
    assert type(back) is IncrementalHHMMLearner and back.n_frames == lr.n_frames
    assert back.library.n_primitives == lr.library.n_primitives


def test_a_learner_saved_with_the_unused_library_seed_loads(tmp_path):
    """LibraryConfig.seed was never read and is gone; files that have it still load."""
    found = []

    def add_seed(x):
        if isinstance(x, dict):
            if x.get("__object__") == "hhmm_gym.primitives.config:LibraryConfig":
                x["attrs"]["seed"] = 0
                found.append(x)
            for v in x.values():
                add_seed(v)
        elif isinstance(x, list):
            for v in x:
                add_seed(v)
        return x

    lr, old = _as_older_file(tmp_path, add_seed)
    assert found  # the file really holds a LibraryConfig with a seed
    back = IncrementalHHMMLearner.load(old)
    assert not hasattr(back.library.config, "seed") and back.n_frames == lr.n_frames


# ------------------------------------------------ frames at the boundary (issue 38, API)
def test_a_reused_frame_buffer_gives_what_fresh_frames_give(stream):
    """A caller that reads every frame into one buffer (as a sensor loop does) gets the same learner."""
    m, F = stream
    fresh, reused = IncrementalHHMMLearner(), IncrementalHHMMLearner()
    buf = np.empty(F.shape[1])
    for t in range(400):
        fresh.observe(F[t].copy(), m.label_name(t))
        fresh.act(F[t].copy())
        buf[:] = F[t]
        reused.observe(buf, m.label_name(t))
        reused.act(buf)
    assert reused.prediction == fresh.prediction and reused.prediction["copy_sse"] > 0
    assert reused.segments == fresh.segments
    for a, b in zip(reused._recent, fresh._recent, strict=True):
        np.testing.assert_array_equal(a, b)


def _strings(x):
    return x.astype(str)


def _object_strings(x):
    return np.array([str(v) for v in x], dtype=object)


@pytest.mark.parametrize(
    "make, match",
    [
        (lambda x: x.astype(complex), "complex"),
        (lambda x: x + 1e-3j, "complex"),
        (_strings, "text"),
        (lambda x: [str(v) for v in x], "text"),
        (_object_strings, "text"),
        (lambda x: np.full(len(x), np.datetime64("2024-01-01", "D")), "date"),
        (lambda x: np.full(len(x), np.timedelta64(1, "s")), "date"),
    ],
)
def test_a_frame_that_is_not_real_numbers_is_refused_and_changes_nothing(stream, make, match, recwarn):
    """Complex numbers, numeric strings and dates are refused at observe() and act(), with what to do."""
    m, F = stream
    lr, ref = IncrementalHHMMLearner(), IncrementalHHMMLearner()
    for t in range(300):
        if t == 150:
            with pytest.raises(ValueError, match=match):
                lr.observe(make(F[t]))
            with pytest.raises(ValueError, match=match):
                lr.act(make(F[t]))
        for learner in (lr, ref):
            learner.observe(F[t], m.label_name(t))
            learner.act(F[t])
    same_model(lr, ref)
    assert not [w for w in recwarn if "complex" in str(w.message).lower()]


def test_watched_frames_are_each_segments_frames_and_none_beyond_the_kept_history(stream):
    m, F = stream
    lr = run(F, m, IncrementalHHMMLearner(LearnerConfig(max_history=10)))
    frames = lr.watched_frames()
    assert len(frames) == len(lr.segments) > 10
    assert all(f is None for f in frames[:-10])
    for s, f in zip(lr.segments[-10:], frames[-10:], strict=True):
        np.testing.assert_array_equal(f, F[s["start"] : s["end"]])
