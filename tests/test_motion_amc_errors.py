"""Malformed AMC and label files: a clear error naming the file and line."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hhmm_gym.motion import AMCError, Motion, load_amc, parse_amc_values
from hhmm_gym.motion.amc import AMC_BONES

HEADER = "#!OML:ASF test.asf\n:FULLY-SPECIFIED\n:DEGREES\n"


def frame(i: int, bones=AMC_BONES) -> str:
    return f"{i}\n" + "".join(f"{name} " + " ".join(["1.5"] * n) + "\n" for name, n in bones)


def write(tmp_path: Path, text: str, name: str = "t.amc") -> Path:
    p = tmp_path / name
    p.write_text(text)
    return p


def test_a_valid_hand_made_file_loads(tmp_path: Path) -> None:
    p = write(tmp_path, HEADER + "".join(frame(i) for i in range(1, 25)))
    assert parse_amc_values(p).shape == (24, 62)
    m = load_amc(p, rate=30.0, labels=False)
    assert m.n_frames == 6 and m.labels is None


@pytest.mark.parametrize(
    "text,match",
    [
        (
            HEADER + frame(1).replace("rtibia 1.5", "rtibia 1.5 2.0"),
            r"t.amc:\d+: bone 'rtibia' has 2 channels, expected 1",
        ),
        (
            HEADER + frame(1).replace("lfemur 1.5", "lfemur abc"),
            r"t.amc:\d+: bone 'lfemur' has a value that is not a number",
        ),
        (
            HEADER + frame(1) + frame(2)[: frame(2).index("rfemur")],
            r"last frame 2 is truncated: 21 of 29 bones",
        ),
        (HEADER + frame(1) + frame(3), r"t.amc:\d+: frame number 3, expected 2"),
        (HEADER + frame(1).replace("thorax", "thoracic"), r"bone 'thoracic', expected 'thorax'"),
        (HEADER, r"no frames found"),
        ("", r"no frames found"),
        (HEADER + "root 1 2 3 4 5 6\n", r"bone data before the first frame number"),
        (HEADER + frame(1).replace("head 1.5", "head nan"), r"frame 1, head channel 1: nan \(not a number\)"),
    ],
)
def test_broken_files_raise_amc_error(tmp_path: Path, text: str, match: str) -> None:
    p = write(tmp_path, text)
    with pytest.raises(AMCError, match=match):
        load_amc(p, labels=False)


@pytest.mark.parametrize("value", ["nan", "inf", "-inf"])
def test_a_frame_with_nan_or_inf_is_a_bad_frame_that_can_be_dropped(tmp_path: Path, value: str) -> None:
    """A dropout exported as NaN: refused by default with the --skip-bad-frames hint, or dropped."""
    frames = [frame(i) for i in range(1, 9)]
    frames[4] = frames[4].replace("rtibia 1.5", f"rtibia {value}")
    p = write(tmp_path, HEADER + "".join(frames))
    said = "not a number" if value == "nan" else "infinite"
    with pytest.raises(AMCError, match=rf"frame 5, rtibia channel 1: {value} \({said}\).*--skip-bad-frames"):
        parse_amc_values(p)
    kept = parse_amc_values(p, bad_frames="skip")
    assert kept.shape == (7, 62) and np.isfinite(kept).all()


def test_missing_and_binary_files(tmp_path: Path) -> None:
    with pytest.raises(FileNotFoundError, match="nope.amc: no such AMC file"):
        load_amc(tmp_path / "nope.amc")
    p = tmp_path / "bin.amc"
    p.write_bytes(bytes(range(256)))
    with pytest.raises(AMCError, match="not a text AMC file"):
        load_amc(p)


@settings(max_examples=150, deadline=None)
@given(st.text(alphabet=st.sampled_from(list("0123456789 .-e\nabroothumerus:#")), max_size=400))
def test_garbage_raises_only_amc_error(tmp_path_factory, text: str) -> None:
    p = tmp_path_factory.mktemp("g") / "g.amc"
    p.write_text(text)
    try:
        values = parse_amc_values(p)
    except AMCError:
        return
    assert values.ndim == 2 and values.shape[1] == 62  # garbage that happens to be valid


def test_motion_round_trip_and_corrupt_file(tmp_path: Path) -> None:
    q = np.zeros((5, 63))
    q[:, 3] = 1.0
    m = Motion(q, 30.0, "x", np.arange(5) % 2, ["a", "b"], np.array([0, 3]))
    back = Motion.load(m.save(tmp_path / "m.npz"))
    np.testing.assert_array_equal(back.qpos, m.qpos)
    np.testing.assert_array_equal(back.labels, m.labels)
    assert back.label_names == ["a", "b"] and back.rate == 30.0
    bad = tmp_path / "bad.npz"
    bad.write_bytes((tmp_path / "m.npz").read_bytes()[:50])
    with pytest.raises(ValueError, match="not a readable hhmm-gym motion file"):
        Motion.load(bad)
    with pytest.raises(ValueError, match=r"qpos must have shape \(T, 63\)"):
        Motion(np.zeros((5, 10)), 30.0)
