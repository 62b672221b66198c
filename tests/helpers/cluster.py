"""Helpers of the cluster tests: killing a worker in the middle of a job, comparing outputs."""

from __future__ import annotations

import hashlib
import json
import os
import signal
import time
from pathlib import Path


class WorkerKiller:
    """A progress callback that, on its first call, kills a worker that is running a task
    (SIGKILL to its process, as the kernel's out-of-memory killer would). The nanny restarts
    it; ``killed`` names it and ``running`` the tasks it held."""

    def __init__(self, client):
        self.client, self.killed, self.running = client, None, []

    def __call__(self, *args) -> None:
        if self.killed is not None:
            return
        deadline = time.time() + 30
        while time.time() < deadline:
            busy = {w: keys for w, keys in self.client.processing().items() if keys}
            if busy:
                self.killed, self.running = next(iter(busy.items()))
                pid = self.client.run(os.getpid, workers=[self.killed])[self.killed]
                os.kill(pid, signal.SIGKILL)
                return
            time.sleep(0.05)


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
