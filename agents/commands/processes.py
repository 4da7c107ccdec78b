"""Independent runs (a sweep's settings) on several local processes, results in order.

What ``hhmm-gym sweep`` and ``scripts/eval_cmu.py --grid`` use on one machine: each item runs
whole in one process, so the results are those of running the items one after another.
"""

from __future__ import annotations

import multiprocessing
import os
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from typing import Any

from tqdm import tqdm

SHARED: dict[str, Any] = {}  # what every item of a worker reads (set once per process)


def _start(shared: dict[str, Any]) -> None:
    """A worker process: the shared inputs, and one thread for numpy's and scikit-learn's loops (the
    processes are the parallelism)."""
    from threadpoolctl import threadpool_limits

    SHARED.clear()
    SHARED.update(shared)
    threadpool_limits(1)


def default_jobs(n_items: int, jobs: int | None = None) -> int:
    """``jobs``, or one per CPU core; never more than there are items (at least 1)."""
    return max(1, min(jobs or os.cpu_count() or 1, n_items))


def run_in_processes(
    fn: Callable[[Any], Any],
    items: Sequence[Any],
    shared: dict[str, Any],
    jobs: int = 1,
    desc: str = "runs",
) -> list[Any]:
    """``[fn(item) for item in items]``, on ``jobs`` processes.

    Parameters
    ----------
    fn : callable
        A module-level function (it is sent to the workers by name); it reads ``SHARED``.
    items : sequence
        Its arguments, one per run (picklable).
    shared : dict
        Inputs every run reads, sent once to each worker as :data:`SHARED` (in this process too
        when ``jobs`` is 1).
    jobs : int
        Processes; 1 runs everything here.
    desc : str
        The progress bar's label (no bar for a single item).

    Returns
    -------
    list
        The results, in the order of ``items``.
    """
    bar = tqdm(total=len(items), desc=desc, disable=len(items) <= 1)
    try:
        if jobs <= 1:
            SHARED.clear()
            SHARED.update(shared)
            out = []
            for item in items:
                out.append(fn(item))
                bar.update()
            return out
        ctx = multiprocessing.get_context("spawn")  # not fork: numba's and BLAS's threads
        results: list[Any] = [None] * len(items)
        with ProcessPoolExecutor(jobs, mp_context=ctx, initializer=_start, initargs=(shared,)) as pool:
            futures = {pool.submit(fn, item): i for i, item in enumerate(items)}
            for fut in as_completed(futures):
                results[futures[fut]] = fut.result()
                bar.update()
        return results
    finally:
        bar.close()
