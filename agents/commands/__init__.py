"""The ``hhmm-gym`` subcommands, one module each, named for its command.

Each module says what its command is and does:

- ``NAME``, ``HELP`` and ``DESCRIPTION``: the command, its line in
  ``hhmm-gym --help`` and its own ``--help`` text;
- ``add_arguments(p)``: its options, on the ``argparse`` parser ``p``;
- ``run(args) -> int``: the job (0 on success; a bad input or setting raises a
  ``ValueError``, which the command line prints as one line with exit status 2).

:data:`COMMANDS` lists them in the order ``hhmm-gym --help`` shows them (from :data:`NAMES`). To
add a command: write ``agents/commands/<name>.py`` with those five names and list it in ``NAMES``.
"""

from __future__ import annotations

import argparse
import importlib
from types import ModuleType

#: The command modules, in the order ``hhmm-gym --help`` shows them; imported when first asked for
#: (``COMMANDS``), so that a script using one small helper here (``options``, ``settings``) does
#: not load every command's dependencies.
NAMES = (
    "learn", "generate", "evaluate_generation", "monitor", "train_tracker", "evaluate", "distill_tracker",
    "sweep",
)  # fmt: skip


def _commands() -> tuple[ModuleType, ...]:
    """The modules of :data:`NAMES`, imported (once: Python keeps them)."""
    return tuple(importlib.import_module(f"{__name__}.{n}") for n in NAMES)


def __getattr__(name: str) -> tuple[ModuleType, ...]:
    if name == "COMMANDS":
        return _commands()
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def add_parsers(sub) -> None:
    """Add every command of :data:`COMMANDS` to ``sub`` (``hhmm-gym``'s subcommands)."""
    for command in _commands():
        p: argparse.ArgumentParser = sub.add_parser(
            command.NAME, help=command.HELP, description=command.DESCRIPTION
        )
        command.add_arguments(p)
        p.set_defaults(func=command.run)


__all__ = ["COMMANDS", "NAMES", "add_parsers"]
