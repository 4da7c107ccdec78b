"""The upper HMM: incrementally learned sequencing of primitives (the paper's contribution).

* :class:`UpperHMM`: ``add_state``, ``update`` (eq. 5-12), ``fit_offline``, ``sample``,
  ``predict_next``, ``log_likelihood`` (per sequence) and ``score`` (their sum).
* :class:`TransitionGraph`: the deterministic baseline with the same interface.
* :class:`RoutineModel`: whole routines, bouts of one exercise and changes between exercises.
* :class:`PartialSequences`: builds the paper's partial observation sequences from recognitions.
* :func:`format_table`, :func:`plot_table`: the transition table in the paper's layout.
"""

from .graph import TransitionGraph
from .model import UpdateReport, UpperHMM
from .routines import RoutineModel, exercise_groups
from .sequences import PartialSequences
from .tables import format_table, plot_table

__all__ = [
    "PartialSequences",
    "RoutineModel",
    "TransitionGraph",
    "UpdateReport",
    "UpperHMM",
    "exercise_groups",
    "format_table",
    "plot_table",
]
