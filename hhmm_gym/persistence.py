"""Saving and loading learned state without pickle: one ``.npz`` holding arrays and a JSON tree.

Above the usual 400 lines on purpose: the file format, what may be written and read (the allow-
lists), and the checks of every loaded object stay in one place, so that nothing can be loaded that
is not listed here.

Objects are written as their attributes, recursively: numbers, strings,
lists, tuples, dicts (any keys), deques, Counters, numpy arrays (stored as
npz members), and instances of a fixed allow-list of hhmm-gym classes
(:data:`CLASSES`). Loading rebuilds exactly those classes and sets their
attributes; nothing else can be instantiated, so a file cannot run code
(the npz is read with ``allow_pickle=False``). Shared references (one
object reached twice) and bound methods of allowed objects are kept.
Writes go to a temporary file that is renamed into place, so a crash while
writing never leaves a broken file.
"""

from __future__ import annotations

import dataclasses
import importlib
import json
import os
import tempfile
import types
from collections import Counter, deque
from pathlib import Path
from typing import Any

import numpy as np

# The classes a learner file may contain, as module:qualname.
CLASSES = [
    "hhmm_gym.segmentation.segmenter:OnlineSegmenter",
    "hhmm_gym.segmentation.segmenter:_Series",
    "hhmm_gym.segmentation.config:SegmenterConfig",
    "hhmm_gym.segmentation.config:FrameSettings",
    "hhmm_gym.segmentation.stages:IdleRuns",
    "hhmm_gym.segmentation.stages:Assembler",
    "hhmm_gym.segmentation.stages:Segment",
    "hhmm_gym.segmentation.windows:WindowDistanceStream",
    "hhmm_gym.segmentation.viterbi:SwitchViterbi",
    "hhmm_gym.primitives.library:PrimitiveLibrary",
    "hhmm_gym.primitives.config:LibraryConfig",
    "hhmm_gym.primitives.tree:Node",
    "hhmm_gym.primitives.tree:Exemplar",
    "hhmm_gym.hmm.gaussian:GaussianHMM",
    "hhmm_gym.hmm.mixture:GMMHMM",
    "hhmm_gym.hmm.factorial:FactorialHMM",
    "hhmm_gym.upper.model:UpperHMM",
    "hhmm_gym.upper.graph:TransitionGraph",
    "hhmm_gym.upper.sequences:PartialSequences",
    "hhmm_gym.learner:IncrementalHHMMLearner",
    "hhmm_gym.learner:LearnerConfig",
]
# Classes that moved: the name an older file gives -> where the class lives now.
RENAMED = {
    "agents.learner:IncrementalHHMMLearner": "hhmm_gym.learner:IncrementalHHMMLearner",
    "agents.learner:LearnerConfig": "hhmm_gym.learner:LearnerConfig",
}
# Attributes renamed since files were first written: old name -> new name, per class.
ATTR_RENAMED = {"hhmm_gym.primitives.library:PrimitiveLibrary": {"nodes": "nodes_"}}
# Fields a class no longer has: an older file's value is dropped on load (it was never used).
DROPPED = {"hhmm_gym.primitives.config:LibraryConfig": {"seed"}}
# Attributes that are caches, rebuilt on demand, never written.
# caches, and the learner's monitor (derived from the learner, started again after loading)
SKIP = {"_bank", "_child_cache", "_checked", "_match", "_exemplar_banks", "_stack_cache", "monitor"}
# The attributes each class may have in a file; anything else is refused on save and on load.
# Fields added after files were first written, and the value that keeps an older file's behaviour
# (the class default would switch a saved learner to the new rules as it goes on learning).
LEGACY: dict[str, dict[str, object]] = {
    "hhmm_gym.primitives.config:LibraryConfig": {
        "recognition": "likelihood",
        "merge": False,
        "rerecognise": False,
        "merge_existing": False,
        "extremity_weight": 1.0,
    },
}

