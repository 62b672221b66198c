"""Helpers of the cluster tests: killing a worker in the middle of a job, comparing outputs."""

from __future__ import annotations

import hashlib
import json
import os
import signal
import threading
import time
from pathlib import Path


class WorkerKiller:
    """Kills a worker while it runs one of the job's tasks (SIGKILL to its process, as the
    kernel's out-of-memory killer would); the nanny restarts it. Use as a context around the
    job: a thread watches the scheduler from the start, so the kill cannot miss the job (a
    callback on the job's first result could come after the last task had finished).
    ``killed`` names the worker and ``running`` the job's tasks it held.

    >>> with WorkerKiller(client) as killer:           # doctest: +SKIP
    ...     run_the_job(client=client)
    >>> assert killer.killed is not None
    """

    def __init__(self, client, timeout_s: float = 60.0):
        self.client, self.timeout_s = client, timeout_s
        self.killed, self.running = None, []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._watch, name="worker-killer", daemon=True)

    def __enter__(self) -> "WorkerKiller":
        self._thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self._stop.set()
        self._thread.join()

    def _watch(self) -> None:
        deadline = time.time() + self.timeout_s
        while not self._stop.is_set() and time.time() < deadline:
            for worker, keys in self.client.processing().items():
                # the job's own tasks, not the shared inputs they wait for
                job_keys = [k for k in keys if str(k).startswith("vizcraft-") and "-shared-" not in str(k)]
                if job_keys:
                    pid = self.client.run(os.getpid, workers=[worker])[worker]
                    os.kill(pid, signal.SIGKILL)
                    self.killed, self.running = worker, job_keys
                    return
            self._stop.wait(0.02)


def tree_digest(folder, skip=()) -> dict[str, str]:
    """{relative path: sha256} of every file under ``folder`` but those named in ``skip``."""
    folder = Path(folder)
    return {p.relative_to(folder).as_posix(): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(folder.rglob("*")) if p.is_file() and p.name not in skip}


def without_timings(value):
    """A JSON value with every timing entry (keys ending in ``seconds`` or ``_s``) removed."""
    if isinstance(value, dict):
        return {k: without_timings(v) for k, v in value.items()
                if not (k.endswith("seconds") or k.endswith("_s") or k == "timings")}
    if isinstance(value, list):
        return [without_timings(v) for v in value]
    return value


def json_without_timings(path) -> dict:
    return without_timings(json.loads(Path(path).read_text()))
