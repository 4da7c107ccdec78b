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
import logging
import os
from datetime import datetime
from pathlib import Path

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
# Files only a run writes: a folder without one of them is not a run's, whatever else it holds.
RUN_MARKERS = ("learner.npz", "report.json")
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


def command_settings(args) -> dict:
    """A command's parsed options (an ``argparse.Namespace``) as JSON-able settings."""
    out = {}
    for k, v in vars(args).items():
        if callable(v):
            continue
        out[k] = v if isinstance(v, (str, int, float, bool, type(None), list, dict)) else str(v)
    return out


class RunFolderError(RuntimeError):
    """A run folder that cannot be used as asked (holds another run, or is in use)."""


class JobError(ValueError):
    """A command that cannot go on as asked (a missing input, a bad option); the CLI prints it as one line."""


_created: list[Path] = []  # folders new_run_dir made, removed again if a failed command left them empty


def new_run_dir(out: str | Path | None, name: str) -> Path:
    """The run folder ``out`` (default ``runs/<name>-<time>``), created if needed.

    A folder made here and left empty when the command fails is removed by
    :func:`drop_empty_run_dirs`, which the command line calls at the end of every command.
    """
    path = Path(out) if out is not None else Path("runs") / f"{name}-{datetime.now():%Y%m%d-%H%M%S}"
    if path.exists() and not path.is_dir():
        raise RunFolderError(f"{path} is a file, not a run folder")
    if not path.exists():
        _created.append(path)
    path.mkdir(parents=True, exist_ok=True)
    return path


def drop_empty_run_dirs() -> None:
    """Remove the folders :func:`new_run_dir` made that are still empty."""
    while _created:
        path = _created.pop()
        if path.is_dir() and not any(path.iterdir()):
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
    ) -> None:
        if out is None:
            out = Path("runs") / f"{name}-{datetime.now():%Y%m%d-%H%M%S}"
        self.path = Path(out)
        if self.path.exists() and not self.path.is_dir():
            raise RunFolderError(f"{self.path} is a file, not a run folder")
        self.created = not self.path.exists()
        self.path.mkdir(parents=True, exist_ok=True)
        self._lock = self.path / LOCK
        self._fd: int | None = None
        self._take_lock()
        try:
            held = [p for p in self.path.iterdir() if p.name != LOCK]
            if held and not resume:
                names = ", ".join(sorted(p.name for p in held)[:5]) + (", ..." if len(held) > 5 else "")
                if not overwrite:
                    raise RunFolderError(
                        f"{self.path} already holds a run ({names}); "
                        "give another --out, --resume it, or --overwrite to replace it"
                    )
                foreign = [p for p in held if not (p.is_file() and any(p.match(g) for g in outputs))]
                if not any((self.path / m).is_file() for m in RUN_MARKERS):
                    foreign = foreign or held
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
        if self.created and self.path.is_dir() and not any(self.path.iterdir()):
            self.path.rmdir()

    def __enter__(self) -> RunFolder:
        return self

    def __exit__(self, *exc) -> None:
        self.release()