# A dataclass's fields are its allow-list.
ATTRIBUTES = {
    "hhmm_gym.segmentation.segmenter:OnlineSegmenter": {
        "_asm", "_calib_frame", "_cap", "_finished", "_frames", "_frames_start", "_held", "_idle", "_keep",
        "_kl_start", "_moving", "_pending", "_reach", "_smooth", "_viterbi", "_windows", "_xhist", "_xspan",
        "_zhist", "config", "fs", "n_features", "n_frames", "rate", "sigma_", "switch_cost_",
    },
    "hhmm_gym.segmentation.segmenter:_Series": {"data", "keep", "n", "start"},
    "hhmm_gym.segmentation.stages:IdleRuns": {"confirmed", "min_idle", "next", "run_start", "threshold"},
    "hhmm_gym.segmentation.stages:Assembler": {"_events", "cursor", "fs", "get_frames", "idle_open"},
    "hhmm_gym.segmentation.windows:WindowDistanceStream": {
        "_inv", "_k", "_r", "_self", "_y", "horizon", "n_dims", "sigma", "size", "t", "window",
    },
    "hhmm_gym.segmentation.viterbi:SwitchViterbi": {
        "_cost", "_first", "_parent", "_root", "_tau", "forced", "horizon", "max_pending", "settle_delays",
        "settled", "switch_cost", "t",
    },
    "hhmm_gym.primitives.library:PrimitiveLibrary": {"config", "n_features", "n_observed", "nodes_", "rate"},
    "hhmm_gym.hmm.gaussian:GaussianHMM": {
        "converged_", "covariance_type", "covars_", "history_", "init_params", "max_jump", "means_",
        "min_covar", "n_iter", "n_iter_", "n_states", "params", "random_state", "startprob_", "tol",
        "topology", "transmat_",
    },
    "hhmm_gym.hmm.mixture:GMMHMM": {
        "covariance_type", "covars_", "left_right", "means_", "min_covar", "n_iter", "n_iter_", "n_mix",
        "n_states", "seed", "startprob_", "tol", "transmat_", "weights_",
    },
    "hhmm_gym.hmm.factorial:FactorialHMM": {
        "covars_", "left_right", "min_covar", "n_chains", "n_iter", "n_states", "seed", "startprob_", "tol",
        "transmat_", "weights_",
    },
    "hhmm_gym.upper.model:UpperHMM": {
        "min_prob", "min_visits", "n_iter", "n_sequences_", "new_state_prob", "prune", "row_counts_",
        "startprob_", "trained_", "transmat_",
    },
    "hhmm_gym.upper.graph:TransitionGraph": {"counts_", "start_counts_"},
    "hhmm_gym.upper.sequences:PartialSequences": {"_ids", "_last_ids", "_rows", "finished"},
    "hhmm_gym.learner:IncrementalHHMMLearner": {
        "_labels", "_labels_start", "_pending_prediction", "_recent", "_traj", "_velocity_prediction",
        "config", "finished", "history", "library", "n_frames", "prediction", "segmenter", "segments",
        "sequences", "tables", "upper",
    },
}  # fmt: skip
# Bound methods a file may refer to (a callback held by an object), as (class, method name).
METHODS = {("hhmm_gym.segmentation.segmenter:OnlineSegmenter", "_get_frames")}


class FormatError(ValueError):
    """A file that is not a readable hhmm-gym state file (corrupt, truncated, other format or version)."""


def _name(obj: Any) -> str:
    return f"{type(obj).__module__}:{type(obj).__qualname__}"


