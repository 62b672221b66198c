"""reshape of a video on a local dask cluster: the same frames, timestamps and report as on
one machine, within the encoder's rounding (each chunk's piece is encoded on its worker), a
killed worker included."""

from __future__ import annotations

import json
import pickle
from fractions import Fraction

import av
import numpy as np
import pytest
from typer.testing import CliRunner

from tests.helpers.cluster import WorkerKiller
from vizcraft.cli import app
from vizcraft.reshape import detection_cluster
from vizcraft.reshape.detection_cluster import detect_on_cluster
from vizcraft.reshape.detection_pass import detect_clip
from vizcraft.reshape.track import track_video
from vizcraft.reshape.track_file import Track
from vizcraft.reshape.video import CLUSTER_PSNR_FLOOR_DB, ClipPerson, reshape_video, reshape_video_people
from vizcraft.synthetic.humans import make_synthetic_clip, make_two_person_clip
from vizcraft.video import FrameSource, VideoInfo, write_video

pytestmark = [pytest.mark.slow, pytest.mark.xdist_group("cluster")]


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


def test_reshaping_a_video_on_a_cluster_with_a_worker_killed_writes_the_local_frames(client, clip_path, tmp_path):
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
    (pts_there, n_there, seconds_there), (pts_here, n_here, seconds_here) = (
        _timestamps(tmp_path / "cluster.mp4"), _timestamps(tmp_path / "local.mp4"))
    assert pts_there == pts_here and n_there == n_here
    # the MP4 muxer's track duration depends on the frame order of the stream's end (a piece of
    # 3 or 4 frames comes out 4/12288 s short even alone): the pieces, whose number follows
    # the workers alive when the job starts, may shift it by that
    assert seconds_there == pytest.approx(seconds_here, abs=1e-3)
    here = [f for _, f in FrameSource(tmp_path / "local.mp4").frames()]
    there = [f for _, f in FrameSource(tmp_path / "cluster.mp4").frames()]
    assert len(there) == len(here) == len(track.frames)
    assert min(_psnr(a, b) for a, b in zip(here, there)) > CLUSTER_PSNR_FLOOR_DB
    assert {k: v for k, v in remote.items() if k != "output"} == {k: v for k, v in local.items() if k != "output"}
    assert [p["frame"] for p in remote["passed_through"]] == [6]
    # lossless, the pieces decode to the very frames of the run here
    reshape_video(FrameSource(path), track, {"weight": 10.0}, tmp_path / "local0.mp4", crf=0)
    reshape_video(FrameSource(path), track, {"weight": 10.0}, tmp_path / "cluster0.mp4", crf=0, client=client,
                  chunk_frames=3)
    here = FrameSource(tmp_path / "local0.mp4").frames()
    assert all(np.array_equal(a, b) for (_, a), (_, b) in zip(here, FrameSource(tmp_path / "cluster0.mp4").frames()))


def test_two_people_reshaped_on_a_cluster_are_the_frames_of_the_run_here(client, tmp_path):
    """Several people of one clip (issue #25), each by their own edit, warped in chunks on the
    cluster: lossless, the very frames of the run here, and the same report."""
    n, w, h = 4, 480, 320
    clip = make_two_person_clip(n, w, h)
    path = tmp_path / "two.mp4"
    write_video(path, clip.frames, VideoInfo(path, Fraction(12), w, h, n, False, "video"))
    res = CliRunner().invoke(app, ["reshape", str(path), "--edit", "0:weight=+15kg", "--edit", "1:height=+10cm",
                                   "--crf", "0", "-o", str(tmp_path / "here.mp4"), "--json"])
    assert res.exit_code == 0, res.output
    here_report = json.loads(res.stdout)
    people = [ClipPerson(Track.load(t), p["requested"], tuple(p["locks"]), p["person"])
              for t, p in zip(here_report["tracks"], here_report["people"])]
    assert len(people) == 2 and all(p.track.ok.all() for p in people)
    there_report = reshape_video_people(FrameSource(path), people, tmp_path / "there.mp4", crf=0, client=client,
                                        chunk_frames=2)
    here = [f for _, f in FrameSource(tmp_path / "here.mp4").frames()]
    there = [f for _, f in FrameSource(tmp_path / "there.mp4").frames()]
    assert len(here) == len(there) == n
    assert all(np.array_equal(a, b) for a, b in zip(here, there))
    assert not all(np.array_equal(a, b) for a, b in zip(here, clip.frames))      # the edits did change them
    # the same report, bar where it was written (the command's own adds its track files)
    assert {k: v for k, v in there_report.items() if k != "output"} == \
        {k: v for k, v in here_report.items() if k not in ("output", "command", "report", "tracks")}


def _timestamps(path):
    """The video's packet presentation times (s), frame count and duration (s)."""
    with av.open(str(path)) as c:
        v = c.streams.video[0]
        return (sorted(float(p.pts * v.time_base) for p in c.demux(v) if p.dts is not None), v.frames,
                float(v.duration * v.time_base))


def _psnr(a: np.ndarray, b: np.ndarray) -> float:
    mse = np.mean((a.astype(float) - b.astype(float)) ** 2)
    return float("inf") if mse == 0 else 10 * np.log10(255.0 ** 2 / mse)
