"""reshape of a video on a local dask cluster: the same output file as on one machine, a
killed worker included."""

from __future__ import annotations

import pickle
from fractions import Fraction

import numpy as np
import pytest

from tests.helpers.cluster import WorkerKiller
from vizcraft.reshape import detection_cluster
from vizcraft.reshape.detection_cluster import detect_on_cluster
from vizcraft.reshape.detection_pass import detect_clip
from vizcraft.reshape.track import track_video
from vizcraft.reshape.video import changed_box, paste_change, reshape_video
from vizcraft.synthetic.humans import make_synthetic_clip
from vizcraft.video import FrameSource, VideoInfo, write_video

pytestmark = [pytest.mark.slow, pytest.mark.xdist_group("cluster")]


def test_changed_box_round_trips_the_warped_frame():
    rng = np.random.default_rng(0)
    before = rng.integers(0, 255, (40, 50, 3), dtype=np.uint8)
    after = before.copy()
    after[10:20, 5:9] = 7
    change = changed_box(before, after)
    assert change[0] == (5, 10, 9, 20)
    assert np.array_equal(paste_change(before, change), after)
    assert changed_box(before, before.copy()) is None and paste_change(before, None) is before


@pytest.fixture(scope="module")
def clip_path(tmp_path_factory):
    clip = make_synthetic_clip(10, 240, 300)
    frames = list(clip.frames)
    frames[6] = np.full_like(frames[6], 90)          # nobody in frame 6: it passes through
    path = tmp_path_factory.mktemp("clip") / "clip.mp4"
    write_video(path, frames, VideoInfo(path, Fraction(12), 240, 300, len(frames), False, "video"))
    return path


def _same_detections(a, b) -> None:
    assert [pickle.dumps(o) for o in a.observations] == [pickle.dumps(o) for o in b.observations]
    assert a.masks == b.masks and a.reasons == b.reasons and a.notices == b.notices and a.causes == b.causes
    for (p, q), (r, t) in zip(a.klt, b.klt):
        assert np.array_equal(p, r) and np.array_equal(q, t)


@pytest.mark.parametrize("chains_meet", [True, False], ids=["chains-meet", "redetected-here"])
def test_the_detection_pass_in_chunks_on_a_cluster_is_the_pass_run_here(client, clip_path, chains_meet,
                                                                        monkeypatch):
    source = FrameSource(clip_path)
    frames = list(range(len(source)))
    args = (None, None, None, True, "detector", (0, 177, 64), None)
    here = detect_clip(source, frames, *args)
    if not chains_meet:      # as if the warm-up had followed someone else: each chunk is redone here
        monkeypatch.setattr(detection_cluster, "_same_state", lambda *a: False)
    with WorkerKiller(client) as killer:
        there = detect_on_cluster(client, source, frames, args, chunk_frames=3)
    assert killer.killed is not None
    _same_detections(there, here)
    assert 6 in there.reasons and there.observations[6] is None


def test_reshaping_a_video_on_a_cluster_with_a_worker_killed_writes_the_local_file(client, clip_path, tmp_path):
    path = clip_path
    track = track_video(FrameSource(path), shape_frames=2)
    assert not track.ok[6] and track.ok.sum() >= 8
    tracked_there = track_video(FrameSource(path), shape_frames=2, client=client)
    assert np.array_equal(tracked_there.ok, track.ok) and np.array_equal(tracked_there.lam, track.lam)
    assert np.array_equal(tracked_there.rotvecs, track.rotvecs) and tracked_there.reasons == track.reasons
    local = reshape_video(FrameSource(path), track, {"weight": 10.0}, tmp_path / "local.mp4")
    with WorkerKiller(client) as killer:
        remote = reshape_video(FrameSource(path), track, {"weight": 10.0}, tmp_path / "cluster.mp4", client=client)
    assert killer.killed is not None and killer.running
    assert (tmp_path / "cluster.mp4").read_bytes() == (tmp_path / "local.mp4").read_bytes()
    assert {k: v for k, v in remote.items() if k != "output"} == {k: v for k, v in local.items() if k != "output"}
    assert [p["frame"] for p in remote["passed_through"]] == [6]
