"""Partial observation sequences, exactly as the paper defines them (Section III).

A partial sequence is a run of consecutive recognised (known) primitives:
it starts at the first recognised pair and ends at the first unknown
primitive or idle span (or a skipped segment); a run needs at least two
known primitives. A run also ends where the library forms a primitive,
since the upper HMM then gains a state and the widths of the observation
vectors change.
"""

from __future__ import annotations

import numpy as np

from .. import state_checks
from ..saving import Saved


class PartialSequences:
    """Collects recognitions and hands out finished partial sequences.

    Examples
    --------
    >>> seqs = PartialSequences()
    >>> for rec in recognitions:           # doctest: +SKIP
    ...     done = seqs.feed(rec)
    ...     if done is not None:
    ...         upper.update(done)          # (T_s, N_h)
    """

    # what a learner file holds of it (hhmm_gym.saving)
    _saved = Saved(
        attributes={"_ids", "_last_ids", "_rows", "finished"},
        check=state_checks.sequences_state,
    )  # fmt: skip

    def __init__(self) -> None:
        self._rows: list[np.ndarray] = []
        self._ids: list[int] = []
        self.finished = 0

    @property
    def pending(self) -> int:
        """Known primitives in the run so far."""
        return len(self._rows)

    def feed(self, rec) -> np.ndarray | None:
        """Add one :class:`~hhmm_gym.primitives.Recognition`; return a finished sequence or None."""
        done = None
        if rec.primitive is not None and rec.skipped is None:
            if self._rows and len(rec.loglik) != len(self._rows[-1]):
                done = self._close()
            self._rows.append(np.asarray(rec.loglik, dtype=np.float64))
            self._ids.append(int(rec.primitive))
        else:
            done = self._close()
        changed = rec.formed is not None or getattr(rec, "renumbered", None) is not None
        if changed and done is None:  # the upper HMM gains or merges states: widths change
            done = self._close()
        return done

    def flush(self) -> np.ndarray | None:
        """End of stream: the last run, if it is long enough."""
        return self._close()

    @property
    def last_ids(self) -> list[int]:
        """Recognised primitive ids of the sequence returned last."""
        return list(self._last_ids) if hasattr(self, "_last_ids") else []

    def _close(self) -> np.ndarray | None:
        rows, ids = self._rows, self._ids
        self._rows, self._ids = [], []
        if len(rows) < 2:
            return None
        self.finished += 1
        self._last_ids = ids
        return np.stack(rows)
