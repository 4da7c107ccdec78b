"""Run folders: created fresh, refused when they hold another run, locked while a run is live.

A run folder holds one run's outputs (``learner.npz``, ``report.json``,
PNGs, MP4s). :class:`RunFolder` keeps two runs from mixing there:

* a folder that already holds files is refused unless the run resumes it or
  the caller asked to overwrite it (then the previous run's outputs are
  removed first, so no stale file is left beside the new ones; a folder
  holding anything else is refused all the same);
* while a run is live it holds a ``flock`` on ``.hhmm-gym.lock`` (the
  file names the owner's process id): a second run into the same folder is
  refused; the lock of a process that is gone is free again;
* temporary files left by a process killed mid-write (``*.tmp``) are removed;
* a folder this run created and left empty (it failed before writing) is
  removed again.
"""

from __future__ import annotations

import errno
import fcntl
import json
import logging
import math
import os
from collections.abc import Callable
from datetime import datetime
from pathlib import Path
from typing import Any

import numpy as np

log = logging.getLogger(__name__)
LOCK = ".hhmm-gym.lock"
# What ``hhmm-gym learn`` writes into its folder (what --overwrite may remove).
RUN_OUTPUTS = (
    "learner.npz",
    "report.json",
    "assignments.csv",
    "table_*.png",
    "segmentation.png",
    "tree.png",
    "primitive_*.mp4",
    "learner.npz.*.tmp",
)
#: The file every command writes first into the folder it makes or takes: what says a folder is a
#: run's (``--overwrite`` empties no other). JSON: format, version and the command.
RUN_MARK = ".hhmm-gym-run"
RUN_MARK_FORMAT = ("hhmm-gym/run-folder", 1)
ORPHANS = "learner.npz.*.tmp"  # what a write killed midway leaves (persistence.save_state)


#: The packages whose versions every output records.
PACKAGES = (
    "hhmm-gym",
    "numpy",
    "scipy",
    "numba",
    "mujoco",
    "dm-control",
    "gymnasium",
    "stable-baselines3",
    "torch",
)


def package_versions() -> dict[str, str]:
    """Installed versions of :data:`PACKAGES` (those not installed are left out)."""
    from importlib import metadata

    out = {}
    for name in PACKAGES:
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            pass
    return out


def output_header(kind: str, version: int, settings: dict) -> dict:
    """What every JSON file the command line writes starts with.

    Parameters
    ----------
    kind : str
        The file's format, ``"hhmm-gym/<name>"``.
    version : int
        Its format version (raised when a key changes meaning or goes away).
    settings : dict
        The settings that produced it (JSON-able).

    Returns
    -------
    dict
        ``format``, ``version``, ``written`` (local ISO time), ``settings`` and ``packages``.
    """
    return {
        "format": kind,
        "version": int(version),
        "written": datetime.now().isoformat(timespec="seconds"),
        "settings": settings,
        "packages": package_versions(),
    }


