"""The loader keeps its promises under crafted files (issue 38).

A file either fails to load with :class:`~hhmm_gym.errors.FormatError` naming the field, or the
learner it gives goes on: more frames, flush, act, save and load again, with no exception, no hang
and no NaN. First each reported case, then a fuzz (hypothesis) over every field a learner file
stores: every leaf of its JSON tree and every array, mutated in value, dtype, shape or type, or
removed. Each load is bounded in time and memory.
"""

from __future__ import annotations

import contextlib
import dataclasses
import faulthandler
import itertools
import json
import shutil
import signal
import subprocess
import sys
import tracemalloc
import zipfile
from datetime import timedelta
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from agents.cli import main
from hhmm_gym.errors import FormatError
from hhmm_gym.evaluation.recognition import recognise_watched
from hhmm_gym.learner import IncrementalHHMMLearner, LearnerConfig
from hhmm_gym.motion import paper_protocol, pose_features
from hhmm_gym.primitives import LibraryConfig
from tests.test_reliability import _obj

REPO = Path(__file__).resolve().parents[1]
RATE = 10.0
# A small learner: 8 pose features at 10 Hz, few exemplars kept; its file has about 200 arrays.
CONFIG = LearnerConfig(
    rate=RATE,
    library=LibraryConfig(max_exemplars=4, max_unknown=6, held_out_folds=0, n_iter=5),
    max_history=8,
)
LOAD_SECONDS = 10.0  # a load, or a load and what follows it, that takes longer has hung


# --------------------------------------------------------------------------- helpers
class Quiet(tuple):
    """A fixture's value that a failing hypothesis example prints in a few characters."""

    def __repr__(self) -> str:
        return f"<{len(self)} items>"


@pytest.fixture(scope="module")
def stream() -> tuple[np.ndarray, list]:
    """The paper protocol at 10 Hz, 8 of its most varied pose features, and its labels."""
    m = paper_protocol(1, rate=RATE)
    F = pose_features(m).values
    cols = np.sort(np.argsort(F.std(axis=0))[::-1][:8])
    return Quiet((F[:, cols], [m.label_name(t) for t in range(m.n_frames)]))


def learned(config: LearnerConfig, stream, path: Path) -> Path:
    """A learner file with every part in use: calibrated segmenter, primitives, tables, a prediction."""
    F, labels = stream
    lr = IncrementalHHMMLearner(config)
    for t in range(600):
        lr.observe(F[t], labels[t])
        lr.act(F[t])
    assert lr.segmenter._viterbi is not None and lr.library.n_primitives >= 2 and lr.tables
    assert lr._pending_prediction is not None
    return lr.save(path)


@pytest.fixture(scope="module")
def small(stream, tmp_path_factory) -> Path:
    return learned(CONFIG, stream, tmp_path_factory.mktemp("small") / "learner.npz")


def read(path: Path) -> tuple[dict, dict[str, np.ndarray]]:
    """A learner file's JSON tree and its arrays."""
    with np.load(path, allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files}
    return json.loads(bytes(arrays.pop("__meta__")).decode()), arrays


def write(path: Path, meta: dict, arrays: dict[str, np.ndarray]) -> Path:
    arrays = {**arrays, "__meta__": np.frombuffer(json.dumps(meta).encode(), dtype=np.uint8)}
    with open(path, "wb") as f:
        np.savez(f, **arrays)
    return path


def objects(meta: dict, suffix: str) -> list[dict]:
    """The attribute dicts of every object of a class (by the end of its name) in a file's tree."""
    return [d["attrs"] for d in _obj(meta, suffix)]


@contextlib.contextmanager
def deadline(seconds: float):
    """Fail with TimeoutError past ``seconds``; a hang in compiled code kills the run (with a traceback)."""

    def expired(signum, frame):
        raise TimeoutError(f"still running after {seconds:g} s: it hangs")

    old = signal.signal(signal.SIGALRM, expired)
    signal.setitimer(signal.ITIMER_REAL, seconds)
    faulthandler.dump_traceback_later(6 * seconds, exit=True)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, old)
        faulthandler.cancel_dump_traceback_later()


