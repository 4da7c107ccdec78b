"""Saving and loading learned state without pickle: one ``.npz`` holding arrays and a JSON tree.

A generic, format-versioned codec: it knows no class's attributes. Each saved class declares what
it writes, its caches, how an older file's entries become today's and how a loaded object is
checked, in its ``_saved`` (:class:`hhmm_gym.saving.Saved`); a file names its format and version,
and a reader lists the older versions it still reads (``load_state(..., reads=)``). Above the
usual 400 lines on purpose: the file format, the allow-list of classes and the reader that checks
each zip member before it reads it stay in one place, so that nothing can be loaded that is not
listed here; what every loaded value must satisfy is :mod:`hhmm_gym.state_checks`.

Objects are written as their attributes, recursively: numbers, strings,
lists, tuples, dicts (any keys), deques, Counters, numpy arrays (stored as
npz members), and instances of a fixed allow-list of hhmm-gym classes
(:data:`CLASSES`; the list stays here, not in the classes, because a file may only name modules
this list names: importing a module a file asked for would run its code). Loading rebuilds
exactly those classes and sets their declared attributes; nothing else can be instantiated, so a
file cannot run code
(no pickle: an array is read from its npy header and bytes, and only
numbers and booleans are read). Every zip member's sizes, and every array's
declared shape, are checked against the file before anything is
decompressed or allocated, so a small file cannot make a load take much
memory. Shared references (one object reached twice) and bound methods of
allowed objects are kept.
Writes go to a temporary file that is renamed into place, so a crash while
writing never leaves a broken file.
"""

from __future__ import annotations

import ast
import dataclasses
import importlib
import json
import math
import os
import re
import tempfile
import types
import zipfile
from collections import Counter, deque
from collections.abc import Collection
from pathlib import Path
from typing import Any

import numpy as np

from .errors import FormatError
from .saving import Saved
from .state_checks import check_loaded, class_name

# The classes a learner file may contain, as module:qualname (what each holds: its ``_saved``).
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
    "hhmm_gym.primitives.online:OnlineRecognizer",
    "hhmm_gym.learner:IncrementalHHMMLearner",
    "hhmm_gym.learner:LearnerConfig",
]
# Classes that moved: the name an older file gives -> where the class lives now.
RENAMED = {
    "agents.learner:IncrementalHHMMLearner": "hhmm_gym.learner:IncrementalHHMMLearner",
    "agents.learner:LearnerConfig": "hhmm_gym.learner:LearnerConfig",
}
_NOTHING = Saved()


def _class(name: str) -> type:
    """The class a listed ``module:qualname`` names."""
    module, qual = name.split(":")
    return getattr(importlib.import_module(module), qual)


def _declared(cls: type) -> Saved:
    """What the class says it saves (its ``_saved``; a dataclass without one: its fields)."""
    saved = getattr(cls, "_saved", None)
    return saved if isinstance(saved, Saved) else _NOTHING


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
            if x.__func__.__name__ not in _declared(type(x.__self__)).methods:
                raise TypeError(
                    f"cannot save the method {x.__func__.__qualname__} (not in its class's _saved.methods)"
                )
            return {"__method__": x.__func__.__name__, "self": self.pack(x.__self__)}
        name = class_name(x)
        if name in CLASSES:
            if id(x) in self.memo:
                return {"__ref__": self.memo[id(x)]}
            ref = len(self.memo)
            self.memo[id(x)] = ref
            self.keep.append(x)
            caches = _declared(type(x)).caches
            unknown = set(vars(x)) - caches - _allowed(type(x))
            if unknown:
                raise TypeError(
                    f"cannot save {name} attribute(s) {sorted(unknown)} "
                    "(not in its class's _saved.attributes)"
                )
            attrs = {k: self.pack(v) for k, v in vars(x).items() if k not in caches}
            return {"__object__": name, "ref": ref, "attrs": attrs}
        raise TypeError(f"cannot save a {type(x).__name__} (not in hhmm_gym.persistence.CLASSES)")


