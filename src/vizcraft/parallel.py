"""Parallel map over items of one large job: on forked processes, or on threads.

Some steps of analysing one big shape (exact point-to-mesh queries) run in C++ code that
holds the GIL, so threads do not help. Forked children inherit the job's arrays without
pickling them; only the small per-item results travel back. Small jobs, platforms without
``fork``, daemonic workers and processes that called :func:`run_serially` (corpus analysis's
workers, which already run one shape per core) run serially instead.

Numpy and scipy release the GIL in their loops, so work on large arrays splits over threads
(:func:`thread_map`), on one pool kept for the process: starting threads costs milliseconds,
and a query of the material memex maps over threads a dozen times. :func:`single_blas_thread` keeps BLAS
on one thread meanwhile.
"""

from __future__ import annotations

import multiprocessing as mp
import os
import signal
import threading
from concurrent.futures import ThreadPoolExecutor, wait
from contextlib import contextmanager
from typing import Any, Callable, Iterable, Sequence

from threadpoolctl import ThreadpoolController

_STATE: tuple[Callable, Any] | None = None
_SERIAL = False
_THREADS: ThreadPoolExecutor | None = None
_IN_POOL = threading.local()
_BLAS: ThreadpoolController | None = None
_BLAS_USERS = 0               # contexts of single_blas_thread open now, over all threads
_BLAS_LIMIT = None
_LOCK = threading.Lock()


def _forget_threads() -> None:
    # a forked child has the pool object but none of its threads (and maybe a lock another
    # thread held): it starts its own
    global _THREADS, _LOCK
    _THREADS = None
    _LOCK = threading.Lock()


os.register_at_fork(after_in_child=_forget_threads)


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


def thread_map(func: Callable[[Any], Any], items: Iterable, threads: int) -> list:
    """``[func(x) for x in items]``, on up to ``threads`` threads of the process's pool.

    ``threads`` <= 1, a single item, or a call from inside one of the pool's own threads
    (which would wait on the pool it occupies) runs in the calling thread. Where items fail,
    every thread has stopped before the first failing item's exception (in item order)
    reaches the caller, so none goes on writing into what the caller holds.
    """
    global _THREADS
    items = list(items)
    if threads <= 1 or len(items) < 2 or getattr(_IN_POOL, "inside", False):
        return [func(x) for x in items]
    with _LOCK:
        if _THREADS is None:
            _THREADS = ThreadPoolExecutor(max(2, available_cores()), thread_name_prefix="vizcraft")
        pool = _THREADS
    n_groups = min(threads, len(items))

    def run(k: int) -> tuple[list, tuple[int, BaseException] | None]:
        # the items k, k + n_groups, ...: no more than n_groups threads run at once
        _IN_POOL.inside = True
        done = []
        for i in range(k, len(items), n_groups):
            try:
                done.append(func(items[i]))
            except BaseException as exc:          # handed to the caller below, in item order
                return done, (i, exc)
        return done, None

    futures = [pool.submit(run, k) for k in range(n_groups)]
    wait(futures)
    results = [f.result() for f in futures]
    failed = [failure for _, failure in results if failure is not None]
    if failed:
        raise min(failed, key=lambda f: f[0])[1]
    out: list = [None] * len(items)
    for k, (done, _) in enumerate(results):
        out[k::n_groups] = done
    return out


@contextmanager
def single_blas_thread():
    """A context in which BLAS runs on one thread (threadpoolctl, on a controller found once:
    finding the libraries reads the process's memory map, 4-6 ms a time). Contexts entered by
    several threads at once share one limit, set by the first to enter and lifted by the last
    to leave (each setting its own would restore the others' limit early, or for good)."""
    global _BLAS, _BLAS_USERS, _BLAS_LIMIT
    with _LOCK:
        if _BLAS is None:
            _BLAS = ThreadpoolController()
        if _BLAS_USERS == 0:
            _BLAS_LIMIT = _BLAS.limit(limits=1, user_api="blas")
        _BLAS_USERS += 1
    try:
        yield
    finally:
        with _LOCK:
            _BLAS_USERS -= 1
            if _BLAS_USERS == 0:
                _BLAS_LIMIT.restore_original_limits()
                _BLAS_LIMIT = None