def _status(key: str) -> int:
    """A size from /proc/self/status, in bytes."""
    with open("/proc/self/status") as f:
        return next(int(line.split()[1]) << 10 for line in f if line.startswith(key + ":"))


def _reset_peak() -> int | None:
    """Reset this process's peak resident size (VmHWM) to its current one and return it; None off Linux."""
    try:
        with open("/proc/self/clear_refs", "w") as f:
            f.write("5")
        return _status("VmRSS")
    except (OSError, StopIteration, ValueError):
        return None


@contextlib.contextmanager
def memory_bound(limit: int, traced: bool = False):
    """Fail if the code inside raises the process's peak memory by more than ``limit`` bytes.

    From the kernel's peak resident size where it can be reset (Linux, at no cost), and from
    tracemalloc where ``traced`` or off Linux: tracemalloc also counts memory allocated and not
    yet touched (a large ``np.zeros``), but a load runs several times slower under it.
    """
    before = _reset_peak()
    traced = traced or before is None
    if traced:
        tracemalloc.start()
    try:
        yield
    finally:
        rise = 0 if before is None else _status("VmHWM") - before
        if traced:
            rise = max(rise, tracemalloc.get_traced_memory()[1])
            tracemalloc.stop()
        assert rise < limit, f"peaked {rise / 2**20:.0f} MiB above where it started"


_LOADS = itertools.count()


def load_bounded(path: Path) -> IncrementalHHMMLearner:
    """Load within the time bound, with peak memory of a few times the file's size (every fourth
    load traced allocation by allocation)."""
    traced = next(_LOADS) % 4 == 0
    with memory_bound(8 * path.stat().st_size + (64 << 20), traced), deadline(LOAD_SECONDS):
        return IncrementalHHMMLearner.load(path)


def go_on(lr: IncrementalHHMMLearner, stream, tmp: Path, n: int = 200) -> None:
    """Everything a caller may do next, with no exception and no NaN; then save and load again."""
    F, labels = stream
    start = lr.n_frames
    with deadline(4 * LOAD_SECONDS):
        if not lr.finished:
            for t in range(start, start + n):
                lr.observe(F[t % len(F)], labels[t % len(F)])
                assert np.isfinite(lr.act(F[t % len(F)])).all()
            lr.flush()
        if lr.n_frames:
            assert np.isfinite(lr.act(lr._recent[-1])).all()
        assert all(np.isfinite(v) for v in lr.prediction.values()), lr.prediction
        names = lr.primitive_names()
        for t in lr.tables:
            assert all(0 <= i < len(names) for i in [*t["sequence"], *t.get("ids", [])])
            assert np.isfinite(t["transmat"]).all()
        recognise_watched(lr)
        for p in lr.library.primitives:
            assert np.isfinite(lr.library.trajectory(p)).all()
        if lr.library.n_primitives and sum(len(f) >= 2 for f in lr.history) >= 2:
            assert np.isfinite(lr.offline_upper().transmat_).all()
        back = IncrementalHHMMLearner.load(lr.save(tmp / "again.npz"))
    assert back.n_frames == lr.n_frames and back.prediction == lr.prediction


# ----------------------------------------------------------------- the reported cases
def _set(cls: str, attr: str, value):
    def edit(meta, arrays):
        objects(meta, cls)[0][attr] = value

    return edit


def _drop(cls: str, attr: str):
    def edit(meta, arrays):
        del objects(meta, cls)[0][attr]

    return edit


def _array(cls: str, attr: str, fn):
    def edit(meta, arrays):
        key = objects(meta, cls)[0][attr]["__array__"]
        arrays[key] = fn(arrays[key])

    return edit


