"""Running one job's independent tasks on a dask.distributed cluster, and stopping cleanly.

Every heavy command that takes ``--cluster`` (``analyze``, ``augment``, ``materials build``,
``blend-matrix``, ``crowd``, ``reshape`` of a video) splits its work into tasks that are
pure functions of their inputs, runs them through :func:`run_tasks`, and writes every
output itself, on the client, once: a worker that dies mid-task only makes the scheduler
run that task again elsewhere (dask reschedules the tasks of a lost worker), so nothing is
lost or written twice, and the output is the same as a run on one machine.

``ADDRESS`` is a scheduler (``tcp://host:8786``) or ``local``: a
:class:`~dask.distributed.LocalCluster` of ``workers`` processes on this machine, one thread
each (dask gives each worker process one BLAS/OpenMP thread).

Stopping: :func:`stop_on_signals` turns Ctrl-C and ``kill`` into a flag that the task
loops read between results, so the job stops at a point where every finished output is
whole. Raising ``KeyboardInterrupt`` from the signal handler instead interrupts whatever the
main thread is doing, possibly inside a lock of ``concurrent.futures`` or of the dask client
that then stays held: the shutdown that follows waits on it for ever.
"""

from __future__ import annotations

import collections
import contextlib
import logging
import os
import signal
import threading
import uuid
from typing import Any, Callable, Iterable, Iterator, Sequence

__all__ = ["LOCAL", "CLUSTER_HELP", "ClusterError", "cluster_client", "optional_client", "run_tasks",
           "results_in_order", "share", "stop_on_signals", "stop_requested", "check_stop"]

LOCAL = "local"
CLUSTER_HELP = ("Run the tasks on a dask.distributed scheduler (tcp://host:8786), or on a local cluster "
                "of --workers processes with 'local'.")
POLL_S = 0.2                 # how often a waiting task loop looks at the stop flag
CONNECT_TIMEOUT = "20s"      # how long to wait for a scheduler that does not answer

_STOP = threading.Event()


class ClusterError(RuntimeError):
    """The dask scheduler could not be reached or started (the message says how to fix it)."""


# ------------------------------------------------------------------------- stopping
@contextlib.contextmanager
def stop_on_signals(signals=(signal.SIGINT, signal.SIGTERM)) -> Iterator[threading.Event]:
    """Within the block, Ctrl-C and ``kill`` set a flag (:func:`stop_requested`) instead of
    raising where the main thread happens to be; the task loops check it between results
    and raise ``KeyboardInterrupt`` there. The previous handlers come back afterwards (a
    test or a notebook running the command keeps its own). Outside the main thread it does
    nothing (Python lets only the main thread set handlers)."""
    if threading.current_thread() is not threading.main_thread():
        yield _STOP
        return
    _STOP.clear()

    def handler(signum, frame):
        if _STOP.is_set():              # a second Ctrl-C: the user insists
            raise KeyboardInterrupt
        _STOP.set()

    previous = {s: signal.signal(s, handler) for s in signals}
    try:
        yield _STOP
    finally:
        for s, h in previous.items():
            signal.signal(s, h)
        _STOP.clear()


def stop_requested() -> bool:
    """Whether Ctrl-C or ``kill`` arrived inside :func:`stop_on_signals`."""
    return _STOP.is_set()


def check_stop() -> None:
    """Raise ``KeyboardInterrupt`` if a stop was requested (call it at a safe point)."""
    if _STOP.is_set():
        raise KeyboardInterrupt


# -------------------------------------------------------------------------- clients
@contextlib.contextmanager
def cluster_client(address: str, workers: int | None = None) -> Iterator[Any]:
    """A dask client of the scheduler at ``address``, or of a new local cluster of
    ``workers`` processes (default: all cores) when ``address`` is ``"local"``.

    Raises :class:`ClusterError` naming the address when no scheduler answers.
    """
    # here, not at the top: dask.distributed adds ~0.45 s (python -X importtime) to every
    # import of the modules that use this one, and only --cluster runs need it
    import dask
    from dask.distributed import Client, LocalCluster

    if address == LOCAL:
        n = max(1, workers or os.cpu_count() or 1)
        try:
            # the workers' statistical profiler samples every thread's stack every 10 ms: CPU
            # time taken from tasks whose deep Python stacks (the fitter's) it walks each time
            with dask.config.set({"distributed.worker.profile.enabled": False}):
                cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True, dashboard_address=None,
                                       silence_logs=logging.ERROR)
        except (OSError, RuntimeError) as exc:
            raise ClusterError(f"cannot start a local dask cluster of {n} workers ({exc})") from exc
        with cluster, Client(cluster) as client:
            yield client
        return
    try:
        client = Client(address, timeout=CONNECT_TIMEOUT)
    except (OSError, TimeoutError, ValueError) as exc:
        raise ClusterError(f"cannot reach the dask scheduler at {address!r} ({exc}); start one with "
                           "`dask scheduler` and workers with `dask worker ADDRESS`, or use --cluster local") from exc
    with client:
        yield client


