"""reshape of a video on a local dask cluster: the same output file as on one machine, a
killed worker included."""

from __future__ import annotations

from fractions import Fraction

import numpy as np
import pytest

from tests.helpers.cluster import WorkerKiller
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


def test_reshaping_a_video_on_a_cluster_with_a_worker_killed_writes_the_local_file(client, tmp_path):
    clip = make_synthetic_clip(10, 240, 300)
    frames = list(clip.frames)
    frames[6] = np.full_like(frames[6], 90)          # nobody in frame 6: it passes through
    path = tmp_path / "clip.mp4"
    write_video(path, frames, VideoInfo(path, Fraction(12), 240, 300, len(frames), False, "video"))
    track = track_video(FrameSource(path), shape_frames=2)
    assert not track.ok[6] and track.ok.sum() >= 8
    local = reshape_video(FrameSource(path), track, {"weight": 10.0}, tmp_path / "local.mp4")
    killer = WorkerKiller(client)
    remote = reshape_video(FrameSource(path), track, {"weight": 10.0}, tmp_path / "cluster.mp4", client=client,
                           progress=killer)
    assert killer.killed is not None and killer.running
    assert (tmp_path / "cluster.mp4").read_bytes() == (tmp_path / "local.mp4").read_bytes()
    assert {k: v for k, v in remote.items() if k != "output"} == {k: v for k, v in local.items() if k != "output"}
    assert [p["frame"] for p in remote["passed_through"]] == [6]