CASES = {  # issue 38's cases: the edit, and the field the refusal must name
    "segmenter tau negative": (_array(":SwitchViterbi", "_tau", lambda a: -a), "_tau"),
    "max_history 1e20": (_set(":LearnerConfig", "max_history", 10**20), "max_history"),
    "history null": (_set(":IncrementalHHMMLearner", "history", None), "history"),
    "a string prediction": (_set(":IncrementalHHMMLearner", "prediction", "x"), "prediction"),
    "missing means": (_drop(":GaussianHMM", "means_"), "means_"),
    "integer labels": (_set(":IncrementalHHMMLearner", "_labels", 7), "_labels"),
    "integer label entries": (_set(":IncrementalHHMMLearner", "_labels", [1, 2, 3]), "_labels"),
    "a NaN cost": (_array(":SwitchViterbi", "_cost", lambda a: np.full_like(a, np.nan)), "_cost"),
    "a NaN pending prediction": (
        _array(":IncrementalHHMMLearner", "_pending_prediction", lambda a: np.full_like(a, np.nan)),
        "_pending_prediction",
    ),
}


@pytest.mark.parametrize("case", sorted(CASES))
def test_each_reported_file_is_refused_naming_the_field(small: Path, stream, tmp_path: Path, case: str):
    edit, field = CASES[case]
    meta, arrays = read(small)
    edit(meta, arrays)
    bad = write(tmp_path / "bad.npz", meta, arrays)
    try:
        lr = load_bounded(bad)
    except FormatError as exc:
        assert field in str(exc), exc
        return
    go_on(lr, stream, tmp_path)  # before the fix: a crash, a hang or a NaN here
    pytest.fail(f"{case}: loaded, and went on")


def _bomb(path: Path, src: Path, megabytes: int = 256) -> Path:
    """``src`` with one array replaced by ``megabytes`` of zeros deflated into a fraction of a MB."""
    meta, arrays = read(src)
    key = objects(meta, ":IncrementalHHMMLearner")[0]["_pending_prediction"]["__array__"]
    n = (megabytes << 20) // 8
    header = np.lib.format.header_data_from_array_1_0(np.zeros(1))
    header["shape"] = (n,)
    with zipfile.ZipFile(path, "w", zipfile.ZIP_DEFLATED, compresslevel=1) as z:
        for k, a in {**arrays, "__meta__": np.frombuffer(json.dumps(meta).encode(), np.uint8)}.items():
            with z.open(f"{k}.npy", "w", force_zip64=True) as f:
                if k != key:
                    np.lib.format.write_array(f, a, allow_pickle=False)
                    continue
                np.lib.format.write_array_header_1_0(f, header)
                chunk = bytes(1 << 20)
                for _ in range(megabytes):
                    f.write(chunk)
    return path


def test_a_zip_bomb_is_refused_before_it_is_decompressed(small: Path, tmp_path: Path):
    bomb = _bomb(tmp_path / "bomb.npz", small)
    assert bomb.stat().st_size < (4 << 20)
    tracemalloc.start()  # every allocation counted, however short-lived
    try:
        with pytest.raises(FormatError, match="compress"):
            IncrementalHHMMLearner.load(bomb)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert peak < (32 << 20), f"peaked at {peak / 2**20:.0f} MiB"


def test_an_array_declaring_more_than_it_holds_is_refused(small: Path, tmp_path: Path):
    """An npy header that claims a larger shape than its bytes is refused from the header alone."""
    with zipfile.ZipFile(small) as z:
        members = {n: z.read(n) for n in z.namelist()}
    name = next(n for n in members if n != "__meta__.npy")
    data = members[name]
    head = data[: data.index(b"\n") + 1]
    shape = head[head.index(b"'shape': (") :].split(b")")[0] + b")"
    lie = head.replace(shape, b"'shape': (1000000,)").rstrip().ljust(len(head) - 1) + b"\n"
    assert len(lie) == len(head)
    members[name] = lie + data[len(head) :]
    with zipfile.ZipFile(tmp_path / "lie.npz", "w") as z:  # a sound zip (its CRCs right)
        for n, b in members.items():
            z.writestr(n, b)
    with pytest.raises(FormatError, match=r"declares shape \(1000000,\)"):
        IncrementalHHMMLearner.load(tmp_path / "lie.npz")