class _Packer:
    def __init__(self) -> None:
        self.arrays: dict[str, np.ndarray] = {}
        self.memo: dict[int, int] = {}
        self.keep: list[Any] = []

    def pack(self, x: Any) -> Any:
        if x is None or isinstance(x, (bool, str)):
            return x
        if isinstance(x, (int, np.integer)) and not isinstance(x, bool):
            return int(x)
        if isinstance(x, (float, np.floating)):
            return {"__float__": repr(float(x))}
        if isinstance(x, np.bool_):
            return bool(x)
        if isinstance(x, np.ndarray):
            if x.dtype == object:
                raise TypeError("object arrays cannot be saved")
            key = f"a{len(self.arrays)}"
            self.arrays[key] = x
            return {"__array__": key}
        if isinstance(x, Counter):
            return {"__counter__": [[self.pack(k), self.pack(v)] for k, v in x.items()]}
        if isinstance(x, deque):
            return {"__deque__": [self.pack(v) for v in x], "maxlen": x.maxlen}
        if isinstance(x, tuple):
            return {"__tuple__": [self.pack(v) for v in x]}
        if isinstance(x, list):
            return [self.pack(v) for v in x]
        if isinstance(x, dict):
            return {"__dict__": [[self.pack(k), self.pack(v)] for k, v in x.items()]}
        if isinstance(x, types.MethodType):
            if (_name(x.__self__), x.__func__.__name__) not in METHODS:
                raise TypeError(f"cannot save the method {x.__func__.__qualname__} (not in METHODS)")
            return {"__method__": x.__func__.__name__, "self": self.pack(x.__self__)}
        name = _name(x)
        if name in CLASSES:
            if id(x) in self.memo:
                return {"__ref__": self.memo[id(x)]}
            ref = len(self.memo)
            self.memo[id(x)] = ref
            self.keep.append(x)
            unknown = set(vars(x)) - SKIP - _allowed(name)
            if unknown:
                raise TypeError(f"cannot save {name} attribute(s) {sorted(unknown)} (not in ATTRIBUTES)")
            attrs = {k: self.pack(v) for k, v in vars(x).items() if k not in SKIP}
            return {"__object__": name, "ref": ref, "attrs": attrs}
        raise TypeError(f"cannot save a {type(x).__name__} (not in hhmm_gym.persistence.CLASSES)")


def _allowed(name: str) -> set[str]:
    if name in ATTRIBUTES:
        return ATTRIBUTES[name]
    module, qual = name.split(":")
    cls = getattr(importlib.import_module(module), qual)
    return {f.name for f in dataclasses.fields(cls)} if dataclasses.is_dataclass(cls) else set()


class _Unpacker:
    def __init__(self, arrays) -> None:
        self.arrays = arrays
        self.objects: dict[int, Any] = {}
        self.loaded: list[tuple[str, Any]] = []

    def unpack(self, x: Any) -> Any:
        if isinstance(x, list):
            return [self.unpack(v) for v in x]
        if not isinstance(x, dict):
            return x
        if "__float__" in x:
            return float(x["__float__"])
        if "__array__" in x:
            return np.array(self.arrays[x["__array__"]])
        if "__counter__" in x:
            return Counter({self.unpack(k): self.unpack(v) for k, v in x["__counter__"]})
        if "__deque__" in x:
            return deque([self.unpack(v) for v in x["__deque__"]], maxlen=x["maxlen"])
        if "__tuple__" in x:
            return tuple(self.unpack(v) for v in x["__tuple__"])
        if "__dict__" in x:
            return {_hashable(self.unpack(k)): self.unpack(v) for k, v in x["__dict__"]}
        if "__ref__" in x:
            return self.objects[x["__ref__"]]
        if "__method__" in x:
            owner = self.unpack(x["self"])
            if (_name(owner), x["__method__"]) not in METHODS:
                raise FormatError(
                    f"the file refers to method {x['__method__']!r} of {_name(owner)}, which is not loaded"
                )
            return getattr(owner, x["__method__"])
        if "__object__" in x:
            name = RENAMED.get(x["__object__"], x["__object__"])
            if name not in CLASSES:
                raise FormatError(f"the file asks for class {name!r}, which hhmm-gym does not load")
            if not isinstance(x.get("attrs"), dict) or not isinstance(x.get("ref"), int):
                raise FormatError(f"a {name} entry without its attributes")
            renamed = ATTR_RENAMED.get(name, {})
            x = {
                **x,
                "attrs": {
                    renamed.get(k, k): v for k, v in x["attrs"].items() if k not in DROPPED.get(name, ())
                },
            }
            unknown = set(x["attrs"]) - _allowed(name)
            if unknown:
                raise FormatError(f"the file gives {name} unknown attribute(s) {sorted(unknown)[:5]}")
            module, qual = name.split(":")
            cls = getattr(importlib.import_module(module), qual)
            obj = cls.__new__(cls)
            self.objects[x["ref"]] = obj
            attrs = {k: self.unpack(v) for k, v in x["attrs"].items()}
            for k, v in LEGACY.get(name, {}).items():  # a file from before the field: its old behaviour
                attrs.setdefault(k, v)
            if dataclasses.is_dataclass(cls) and cls.__dataclass_params__.frozen:
                for k, v in attrs.items():
                    object.__setattr__(obj, k, v)
            else:
                obj.__dict__.update(attrs)
            if name.endswith(":PrimitiveLibrary"):
                obj.__dict__["_bank"] = None  # a cache, rebuilt on first use
            self.loaded.append((name, obj))
            return obj
        raise FormatError(f"unknown entry in the file: {sorted(x)[:3]}")


