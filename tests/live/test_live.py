"""The live mirror without a browser: the frame-dropping slot and worker, the mirror's
phases on a synthetic person (measuring, live, nobody), the edit on the next frame, the
stream server's answers to bad input, recording, and ``vizcraft live``'s argument errors."""

from __future__ import annotations

import http.client
import time
from fractions import Fraction

import cv2
import numpy as np
import pytest
from typer.testing import CliRunner

from vizcraft.live.pipeline import LatestFrame, LiveWorker, RateMeter


def test_latest_frame_keeps_only_the_newest():
    slot = LatestFrame()
    for k in range(3):
        slot.put(np.full((2, 2, 3), k, np.uint8), t=float(k))
    frame = slot.take(timeout=0.1)
    assert frame.image[0, 0, 0] == 2 and frame.seq == 3 and slot.dropped == 2
    assert slot.take(timeout=0.05) is None           # nothing queued behind it


def test_a_slow_worker_drops_frames_and_keeps_latency_bounded():
    slot, latencies = LatestFrame(), []
    process_s = 0.04

    def process(frame):
        time.sleep(process_s)
        return frame

    worker = LiveWorker(slot, process, lambda f, r: latencies.append(time.monotonic() - f.t))
    t_end = time.monotonic() + 0.6
    while time.monotonic() < t_end:                  # a 500 fps camera
        slot.put(np.zeros((2, 2, 3), np.uint8))
        time.sleep(0.002)
    worker.stop()
    assert slot.dropped > 5 * len(latencies)         # most frames dropped, none queued
    # each shown frame waited at most one processing time before its own (plus slack)
    assert max(latencies[1:]) < 2 * process_s + 0.03


def test_rate_meter_counts_frames_per_second():
    meter = RateMeter(window=2.0)
    for k in range(11):
        meter.tick(k * 0.1)
    assert meter.rate == pytest.approx(10.0)


@pytest.fixture(scope="module")
def person():
    from vizcraft.synthetic.humans import make_synthetic_photo

    return make_synthetic_photo(width=640, height=480)


@pytest.fixture(scope="module")
def mirror():
    from vizcraft.live.mirror import LiveMirror, LiveSettings

    return LiveMirror(LiveSettings(measure_seconds=0.0), background_shape_fit=False)


def test_the_mirror_measures_then_reshapes_the_person_only(mirror, person):
    first = mirror.process(person.image, 0.0)
    assert first.stats.phase == "measuring" and np.array_equal(first.image, person.image)
    assert mirror.measured["height"] > 150
    version = mirror.set_edit({"weight": 20.0}, ["height"])
    out = mirror.process(person.image, 0.07)          # the next frame shows the edit
    assert out.stats.phase == "live" and out.stats.edit_version == version
    # the per-frame pose (keypoints only, from the measured one) lands on the true joints
    err = np.linalg.norm(mirror.last_keypoints[:17] - person.keypoints_2d[:17], axis=1).mean()
    assert err / person.height_px < 0.03
    diff = np.abs(out.image.astype(int) - person.image.astype(int)).max(-1)
    ring = cv2.dilate(person.mask.astype(np.uint8), np.ones((25, 25), np.uint8)) > 0
    assert (diff[ring] > 40).sum() > 500               # heavier: the outline moved out
    far = cv2.distanceTransform((~person.mask).astype(np.uint8), cv2.DIST_L2, 5) > 0.2 * person.height_px
    assert diff[far].max() == 0                         # the room stays exactly as it was
    # the person's true mask carried by the warp: wider than before
    warped_mask = cv2.remap(person.mask.astype(np.uint8) * 255, *out.full_maps(), cv2.INTER_LINEAR) > 127
    assert warped_mask.sum() > 1.03 * person.mask.sum()

    slimmer = mirror.set_edit({"weight": -15.0}, ["height"])
    out2 = mirror.process(person.image, 0.14)
    assert out2.stats.edit_version == slimmer
    warped2 = cv2.remap(person.mask.astype(np.uint8) * 255, *out2.full_maps(), cv2.INTER_LINEAR) > 127
    assert warped2.sum() < 0.98 * person.mask.sum()


def test_without_a_person_the_input_passes_unwarped(mirror):
    from vizcraft.synthetic.humans import room_background

    room = room_background(640, 480)
    out = mirror.process(room, 1.0)
    assert out.stats.phase == "no person" and not out.stats.person
    assert "No person" in out.stats.notice and np.array_equal(out.image, room)


def test_unknown_attributes_are_refused(mirror):
    with pytest.raises(ValueError, match="shoe_size"):
        mirror.set_edit({"shoe_size": 2.0})


class _Echo:
    """A stand-in mirror for the session's plumbing: returns the frame as it came."""

    def detect(self, image, t):
        return image, t

    def reshape(self, detection):
        from vizcraft.live.mirror import FrameStats, LiveFrame

        image, t = detection
        return LiveFrame(image, FrameStats("live", True, "", 1.0, 0, t))


def test_the_session_records_an_mp4_only_when_asked(tmp_path):
    from vizcraft.live.stream import LiveSession
    from vizcraft.video import FrameSource

    session = LiveSession(tmp_path / "out", mirror=_Echo())
    try:
        frame = np.zeros((120, 160, 3), np.uint8)
        session.offer(frame, 0.0)
        assert session.wait_result(0, timeout=5) is not None
        assert not (tmp_path / "out").exists()           # nothing on disk without record
        session.start_recording()
        seq = session.result.seq
        for k in range(6):
            frame[:, :] = 40 * k
            session.offer(frame.copy(), 0.1 * (k + 1))
            r = session.wait_result(seq, timeout=5)
            seq = r.seq
        path = session.stop_recording()
        src = FrameSource(path)
        assert path.parent == tmp_path / "out" and src.info.n_frames == 6
        assert float(src.info.fps) == pytest.approx(10.0, rel=0.01)
        assert [p.name for p in (tmp_path / "out").iterdir()] == [path.name]    # no temporaries
        assert session.stop_recording() is None          # not recording: nothing written
    finally:
        session.close()


