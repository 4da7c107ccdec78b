"""Saving and loading learned state without pickle: one ``.npz`` holding arrays and a JSON tree.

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
    "hhmm_gym.upper.model:UpperHMM",
    "hhmm_gym.upper.graph:TransitionGraph",
    "hhmm_gym.upper.sequences:PartialSequences",
    "agents.learner:IncrementalHHMMLearner",
    "agents.learner:LearnerConfig",
]
# Attributes that are caches, rebuilt on demand, never written.
SKIP = {"_bank", "_child_cache", "_checked", "_match", "_exemplar_banks", "_stack_cache"}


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
            return {"__method__": x.__func__.__name__, "self": self.pack(x.__self__)}
        name = _name(x)
        if name in CLASSES:
            if id(x) in self.memo:
                return {"__ref__": self.memo[id(x)]}
            ref = len(self.memo)
            self.memo[id(x)] = ref
            self.keep.append(x)
            attrs = {k: self.pack(v) for k, v in vars(x).items() if k not in SKIP}
            return {"__object__": name, "ref": ref, "attrs": attrs}
        raise TypeError(f"cannot save a {type(x).__name__} (not in hhmm_gym.persistence.CLASSES)")


class _Unpacker:
    def __init__(self, arrays) -> None:
        self.arrays = arrays
        self.objects: dict[int, Any] = {}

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
            return getattr(self.unpack(x["self"]), x["__method__"])
        if "__object__" in x:
            name = x["__object__"]
            if name not in CLASSES:
                raise FormatError(f"the file asks for class {name!r}, which hhmm-gym does not load")
            module, qual = name.split(":")
            cls = getattr(importlib.import_module(module), qual)
            obj = cls.__new__(cls)
            self.objects[x["ref"]] = obj
            attrs = {k: self.unpack(v) for k, v in x["attrs"].items()}
            if dataclasses.is_dataclass(cls) and cls.__dataclass_params__.frozen:
                for k, v in attrs.items():
                    object.__setattr__(obj, k, v)
            else:
                obj.__dict__.update(attrs)
            if name.endswith(":PrimitiveLibrary"):
                obj.__dict__["_bank"] = None  # a cache, rebuilt on first use
            return obj
        raise FormatError(f"unknown entry in the file: {sorted(x)[:3]}")


def _hashable(k: Any) -> Any:
    return tuple(_hashable(v) for v in k) if isinstance(k, list) else k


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
            return _Unpacker(z).unpack(meta["state"])
    except FormatError:
        raise
    except Exception as exc:
        raise FormatError(f"{path} could not be read back: {exc}") from None
