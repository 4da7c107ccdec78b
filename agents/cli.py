"""The ``hhmm-gym`` command line.

Subcommands: ``learn`` (the main job), ``generate``, ``evaluate-generation``,
``monitor``, ``train-tracker``, ``distill-tracker``, ``evaluate`` and ``sweep``; each says what it does and
what it writes in its ``--help``. This module sits above everything else
(``agents`` -> ``envs`` -> ``hhmm_gym``) and only wires the subcommands
together: each is a module of :mod:`agents.commands`, named for its command.

Every subcommand takes ``-v`` (debug log) and ``-q`` (warnings and errors
only); a bad input or setting is one line on stderr and exit status 2, and a
run folder the command made and left empty is removed.
"""

from __future__ import annotations

import argparse
import logging
import sys

import hhmm_gym
from hhmm_gym.runs import RunFolderError, drop_empty_run_dirs

from .commands import add_parsers

logger = logging.getLogger("hhmm_gym")


class HelpFormatter(argparse.ArgumentDefaultsHelpFormatter):
    """Shows each option's default, unless it has none (None, a flag, []) or its help already says it."""

    def _get_help_string(self, action: argparse.Action) -> str:
        text = action.help or ""
        d = action.default
        if d is None or d is False or d is argparse.SUPPRESS or d == [] or "(default" in text:
            return text
        return super()._get_help_string(action)


class DescriptionHelpFormatter(HelpFormatter, argparse.RawDescriptionHelpFormatter):
    """:class:`HelpFormatter` that keeps a description's own line breaks."""


class _Subcommands:
    """``add_subparsers()``, giving every subcommand the shared options and the help formatter."""

    def __init__(self, sub, common: argparse.ArgumentParser) -> None:
        self._sub, self._common = sub, common

    def add_parser(self, name: str, **kwargs) -> argparse.ArgumentParser:
        raw = "\n" in (kwargs.get("description") or "")  # written with its own line breaks
        kwargs.setdefault("formatter_class", DescriptionHelpFormatter if raw else HelpFormatter)
        kwargs["parents"] = [*kwargs.get("parents", []), self._common]
        return self._sub.add_parser(name, **kwargs)


def _logging_options(parser: argparse.ArgumentParser, default) -> None:
    g = parser.add_mutually_exclusive_group()
    g.add_argument("-v", "--verbose", action="store_true", default=default, help="log debug messages")
    g.add_argument("-q", "--quiet", action="store_true", default=default, help="log warnings and errors only")


def build_parser() -> argparse.ArgumentParser:
    """The ``hhmm-gym`` parser with every subcommand."""
    parser = argparse.ArgumentParser(
        prog="hhmm-gym",
        description=(
            "hhmm-gym: learn human motion primitives and their sequencing online with "
            "incremental hierarchical HMMs (Kulic, Nakamura et al.)."
        ),
        formatter_class=HelpFormatter,
    )
    parser.add_argument("--version", action="version", version=f"%(prog)s {hhmm_gym.__version__}")
    _logging_options(parser, False)
    common = argparse.ArgumentParser(add_help=False)
    _logging_options(common, argparse.SUPPRESS)  # given after the subcommand: overrides, never resets
    sub = _Subcommands(parser.add_subparsers(dest="command", required=True, metavar="COMMAND"), common)
    add_parsers(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Run one subcommand; a bad input or setting is one line on stderr and exit status 2."""
    parser = build_parser()
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.WARNING, format="%(message)s")
    for h in logging.getLogger().handlers:  # dm_control's absl made one with "LEVEL:name:" first
        if type(h) is logging.StreamHandler and h.formatter and h.formatter._fmt == logging.BASIC_FORMAT:
            h.setFormatter(logging.Formatter("%(message)s"))
    logger.setLevel(logging.DEBUG if args.verbose else logging.WARNING if args.quiet else logging.INFO)
    try:
        return int(args.func(args))
    except (ValueError, FileNotFoundError, RunFolderError) as exc:  # JobError, AMCError, FormatError...
        if args.verbose:
            raise
        print(f"hhmm-gym {args.command}: error: {exc}", file=sys.stderr)
        return 2
    finally:
        drop_empty_run_dirs()


if __name__ == "__main__":
    sys.exit(main())