def _finite(obj: Any) -> Any:
    """``obj`` with numpy scalars and arrays as Python values and every NaN or infinity as None."""
    if isinstance(obj, dict):
        return {k: _finite(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_finite(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return _finite(obj.tolist())
    if isinstance(obj, (bool, np.bool_)):
        return bool(obj)
    if isinstance(obj, (int, np.integer)):
        return int(obj)
    if isinstance(obj, (float, np.floating)):
        return float(obj) if math.isfinite(obj) else None
    return obj


def dumps_json(obj: Any, indent: int | None = 2) -> str:
    """``obj`` as strict JSON: a figure that is NaN or infinite (nothing measured) is written ``null``.

    ``json.dumps`` writes bare ``NaN`` and ``Infinity`` tokens, which are not JSON
    and which most readers other than Python's refuse; every JSON file the command
    line and the scripts write goes through here instead.

    Parameters
    ----------
    obj : JSON-able data, numpy scalars and arrays allowed
    indent : int or None

    Returns
    -------
    str
    """
    return json.dumps(_finite(obj), indent=indent, allow_nan=False, default=str)


def write_results(path: str | Path | None, content: Any, indent: int | None = 2) -> Path | None:
    """Write a script's results to ``path`` (its folder made), if a path is given.

    ``content`` that is a string is written as it is (a Markdown table); anything else as strict
    JSON (:func:`dumps_json`). Returns the path written, or None.
    """
    if path is None:
        return None
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(content if isinstance(content, str) else dumps_json(content, indent=indent))
    return path


def write_report(
    json_path: str | Path | None,
    markdown_path: str | Path | None,
    doc: dict,
    render: Callable[[dict], str],
    indent: int | None = 1,
) -> str:
    """Write a script's results as JSON and as the Markdown table ``render(doc)``; the table.

    Either path may be None (that file is not written); the table is made either way, for the
    script to print.
    """
    text = render(doc)
    write_results(json_path, doc, indent)
    write_results(markdown_path, text)
    return text


#: CSV outputs (format name, version), each written with :func:`csv_header` as its first line.
CSV_FORMATS = {
    "assignments.csv": ("hhmm-gym/assignments", 2),  # 2: frame_primitive
    "curve.csv": ("hhmm-gym/tracking-curve", 1),
    "results.csv": ("hhmm-gym/sweep-results", 1),
}


def csv_header(name: str) -> str:
    """The first line of CSV output ``name``: ``# format: hhmm-gym/<kind>, version: N``.

    A ``#`` comment, which ``pandas.read_csv(path, comment="#")`` and
    ``numpy.genfromtxt`` skip; :func:`read_csv` checks it. The column header
    follows on the next line.
    """
    kind, version = CSV_FORMATS[name]
    return f"# format: {kind}, version: {version}\n"


def read_csv(path: str | Path) -> list[dict[str, str]]:
    """The rows of a CSV output (:data:`CSV_FORMATS`), checked against its format line.

    Files written before the format line was added (no leading ``#``) are read as version 1.

    Raises
    ------
    ValueError
        The format line names another format or a newer version.
    """
    import csv

    path = Path(path)
    lines = path.read_text().splitlines()
    if lines and lines[0].startswith("#"):
        kind, version = CSV_FORMATS.get(path.name, (None, 1))
        head = dict(part.strip().split(": ", 1) for part in lines[0].lstrip("# ").split(",") if ": " in part)
        if kind is not None and (head.get("format") != kind or int(head.get("version", 0)) > version):
            raise ValueError(
                f"{path} is {head.get('format')} version {head.get('version')}; "
                f"this hhmm-gym reads {kind} version {version}"
            )
        lines = lines[1:]
    return list(csv.DictReader(lines))


class RunFolderError(RuntimeError):
    """A run folder that cannot be used as asked (holds another run, or is in use)."""


_created: list[Path] = []  # folders new_run_dir made, removed again if a failed command left them empty


def new_run_dir(out: str | Path | None, name: str, resume: bool = False) -> Path:
    """The run folder ``out`` (default ``runs/<name>-<time>``), created if needed.

    An existing folder must be empty (or, with ``resume``, a run of ``name``'s):
    a command never writes over what a folder already holds. A folder made
    here and left empty when the command fails is removed by
    :func:`drop_empty_run_dirs`, which the command line calls at the end of
    every command.

    Raises
    ------
    RunFolderError
        ``out`` is a file, lies below one, cannot be made, or holds files.
    """
    path = Path(out) if out is not None else Path("runs") / f"{name}-{datetime.now():%Y%m%d-%H%M%S}"
    if path.exists() and not path.is_dir():
        raise RunFolderError(f"{path} is a file, not a run folder")
    if not resume:
        refuse_taken(path)
    if not path.exists():
        _make(path)
        _created.append(path)
    mark_run_folder(path, name)
    return path


def refuse_taken(out: str | Path | None) -> None:
    """Refuse an ``--out`` that already holds files, before a command spends time on its work.

    Raises
    ------
    RunFolderError
        ``out`` is a file, or a folder that is not empty.
    """
    if out is None:
        return
    path = Path(out)
    if path.exists() and not path.is_dir():
        raise RunFolderError(f"{path} is a file, not a run folder")
    if path.is_dir():
        held = sorted(p.name for p in path.iterdir())
        if held:
            names = ", ".join(held[:5]) + (", ..." if len(held) > 5 else "")
            raise RunFolderError(
                f"{path} already holds files ({names}); give another --out (a new or empty folder)"
            )


def _make(path: Path) -> None:
    """``mkdir -p`` with the reasons it fails said as a :class:`RunFolderError`."""
    try:
        path.mkdir(parents=True, exist_ok=True)
    except (NotADirectoryError, FileExistsError):
        raise RunFolderError(f"cannot make {path}: a part of that path is a file, not a folder") from None
    except PermissionError:
        raise RunFolderError(f"cannot make {path}: permission denied; give an --out you can write") from None
    except OSError as exc:
        raise RunFolderError(f"cannot make {path}: {exc.strerror or exc}") from None


def mark_run_folder(path: Path, command: str) -> None:
    """Write :data:`RUN_MARK` into ``path`` (once): the folder is a run's from now on."""
    mark = path / RUN_MARK
    if not mark.exists():
        kind, version = RUN_MARK_FORMAT
        mark.write_text(json.dumps({"format": kind, "version": version, "command": command}) + "\n")


def is_run_folder(path: Path) -> bool:
    """Whether ``path`` was made by a command (it holds a readable :data:`RUN_MARK`), or is a ``learn``
    run from before the mark (it holds a learner.npz that reads as one)."""
    mark = path / RUN_MARK
    if mark.is_file():
        try:
            doc = json.loads(mark.read_text())
        except (OSError, ValueError):
            return False
        return isinstance(doc, dict) and doc.get("format") == RUN_MARK_FORMAT[0]
    learner = path / "learner.npz"
    if not learner.is_file():
        return False
    from .learner import FORMAT, FORMAT_READS, FORMAT_VERSION
    from .persistence import FormatError, read_meta

    try:
        read_meta(learner, FORMAT, FORMAT_VERSION, FORMAT_READS)
    except (FormatError, OSError, ValueError):
        return False
    return True


def drop_empty_run_dirs() -> None:
    """Remove the folders :func:`new_run_dir` made that are still empty."""
    while _created:
        path = _created.pop()
        if path.is_dir() and all(p.name == RUN_MARK for p in path.iterdir()):
            (path / RUN_MARK).unlink(missing_ok=True)
            path.rmdir()


class RunFolder:
    """One run's output folder, locked for the run's duration.

    Parameters
    ----------
    out : str, Path or None
        The folder; None makes ``runs/<name>-<time>``.
    name : str
        Prefix of the default folder name.
    resume : bool
        The run continues what the folder holds (its files are kept).
    overwrite : bool
        Remove a previous run's outputs instead of refusing the folder. Only
        files named in ``outputs`` are removed; a folder holding anything
        else (another kind of file, a sub-folder) is refused all the same, so
        ``--out ~ --overwrite`` deletes nothing.
    outputs : tuple of str
        Glob patterns of the files a run writes.
    options : tuple of str
        The command's options that take a folder holding a run (``--resume``,
        ``--overwrite``), named in the refusal; none for a command without them.

    Raises
    ------
    RunFolderError
        The folder holds files and neither ``resume`` nor ``overwrite`` was
        given (or it holds what is not a run's output), or another live run
        holds its lock.

    Notes
    -----
    The lock is an advisory ``flock`` on ``.hhmm-gym.lock``, held while the
    process lives: the kernel drops it when the process ends, killed or not,
    so a lock left by a dead run is taken over without guessing from a pid.

    Examples
    --------
    >>> with RunFolder(None, "learn") as run:  # doctest: +SKIP
    ...     (run.path / "report.json").write_text("{}")
    """

    def __init__(
        self,
        out: str | Path | None,
        name: str,
        resume: bool = False,
        overwrite: bool = False,
        outputs: tuple[str, ...] = RUN_OUTPUTS,
        options: tuple[str, ...] = (),
    ) -> None:
        if out is None:
            out = Path("runs") / f"{name}-{datetime.now():%Y%m%d-%H%M%S}"
        self.path = Path(out)
        if self.path.exists() and not self.path.is_dir():
            raise RunFolderError(f"{self.path} is a file, not a run folder")
        self.created = not self.path.exists()
        _make(self.path)
        self._lock = self.path / LOCK
        self._fd: int | None = None
        self._take_lock()
        try:
            held = [p for p in self.path.iterdir() if p.name not in (LOCK, RUN_MARK)]
            if held and not resume:
                names = ", ".join(sorted(p.name for p in held)[:5]) + (", ..." if len(held) > 5 else "")
                if not overwrite:
                    offer = " or ".join(
                        {"--resume": "--resume it", "--overwrite": "--overwrite to replace it"}[o]
                        for o in options
                    )
                    raise RunFolderError(
                        f"{self.path} already holds a run or other files ({names}); give another --out"
                        + (f", {offer}" if offer else "")
                    )
                foreign = [p for p in held if not (p.is_file() and any(p.match(g) for g in outputs))]
                if not is_run_folder(self.path):  # a run's names in a folder no run made are a user's
                    foreign = held
                if foreign:
                    listed = ", ".join(sorted(p.name for p in foreign)[:5])
                    raise RunFolderError(
                        f"{self.path} holds what is not a run's output ({listed}); "
                        "--overwrite replaces only a previous run: give another --out"
                    )
                for p in held:
                    p.unlink()
                log.info("removed the previous run's outputs from %s", self.path)
            self._clean_orphans()  # the folder is ours now
            mark_run_folder(self.path, name)
        except BaseException:
            self.release()
            raise

    def _take_lock(self) -> None:
        for _ in range(5):
            try:
                fd = os.open(self._lock, os.O_CREAT | os.O_RDWR | os.O_NOFOLLOW, 0o644)
            except OSError as exc:
                raise RunFolderError(f"cannot open the lock file {self._lock}: {exc}") from None
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except OSError as exc:
                if exc.errno not in (errno.EWOULDBLOCK, errno.EAGAIN):
                    os.close(fd)
                    raise RunFolderError(
                        f"cannot lock {self.path} ({exc}); use a folder on a local disk"
                    ) from None
                try:
                    pid = os.read(fd, 32).decode(errors="replace").strip() or "?"
                finally:
                    os.close(fd)
                raise RunFolderError(
                    f"{self.path} is in use by another run (process {pid}); wait for it or use another --out"
                ) from None
            try:
                try:
                    same = os.fstat(fd).st_ino == os.stat(self._lock).st_ino
                except FileNotFoundError:
                    same = False
                if same:
                    os.ftruncate(fd, 0)
                    os.write(fd, str(os.getpid()).encode())
            except OSError:
                os.close(fd)
                raise
            if not same:  # the holder removed the file as we opened it: lock the new one
                os.close(fd)
                continue
            self._fd = fd
            return
        raise RunFolderError(f"could not lock {self.path}")  # pragma: no cover - lost the race five times

    def _clean_orphans(self) -> None:
        for p in self.path.glob(ORPHANS):
            log.info("removing %s, left by a run killed while writing", p)
            p.unlink(missing_ok=True)

    def release(self) -> None:
        """Drop the lock, and the folder itself if this run created it and wrote nothing."""
        if self._fd is not None:
            self._lock.unlink(missing_ok=True)  # while still holding it: nobody else owns this file
            os.close(self._fd)
            self._fd = None
        if self.path.is_dir():
            left = list(self.path.iterdir())
            if all(p.name == RUN_MARK for p in left):  # nothing written: leave the folder as it was
                for p in left:
                    p.unlink()
                if self.created:
                    self.path.rmdir()

    def __enter__(self) -> RunFolder:
        return self

    def __exit__(self, *exc) -> None:
        self.release()
