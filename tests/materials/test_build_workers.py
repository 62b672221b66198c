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


def test_fork_map_pools_end_inside_stop_on_signals():
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(Path(vizcraft.__file__).parents[1]),
                                                        os.environ.get("PYTHONPATH", "")])}
    child = subprocess.Popen([sys.executable, "-c", SCRIPT], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                             text=True, env=env, start_new_session=True)
    try:
        out, err = child.communicate(timeout=60)
    except subprocess.TimeoutExpired:
        os.killpg(child.pid, 9)        # the child and its stuck pool workers
        child.communicate()
        raise AssertionError("fork_map's pool never ended: its workers ignored the pool's SIGTERM") from None
    assert child.returncode == 0, err
    assert out.split() == ["56"] * 20