def _allowed(cls: type) -> frozenset[str]:
    """The attributes a file may hold of an object of ``cls``."""
    saved = _declared(cls)
    if saved.attributes or not dataclasses.is_dataclass(cls):
        return saved.attributes
    return frozenset(f.name for f in dataclasses.fields(cls))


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
            return self.arrays.read(x["__array__"])
        if "__counter__" in x:
            return Counter({_hashable(self.unpack(k)): self.unpack(v) for k, v in _pairs(x["__counter__"])})
        if "__deque__" in x:
            maxlen = x.get("maxlen")
            if maxlen is not None and (isinstance(maxlen, bool) or not isinstance(maxlen, int) or maxlen < 0):
                raise FormatError(f"a deque's maxlen must be an integer >= 0 or None, got {maxlen!r}")
            return deque([self.unpack(v) for v in _listed(x["__deque__"])], maxlen=maxlen)
        if "__tuple__" in x:
            return tuple(self.unpack(v) for v in _listed(x["__tuple__"]))
        if "__dict__" in x:
            return {_hashable(self.unpack(k)): self.unpack(v) for k, v in _pairs(x["__dict__"])}
        if "__ref__" in x:
            if x["__ref__"] not in self.objects:
                raise FormatError(f"the file refers to object {x['__ref__']!r} before it holds it")
            return self.objects[x["__ref__"]]
        if "__method__" in x:
            owner = self.unpack(x["self"])
            if x["__method__"] not in _declared(type(owner)).methods:
                raise FormatError(
                    f"the file refers to method {x['__method__']!r} of {class_name(owner)}, "
                    "which is not loaded"
                )
            return getattr(owner, x["__method__"])
        if "__object__" in x:
            name = RENAMED.get(x["__object__"], x["__object__"])
            if name not in CLASSES:
                raise FormatError(f"the file asks for class {name!r}, which hhmm-gym does not load")
            if not isinstance(x.get("attrs"), dict) or not isinstance(x.get("ref"), int):
                raise FormatError(f"a {name} entry without its attributes")
            cls = _class(name)
            saved = _declared(cls)
            attrs = {saved.renamed.get(k, k): v for k, v in x["attrs"].items() if k not in saved.dropped}
            if saved.upgrade is not None:  # the class brings an older file's entries up to today's
                attrs = saved.upgrade(attrs)
            unknown = set(attrs) - _allowed(cls)
            if unknown:
                raise FormatError(f"the file gives {name} unknown attribute(s) {sorted(unknown)[:5]}")
            obj = cls.__new__(cls)
            self.objects[x["ref"]] = obj
            attrs = {k: self._attribute(name, k, v) for k, v in attrs.items()}
            for k, v in saved.legacy.items():  # a file from before the field: its old behaviour
                attrs.setdefault(k, v)
            if dataclasses.is_dataclass(cls) and cls.__dataclass_params__.frozen:
                for k, v in attrs.items():
                    object.__setattr__(obj, k, v)
            else:
                obj.__dict__.update(attrs)
            self.loaded.append((name, obj))
            return obj
        raise FormatError(f"unknown entry in the file: {sorted(x)[:3]}")

    def _attribute(self, name: str, attr: str, x: Any) -> Any:
        """One attribute's value; what makes it unreadable is said of that attribute."""
        try:
            return self.unpack(x)
        except FormatError as exc:
            if getattr(exc, "named", False):  # said of an attribute inside this one
                raise
            err = FormatError(f"{name.split(':')[1]}.{attr}: {exc}")
        except (TypeError, ValueError, KeyError, OverflowError, RecursionError) as exc:
            err = FormatError(f"{name.split(':')[1]}.{attr} could not be read: {exc}")
        err.named = True
        raise err from None


def _listed(v: Any) -> list:
    if not isinstance(v, list):
        raise FormatError(f"a sequence entry must hold a list, got {type(v).__name__}")
    return v


def _pairs(v: Any) -> list:
    if not all(isinstance(p, list) and len(p) == 2 for p in _listed(v)):
        raise FormatError("a dict entry must hold [key, value] pairs")
    return v


def _hashable(k: Any) -> Any:
    if isinstance(k, dict):
        raise FormatError("a dict key must be a number, string or list of them")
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
    try:  # the folders it goes in are made, as SB3's save makes them
        path.parent.mkdir(parents=True, exist_ok=True)
    except (NotADirectoryError, FileExistsError):
        raise NotADirectoryError(f"cannot save {path}: a part of that path is a file, not a folder") from None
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