def _hashable(k: Any) -> Any:
    return tuple(_hashable(v) for v in k) if isinstance(k, list) else k


def _read_umask() -> int:
    mask = os.umask(0)  # the only way to read it; done once, at import
    os.umask(mask)
    return mask


_UMASK = _read_umask()


def save_state(obj: Any, path: str | Path, kind: str, version: int, extra: dict | None = None) -> Path:
    """Write ``obj`` atomically to ``path`` (an ``.npz``).

    Parameters
    ----------
    obj : object of an allowed class
    kind : str
        The file's format name, checked on load.
    version : int
        The format version, checked on load.
    extra : dict, optional
        JSON-able metadata stored beside the state (read with :func:`read_meta`).
    """
    path = Path(path)
    p = _Packer()
    tree = p.pack(obj)
    from . import __version__

    meta = {"format": kind, "version": version, "hhmm_gym": __version__, "extra": extra or {}, "state": tree}
    arrays = dict(p.arrays)
    arrays["__meta__"] = np.frombuffer(json.dumps(meta).encode(), dtype=np.uint8)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=path.name + ".", suffix=".tmp", dir=path.parent)
    try:
        os.fchmod(fd, 0o666 & ~_UMASK)  # mkstemp makes 0600: give it every other output's mode
        with os.fdopen(fd, "wb") as f:
            np.savez(f, **arrays)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    return path


def _open(path: Path, kind: str, version: int):
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such file")
    try:
        z = np.load(path, allow_pickle=False)
        meta = json.loads(bytes(z["__meta__"]).decode())
    except Exception as exc:  # zip, key, decode or JSON errors all mean a broken file
        raise FormatError(f"{path} is not a readable hhmm-gym file (corrupt or truncated?): {exc}") from None
    if meta.get("format") != kind:
        raise FormatError(f"{path} holds {meta.get('format')!r}, not {kind!r}")
    if meta.get("version") != version:
        raise FormatError(
            f"{path} is format version {meta.get('version')} (written by hhmm-gym {meta.get('hhmm_gym')}); "
            f"this hhmm-gym reads version {version} only: re-run the learning, or use the matching release"
        )
    return z, meta


def read_meta(path: str | Path, kind: str, version: int) -> dict:
    """The ``extra`` metadata of a state file, without loading the state."""
    z, meta = _open(Path(path), kind, version)
    z.close()
    return meta["extra"]


