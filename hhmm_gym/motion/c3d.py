"""C3D marker files, read and written with ezc3d.

C3D is the motion-capture industry's binary format (Vicon, Qualisys,
Motion Analysis all write it). :func:`load_c3d` reads the 3-D points of a
file into :class:`~hhmm_gym.motion.markers.Markers`; :func:`save_c3d` writes
one.

What a file must hold to be streamed through the IK:

* points labelled with the names of :data:`~hhmm_gym.motion.markers.MARKER_SET`
  (``LASI``, ``RKNE``, ...), optionally with a ``Subject:`` prefix, as Vicon
  Nexus writes them; other points are ignored, and a marker of the set that
  the file lacks counts as missing in every frame;
* at least three of the four pelvis markers and twelve markers in all;
* ``POINT:UNITS`` of ``mm`` (the usual) or ``m``; z up, as MuJoCo's world.

Missing points (a negative residual, or NaN, which is how ezc3d writes
them) become NaN. Per-frame activity
labels, when the file was written by :func:`save_c3d` from labelled
markers, travel in a parameter group ``HHMM_GYM`` (``LABEL_NAMES``, and
``FRAME_LABELS`` as "start:label" runs, since a C3D parameter holds at most
255 values); other programs ignore it.
"""

from __future__ import annotations

import logging
import struct
from pathlib import Path

import numpy as np

from .markers import Markers, marker_names

log = logging.getLogger(__name__)
_UNITS = {"mm": 1e-3, "cm": 1e-2, "m": 1.0}


class C3DError(ValueError):
    """A C3D file that cannot be read as a marker stream."""


def save_c3d(markers: Markers, path: str | Path) -> Path:
    """Write a marker stream as a C3D file (mm; a missing point stays NaN).

    Parameters
    ----------
    markers : Markers
    path : str or Path

    Returns
    -------
    Path
    """
    import ezc3d

    path = Path(path)
    c = ezc3d.c3d()
    c["parameters"]["POINT"]["RATE"]["value"] = [markers.rate]
    c["parameters"]["POINT"]["LABELS"]["value"] = list(markers.names)
    c["parameters"]["POINT"]["UNITS"]["value"] = ["mm"]
    pts = np.ones((4, len(markers.names), markers.n_frames))
    pts[:3] = np.transpose(markers.positions, (2, 1, 0)) * 1000.0  # NaN: ezc3d flags it missing
    c["data"]["points"] = pts
    if markers.labels is not None:
        c.add_parameter("HHMM_GYM", "LABEL_NAMES", list(markers.label_names) or [""])
        c.add_parameter("HHMM_GYM", "FRAME_LABELS", _run_lengths(markers.labels))
    c.add_parameter("HHMM_GYM", "SOURCE", markers.source or "hhmm-gym")
    c.write(str(path))
    return path


def _run_lengths(labels: np.ndarray) -> list[str]:
    """Labels as "start:label" runs in strings of at most 255 characters (a C3D parameter's limit)."""
    starts = np.flatnonzero(np.r_[True, labels[1:] != labels[:-1]])
    tokens = [f"{int(t)}:{int(labels[t])}" for t in starts] + [f"{len(labels)}:end"]
    out, line = [], ""
    for tok in tokens:
        if len(line) + len(tok) + 1 > 255:
            out.append(line)
            line = ""
        line = f"{line} {tok}".strip()
    if len(out) >= 255:
        raise ValueError("too many label changes to store in a C3D parameter (more than about 16000)")
    return out + [line]


def _from_run_lengths(lines: list[str], n_frames: int) -> np.ndarray | None:
    runs = [tok.split(":") for line in lines for tok in str(line).split()]
    try:
        if runs[-1] != [str(n_frames), "end"]:
            return None
        out = np.full(n_frames, -1, dtype=int)
        for (t0, lab), (t1, _) in zip(runs[:-1], runs[1:], strict=True):
            out[int(t0) : int(t1)] = int(lab)
    except (ValueError, IndexError):
        return None
    return out


MIN_RATE, MAX_RATE = 1.0, 10000.0  # frame rates (Hz) a marker stream may have


def _declared_size(path: Path) -> tuple[int, int] | None:
    """The bytes a C3D file's header says it holds, and its frames; None where it cannot say.

    ezc3d reads a truncated file as its first frames and rewrites the header to
    match, so the check is made on the raw header: the data's first block,
    points and analog samples per frame, the first and last frame, and the
    value size (4-byte floats where the scale factor is negative, else 2-byte
    integers). Only little-endian files (Intel and DEC processors, the
    usual ones) with a 16-bit frame range are checked.
    """
    with open(path, "rb") as f:
        head = f.read(512)
        f.seek(512)
        param = f.read(4)
    if len(head) < 512 or len(param) < 4 or param[3] not in (84, 85):  # 84 Intel, 85 DEC
        return None
    n_points, n_analog, first, last = struct.unpack_from("<4H", head, 2)
    scale = struct.unpack_from("<f", head, 12)[0]
    start = struct.unpack_from("<H", head, 16)[0]
    if param[3] == 85:  # DEC floats: the same bytes, a factor of 4 in the exponent
        scale = scale / 4.0
    if not (1 <= first <= last < 65535) or start < 2:
        return None
    frames = last - first + 1
    size = 4 if scale < 0 else 2
    return (start - 1) * 512 + frames * (4 * n_points + n_analog) * size, frames