# A member may be this many times larger than it is stored (hhmm-gym writes them uncompressed; a
# compressed copy of a real file is a few times smaller), and the file as a whole likewise.
MAX_RATIO = 32
_SLACK = 1 << 20  # bytes beyond that any member and the file may declare
_NPY_HEADER = re.compile(  # the header numpy writes
    r"\{'descr': '([<>|=]?[biuf][1-8])', 'fortran_order': (True|False), "
    r"'shape': \(((?:\d+, ?)*\d*)\), \} *\n?"
)


class _Members:
    """The arrays of an npz file, each read after its sizes were checked against the file.

    The zip's central directory is read first: a member that declares more than
    :data:`MAX_RATIO` times its stored size (plus a MiB), or members that together
    declare more than that times the file, are refused before anything is
    decompressed. An array is read from its npy header, which must declare a
    numeric or boolean dtype and a shape whose bytes are exactly what the member
    holds, then from its bytes: nothing is allocated that the file does not hold.
    """

    def __init__(self, path: Path) -> None:
        size = path.stat().st_size
        self.zip = zipfile.ZipFile(path)
        try:
            self._check(size)
        except BaseException:
            self.zip.close()
            raise

    def _check(self, size: int) -> None:
        self.info: dict[str, zipfile.ZipInfo] = {}
        total = 0
        for info in self.zip.infolist():
            name = info.filename
            if not name.endswith(".npy") or name[:-4] in self.info:
                raise FormatError(f"member {name!r} is not one array of an hhmm-gym file")
            if info.compress_type not in (zipfile.ZIP_STORED, zipfile.ZIP_DEFLATED):
                raise FormatError(
                    f"member {name!r} is compressed with method {info.compress_type}, not deflate"
                )
            if info.file_size > MAX_RATIO * info.compress_size + _SLACK:
                raise FormatError(
                    f"member {name!r} declares {info.file_size} bytes compressed into {info.compress_size}: "
                    f"more than {MAX_RATIO} times, no learner's array compresses so (a zip bomb?)"
                )
            total += info.file_size
            self.info[name[:-4]] = info
        if total > MAX_RATIO * size + _SLACK:
            raise FormatError(
                f"its members declare {total} bytes, more than {MAX_RATIO} times the file's {size} "
                "(a zip bomb?)"
            )

    def __enter__(self) -> _Members:
        return self

    def __exit__(self, *exc) -> None:
        self.zip.close()

    def read(self, key: str) -> np.ndarray:
        """Array ``key`` (a new, writable, C-ordered array in native byte order)."""
        info = self.info.get(key) if isinstance(key, str) else None
        if info is None:
            raise FormatError(f"the file refers to array {key!r}, which it does not hold")
        with self.zip.open(info) as f:
            head = f.read(10)
            if len(head) < 10 or head[:6] != b"\x93NUMPY" or head[6] not in (1, 2, 3):
                raise FormatError(f"array {key!r} is not in the npy format")
            if head[6] == 1:
                length, start = int.from_bytes(head[8:10], "little"), 10
            else:
                head += f.read(2)
                length, start = int.from_bytes(head[8:12], "little"), 12
            if length > 4096:
                raise FormatError(f"array {key!r} has a header of {length} bytes")
            dtype, fortran, shape = _npy_header(f.read(length), key)
            nbytes = math.prod(shape) * dtype.itemsize
            if start + length + nbytes != info.file_size:
                raise FormatError(
                    f"array {key!r} declares shape {shape} of {dtype} ({nbytes} bytes), but the file "
                    f"holds {info.file_size - start - length} bytes of it"
                )
            data = f.read(nbytes)
        if len(data) != nbytes:
            raise FormatError(f"array {key!r} is truncated")
        a = np.frombuffer(bytearray(data), dtype=dtype).reshape(shape, order="F" if fortran else "C")
        if not dtype.isnative:
            a = a.astype(dtype.newbyteorder("="))
        return np.ascontiguousarray(a)