# ------------------------------------------------------------- the same through --resume
@pytest.fixture(scope="module")
def run20(tmp_path_factory) -> Path:
    """A learn run stopped at 20 s (two primitives, a calibrated segmenter, a pending prediction)."""
    out = tmp_path_factory.mktemp("cli") / "run"
    assert main(["learn", "--stop-at", "20", "--no-video", "--out", str(out)]) == 0
    return out


def _broken_run(run20: Path, tmp_path: Path, case: str) -> Path:
    run = tmp_path / "run"
    shutil.copytree(run20, run)
    meta, arrays = read(run / "learner.npz")
    CASES[case][0](meta, arrays)
    write(run / "learner.npz", meta, arrays)
    return run


@pytest.mark.parametrize("case", sorted(set(CASES) - {"segmenter tau negative"}))
def test_resume_refuses_each_reported_file_in_one_line(run20: Path, tmp_path: Path, capsys, case: str):
    run = _broken_run(run20, tmp_path, case)
    report = (run / "report.json").read_text()
    assert main(["learn", "--resume", str(run), "--no-video"]) == 2
    err = capsys.readouterr().err
    assert CASES[case][1] in err and "Traceback" not in err and len(err.strip().splitlines()) == 1, err
    assert (run / "report.json").read_text() == report  # no NaN written into it, nothing else either


def test_resume_refuses_a_zip_bomb_in_one_line(run20: Path, tmp_path: Path, capsys):
    run = tmp_path / "run"
    shutil.copytree(run20, run)
    _bomb(run / "learner.npz", run20 / "learner.npz")
    assert main(["learn", "--resume", str(run), "--no-video"]) == 2
    err = capsys.readouterr().err
    assert "zip bomb" in err and "Traceback" not in err and len(err.strip().splitlines()) == 1, err


def test_resume_of_a_negative_tau_is_refused_not_a_hang(run20: Path, tmp_path: Path):
    run = _broken_run(run20, tmp_path, "segmenter tau negative")
    try:
        proc = subprocess.run(
            [sys.executable, "-m", "agents.cli", "learn", "--resume", str(run), "--no-video"],
            cwd=REPO,
            capture_output=True,
            text=True,
            timeout=120,
        )
    except subprocess.TimeoutExpired:
        pytest.fail("--resume hangs on a checkpoint with a negative tau")
    assert proc.returncode == 2 and "_tau" in proc.stderr and "Traceback" not in proc.stderr, proc.stderr


# ------------------------------------------------------------------------ the fuzz
# What a stored value may be replaced with: the same kind out of range, another type, or nothing.
VALUES = {
    "NaN": {"__float__": "nan"},
    "inf": {"__float__": "inf"},
    "-inf": {"__float__": "-inf"},
    "1e300": {"__float__": "1e300"},
    "-1e300": {"__float__": "-1e300"},
    "0.5": {"__float__": "0.5"},
    "1e-300": {"__float__": "1e-300"},
    "10**20": 10**20,
    "-10**20": -(10**20),
    "-1": -1,
    "0": 0,
    "1": 1,
    "True": True,
    "False": False,
    "None": None,
    "a string": "x",
    "an empty string": "",
    "a list": [1, 2],
    "an empty list": [],
    "a dict": {"__dict__": [[1, 2]]},
    "a tuple": {"__tuple__": [1]},
    "a deque": {"__deque__": [1], "maxlen": None},
    "a missing array": {"__array__": "nowhere"},
    "a reference": {"__ref__": 0},
    "an unknown entry": {"__what__": 1},
}
RELATIVE = ("negated", "plus one", "minus one", "times 1e6", "times 1e-6")
CONTAINER = ("emptied", "first dropped", "last dropped", "first repeated")
ARRAY = (
    "one NaN", "one inf", "one -inf", "one 1e300", "one negative", "one 2**62", "negated", "times 1e6",
    "zeros", "ones", "all NaN", "plus one",
    "float32", "float16", "int64", "int32", "uint8", "bool", "complex", "text", "big-endian",
    "flattened", "first row dropped", "last row dropped", "a row added", "transposed", "an axis added",
    "a scalar", "empty", "the member removed",
)  # fmt: skip


