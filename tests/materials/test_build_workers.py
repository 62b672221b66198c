"""`materials build` with its default two workers finishes under the command line's signal handler."""

import os
import subprocess
import sys
from pathlib import Path

import vizcraft

# what the memex build does inside `vizcraft materials build|assign|eval` (stop_on_signals in
# cli._open_memex, then fork_map per batch of shapes); a hang is the failure, so it runs in a
# child process with a timeout
SCRIPT = """
import operator
from vizcraft.jobs import stop_on_signals
from vizcraft.parallel import fork_map
with stop_on_signals():
    for batch in range(20):   # the hang is a race: about one pool in six without the fix
        print(sum(fork_map(operator.mul, 8, 2, workers=2)))
"""


def _run(script: str, timeout: float, hang: str) -> str:
    """``script``'s standard output, run by this Python in its own session with this checkout's
    package first on the path; a run past ``timeout`` s is killed with its pool and fails with
    ``hang``."""
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(Path(vizcraft.__file__).parents[1]),
                                                        os.environ.get("PYTHONPATH", "")])}
    child = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                             text=True, env=env, start_new_session=True)
    try:
        out, err = child.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        os.killpg(child.pid, 9)        # the child and its stuck pool workers
        child.communicate()
        raise AssertionError(hang) from None
    assert child.returncode == 0, err
    return out


def test_fork_map_pools_end_inside_stop_on_signals():
    out = _run(SCRIPT, 60, "fork_map's pool never ended: its workers ignored the pool's SIGTERM")
    assert out.split() == ["56"] * 20


# a worker that the pool ends before it has set up its signals: the first worker takes every
# chunk while the second is still starting (made slow here, as a loaded machine makes it), and
# the pool's exit sends that second worker SIGTERM in its inherited handler's time
SLOW_START = """
import operator, os, tempfile, time
from pathlib import Path
import vizcraft.parallel as parallel
from vizcraft.jobs import stop_on_signals
marker = Path(tempfile.mkdtemp()) / "first"
setup = parallel.pool_worker_signals
def slow_second_worker():
    try:
        marker.touch(exist_ok=False)
    except FileExistsError:
        time.sleep(1.5)
    setup()
parallel.pool_worker_signals = slow_second_worker
with stop_on_signals():
    print(sum(parallel.fork_map(operator.mul, 8, 2, workers=2)))
"""


def test_a_pool_ends_a_worker_that_had_not_started():
    out = _run(SLOW_START, 30, "the pool waited for ever on a worker it ended before the worker had started")
    assert out.split() == ["56"]
