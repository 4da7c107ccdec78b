"""CMU motion capture: AMC files onto the humanoid, and their exercise labels.

The label format is that of ``../shared/data/cmu/README.md``: one integer per
block of 12 AMC frames (10 labels per second at 120 fps), label ``k`` naming
exercise ``k`` of :data:`EXERCISE_NAMES` (1-based).
"""

from __future__ import annotations

import logging
import math
from pathlib import Path

import numpy as np

from ..validation import check_choice
from .humanoid import physics
from .motion import Motion

logger = logging.getLogger(__name__)

AMC_RATE = 120.0
FRAMES_PER_LABEL = 12
EXERCISE_NAMES = [
    "JumpJack",
    "Jog",
    "Squat",
    "KneeRaise",
    "ArmCircle",
    "Twist",
    "SideReach",
    "Box",
    "UpDown",
    "ToeTouchOneHand",
    "SideBend",
    "ToeTouchTwoHands",
]
# Bones of every AMC frame in file order, with their channel counts (62 in all).
AMC_BONES = [
    ("root", 6), ("lowerback", 3), ("upperback", 3), ("thorax", 3), ("lowerneck", 3),
    ("upperneck", 3), ("head", 3), ("rclavicle", 2), ("rhumerus", 3), ("rradius", 1),
    ("rwrist", 1), ("rhand", 2), ("rfingers", 1), ("rthumb", 2), ("lclavicle", 2),
    ("lhumerus", 3), ("lradius", 1), ("lwrist", 1), ("lhand", 2), ("lfingers", 1),
    ("lthumb", 2), ("rfemur", 3), ("rtibia", 1), ("rfoot", 2), ("rtoes", 1),
    ("lfemur", 3), ("ltibia", 1), ("lfoot", 2), ("ltoes", 1),
]  # fmt: skip


class AMCError(ValueError):
    """A malformed AMC or label file; the message names the file and line."""


# Plausible channel values (after conversion to degrees): a joint turned more than three
# times round, or a root 1 km from the origin, is a corrupt value, not motion.
MAX_ANGLE_DEG = 1080.0
MAX_ROOT_TRANSLATION = 1e5
_CHANNEL_NAMES = [f"{bone} channel {c + 1}" for bone, n in AMC_BONES for c in range(n)]
BAD_FRAMES = ("error", "skip")


def _read_text(path: Path) -> str:
    """The file's text: UTF-8 (a BOM is dropped); only comments may hold non-ASCII characters."""
    raw = path.read_bytes()
    if b"\x00" in raw:
        raise AMCError(f"{path}: not a text AMC file (it holds NUL bytes)")
    text = raw.decode("utf-8-sig", errors="replace")
    for lineno, line in enumerate(text.splitlines(), start=1):
        if not line.isascii() and not line.lstrip().startswith("#"):
            raise AMCError(f"{path}:{lineno}: non-ASCII characters outside a comment: {line.strip()[:40]!r}")
    return text


def parse_amc_values(path: str | Path, bad_frames: str = "error") -> np.ndarray:
    """Read and validate an AMC file strictly.

    Parameters
    ----------
    path : str or Path
    bad_frames : {"error", "skip"}
        What to do with a frame holding an implausible value (an angle
        beyond +-:data:`MAX_ANGLE_DEG` degrees, a root translation beyond
        +-:data:`MAX_ROOT_TRANSLATION`): refuse the file, naming the frame
        and channel, or drop the frame (counted in the log). See
        :func:`parse_amc` for which frames were kept.

    Returns
    -------
    ndarray, shape (T, 62)
        Channel values per frame in file order (degrees, root translation
        in AMC units). A ``:RADIANS`` file's angles are converted to degrees.

    Raises
    ------
    FileNotFoundError
        If the file does not exist.
    AMCError
        Naming the file and line: text where a number should be, a wrong
        channel count, a bone out of order, a frame number out of sequence,
        a truncated last frame, an implausible value, or no frames at all.
    """
    return parse_amc(path, bad_frames)[0]