def load_state(path: str | Path, kind: str, version: int) -> Any:
    """Read an object written by :func:`save_state`.

    Raises
    ------
    FormatError
        A corrupt or truncated file, another format, or another version.
    """
    path = Path(path)
    z, meta = _open(path, kind, version)
    try:
        with z:
            u = _Unpacker(z)
            obj = u.unpack(meta["state"])
        for name, o in u.loaded:
            check_loaded(name, o)
        return obj
    except FormatError as exc:
        raise FormatError(f"{path}: {exc}") from None
    except Exception as exc:
        raise FormatError(f"{path} could not be read back: {exc}") from None


def _fail(name: str, what: str) -> None:
    raise FormatError(f"{name.split(':')[1]} {what}")


def _array(name: str, obj: Any, attr: str, shape: tuple, kind: str = "f") -> np.ndarray:
    a = getattr(obj, attr, None)
    if not isinstance(a, np.ndarray) or a.dtype.kind not in ("f", "i", "u", "b") or a.shape != shape:
        _fail(
            name,
            f"{attr} must be a numeric array of shape {shape}, got {getattr(a, 'shape', type(a).__name__)}",
        )
    if kind == "f" and not np.isfinite(a).all():
        _fail(name, f"{attr} holds NaN or inf")
    return a


def _stochastic(name: str, obj: Any, attr: str, shape: tuple) -> None:
    a = _array(name, obj, attr, shape)
    if a.size and ((a < 0).any() or not np.allclose(a.sum(axis=-1), 1.0)):
        _fail(name, f"{attr} must be non-negative with rows summing to 1")


def _int(name: str, obj: Any, attr: str, lo: int = 0) -> int:
    v = getattr(obj, attr, None)
    if isinstance(v, bool) or not isinstance(v, int) or v < lo:
        _fail(name, f"{attr} must be an integer >= {lo}, got {v!r}")
    return v


