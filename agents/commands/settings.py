"""``--set`` values: one reader for every command that takes ``--set NAME=VALUE``.

``learn`` and ``sweep`` set the learner's fields (``library.min_exemplars=4``,
``segmenter.snap=false``; a sweep gives several values or a ``lo:hi`` range) and
``train-tracker`` sets :class:`~agents.tracking.TrackerConfig`'s (``net=128,128``).
Every value is read by the field's type annotation (:func:`field_value`), so a
new config field takes ``--set`` with no parser of its own.
"""

from __future__ import annotations

import argparse
import dataclasses
import types
import typing
from typing import Any

from hhmm_gym.learner import LearnerConfig
from hhmm_gym.primitives import LibraryConfig
from hhmm_gym.segmentation import SegmenterConfig

from .options import JobError

# The learner's settings a --set may name: SECTION.FIELD
SECTIONS = {"library": LibraryConfig, "segmenter": SegmenterConfig}


class SettingError(JobError):
    """A ``--set`` that names no field or gives a value the field cannot take."""


def add_setting_option(parser: argparse.ArgumentParser, metavar: str, help: str, flag: str = "--set") -> None:
    """A repeatable option of ``NAME=VALUE`` specs for this module's readers: ``--set``, or ``flag``.

    Each use of the option adds one spec to a list (empty where it is not given).

    Parameters
    ----------
    parser : argparse.ArgumentParser
    metavar : str
        How a spec looks in ``--help``, e.g. ``"SECTION.FIELD=VALUE"``.
    help : str
        The option's help text.
    flag : str
        The option, e.g. ``"--grid"`` for a script's settings tried in turn.
    """
    parser.add_argument(flag, action="append", default=[], metavar=metavar, help=help)


def field_value(cls: type, name: str, text: str) -> Any:
    """``text`` as a value of dataclass ``cls``'s field ``name``, read by the field's annotation.

    ``none`` is None where the field may be None; a bool is true, false, 1 or 0; a list or
    tuple field takes comma-separated values; a str field takes the text as it is.

    Raises
    ------
    SettingError
        Saying what is wrong (``'x' is not a number``); the caller names the option.
    """
    return _read(_annotation(cls, name), text.strip())


def _annotation(cls: type, name: str) -> Any:
    """The type annotation of dataclass ``cls``'s field ``name`` (a SettingError if it has none)."""
    names = {f.name for f in dataclasses.fields(cls)}
    if name not in names:
        raise SettingError(f"{cls.__name__} has no field {name!r}; fields: {', '.join(sorted(names))}")
    return typing.get_type_hints(cls)[name]


def _read(hint: Any, t: str) -> Any:
    origin, args = typing.get_origin(hint), typing.get_args(hint)
    if origin in (typing.Union, types.UnionType):
        kinds = [a for a in args if a is not type(None)]
        if t.lower() == "none" and len(kinds) < len(args):
            return None
        if len(kinds) != 1:
            raise SettingError(f"cannot read {t!r} as {hint}")
        return _read(kinds[0], t)
    if origin in (list, tuple):
        items = [_read(args[0] if args else str, v.strip()) for v in t.split(",") if v.strip()]
        return items if origin is list else tuple(items)
    if hint is bool:
        if t.lower() not in ("true", "false", "1", "0"):
            raise SettingError(f"{t!r} is not a boolean (true/false)")
        return t.lower() in ("true", "1")
    if hint in (int, float):
        try:
            return hint(t)
        except ValueError:
            whole = " (the field takes a whole number)" if hint is int else ""
            raise SettingError(f"{t!r} is not a number{whole}") from None
    return t