def _npy_header(raw: bytes, key: str) -> tuple[np.dtype, bool, tuple[int, ...]]:
    """An npy header's dtype (numbers and booleans only), order and shape."""
    text = raw.decode("latin1")
    m = _NPY_HEADER.fullmatch(text)
    if m is not None:  # the header numpy writes: read without the Python parser
        descr, fortran = m.group(1), m.group(2) == "True"
        shape = tuple(int(n) for n in m.group(3).replace(" ", "").split(",") if n)
    else:
        try:
            d = ast.literal_eval(text)
            descr, fortran, shape = d["descr"], d["fortran_order"], tuple(d["shape"])
        except Exception:
            raise FormatError(f"array {key!r} has an unreadable npy header") from None
        if not (isinstance(descr, str) and isinstance(fortran, bool)) or not all(
            isinstance(n, int) and not isinstance(n, bool) and n >= 0 for n in shape
        ):
            raise FormatError(f"array {key!r} has an unreadable npy header")
    try:
        dtype = np.dtype(descr)
    except TypeError:
        raise FormatError(f"array {key!r} has an unknown dtype {descr!r}") from None
    if dtype.kind not in "biuf" or dtype.fields is not None or dtype.subdtype is not None:
        raise FormatError(f"array {key!r} holds {dtype}, not numbers (a learner file holds no other arrays)")
    return dtype, fortran, shape


def _open(path: Path, kind: str, version: int, reads: Collection[int] | None) -> tuple[_Members, dict]:
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such file")
    try:
        z = _Members(path)
    except FormatError as exc:
        raise FormatError(f"{path} is not a readable hhmm-gym file: {exc}") from None
    except Exception as exc:  # zip errors all mean a broken file
        raise FormatError(f"{path} is not a readable hhmm-gym file (corrupt or truncated?): {exc}") from None
    try:
        meta = json.loads(z.read("__meta__").tobytes().decode())
    except Exception as exc:  # key, decode or JSON errors all mean a broken file
        z.zip.close()
        raise FormatError(f"{path} is not a readable hhmm-gym file (corrupt or truncated?): {exc}") from None
    if not isinstance(meta, dict) or meta.get("format") != kind:
        z.zip.close()
        raise FormatError(
            f"{path} holds {meta.get('format') if isinstance(meta, dict) else meta!r}, not {kind!r}"
        )
    readable = sorted({version, *(reads or ())})
    if isinstance(meta.get("version"), bool) or meta.get("version") not in readable:
        z.zip.close()
        said = f"version {readable[0]} only" if len(readable) == 1 else f"versions {readable}"
        raise FormatError(
            f"{path} is format version {meta.get('version')} (written by hhmm-gym {meta.get('hhmm_gym')}); "
            f"this hhmm-gym reads {said}: re-run the learning, or use the matching release"
        )
    if not isinstance(meta.get("extra"), dict) or "state" not in meta:
        z.zip.close()
        raise FormatError(f"{path} has no state or no metadata (extra must be a JSON object)")
    return z, meta


def read_meta(path: str | Path, kind: str, version: int, reads: Collection[int] | None = None) -> dict:
    """The ``extra`` metadata of a state file, without loading the state (``reads`` as in load_state)."""
    z, meta = _open(Path(path), kind, version, reads)
    z.zip.close()
    return meta["extra"]


def load_state(path: str | Path, kind: str, version: int, reads: Collection[int] | None = None) -> Any:
    """Read an object written by :func:`save_state`.

    Every object is checked (:func:`hhmm_gym.state_checks.check_loaded`) before it is returned.
    ``version`` is the format version this code writes; ``reads`` adds older versions it still
    reads. An object of an older file is brought up to today's attributes by its class's
    ``_from_saved(attrs)`` where it has one (a classmethod that renames the file's entries or
    fills a field the file predates, before anything is checked).

    Raises
    ------
    FormatError
        A corrupt or truncated file, another format, or another version, or a value that the
        object could not have held (naming the class and the attribute).
    """
    path = Path(path)
    z, meta = _open(path, kind, version, reads)
    try:
        with z:
            u = _Unpacker(z)
            obj = u.unpack(meta["state"])
        for name, o in u.loaded:
            check_loaded(name, o)
        for _, o in u.loaded:
            restore = _declared(type(o)).restore
            if restore is not None:  # caches set up again
                restore(o)
        return obj
    except FormatError as exc:
        raise FormatError(f"{path}: {exc}") from None
    except Exception as exc:
        raise FormatError(f"{path} could not be read back: {exc}") from None