def parse_amc(path: str | Path, bad_frames: str = "error") -> tuple[np.ndarray, np.ndarray]:
    """:func:`parse_amc_values`, and which of the file's frames it kept.

    Returns
    -------
    values : ndarray, shape (T, 62)
    kept : ndarray of bool, shape (n_file_frames,)
        False for frames dropped with ``bad_frames="skip"``.
    """
    check_choice(bad_frames, "bad_frames", BAD_FRAMES)
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such AMC file")
    text = _read_text(path)
    frames: list[list[float]] = []
    starts: list[int] = []  # line of each frame number
    current: list[float] | None = None
    bone = 0
    expected_frame = 1
    radians = False
    for lineno, raw in enumerate(text.splitlines(), start=1):
        line = raw.strip()
        if not line or line.startswith("#") or line.startswith(":"):
            if line.startswith(":") and (frames or current is not None):
                raise AMCError(f"{path}:{lineno}: header keyword inside the frame data")
            if line.upper().startswith(":RAD"):
                radians = True
            continue
        tokens = line.split()
        if len(tokens) == 1 and tokens[0].isdigit():
            if current is not None:
                if bone != len(AMC_BONES):
                    raise AMCError(
                        f"{path}:{lineno}: frame {expected_frame - 1} has {bone} bones, expected "
                        f"{len(AMC_BONES)} (missing {AMC_BONES[bone][0]})"
                    )
                frames.append(current)
            if int(tokens[0]) != expected_frame:
                raise AMCError(f"{path}:{lineno}: frame number {tokens[0]}, expected {expected_frame}")
            starts.append(lineno)
            expected_frame += 1
            current, bone = [], 0
            continue
        if current is None:
            raise AMCError(f"{path}:{lineno}: bone data before the first frame number: {line[:40]!r}")
        if bone >= len(AMC_BONES):
            raise AMCError(f"{path}:{lineno}: extra bone line {tokens[0]!r} in frame {expected_frame - 1}")
        name, n = AMC_BONES[bone]
        if tokens[0] != name:
            raise AMCError(f"{path}:{lineno}: bone {tokens[0]!r}, expected {name!r}")
        if len(tokens) - 1 != n:
            raise AMCError(f"{path}:{lineno}: bone {name!r} has {len(tokens) - 1} channels, expected {n}")
        try:
            vals = [float(v) for v in tokens[1:]]
        except ValueError:
            raise AMCError(
                f"{path}:{lineno}: bone {name!r} has a value that is not a number: {line!r}"
            ) from None
        current.extend(vals)  # NaN and inf are bad frames, below: refused or dropped like any other
        bone += 1
    if current is not None:
        if bone != len(AMC_BONES):
            raise AMCError(
                f"{path}: last frame {expected_frame - 1} is truncated: {bone} of {len(AMC_BONES)} bones"
            )
        frames.append(current)
    if not frames:
        raise AMCError(f"{path}: no frames found (an AMC file lists frame numbers followed by bone lines)")
    values = np.array(frames)
    if radians:
        logger.info("%s: angles in radians (:RADIANS), converted to degrees", path)
        values[:, 3:] = np.degrees(values[:, 3:])
    limit = np.full(values.shape[1], MAX_ANGLE_DEG)
    limit[:3] = MAX_ROOT_TRANSLATION
    bad = ~np.isfinite(values) | (np.abs(values) > limit)
    kept = ~bad.any(axis=1)
    if not kept.all():
        f, c = np.argwhere(bad)[0]
        if bad_frames == "error":
            unit = "in AMC units" if c < 3 else "degrees"
            what = (
                f"{values[f, c]:.6g} {unit} is outside +-{limit[c]:g}"
                if np.isfinite(values[f, c])
                else ("nan (not a number)" if np.isnan(values[f, c]) else f"{values[f, c]} (infinite)")
            )
            raise AMCError(
                f"{path}:{starts[f]}: frame {f + 1}, {_CHANNEL_NAMES[c]}: {what}, not a pose "
                f"({int((~kept).sum())} such frames); repair the file, or drop those frames "
                "(hhmm-gym learn --skip-bad-frames)"
            )
        logger.warning(
            "%s: dropped %d frames with implausible values (first: frame %d)", path, (~kept).sum(), f + 1
        )
        values = values[kept]
        if len(values) == 0:
            raise AMCError(f"{path}: every frame holds an implausible value")
    return values, kept


def _amc_to_qpos(values: np.ndarray) -> np.ndarray:
    """Convert AMC channel values to humanoid qpos with dm_control's converter."""
    from dm_control.suite.utils import parse_amc

    p = physics()
    index2joint = {}
    for name in p.named.data.qpos.axes.row.names:
        idx = p.named.data.qpos.axes.row.convert_key_item(name)
        for ii in range(idx.start, idx.stop) if isinstance(idx, slice) else [idx]:
            index2joint[ii] = name
    convert = parse_amc.Amcvals2qpos(index2joint, parse_amc._CMU_MOCAP_JOINT_ORDER)
    qpos = np.stack([convert(v) for v in values])
    qpos[:, 3:7] /= np.linalg.norm(qpos[:, 3:7], axis=1, keepdims=True)
    return qpos