def parse_setting(spec: str, random: bool) -> tuple[str, list | tuple]:
    """``section.field=v1,v2,...`` (grid) or ``section.field=lo:hi`` (random, uniform).

    Returns
    -------
    key : str
        ``"library.min_exemplars"`` style.
    values : list (grid) or (lo, hi) tuple (a random range)
    """
    if "=" not in spec:
        raise SettingError(
            f"setting {spec!r} must look like library.min_exemplars=4 (a sweep's grid: =4,6,8)"
        )
    key, vals = spec.split("=", 1)
    key = key.strip()
    section, _, name = key.partition(".")
    if section not in SECTIONS or not name:
        raise SettingError(f"setting {key!r} must start with 'library.' or 'segmenter.'")
    cls = SECTIONS[section]
    _annotation(cls, name)  # a field that does not exist is said first
    if not random and ":" in vals:
        raise SettingError(
            f"{key}={vals}: a lo:hi range is drawn from only by hhmm-gym sweep --random N; give values "
            "(0.5, or 0.3,0.5,0.7 for a sweep's grid)"
        )
    if random and ":" in vals:
        lo, hi = (field_value(cls, name, v) for v in vals.split(":", 1))
        if lo is None or hi is None or not lo < hi:
            raise SettingError(f"{key}: a random range needs lo < hi, got {vals!r}")
        return key, (lo, hi)
    values = [field_value(cls, name, v) for v in vals.split(",") if v.strip()]
    if not values:
        raise SettingError(f"{key}: no values given")
    return key, values


def parse_settings(specs: list[str], random: bool) -> dict[str, list | tuple]:
    """:func:`parse_setting` of every spec, in order, refusing a setting given twice (the last one
    would win without a word)."""
    out: dict[str, list | tuple] = {}
    for spec in specs:
        key, values = parse_setting(spec, random)
        if key in out:
            raise SettingError(
                f"{key} is given twice; give each setting once (a sweep's values separated by commas)"
            )
        out[key] = values
    return out


def learner_config(settings: dict) -> LearnerConfig:
    """A LearnerConfig with ``{"library.min_exemplars": 4, ...}`` applied (values checked by the configs)."""
    parts: dict[str, dict] = {"library": {}, "segmenter": {}}
    for key, value in settings.items():
        section, _, name = key.partition(".")
        if isinstance(value, float) and _annotation(SECTIONS[section], name) is int:
            value = int(round(value))  # a random draw of an integer field
        parts[section][name] = value
    try:
        return LearnerConfig(
            library=LibraryConfig(**parts["library"]), segmenter=SegmenterConfig(**parts["segmenter"])
        )
    except (TypeError, ValueError) as exc:
        raise SettingError(f"settings {settings} are not valid: {exc}") from None


def config_overrides(cls: type, items: list[str]) -> dict:
    """``["gamma=0.99", "net=128,128", ...]`` (``--set NAME=VALUE``) as fields of dataclass ``cls``.

    Checked by constructing ``cls`` with them (its own checks).
    """
    out = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep:
            raise SettingError(f"--set NAME=VALUE, NAME a {cls.__name__} field; got {item!r}")
        if key.strip() in out:
            raise SettingError(f"--set {key.strip()} is given twice; give it once")
        try:
            out[key.strip()] = field_value(cls, key.strip(), value)
        except SettingError as exc:
            raise SettingError(f"--set {key.strip()}: {exc}") from None
    try:
        cls(**out)
    except (TypeError, ValueError) as exc:
        raise SettingError(f"--set: {exc}") from None
    return out


def fixed_settings(specs: list[str], base: dict | None = None) -> LearnerConfig:
    """A LearnerConfig from ``base`` (``{"library.min_exemplars": 4}``) and ``--set`` specs of one value each.

    Raises
    ------
    SettingError
        Prefixed ``--set:``: a spec with several values (the sweep's), a setting given twice, or a
        bad name or value.
    """
    settings = dict(base or {})
    try:
        for key, values in parse_settings(specs, random=False).items():
            if len(values) != 1:
                raise SettingError(f"{key} takes one value here, got {len(values)} (sweep takes several)")
            settings[key] = values[0]
        return learner_config(settings)
    except SettingError as exc:
        raise SettingError(f"--set: {exc}") from None