def _strip(label: str) -> str:
    return label.strip().split(":")[-1]


def load_c3d(path: str | Path) -> Markers:
    """Read the labelled points of a C3D file as a marker stream.

    Parameters
    ----------
    path : str or Path

    Returns
    -------
    Markers
        The markers of the standard set, in its order (missing ones NaN),
        in metres; with activity labels where the file carries them.

    Raises
    ------
    FileNotFoundError
    C3DError
        A file ezc3d cannot parse, with no points, with no labels of the
        marker set, or in an unknown unit.
    """
    import ezc3d

    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such C3D file")
    if path.stat().st_size == 0:
        raise C3DError(f"{path}: the file is empty")
    try:
        c = ezc3d.c3d(str(path), extract_forceplat_data=False)
    except Exception as exc:  # ezc3d raises plain RuntimeError/IOError on a broken file
        raise C3DError(f"{path}: not a readable C3D file ({exc})") from None
    point = c["parameters"]["POINT"]
    labels = [_strip(str(v)) for v in point["LABELS"]["value"]]
    pts = np.asarray(c["data"]["points"], dtype=float)
    if pts.ndim != 3 or pts.shape[1] == 0 or pts.shape[2] == 0:
        raise C3DError(f"{path}: the file holds no 3-D points")
    unit_value = point["UNITS"]["value"] if "UNITS" in point else []
    unit = str(unit_value[0]).strip().lower() if len(unit_value) else "mm"
    if unit not in _UNITS:
        raise C3DError(f"{path}: POINT:UNITS is {unit!r}; expected one of {', '.join(_UNITS)}")
    rate = float(np.asarray(point["RATE"]["value"]).ravel()[0])
    if not MIN_RATE <= rate <= MAX_RATE:
        raise C3DError(
            f"{path}: POINT:RATE is {rate}; a marker stream needs a frame rate in "
            f"[{MIN_RATE:g}, {MAX_RATE:g}] Hz (motion capture runs at 30-2000)"
        )
    need = _declared_size(path)
    if need is not None and path.stat().st_size < need[0]:
        raise C3DError(
            f"{path}: the header declares {need[1]} frames ({need[0]} bytes) but the file has "
            f"{path.stat().st_size} bytes: it is truncated (an interrupted copy or export?); copy or "
            "export it again"
        )
    names = marker_names()
    have = {lab: i for i, lab in enumerate(labels[: pts.shape[1]])}
    found = [n for n in names if n in have]
    if not found:
        raise C3DError(
            f"{path}: none of its {len(labels)} point labels ({', '.join(labels[:6])}...) is a marker "
            f"of the set hhmm-gym reads ({', '.join(names)}); relabel the file"
        )
    lacking = [n for n in names if n not in have]
    if lacking:
        log.warning(
            "%s lacks %d marker(s) of the set: %s (missing in every frame)", path, len(lacking), lacking
        )
    T = pts.shape[2]
    out = np.full((T, len(names), 3), np.nan)
    res = c["data"]["meta_points"]["residuals"] if "meta_points" in c["data"] else None
    for k, n in enumerate(names):
        if n not in have:
            continue
        i = have[n]
        xyz = pts[:3, i, :].T * _UNITS[unit]
        if res is not None:
            xyz[np.asarray(res)[0, i, :] < 0] = np.nan
        out[:, k] = xyz
    out[np.isinf(out)] = np.nan
    labels_arr, label_names = None, []
    extra = c["parameters"].get("HHMM_GYM", {})
    if "FRAME_LABELS" in extra:
        labels_arr = _from_run_lengths(list(extra["FRAME_LABELS"]["value"]), T)
        if labels_arr is None:
            log.warning("%s: its HHMM_GYM:FRAME_LABELS do not fit its %d frames; labels ignored", path, T)
        elif "LABEL_NAMES" not in extra:
            log.warning("%s: HHMM_GYM:FRAME_LABELS without HHMM_GYM:LABEL_NAMES; labels ignored", path)
            labels_arr = None
        else:
            label_names = [str(v).strip() for v in extra["LABEL_NAMES"]["value"]]
            if labels_arr.size and labels_arr.max() >= len(label_names):
                log.warning("%s: HHMM_GYM:FRAME_LABELS name more labels than LABEL_NAMES; ignored", path)
                labels_arr, label_names = None, []
    source = str(extra["SOURCE"]["value"][0]).strip() if "SOURCE" in extra else path.name
    return Markers(out, names, rate, source, labels_arr, label_names)
