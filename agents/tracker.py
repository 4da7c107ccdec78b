"""The tracking policy's public names in one place (``from agents.tracker import train, evaluate``).

The code lives in :mod:`agents.tracking`, one module per job.
"""

from .tracking import *  # noqa: F403
from .tracking import __all__  # noqa: F401