def check_loaded(name: str, obj: Any) -> None:
    """Check a loaded object's structure: required attributes, shapes, dtypes and ranges.

    Raises
    ------
    FormatError
        Naming the class and attribute.
    """
    cls = type(obj)
    if dataclasses.is_dataclass(cls):
        for f in dataclasses.fields(cls):
            if f.name not in vars(obj) and f.default is dataclasses.MISSING:
                _fail(name, f"has no {f.name}")
        post = getattr(obj, "__post_init__", None)
        if post is not None:  # the configs check their own fields
            try:
                post()
            except (TypeError, ValueError) as exc:
                _fail(name, f"settings are not valid: {exc}")
    if name.endswith(":GaussianHMM"):
        N = _int(name, obj, "n_states", 1)
        if hasattr(obj, "means_"):
            means = _array(
                name, obj, "means_", (N, np.shape(obj.means_)[-1] if np.ndim(obj.means_) == 2 else -1)
            )
            K = means.shape[1]
            _stochastic(name, obj, "startprob_", (N,))
            _stochastic(name, obj, "transmat_", (N, N))
            shape = (N, K, K) if obj.covariance_type == "full" else (N, K)
            cov = _array(name, obj, "covars_", shape)
            pos = (cov > 0).all() if obj.covariance_type == "diag" else (np.linalg.eigvalsh(cov) > 0).all()
            if not pos:
                _fail(name, "covars_ must be positive (definite)")
    elif name.endswith(":GMMHMM"):
        N, M = _int(name, obj, "n_states", 1), _int(name, obj, "n_mix", 1)
        if getattr(obj, "covariance_type", None) not in ("diag", "full"):
            _fail(
                name,
                f"covariance_type must be 'diag' or 'full', got {getattr(obj, 'covariance_type', None)!r}",
            )
        if getattr(obj, "means_", None) is not None:
            if np.ndim(obj.means_) != 3:
                _fail(name, f"means_ must have shape (n_states, n_mix, K), got {np.shape(obj.means_)}")
            means = _array(name, obj, "means_", (N, M, np.shape(obj.means_)[-1]))
            K = means.shape[2]
            _stochastic(name, obj, "startprob_", (N,))
            _stochastic(name, obj, "transmat_", (N, N))
            _stochastic(name, obj, "weights_", (N, M))
            full = obj.covariance_type == "full"
            cov = _array(name, obj, "covars_", (N, M, K, K) if full else (N, M, K))
            if not ((np.linalg.eigvalsh(cov) > 0).all() if full else (cov > 0).all()):
                _fail(name, "covars_ must be positive (definite)")
    elif name.endswith(":FactorialHMM"):
        C, K = _int(name, obj, "n_chains", 1), _int(name, obj, "n_states", 1)
        if getattr(obj, "weights_", None) is not None:
            if np.ndim(obj.weights_) != 3:
                _fail(name, f"weights_ must have shape (n_chains, D, n_states), got {np.shape(obj.weights_)}")
            D = _array(name, obj, "weights_", (C, np.shape(obj.weights_)[1], K)).shape[1]
            _stochastic(name, obj, "startprob_", (C, K))
            _stochastic(name, obj, "transmat_", (C, K, K))
            if not (_array(name, obj, "covars_", (D,)) > 0).all():
                _fail(name, "covars_ must be positive")
    elif name.endswith(":UpperHMM"):
        n = np.shape(getattr(obj, "transmat_", None))
        N = n[0] if len(n) == 2 else -1
        _stochastic(name, obj, "transmat_", (N, N))
        _array(name, obj, "startprob_", (N,))
        _array(name, obj, "trained_", (N,), kind="b")
        counts = _array(name, obj, "row_counts_", (N,), kind="i")
        if (counts < 0).any():
            _fail(name, "row_counts_ must be non-negative")
        _int(name, obj, "n_sequences_")
    elif name.endswith(":IncrementalHHMMLearner"):
        for attr in ATTRIBUTES[name]:
            if attr not in vars(obj):
                _fail(name, f"has no {attr}")
        _int(name, obj, "n_frames")
        for attr, want in (
            ("config", "hhmm_gym.learner:LearnerConfig"),
            ("library", "hhmm_gym.primitives.library:PrimitiveLibrary"),
            ("segmenter", "hhmm_gym.segmentation.segmenter:OnlineSegmenter"),
            ("upper", "hhmm_gym.upper.model:UpperHMM"),
        ):
            if _name(getattr(obj, attr)) != want:
                _fail(name, f"{attr} must be a {want.split(':')[1]}")
        if obj.segmenter.n_frames != obj.n_frames:
            _fail(name, f"n_frames {obj.n_frames} disagrees with its segmenter's {obj.segmenter.n_frames}")
    elif name.endswith(":PrimitiveLibrary"):
        nodes = getattr(obj, "nodes_", None)
        if not isinstance(nodes, dict) or -1 not in nodes:
            _fail(name, "nodes_ must be a dict holding the root (-1)")
        _int(name, obj, "n_observed")
    elif name.endswith(":OnlineSegmenter"):
        _int(name, obj, "n_frames")
    elif name.endswith(":WindowDistanceStream"):  # its buffers go to compiled code: sizes must agree
        W, H, D = _int(name, obj, "window", 1), _int(name, obj, "horizon", 1), _int(name, obj, "n_dims", 1)
        B = _int(name, obj, "size", 1)
        if B != W + H:
            _fail(name, f"size {B} is not window + horizon ({W} + {H})")
        _int(name, obj, "t", -1)
        for attr, shape in (("_y", (B, D)), ("_k", (B, B)), ("_r", (B,)), ("_self", (B,))):
            a = _array(name, obj, attr, shape)
            if a.dtype != np.float64:
                _fail(name, f"{attr} must be float64, got {a.dtype}")
        inv = getattr(obj, "_inv", None)
        if not isinstance(inv, float) or not np.isfinite(inv) or inv <= 0:
            _fail(name, f"_inv must be a finite float > 0, got {inv!r}")