def test_the_stream_server_refuses_bad_frames_and_binds_localhost(tmp_path):
    from vizcraft.live.stream import LiveSession, StreamServer

    session = LiveSession(tmp_path, mirror=_Echo())
    server = StreamServer(session)
    try:
        assert server.httpd.server_address[0] == "127.0.0.1"
        conn = http.client.HTTPConnection("127.0.0.1", server.port, timeout=10)
        conn.request("POST", "/frame", body=b"not a jpeg", headers={"Content-Type": "image/jpeg"})
        r = conn.getresponse()
        assert r.status == 400 and b"not a JPEG" in r.read()
        _, jpeg = cv2.imencode(".jpg", np.zeros((48, 64, 3), np.uint8))
        conn.request("POST", "/frame", body=jpeg.tobytes(), headers={"X-Capture-Ms": "12.5"})
        r = conn.getresponse()
        assert r.status == 200 and r.read()
        conn.request("GET", "/result?after=0")
        r = conn.getresponse()
        body = r.read()
        assert r.status == 200 and r.getheader("X-Capture-Ms") == "12.5"
        assert cv2.imdecode(np.frombuffer(body, np.uint8), cv2.IMREAD_COLOR).shape == (48, 64, 3)
        conn.request("GET", "/")
        r = conn.getresponse()
        assert b"getUserMedia" in r.read()
    finally:
        server.stop()
        session.close()


class _SlowDetector(_Echo):
    """An :class:`_Echo` whose detection takes ``seconds``."""

    def __init__(self, seconds: float):
        self.seconds = seconds

    def detect(self, image, t):
        time.sleep(self.seconds)
        return image, t


def test_a_posted_frame_is_answered_once_detected_with_its_steps_timed(tmp_path):
    from vizcraft.live.stream import LiveSession, StreamServer

    session = LiveSession(tmp_path, mirror=_SlowDetector(0.3))
    server = StreamServer(session)
    try:
        assert not session.wait_detected(1, timeout=0.05)        # nothing offered yet
        _, jpeg = cv2.imencode(".jpg", np.zeros((48, 64, 3), np.uint8))
        conn = http.client.HTTPConnection("127.0.0.1", server.port, timeout=10)
        t0 = time.monotonic()
        conn.request("POST", "/frame", body=jpeg.tobytes())
        r = conn.getresponse()
        # the page sends its next frame on this answer: it comes when the detector is free
        assert r.status == 200 and r.read() and time.monotonic() - t0 >= 0.3
        assert session.wait_detected(1, timeout=0)
        steps = session.wait_result(0, timeout=5).frame.stats.timings_ms
        assert {"wait_detect", "wait_reshape", "encode"} <= set(steps)
        assert all(0 <= steps[k] < 300 for k in ("wait_detect", "wait_reshape", "encode"))
    finally:
        server.stop()
        session.close()


def test_vizcraft_live_names_a_missing_source(tmp_path):
    from vizcraft.cli import app

    missing = tmp_path / "nobody.mp4"
    r = CliRunner().invoke(app, ["live", "--source", str(missing)])
    assert r.exit_code == 1 and "nobody.mp4: no such file" in r.output
    r = CliRunner().invoke(app, ["live", "--camera", "0", "--source", str(missing)])
    assert r.exit_code == 1 and "not both" in r.output


def test_a_source_video_feeds_the_session_in_real_time(tmp_path):
    from vizcraft.live.inputs import VideoInput
    from vizcraft.live.stream import LiveSession
    from vizcraft.video import VideoInfo, write_video

    path = tmp_path / "clip.mp4"
    frames = [np.full((64, 64, 3), 10 * k, np.uint8) for k in range(10)]
    write_video(path, frames, VideoInfo(path, Fraction(20), 64, 64, 10, False, "video"))
    session = LiveSession(tmp_path, mirror=_Echo())
    feeder = VideoInput(session, path, loop=False).start()
    try:
        t0 = time.monotonic()
        feeder._thread.join(5)
        assert feeder.frames == 10 and time.monotonic() - t0 >= 0.4     # 10 frames at 20 fps
    finally:
        feeder.stop()
        session.close()


def test_a_dragged_slider_computes_one_exact_edit_at_a_time(mirror, person):
    """A new edit every frame (a slider dragged): the quick edit shows at once, at most one
    exact edit is computed at a time, and the last request ends up exact."""
    import threading
    import time

    mirror.process(person.image, 2.0)
    alive = []
    for k in range(8):
        version = mirror.set_edit({"weight": 2.0 * k + 1}, ["height"])
        out = mirror.process(person.image, 2.1 + 0.05 * k)
        assert out.stats.edit_version == version
        alive.append(sum(t.name == "vizcraft-live-exact-edit" and t.is_alive() for t in threading.enumerate()))
    assert max(alive) <= 1
    deadline = time.monotonic() + 60
    while not (mirror._edit.exact and mirror._edit.version == version) and time.monotonic() < deadline:
        mirror.process(person.image, 3.0)
        time.sleep(0.05)
    assert mirror._edit.exact and mirror._edit.version == version
