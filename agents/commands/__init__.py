"""The ``hhmm-gym`` subcommands, one module each, named for its command.

Each module has ``add_parser(sub)``, which adds its command to the ``hhmm-gym``
subcommands (arguments, ``--help`` text, and ``set_defaults(func=run)``), and
``run(args) -> int``, which does the job. :data:`COMMANDS` lists them in the
order ``hhmm-gym --help`` shows them. To add a command: write
``agents/commands/<name>.py`` with those two functions and list it here.
"""

from __future__ import annotations

from . import distill_tracker, evaluate, evaluate_generation, generate, learn, monitor, sweep, train_tracker

COMMANDS = (learn, generate, evaluate_generation, monitor, train_tracker, evaluate, distill_tracker, sweep)

__all__ = ["COMMANDS"]
