"""Run folders: created fresh, refused when they hold another run, locked while a run is live.

A run folder holds one run's outputs (``learner.npz``, ``report.json``,
PNGs, MP4s). :class:`RunFolder` keeps two runs from mixing there:

* a folder that already holds files is refused unless the run resumes it or
  the caller asked to overwrite it (then the old outputs are removed first,
  so no stale file is left beside the new ones);
* while a run is live it holds ``.hhmm-gym.lock`` (created exclusively,
  with the owner's process id): a second run into the same folder is
  refused; a lock whose process is gone is taken over;
* temporary files left by a process killed mid-write (``*.tmp``) are removed;
* a folder this run created and left empty (it failed before writing) is
  removed again.
"""

from __future__ import annotations

import logging
import os
import shutil
from datetime import datetime
from pathlib import Path

log = logging.getLogger(__name__)
LOCK = ".hhmm-gym.lock"


class RunFolderError(RuntimeError):
    """A run folder that cannot be used as asked (holds another run, or is in use)."""


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # exists, owned by someone else
        return True
    return True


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
        Remove what a non-empty folder holds instead of refusing it.

    Raises
    ------
    RunFolderError
        The folder holds files and neither ``resume`` nor ``overwrite`` was
        given, or another live run holds its lock.

    Examples
    --------
    >>> with RunFolder(None, "learn") as run:  # doctest: +SKIP
    ...     (run.path / "report.json").write_text("{}")
    """

    def __init__(
        self, out: str | Path | None, name: str, resume: bool = False, overwrite: bool = False
    ) -> None:
        if out is None:
            out = Path("runs") / f"{name}-{datetime.now():%Y%m%d-%H%M%S}"
        self.path = Path(out)
        if self.path.exists() and not self.path.is_dir():
            raise RunFolderError(f"{self.path} is a file, not a run folder")
        self.created = not self.path.exists()
        self.path.mkdir(parents=True, exist_ok=True)
        self._lock = self.path / LOCK
        self._take_lock()
        try:
            self._clean_orphans()
            held = [p for p in self.path.iterdir() if p.name != LOCK]
            if held and not resume:
                if not overwrite:
                    names = ", ".join(sorted(p.name for p in held)[:5])
                    raise RunFolderError(
                        f"{self.path} already holds a run ({names}{', ...' if len(held) > 5 else ''}); "
                        "give another --out, --resume it, or --overwrite to replace it"
                    )
                for p in held:
                    shutil.rmtree(p) if p.is_dir() else p.unlink()
                log.info("removed the old contents of %s", self.path)
        except BaseException:
            self.release()
            raise

    def _take_lock(self) -> None:
        for _ in range(2):
            try:
                fd = os.open(self._lock, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o644)
            except FileExistsError:
                try:
                    pid = int(self._lock.read_text().strip() or "0")
                except (OSError, ValueError):
                    pid = 0
                if pid and pid != os.getpid() and _alive(pid):
                    raise RunFolderError(
                        f"{self.path} is in use by another run (process {pid}); "
                        "wait for it or use another --out"
                    ) from None
                log.warning("taking over the stale lock of %s (process %s is gone)", self.path, pid or "?")
                self._lock.unlink(missing_ok=True)
                continue
            with os.fdopen(fd, "w") as f:
                f.write(str(os.getpid()))
            return
        raise RunFolderError(f"could not lock {self.path}")  # pragma: no cover - a race lost twice

    def _clean_orphans(self) -> None:
        for p in self.path.glob("*.tmp"):
            log.info("removing %s, left by a run killed while writing", p)
            p.unlink(missing_ok=True)

    def release(self) -> None:
        """Drop the lock, and the folder itself if this run created it and wrote nothing."""
        self._lock.unlink(missing_ok=True)
        if self.created and self.path.is_dir() and not any(self.path.iterdir()):
            self.path.rmdir()

    def __enter__(self) -> RunFolder:
        return self

    def __exit__(self, *exc) -> None:
        self.release()
