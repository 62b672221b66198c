"""materials build on a local dask cluster: the same memex as on one machine, a killed worker included."""

from __future__ import annotations

import numpy as np
import pytest

from tests.helpers.cluster import WorkerKiller
from vizcraft.materials.memex import MaterialMemex, build_memex

pytestmark = [pytest.mark.slow, pytest.mark.xdist_group("cluster")]


def test_memex_built_on_a_cluster_with_a_worker_killed_equals_the_local_build(client, corpus):
    local = build_memex(corpus, workers=1)
    with WorkerKiller(client) as killer:
        remote = build_memex(corpus, client=client)
    assert killer.killed is not None and killer.running
    assert remote.object_names == local.object_names and remote.part_names == local.part_names
    assert [m.to_dict() for m in remote.materials] == [m.to_dict() for m in local.materials]
    for name in MaterialMemex._ARRAYS:
        a, b = getattr(remote, name), getattr(local, name)
        assert a.dtype == b.dtype and np.array_equal(a, b, equal_nan=True), name