def _fields(meta: dict) -> dict[str, list[list]]:
    """Every stored field: a name (class.attribute, list positions as [*]) -> the paths of its values."""
    out: dict[str, list[list]] = {}

    def walk(x, path: list, name: str) -> None:
        out.setdefault(name, []).append(path)
        if isinstance(x, list):
            for i, v in enumerate(x):
                walk(v, [*path, i], f"{name}[*]")
        elif isinstance(x, dict) and "__object__" in x:
            cls = x["__object__"].split(":")[1]
            for k, v in x["attrs"].items():
                walk(v, [*path, "attrs", k], f"{cls}.{k}")
        elif isinstance(x, dict) and not {"__array__", "__float__", "__ref__"} & set(x):
            for k, v in x.items():
                if k in ("__dict__", "__tuple__", "__deque__", "__counter__"):
                    for i, item in enumerate(v):
                        walk(item, [*path, k, i], f"{name}[*]")
                elif k != "__method__":
                    walk(v, [*path, k], f"{name}.{k}")

    walk(meta, [], "file")
    del out["file"]  # the tree as a whole is the truncation tests' business
    return out


def _relative(v, how: str):
    x = float(v["__float__"]) if isinstance(v, dict) else v
    y = {"negated": -x, "plus one": x + 1, "minus one": x - 1, "times 1e6": x * 1e6, "times 1e-6": x * 1e-6}
    y = y[how]
    return int(y) if isinstance(x, int) and how not in ("times 1e-6",) else {"__float__": repr(float(y))}


def _items(v) -> list | None:
    """The list a container value holds its items in (None for a scalar)."""
    if isinstance(v, list):
        return v
    if isinstance(v, dict):
        for k in ("__dict__", "__tuple__", "__deque__", "__counter__"):
            if k in v:
                return v[k]
    return None


def _mutate_array(a: np.ndarray, how: str, i: int) -> np.ndarray | None:
    f = a.astype(np.float64) if a.dtype.kind != "f" else a.copy()
    if how.startswith("one "):
        if a.size == 0:
            return f
        value = {"NaN": np.nan, "inf": np.inf, "-inf": -np.inf, "1e300": 1e300, "negative": -1.0}
        if how == "one 2**62":
            out = a.astype(np.int64)
            out.flat[i % a.size] = 2**62
            return out
        f.flat[i % a.size] = value[how[4:]] if how != "one negative" else -abs(f.flat[i % a.size]) - 1
        return f
    whole = {
        "negated": lambda: ~a if a.dtype == bool else -a,
        "times 1e6": lambda: f * 1e6,
        "zeros": lambda: np.zeros_like(a),
        "ones": lambda: np.ones_like(a),
        "all NaN": lambda: np.full(a.shape, np.nan),
        "plus one": lambda: f + 1,
        "float32": lambda: a.astype(np.float32),
        "float16": lambda: a.astype(np.float16),
        "int64": lambda: f.astype(np.int64),
        "int32": lambda: np.nan_to_num(f).clip(-(2**31), 2**31 - 1).astype(np.int32),
        "uint8": lambda: np.nan_to_num(f).clip(0, 255).astype(np.uint8),
        "bool": lambda: a.astype(bool),
        "complex": lambda: a.astype(np.complex128) + 1j,
        "text": lambda: a.astype(str),
        "big-endian": lambda: a.astype(a.dtype.newbyteorder(">")),
        "flattened": lambda: a.ravel(),
        "first row dropped": lambda: a[1:],
        "last row dropped": lambda: a[:-1],
        "a row added": lambda: np.concatenate([a, a[-1:]]) if a.ndim and len(a) else np.zeros((1, 1)),
        "transposed": lambda: a.T.copy(),
        "an axis added": lambda: a[None],
        "a scalar": lambda: np.array(a.ravel()[0] if a.size else 0.0),
        "empty": lambda: a[:0],
    }
    return whole[how]()


