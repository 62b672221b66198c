"""augment on a local dask cluster: the same output as on one machine, a killed worker included."""

from __future__ import annotations

import pytest

from tests.helpers.cluster import WorkerKiller, json_without_timings, tree_digest
from vizcraft.augment.annotations import load_annotations
from vizcraft.augment.dataset import AugmentJob, augment_dataset
from vizcraft.augment.pose_database import PoseDatabase
from vizcraft.augment.synthesis import AugmentSettings
from vizcraft.synthetic.humans import write_annotated_set

pytestmark = [pytest.mark.slow, pytest.mark.xdist_group("cluster")]


def test_augment_on_a_cluster_with_a_worker_killed_equals_the_local_run(client, tmp_path):
    write_annotated_set(tmp_path / "set", count=4, width=192, height=256, seed=2, masks=True)
    entries = load_annotations(tmp_path / "set" / "annotations.json", tmp_path / "set" / "images")
    database = PoseDatabase.procedural()

    def job(out):
        return AugmentJob(out, 1, AugmentSettings(shape_sigma=1.0, pose_radius_mm=90.0), seed=5,
                          masks_dir=tmp_path / "set" / "masks")

    local = augment_dataset(entries, job(tmp_path / "local"), database=database)
    with WorkerKiller(client) as killer:
        remote = augment_dataset(entries, job(tmp_path / "cluster"), database=database, client=client)
    assert killer.killed is not None and killer.running      # a worker died with a task on it
    assert len(remote.samples) == len(local.samples) == 4
    assert tree_digest(tmp_path / "cluster", skip={"samples.json"}) == \
        tree_digest(tmp_path / "local", skip={"samples.json"})
    remote_meta, local_meta = (json_without_timings(tmp_path / d / "samples.json") for d in ("cluster", "local"))
    assert remote_meta.pop("outputs") != local_meta.pop("outputs")      # the folders' own paths
    assert remote_meta == local_meta