@contextlib.contextmanager
def optional_client(address: str | None, workers: int | None = None) -> Iterator[Any]:
    """:func:`cluster_client` of ``address``, or None (run on this machine) without one."""
    if not address:
        yield None
        return
    with cluster_client(address, workers) as client:
        yield client


def run_tasks(client, func: Callable, tasks: Sequence[tuple], on_result: Callable[[int, Any], None],
              shared: Sequence[Any] = (), label: str = "task") -> None:
    """Run ``func(*shared, *tasks[i])`` for every ``i`` on the cluster; call
    ``on_result(i, result)`` on this machine as each finishes (in completion order).

    ``shared`` objects (a pose database, an analysed shape) are sent to the cluster once
    and passed to every task by reference, not pickled into each task (a dask ``Future``
    among them, from :func:`share`, is passed as it is: data sent once for several calls). A task that
    raises stops the job with its error; a worker lost mid-task costs only a rerun of its
    tasks on the others. On a stop request (:func:`stop_on_signals`) or an error the tasks
    not yet finished are cancelled and ``KeyboardInterrupt`` (or the error) is raised.
    """
    from dask.distributed import as_completed  # lazy: see cluster_client

    if not tasks:
        return
    refs = _shared_futures(client, shared)
    run = uuid.uuid4().hex[:8]
    futures = [client.submit(func, *refs, *task, key=f"vizcraft-{label}-{run}-{i}", pure=False)
               for i, task in enumerate(tasks)]
    index = {f.key: i for i, f in enumerate(futures)}
    pending = as_completed(futures)
    try:
        while not pending.is_empty():
            check_stop()
            done = pending.next_batch(block=False) if pending.has_ready() else []
            if not done:
                _wait_any(pending)
                continue
            for fut in done:
                on_result(index[fut.key], fut.result())
                check_stop()
    except BaseException:
        client.cancel(futures)
        raise


def _wait_any(pending) -> None:
    """Wait up to :data:`POLL_S` for the next finished task (so a stop request is seen)."""
    with pending.thread_condition:
        if not pending.has_ready():
            pending.thread_condition.wait(POLL_S)


def results_in_order(client, func: Callable, tasks: Iterable[tuple], shared: Sequence[Any] = (),
                     label: str = "task", window: int = 8) -> Iterator[Any]:
    """Yield ``func(*shared, *task)`` for each task, in the tasks' order, keeping at most
    ``window`` tasks submitted and unread: a stream whose results this machine consumes in
    order (the frames of a video to encode) without holding them all. Stops, errors and
    lost workers as :func:`run_tasks`; closing the generator cancels what is in flight."""
    from dask.distributed import wait  # lazy: see cluster_client

    refs = _shared_futures(client, shared)
    run = uuid.uuid4().hex[:8]
    todo = iter(enumerate(tasks))
    in_flight: collections.deque = collections.deque()

    def submit_next() -> None:
        for i, task in todo:
            in_flight.append(client.submit(func, *refs, *task, key=f"vizcraft-{label}-{run}-{i}", pure=False))
            return

    try:
        for _ in range(max(1, window)):
            submit_next()
        while in_flight:
            head = in_flight[0]
            while not head.done():
                check_stop()
                try:
                    wait(head, timeout=POLL_S)
                except TimeoutError:
                    pass
            check_stop()
            result = head.result()
            in_flight.popleft()
            submit_next()
            yield result
    finally:
        if in_flight:
            client.cancel(list(in_flight))


def share(client, obj: Any):
    """``obj`` sent to the cluster once, as a future to pass to several :func:`run_tasks`."""
    return _shared_futures(client, [obj])[0]


def shared_value(value: Any) -> Any:
    """The task that holds a shared object (see :func:`_shared_futures`)."""
    return value


def _shared_futures(client, shared: Sequence[Any]) -> list:
    """Each shared object as the result of a task of its own (a dask ``Future`` among them
    is kept as it is). Not ``client.scatter``: scattered data has no task to recompute it
    from, so when every worker holding it dies (a worker killed while the others are still
    starting) every task needing it fails; a task's result is recomputed.
    The object travels once through the scheduler, then from worker to worker."""
    from dask.distributed import Future  # lazy: see cluster_client

    run = uuid.uuid4().hex[:8]
    return [obj if isinstance(obj, Future) else
            client.submit(shared_value, obj, key=f"vizcraft-shared-{run}-{i}", pure=False)
            for i, obj in enumerate(shared)]
