"""Parallel map over items of one large job, on forked processes.

Some steps of analysing one big shape (exact point-to-mesh queries) run in C++ code that
holds the GIL, so threads do not help. Forked children inherit the job's arrays without
pickling them; only the small per-item results travel back. Small jobs, platforms without
``fork``, daemonic workers and processes that called :func:`run_serially` (corpus analysis's
workers, which already run one shape per core) run serially instead.
"""

from __future__ import annotations

import multiprocessing as mp
import os
import signal
from typing import Any, Callable, Sequence

_STATE: tuple[Callable, Any] | None = None
_SERIAL = False


def pool_worker_signals() -> None:
    """A pool worker dies on SIGTERM, whatever handler it inherited: the pool's ``terminate``
    (which ``with Pool()`` calls on exit) ends its workers with SIGTERM and waits for them, so a
    worker forked inside :func:`vizcraft.jobs.stop_on_signals`, whose handler only sets a
    flag, would keep the pool waiting for ever. The worker is forked with SIGTERM blocked
    (:func:`fork_pool`), so one that the pool ends before it has run this still dies, here."""
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGTERM})


def fork_pool(processes: int):
    """A fork ``multiprocessing.Pool`` of ``processes`` workers that end on the pool's SIGTERM.

    The workers are forked with SIGTERM blocked and unblock it only once their handler is the
    default (:func:`pool_worker_signals`): a pool whose work is done before a worker has even
    started - the other worker took every chunk - terminates that worker while it still has
    the parent's handler, which under :func:`vizcraft.jobs.stop_on_signals` only sets a flag,
    and would then wait for it for ever. This process's own SIGTERM waits, pending, for the
    few milliseconds the forks take."""
    previous = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGTERM})
    try:
        return mp.get_context("fork").Pool(processes, initializer=pool_worker_signals)
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, previous)


def _run_chunk(chunk: list[int]) -> list:
    func, context = _STATE
    return [func(i, context) for i in chunk]


def run_serially() -> None:
    """Make every later :func:`fork_map` of this process run in it: for a worker of a pool
    that already keeps every core busy, where more processes would only compete."""
    global _SERIAL
    _SERIAL = True


def available_cores() -> int:
    """How many cores this process may run on (its affinity where the platform tells)."""
    if hasattr(os, "sched_getaffinity"):
        return len(os.sched_getaffinity(0))
    return os.cpu_count() or 1


def can_fork() -> bool:
    return not _SERIAL and "fork" in mp.get_all_start_methods() and not mp.current_process().daemon


def fork_map(func: Callable[[int, Any], Any], n_items: int, context: Any, weights: Sequence[float] | None = None,
             workers: int = 1) -> list:
    """``[func(i, context) for i in range(n_items)]``, split over ``workers`` processes.

    Parameters
    ----------
    func : a module-level function ``func(index, context)``
    context : whatever the items need (shared with the children by fork, not pickled)
    weights : (n_items,) expected cost per item, used to balance the chunks
    workers : processes; 1, or no fork available, runs in this process
    """
    if workers <= 1 or n_items < 2 or not can_fork():
        return [func(i, context) for i in range(n_items)]
    global _STATE
    weights = [1.0] * n_items if weights is None else list(weights)
    load = [0.0] * workers
    chunks: list[list[int]] = [[] for _ in range(workers)]
    for i in sorted(range(n_items), key=lambda i: -weights[i]):  # greedy, heaviest first
        k = load.index(min(load))
        chunks[k].append(i)
        load[k] += weights[i]
    _STATE = (func, context)
    try:
        with fork_pool(workers) as pool:
            results = pool.map(_run_chunk, [c for c in chunks if c])
    finally:
        _STATE = None
    out: list = [None] * n_items
    for chunk, res in zip([c for c in chunks if c], results):
        for i, r in zip(chunk, res):
            out[i] = r
    return out
