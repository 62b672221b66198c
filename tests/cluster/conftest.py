"""One local dask cluster of two worker processes for every cluster test of the run."""

from __future__ import annotations

import pytest

from vizcraft.jobs import cluster_client


@pytest.fixture(scope="session")
def client():
    with cluster_client("local", 2) as c:
        yield c


@pytest.fixture(scope="session")
def corpus(client, tmp_path_factory):
    """A procedural corpus (two vehicles, chairs and tables), analysed on the cluster."""
    from vizcraft.corpus import Corpus
    from vizcraft.corpus.build import analyze_paths
    from vizcraft.synthetic import generate_corpus

    root = tmp_path_factory.mktemp("cluster-corpus")
    generate_corpus(root / "models", per_category=2, seed=0, categories=("vehicle", "chair", "table"), exploded=())
    report = analyze_paths([root / "models"], root / "corpus", cluster=client.scheduler.address)
    assert not report.failed, report.failed
    return Corpus(root / "corpus")