def mutations(v) -> tuple[str, ...]:
    """What may be done to a stored value ``v`` (an array reference, a number, a container...)."""
    if isinstance(v, dict) and "__array__" in v:
        return ARRAY
    out = ("removed", *VALUES)
    if isinstance(v, (int, float)) and not isinstance(v, bool) or isinstance(v, dict) and "__float__" in v:
        out += RELATIVE
    return out + CONTAINER if _items(v) else out


def mutate(meta: dict, arrays: dict, path: list, how: str, i: int) -> None:
    """Apply mutation ``how`` (one of :func:`mutations`) to the value at ``path``; ``i`` picks an element."""
    parent = meta
    for k in path[:-1]:
        parent = parent[k]
    v = parent[path[-1]]
    items = _items(v)
    if how == "the member removed":
        del arrays[v["__array__"]]
    elif isinstance(v, dict) and "__array__" in v:
        arrays[v["__array__"]] = _mutate_array(arrays[v["__array__"]], how, i)
    elif how == "removed":
        del parent[path[-1]]
    elif how in RELATIVE:
        parent[path[-1]] = _relative(v, how)
    elif how == "emptied":
        items.clear()
    elif how == "first dropped":
        items.pop(0)
    elif how == "last dropped":
        items.pop()
    elif how == "first repeated":
        items.append(json.loads(json.dumps(items[0])))
    else:
        parent[path[-1]] = VALUES[how]


@pytest.fixture(scope="module")
def fields(small: Path, stream, tmp_path_factory) -> tuple[dict, dict, dict]:
    """Each file's JSON tree (as text) and arrays, and every field: name -> (file, paths to its values).

    The small learner's file, and for the fields only they have (their primitives' models), the
    same learner with mixture and with factorial primitives.
    """
    files = {"hmm": small}
    for model in ("gmm-hmm", "fhmm"):
        config = dataclasses.replace(CONFIG, library=dataclasses.replace(CONFIG.library, model=model))
        files[model] = learned(config, stream, tmp_path_factory.mktemp(model) / "learner.npz")
    texts, arrays, found = {}, {}, {}
    for kind, path in files.items():
        meta, arrays[kind] = read(path)
        texts[kind] = json.dumps(meta)
        for name, paths in _fields(meta).items():
            if kind == "hmm" or name not in found:
                found[name if kind == "hmm" else f"{kind} {name}"] = (kind, paths)
    return Quiet((texts, arrays, found))


@settings(
    max_examples=250,
    derandomize=True,
    database=None,
    deadline=timedelta(seconds=4 * LOAD_SECONDS),  # and each load has its own bound (deadline())
    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
)
@given(data=st.data())
def test_fuzz_every_stored_field_is_refused_or_loads_into_a_learner_that_goes_on(
    fields, stream, tmp_path: Path, data
) -> None:
    texts, arrays, found = fields
    name = data.draw(st.sampled_from(sorted(found)), label="field")
    kind, paths = found[name]
    meta, arrays = json.loads(texts[kind]), dict(arrays[kind])
    path = data.draw(st.sampled_from(paths), label="where")
    parent = meta
    for k in path[:-1]:
        parent = parent[k]
    how = data.draw(st.sampled_from(mutations(parent[path[-1]])), label="mutation")
    mutate(meta, arrays, path, how, data.draw(st.integers(0, 10**6), label="element"))
    bad = write(tmp_path / "fuzz.npz", meta, arrays)
    try:
        lr = load_bounded(bad)
    except FormatError:
        return
    go_on(lr, stream, tmp_path)
