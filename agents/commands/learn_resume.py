"""``hhmm-gym learn``'s checkpoints: what a resumed run checks, and stopping cleanly on a signal."""

from __future__ import annotations

import hashlib
import math
import signal
from pathlib import Path

from .options import JobError


def resume_extra(ckpt: Path, extra) -> dict:
    """A checkpoint's run metadata (what it watched, where it stopped), checked before it is used.

    Raises
    ------
    JobError
        A field of the wrong kind: the file was not written by ``hhmm-gym learn``, or was edited.
    """

    def bad(what: str) -> JobError:
        return JobError(
            f"{ckpt}: its run metadata {what}; it was not written by hhmm-gym learn: start a new run"
        )

    if not isinstance(extra, dict):
        raise bad("is not a record")
    src = extra.get("source_args")
    if not isinstance(src, dict) or src.get("source") not in ("synthetic", "amc", "c3d"):
        raise bad("does not say what it watched (source_args)")
    files = src.get("files", [])
    if not isinstance(files, list) or not all(isinstance(f, str) for f in files):
        raise bad("names its files wrongly (source_args.files)")
    for key in ("skipped_frames",):
        v = extra.get(key, [])
        if not isinstance(v, list) or not all(
            isinstance(f, int) and not isinstance(f, bool) and f >= 0 for f in v
        ):
            raise bad(f"has a {key} that is not a list of frame numbers")
    for key in ("source_frame",):
        v = extra.get(key, 0)
        if not isinstance(v, int) or isinstance(v, bool) or v < 0:
            raise bad(f"has a {key} that is not a frame number")
    every = extra.get("checkpoint_every", 30.0)  # None: the default, by the wall clock
    if every is not None and (
        isinstance(every, bool)
        or not isinstance(every, (int, float))
        or not (math.isfinite(every) and every >= 0)
    ):
        raise bad("has a checkpoint_every that is not a number of seconds >= 0 (or null)")
    if not isinstance(extra.get("skip_bad_frames", False), bool):
        raise bad("has a skip_bad_frames that is not true or false")
    if "fingerprint" in extra and not isinstance(extra["fingerprint"], dict):
        raise bad("has a fingerprint that is not a record")
    return extra


def source_fingerprint(src: dict) -> dict:
    """What a resumed run must find unchanged: each AMC file's size and SHA-256, and the source settings."""
    files = []
    for f in src.get("files", []):
        h = hashlib.sha256()
        with open(f, "rb") as fh:
            for chunk in iter(lambda: fh.read(1 << 20), b""):
                h.update(chunk)
        files.append({"path": f, "size": Path(f).stat().st_size, "sha256": h.hexdigest()})
    return {"settings": {k: v for k, v in src.items() if k != "files"}, "files": files}


class _Interrupt:
    """SIGINT / SIGTERM during streaming: finish the frame, checkpoint, exit cleanly."""

    def __init__(self) -> None:
        self.signum: int | None = None
        self._old: dict = {}

    def __enter__(self) -> _Interrupt:
        for sig in (signal.SIGINT, signal.SIGTERM):
            try:
                self._old[sig] = signal.signal(sig, self._handle)
            except ValueError:  # not the main thread: leave the default handling
                pass
        return self

    def _handle(self, signum, frame) -> None:
        self.signum = signum

    def __exit__(self, *exc) -> None:
        for sig, old in self._old.items():
            signal.signal(sig, old)