def load_labels(path: str | Path, n_amc_frames: int) -> np.ndarray:
    """Read a label file and expand it to one label per AMC frame.

    Parameters
    ----------
    path : str or Path
        Whitespace-separated integers, one per block of 12 AMC frames; the
        last, partial block has a label too.
    n_amc_frames : int
        Frames in the matching AMC file.

    Returns
    -------
    ndarray of int, shape (n_amc_frames,)
        0-based exercise index (label k in the file becomes k - 1).

    Raises
    ------
    AMCError
        If the file has text that is not an integer, a label outside 1..12,
        or a count that does not match ``ceil(n_amc_frames / 12)``.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such label file")
    try:
        tokens = path.read_text(encoding="utf-8-sig").split()
    except UnicodeDecodeError as exc:
        raise AMCError(f"{path}: not a text label file (byte {exc.start} is not UTF-8)") from None
    bad = next((t for t in tokens if not (t.lstrip("-").isdigit() and len(t) <= 6)), None)
    if bad is not None:  # a label is a small integer: refuse text and absurd numbers alike
        what = "an exercise number" if bad.lstrip("-").isdigit() else "an integer"
        raise AMCError(f"{path}: label {bad[:30]!r} is not {what} (1..{len(EXERCISE_NAMES)})")
    raw = np.array([int(t) for t in tokens], dtype=int)
    want = math.ceil(n_amc_frames / FRAMES_PER_LABEL)
    if len(raw) != want:
        raise AMCError(
            f"{path}: {len(raw)} labels, but a motion of {n_amc_frames} AMC frames needs {want} "
            f"(one per {FRAMES_PER_LABEL} frames); is it the label file of another trial?"
        )
    if raw.min() < 1 or raw.max() > len(EXERCISE_NAMES):
        raise AMCError(f"{path}: labels must be 1..{len(EXERCISE_NAMES)}, found {raw.min()}..{raw.max()}")
    return np.repeat(raw - 1, FRAMES_PER_LABEL)[:n_amc_frames]


def load_amc(
    path: str | Path, rate: float = 30.0, labels: str | Path | None | bool = None, bad_frames: str = "error"
) -> Motion:
    """Load a CMU AMC file onto the humanoid, resampled to ``rate``.

    Parameters
    ----------
    path : str or Path
    rate : float
        Output frames per second (AMC files are 120 fps).
    labels : path, None or False
        A label file; None looks for ``labels/<stem>.txt`` beside the AMC
        file and uses it when present; False loads no labels.

    Returns
    -------
    Motion
        With exercise labels (names from :data:`EXERCISE_NAMES`) where a
        label file was found.
    bad_frames : {"error", "skip"}
        Frames with implausible values refused or dropped (:func:`parse_amc_values`).
    """
    path = Path(path)
    values, kept = parse_amc(path, bad_frames)
    qpos = _amc_to_qpos(values)
    label_arr = None
    if labels is None:
        guess = path.parent / "labels" / f"{path.stem}.txt"
        labels = guess if guess.is_file() else False
    if labels is not False:
        label_arr = load_labels(labels, len(kept))[kept]
    full = Motion(qpos, AMC_RATE, source=path.name, labels=label_arr, label_names=list(EXERCISE_NAMES))
    if label_arr is not None:
        full.boundaries = np.flatnonzero(np.diff(label_arr)) + 1
    logger.debug("loaded %s: %d frames at %.0f Hz", path, len(values), AMC_RATE)
    return full if rate == AMC_RATE else full.resample(rate)


def default_data_dir() -> Path:
    """``../shared/data/cmu`` relative to the working directory or this checkout.

    Relative to the working directory where it is found there, so that what a
    run records of it names no folder of this machine.
    """
    here = Path(__file__).resolve().parents[3] / "shared" / "data" / "cmu"
    for cand in (Path("..") / "shared" / "data" / "cmu", here):
        if cand.is_dir():
            return cand
    raise FileNotFoundError(
        "the CMU data folder was not found: expected ../shared/data/cmu beside the checkout; "
        "pass the folder explicitly"
    )


def load_cmu_trial(name: str, rate: float = 30.0, data_dir: str | Path | None = None) -> Motion:
    """Load one of the labelled CMU trials (``"13_29"``, ``"13_30"``, ``"14_14"``) with labels."""
    folder = Path(data_dir) if data_dir is not None else default_data_dir()
    return load_amc(folder / f"{name}.amc", rate=rate, labels=folder / "labels" / f"{name}.txt")
