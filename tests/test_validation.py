"""The settings checks every config shares (hhmm_gym.validation): what they refuse and how they say it."""

from __future__ import annotations

from dataclasses import dataclass

import pytest

from hhmm_gym.validation import check_choice, check_numbers


@dataclass
class _Settings:
    rate: float = 30.0
    smooth: int = 5
    floor: float = 0.1


def test_check_choice_lists_two_choices_with_or_and_more_as_one_of() -> None:
    assert check_choice("fixed", "root", ("fixed", "free")) == "fixed"
    assert check_choice(None, "render_mode", (None, "rgb_array")) is None
    with pytest.raises(ValueError, match=r"^root must be 'fixed' or 'free', got 'loose'$"):
        check_choice("loose", "root", ("fixed", "free"))
    with pytest.raises(ValueError, match=r"must be one of 'joint', 'pose', 'fall' \(v3\), got 'x'$"):
        check_choice("x", "termination", ("joint", "pose", "fall"), " (v3)")


def test_check_choice_refuses_choices_given_as_one_string() -> None:
    with pytest.raises(TypeError, match="sequence of values"):
        check_choice("a", "x", "ab")  # would have accepted "a" as one of "a", "b"


def test_check_numbers_names_the_class_and_field_and_keeps_the_bounds() -> None:
    check_numbers(_Settings(), ("rate", "floor"), 0, open_low=True)
    check_numbers(_Settings(), ("smooth",), 3, integer=True)
    with pytest.raises(ValueError, match=r"^_Settings\.floor must be a finite number > 0, got 0\.0$"):
        check_numbers(_Settings(floor=0.0), ("rate", "floor"), 0, open_low=True)
    with pytest.raises(ValueError, match=r"_Settings\.smooth must be an integer >= 3, got 2"):
        check_numbers(_Settings(smooth=2), ("smooth",), 3, integer=True)
    with pytest.raises(ValueError, match=r"_Settings\.rate must be a finite number in \[0, 1\], got nan"):
        check_numbers(_Settings(rate=float("nan")), ("rate",), 0, 1)
