"""blend-matrix and crowd on a local dask cluster: the same blends as on one machine, a killed
worker included."""

from __future__ import annotations

import numpy as np
import pytest

from tests.helpers.cluster import WorkerKiller
from vizcraft.blend.operations import blend_matrix, crowd

pytestmark = [pytest.mark.slow, pytest.mark.xdist_group("cluster")]


def _same_shape(a, b) -> None:
    assert [p.name for p in a.parts] == [p.name for p in b.parts]
    for pa, pb in zip(a.parts, b.parts):
        assert np.array_equal(pa.vertices, pb.vertices) and np.array_equal(pa.faces, pb.faces)
        assert pa.material == pb.material


@pytest.fixture(scope="module")
def analyses(corpus):
    return [corpus.load(n) for n in corpus.names() if n.split("/")[0] in ("chair", "table")]


def test_blend_matrix_on_a_cluster_with_a_worker_killed_equals_the_local_one(client, analyses):
    local_rows, local_reports = blend_matrix(analyses, 0.5)
    with WorkerKiller(client) as killer:
        rows, reports = blend_matrix(analyses, 0.5, client=client)
    assert killer.killed is not None and killer.running
    for i, row in enumerate(rows):
        for j, shape in enumerate(row):
            _same_shape(shape, local_rows[i][j])
            if i != j:
                strip = {"matching_s", "synthesis_s"}
                assert {k: v for k, v in reports[i][j].items() if k not in strip} == \
                    {k: v for k, v in local_reports[i][j].items() if k not in strip}


def test_crowd_on_a_cluster_is_the_local_crowd(client, analyses):
    local = crowd(analyses, 5, seed=3)
    remote = crowd(analyses, 5, seed=3, client=client)
    assert len(local) == len(remote) >= 3
    assert [d for _, d in remote] == [d for _, d in local]
    for (a, _), (b, _) in zip(remote, local):
        _same_shape(a, b)
    assert remote.rejected == local.rejected and remote.candidates == local.candidates
