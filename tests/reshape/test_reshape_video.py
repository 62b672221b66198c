"""Tracking a synthetic clip and reshaping every frame; track files; the video commands."""

from __future__ import annotations

import copy
import json
import threading
import time
from dataclasses import replace
from fractions import Fraction

import numpy as np
import pytest
import torch
from typer.testing import CliRunner

from vizcraft.body.shape_space import shape_space
from vizcraft.cli import app
from vizcraft.reshape.warp_quality import track_accuracy
from vizcraft.synthetic.humans import make_synthetic_clip, room_background
from vizcraft.reshape.track import track_video
from vizcraft.reshape.track_file import Track, TrackError
from vizcraft.reshape.video import report_path, reshape_video
from vizcraft.video import FrameSource, write_video
from vizcraft.video.io import VideoInfo

from tests.helpers import SHARED_DATA, interrupt_at

N, W, H, BLANK = 10, 320, 400, 6


@pytest.fixture(scope="module")
def clip_file(tmp_path_factory):
    """A 10-frame synthetic clip whose frame 6 shows nobody (the empty room)."""
    clip = make_synthetic_clip(N, W, H)
    frames = list(clip.frames)
    frames[BLANK] = room_background(W, H, 0)
    path = tmp_path_factory.mktemp("clip") / "walk.mp4"
    write_video(path, frames, VideoInfo(path, Fraction(12), W, H, N, False, "video"))
    return clip, path


@pytest.fixture(scope="module")
def tracked(clip_file, tmp_path_factory):
    clip, path = clip_file
    out = tmp_path_factory.mktemp("track") / "walk.track.npz"
    return track_video(FrameSource(path), output=out, shape_frames=4), out


def test_tracking_follows_the_person(clip_file, tracked, record_property):
    clip, _ = clip_file
    track, _ = tracked
    assert list(track.ok) == [k != BLANK for k in range(N)]
    assert "no person found" in track.reasons[BLANK] and "walk.mp4 frame 6" in track.reasons[BLANK]
    ious, errs = track_accuracy(track.fit, clip, [k for k in range(N) if k != BLANK])
    record_property("run_summary", f"tracking: IoU min {min(ious):.3f} mean {np.mean(ious):.3f}; "
                    f"joint error max {100 * max(errs):.2f} % of body height")
    # done-when: IoU >= 0.9 and joint error <= 3 % of the height in every frame
    assert min(ious) >= 0.9 and max(errs) <= 0.03


def test_track_file_round_trip_and_errors(tracked, tmp_path):
    track, path = tracked
    again = Track.load(path)
    assert np.array_equal(again.ok, track.ok) and np.allclose(again.rotvecs, track.rotvecs)
    assert (again.recovered, again.polished, again.searched) == (track.recovered, track.polished, track.searched)
    assert again.shape_frames == track.shape_frames == [0, 1, 2, 3]     # the first 4 tracked frames
    assert again.mask(0) is not None and again.mask(0).any()
    (tmp_path / "bad.npz").write_bytes(b"junk")
    with pytest.raises(TrackError, match="bad.npz: not a readable track file"):
        Track.load(tmp_path / "bad.npz")


def test_tracking_leaves_a_users_file_at_the_output_path_alone(clip_file, tracked, tmp_path):
    """Only a track file (of any job) may be replaced: a file of the user's that has the
    output's name - an unrelated .npz, or not even that - stops the run before anything is
    written, naming the file."""
    from vizcraft.reshape.track_file import is_track_file

    _, path = clip_file
    _, track_path = tracked
    theirs = tmp_path / "theirs.npz"
    np.savez(theirs, weights=np.arange(5.0))
    notes = tmp_path / "notes.npz"
    notes.write_text("my notes")
    assert is_track_file(track_path) and not is_track_file(theirs) and not is_track_file(notes)
    for user_file in (theirs, notes):
        before = user_file.read_bytes()
        with pytest.raises(TrackError, match=f"{user_file.name}: exists and is not a vizcraft track file"):
            track_video(FrameSource(path), range(2), output=user_file)
        assert user_file.read_bytes() == before
        assert not (tmp_path / (user_file.stem + ".detections.npz")).exists()


def test_the_shape_frames_refit_in_one_batch_as_one_by_one(clip_file, tracked):
    """The refit with the clip's shape optimises its frames as one batch; each frame's fit
    must be the one it gets alone (up to round-off), constraints included."""
    from vizcraft.body.fit import fit_person, refit_poses
    from vizcraft.reshape.detection_pass import detect_clip
    from vizcraft.reshape.schedules import tracking_schedules
    from vizcraft.reshape.track import refit_with_clip_shape

    _, path = clip_file
    track, _ = tracked
    n = 5
    dets = detect_clip(FrameSource(path), np.arange(n))
    settings = replace(tracking_schedules().follow_fixed, iterations=(0, 0, 0, 10))
    obs = [replace(dets.observations[k], mask=track.mask(k)) for k in range(n)]
    obs[3] = replace(obs[3], mask=None)         # a frame of keypoints alone: no outline search
    fits = [track.fit(k) for k in range(n)]
    # a user's point track on frame 1 (a vertex held 5 px off where the fit has it)
    vid = int(np.argmax(fits[1].vertices[:, 1]))
    cons = [None, (np.array([vid]), fits[1].project(fits[1].vertices[[vid]]) + [5.0, 0.0]), None, None, None]
    batch = refit_poses(obs, fits, settings, constraints=cons)
    alone = [fit_person(o, settings, init=f, constraints=c) for o, f, c in zip(obs, fits, cons)]
    for b, a, f in zip(batch, alone, fits):
        assert not np.allclose(b.rotvecs, f.rotvecs)                       # it did refit
        np.testing.assert_allclose(b.rotvecs, a.rotvecs, atol=1e-7)
        np.testing.assert_allclose(b.camera.offset, a.camera.offset, atol=1e-5)
        np.testing.assert_allclose(b.vertices, a.vertices, atol=1e-6)
        assert b.losses["total"] == pytest.approx(a.losses["total"], rel=1e-6)
    assert "constraints" in batch[1].losses and "constraints" not in batch[0].losses
    assert "cover" in batch[2].losses and "cover" not in batch[3].losses
    # the tracker's refit (the track's masks, no constraints) writes them into the track, in
    # batches on two threads, and gives the process its torch thread count back
    torch_threads_before = torch.get_num_threads()
    t = copy.deepcopy(track)
    t.done = n
    refit_with_clip_shape(t, dets.observations, settings, threads=2)
    with_masks = [replace(dets.observations[k], mask=track.mask(k)) for k in range(n)]
    np.testing.assert_allclose(t.rotvecs[:n], [fit_person(o, settings, init=f).rotvecs
                                               for o, f in zip(with_masks, fits)], atol=1e-7)
    assert torch.get_num_threads() == torch_threads_before
    with pytest.raises(ValueError, match="share one shape"):
        refit_poses(obs[:2], [fits[0], replace(fits[1], lam=fits[1].lam + 0.1)], settings)
    with pytest.raises(ValueError, match="fit_shape must be False"):
        refit_poses(obs[:1], fits[:1], replace(settings, fit_shape=True))
    with pytest.raises(ValueError, match="2 constraint sets for 3 fits"):
        refit_poses(obs[:3], fits[:3], settings, constraints=cons[:2])


def test_interrupted_tracking_resumes(clip_file, tmp_path):
    _, path = clip_file
    out = tmp_path / "t.npz"
    src = FrameSource(path)

    with pytest.raises(KeyboardInterrupt):
        track_video(src, range(0, 5), out, shape_frames=2, save_every=1, progress=interrupt_at(3))
    assert Track.load(out).done == 3
    seen = []
    t = track_video(src, range(0, 5), out, shape_frames=2, save_every=1,
                    progress=lambda d, n: seen.append(d))
    assert seen == [4, 5] and t.done == 5 and t.ok.all()
    # the detection pass, which ran beside the fitting, stopped with it
    assert not any(th.name == "vizcraft-detection-pass" for th in threading.enumerate())


def test_the_detection_pass_hands_each_frame_on_as_it_is_detected():
    """The pass runs on a thread beside the fitting: a frame is handed on once detected,
    the pass's error reaches the fitter at the frame where it stopped (not before), and a
    pass that is cancelled stops."""
    from vizcraft.body.detect import DetectionError
    from vizcraft.reshape.detection_pass import DetectionPass

    go, saved = threading.Event(), []

    def run(into, frame_done, stop):
        for k in range(3):
            if k == 2:
                go.wait(10)
                raise DetectionError("clip.mp4 frame 2: cannot decode")
            into.observations[k] = f"person {k}"
            frame_done(k)

    detection = DetectionPass(4, run, then=saved.append)
    detection.wait(1)                       # frames 0 and 1, while the pass is held at frame 2
    assert detection.detections.observations[:2] == ["person 0", "person 1"] and detection.running
    go.set()
    with pytest.raises(DetectionError, match="frame 2"):
        detection.wait(2)
    with pytest.raises(DetectionError, match="frame 2"):
        detection.finish()
    assert saved == []                      # an incomplete pass is not kept for a resume

    def endless(into, frame_done, stop):
        k = 0
        while not stop.is_set():
            frame_done(k)
            k += 1
            time.sleep(0.001)

    forever = DetectionPass(10, endless, then=saved.append)
    forever.wait(3)
    forever.cancel()
    assert not forever.running and saved == []
    complete = DetectionPass(2, lambda into, frame_done, stop: [frame_done(k) for k in range(2)], then=saved.append)
    assert complete.finish() is complete.detections and saved == [complete.detections]


def test_a_resumed_track_reuses_the_detections(clip_file, tmp_path, monkeypatch):
    from vizcraft.reshape import detection_pass as track_module
    from vizcraft.reshape.detection_pass import detections_path

    _, path = clip_file
    src = FrameSource(path)
    whole = track_video(src, range(4, 8), None, shape_frames=2)    # the same job, never stopped
    out = tmp_path / "t.npz"

    with pytest.raises(KeyboardInterrupt):
        track_video(src, range(4, 8), out, shape_frames=2, save_every=1, progress=interrupt_at(2))
    assert detections_path(out).exists()
    calls = []
    real = track_module.observe_person
    monkeypatch.setattr(track_module, "observe_person", lambda *a, **k: calls.append(1) or real(*a, **k))
    t = track_video(src, range(4, 8), out, shape_frames=2, save_every=1)
    assert calls == [] and t.done == 4
    # the same track as the run that was never stopped, the empty frame's reason included
    assert np.array_equal(t.ok, whole.ok) and np.allclose(t.rotvecs, whole.rotvecs, atol=1e-9)
    assert t.reasons == whole.reasons and "walk.mp4 frame 6" in t.reasons[BLANK]
    assert all(t.masks[k] == whole.masks[k] for k in range(4))
    assert not detections_path(out).exists()          # the complete track needs it no more
    # a file of the user's under that name is neither replaced nor deleted
    foreign = detections_path(out.with_name("v.npz"))
    foreign.write_bytes(b"the user's own file")
    track_video(src, range(4, 6), out.with_name("v.npz"), shape_frames=2)
    assert foreign.read_bytes() == b"the user's own file"
    calls.clear()
    # another job (more frames) detects every frame again
    with pytest.raises(KeyboardInterrupt):
        track_video(src, range(4, 8), out.with_name("u.npz"), shape_frames=2, save_every=1, progress=interrupt_at(2))
    assert len(calls) == 4
    track_video(src, range(3, 8), out.with_name("u.npz"), shape_frames=2)
    assert len(calls) == 4 + 5


def test_a_detections_cache_that_cannot_be_written_costs_the_track_nothing(clip_file, tmp_path, monkeypatch, caplog):
    """The saved detection pass is only a cache for a resume: failing to write it (a full
    disk) is logged, and the track is still tracked and written."""
    from vizcraft.reshape.detection_pass import ClipDetections, detections_path

    _, path = clip_file

    def disk_full(self, where, key):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(ClipDetections, "save", disk_full)
    out = tmp_path / "t.npz"
    with caplog.at_level("WARNING", logger="vizcraft.reshape.track"):
        t = track_video(FrameSource(path), range(0, 2), out, shape_frames=1)
    assert t.done == 2 and t.ok.all() and Track.load(out).done == 2
    assert "not kept for a resume" in caplog.text and "No space left" in caplog.text
    assert not detections_path(out).exists()


def test_user_masks_are_the_videos_frames_whatever_range_is_tracked(clip_file, tmp_path):
    import cv2

    clip, path = clip_file
    masks = tmp_path / "masks"
    masks.mkdir()
    for k, m in enumerate(clip.masks):
        cv2.imwrite(str(masks / f"{k:04d}.png"), m.astype(np.uint8) * 255)
    t = track_video(FrameSource(path), range(3, 5), masks_dir=masks, shape_frames=2)
    assert t.ok.all()
    assert np.array_equal(t.mask(0), clip.masks[3]) and np.array_equal(t.mask(1), clip.masks[4])


def test_a_person_leaving_the_frame_is_tracked_while_seen_then_reported(tmp_path):
    """The person drifts off the right edge: tracked while mostly visible, then the frames
    where the detector finds nobody pass through, and their reason says the person was at
    the edge."""
    clip = make_synthetic_clip(8, W, H)
    frames = []
    for k, frame in enumerate(clip.frames):
        shift = 40 * k
        out = room_background(W, H, 0)
        out[:, shift:] = frame[:, :W - shift]
        frames.append(out)
    path = tmp_path / "leave.mp4"
    write_video(path, frames, VideoInfo(path, Fraction(12), W, H, 8, False, "video"))
    track = track_video(FrameSource(path), shape_frames=3)
    assert track.ok[:4].all() and not track.ok[-1]
    lost = [k for k in range(8) if not track.ok[k]]
    assert "may have left it" in track.reasons[lost[0]] and "frame %d" % lost[0] in track.reasons[lost[0]]
    report = reshape_video(FrameSource(path), track, {"weight": 8.0}, tmp_path / "out.mp4")
    assert [p["frame"] for p in report["passed_through"]] == lost


def test_reshape_every_frame(clip_file, tracked, tmp_path):
    clip, path = clip_file
    track, _ = tracked
    src = FrameSource(path)
    out = tmp_path / "fat.mp4"
    report = reshape_video(src, track, {"weight": 10.0}, out, locks=["height"])
    res = FrameSource(out)
    assert (res.info.width, res.info.height, len(res), res.info.fps) == (W, H, N, Fraction(12))
    # the person vanishes where they stood: to the camera, hidden
    assert report["passed_through"] == [{"frame": BLANK, "reason": track.reasons[BLANK], "cause": "occluded"}]
    assert json.loads(report_path(out).read_text())["after"]["weight"] == pytest.approx(
        report["before"]["weight"] + 10, abs=1)
    before = [f for _, f in src.frames()]
    after = [f for _, f in res.frames()]
    # pixels that changed by more than re-encoding does (it changes a few levels at most)
    changed = [(np.abs(a.astype(int) - b.astype(int)).max(-1) > 40).mean() for a, b in zip(before, after)]
    assert changed[BLANK] < 0.001                     # passed through
    assert all(c > 0.005 for k, c in enumerate(changed) if k != BLANK), changed
    with pytest.raises(ValueError, match="overwrite the input"):
        reshape_video(src, track, {"weight": 1.0}, path)
    assert report["warnings"] == [] and report["side_effects"] == {}
    # the line warp, with the clip's own background plate: still camera, the blank frame not sampled
    assert report["warp"] == "lines" and report["background"]["camera"] == "still"
    assert BLANK not in report["background"]["sampled_frames"]


def test_a_fit_outside_the_population_is_reported_with_the_frames_it_came_from(clip_file, tracked, tmp_path):
    _, path = clip_file
    track, _ = tracked
    space = shape_space()
    far = copy.copy(track)        # as if two people had been fitted as one: 4.2 sd on the first component
    far.lam = track.lam.copy()
    far.lam[0] = 4.2 * space.stdev[0]
    report = reshape_video(FrameSource(path), far, {"weight": 5.0}, tmp_path / "far.mp4")
    assert report["sigma_before"] == pytest.approx(4.2, abs=0.05)
    assert len(report["warnings"]) >= 1
    assert report["warnings"][0].startswith("the body fitted to frames 0-3 is 4.2 standard deviations")
    assert "--person" in report["warnings"][0]
    assert json.loads(report_path(tmp_path / "far.mp4").read_text())["warnings"] == report["warnings"]


def test_cli_track_then_reshape(clip_file, tmp_path):
    _, path = clip_file
    runner = CliRunner()
    res = runner.invoke(app, ["track", str(path), "-o", str(tmp_path / "t.npz"), "--frames", "0:3",
                              "--overlay", str(tmp_path / "overlay.mp4"), "--json"])
    assert res.exit_code == 0, res.output
    r = json.loads(res.stdout)
    assert r["tracked"] == 3 and r["failed"] == [] and len(FrameSource(tmp_path / "overlay.mp4")) == 3
    res = runner.invoke(app, ["reshape", str(path), "--track", str(tmp_path / "t.npz"), "--waist", "-4cm",
                              "-o", str(tmp_path / "slim.mp4"), "--json"])
    assert res.exit_code == 0, res.output
    r = json.loads(res.stdout)
    assert r["frames"] == 3 and r["after"]["waist"] - r["before"]["waist"] == pytest.approx(-4, abs=1)
    assert "height" in r["locks"]                     # the suggested locks are on by default
    res = runner.invoke(app, ["reshape", str(path), "--weight", "+1kg", "-o", str(path)])
    assert res.exit_code == 2 and "overwrite" in res.output
    res = runner.invoke(app, ["track", str(tmp_path / "missing.mp4"), "-o", str(tmp_path / "x.npz")])
    assert res.exit_code == 1 and "missing.mp4" in res.output


def test_cli_track_names_each_failed_frame_once_and_stops_on_an_empty_person_box(clip_file, tmp_path):
    _, path = clip_file
    runner = CliRunner()
    res = runner.invoke(app, ["track", str(path), "-o", str(tmp_path / "t.npz"), "--frames", "5:8"])
    assert res.exit_code == 0, res.output
    notes = [line for line in res.output.splitlines() if "no person found" in line]
    assert len(notes) == 1 and notes[0].count("frame 6") == 1, res.output
    # a --person box round nobody: the first frame says so and tracking stops there
    res = runner.invoke(app, ["track", str(path), "-o", str(tmp_path / "box.npz"), "--person", "0,0,12,12"])
    assert res.exit_code == 1
    assert "walk.mp4 frame 0: nobody in the --person box x,y,w,h=0,0,12,12" in res.output
    assert not (tmp_path / "box.npz").exists()


MOCAP = SHARED_DATA / "mocap"


@pytest.mark.skipif(not (MOCAP / "cmu_via_bvh11" / "131_02.bvh").is_file(), reason="shared mocap absent")
def test_tracking_a_retargeted_mocap_clip(tmp_path, record_property):
    """An Anny body of known shape moving as CMU subject 131, tracked from its pixels."""
    clip = make_synthetic_clip(14, W, H, motion=MOCAP / "cmu_via_bvh11" / "131_02.bvh", fps=10)
    path = tmp_path / "mocap.mp4"
    write_video(path, clip.frames, VideoInfo(path, Fraction(10), W, H, 14, False, "video"))
    track = track_video(FrameSource(path), shape_frames=6)
    ious, errs = track_accuracy(track.fit, clip)
    record_property("run_summary", f"mocap clip tracking: IoU min {min(ious):.3f} mean {np.mean(ious):.3f}; "
                    f"joint error mean {100 * np.mean(errs):.2f} % max {100 * max(errs):.2f} %")
    assert track.ok.all() and min(ious) >= 0.9 and max(errs) <= 0.03
    # the kick (frames 8-13) pulls the torso off the outline: the silhouette polish puts it back
    assert track.polished and all(8 <= k <= 13 for k in track.polished)
    untouched = track_video(FrameSource(path), shape_frames=6, polish_threshold=None)
    assert not untouched.polished
    assert min(track_accuracy(untouched.fit, clip)[0]) < min(ious)


def test_warp_closes_the_gap_to_the_edited_body_in_every_frame(tmp_path, record_property):
    """The tracked clip reshaped (the benchmark's edit): the symmetric difference between the
    person and the truly edited body shrinks by >= 70 % in every frame. 480x600: at 320x400
    the edit moves the outline by about a pixel, below the masks' own rounding."""
    from vizcraft.body.edit import Body, edit_body
    from vizcraft.reshape.warp_quality import warp_closure

    clip = make_synthetic_clip(6, 480, 600)
    path = tmp_path / "walk.mp4"
    write_video(path, clip.frames, VideoInfo(path, Fraction(12), 480, 600, 6, False, "video"))
    track = track_video(FrameSource(path), shape_frames=4)
    edit = {"weight": 10.0, "height": 5.0, "waist": -4.0}
    truth, fitted = edit_body(clip.body, edit), edit_body(Body.from_pca(track.lam), edit)
    closed = [warp_closure(clip.body, truth.body, clip.rotvecs[k], clip.translations[k], clip.camera,
                           clip.frames[k], clip.masks[k], track.fit(k), fitted.body.coefficients, track.mask(k))
              for k in range(6)]
    record_property("run_summary", f"monocular warp: symmetric difference closed min {100 * min(closed):.1f} %, "
                    f"mean {100 * np.mean(closed):.1f} %")
    assert min(closed) >= 0.7


def test_checkpoints_save_periodically_but_spend_little_time_saving(tmp_path):
    """A long clip's track file grows with every frame; the checkpoints keep saving it
    (resume) without the saves taking over: at most ~5 % of the time, always at the end."""
    import time

    from vizcraft.reshape.track import Checkpoints

    class SlowTrack:
        saves = 0

        def save(self, path):
            time.sleep(0.02)
            self.saves += 1

    fast = SlowTrack()
    cp = Checkpoints(fast, tmp_path / "t.npz", every=1)
    for done in range(1, 41):         # frames done in no time: a save costs more than they do
        cp.frame_done(done, 40)
    assert 2 <= fast.saves <= 3       # the first, the end (and perhaps one between)
    slow = SlowTrack()
    cp = Checkpoints(slow, tmp_path / "t.npz", every=2)
    for done in range(1, 7):          # frames of 0.5 s: every second frame saved
        time.sleep(0.5)
        cp.frame_done(done, 6)
    assert slow.saves == 3
    none = SlowTrack()
    Checkpoints(none, None).frame_done(5, 5)
    assert none.saves == 0


def _uncovered(true_mask, maps):
    """What the slimmer person uncovers: the filmed person's pixels the warped one leaves,
    less a 2 px rim of the warped person."""
    import cv2

    person = cv2.remap(true_mask.astype(np.float32), *maps, cv2.INTER_LINEAR) > 0.5
    return true_mask & ~(cv2.dilate(person.astype(np.uint8), np.ones((5, 5), np.uint8)) > 0)


def test_the_clips_plate_fills_what_the_slimmer_person_uncovers_and_holds_it_still(clip_file, tracked):
    """Issue #26 on a static camera: what a slimming edit uncovers comes from the frames where
    the person stood elsewhere - within 3 grey levels of the true background in every frame
    (the codec's own noise is about 2) - and it is the same in consecutive frames."""
    from vizcraft.body.edit import Body, edit_body
    from vizcraft.reshape.plate import build_plate
    from vizcraft.reshape.video import warp_frame
    from vizcraft.reshape.warp_quality import fill_error

    clip, path = clip_file
    track, _ = tracked
    src = FrameSource(path)
    plate = build_plate(src, track)
    truth = room_background(W, H, 0)
    assert plate.still and BLANK not in plate.samples and len(plate.samples) == N - 1
    assert fill_error(plate.canvas, truth, plate.known) <= 3.0 and plate.known.mean() > 0.8
    coefficients = edit_body(Body.from_pca(track.lam), {"weight": -10.0, "waist": -6.0}).body.coefficients
    frames = [f for _, f in src.frames()]
    out, fill = {"plate": {}, "inpainted": {}}, {"plate": [], "inpainted": []}
    for k in [k for k in range(N) if track.ok[k]]:
        for name in out:
            w = warp_frame(frames[k], track.fit(k), track.mask(k), coefficients, "lines", True,
                           plate.view(k) if name == "plate" else None)
            region = _uncovered(clip.masks[k], w.maps)
            assert region.sum() > 200
            out[name][k] = (w.image, region)
            fill[name].append(fill_error(w.image, truth, region))
    assert max(fill["plate"]) <= 3.0, fill
    assert np.mean(fill["plate"]) < np.mean(fill["inpainted"]), fill

    def flicker(name):
        """Mean grey change between consecutive frames where both show uncovered background."""
        steps = []
        for k in out[name]:
            if k + 1 in out[name]:
                (a, ra), (b, rb) = out[name][k], out[name][k + 1]
                both = ra & rb
                steps.append(float(np.abs(a.astype(int) - b.astype(int)).mean(-1)[both].mean()))
        return np.mean(steps)

    assert flicker("plate") <= 1.0 and flicker("plate") < 0.5 * flicker("inpainted")


def test_a_users_clean_plate_fills_the_clip(clip_file, tracked, tmp_path):
    import cv2

    _, path = clip_file
    _, track_path = tracked
    plate = tmp_path / "plate.png"
    cv2.imwrite(str(plate), room_background(W, H, 0)[..., ::-1])
    res = CliRunner().invoke(app, ["reshape", str(path), "--track", str(track_path), "--weight", "-8",
                                   "--background", str(plate), "-o", str(tmp_path / "slim.mp4"), "--json"])
    assert res.exit_code == 0, res.output
    assert json.loads(res.stdout)["background"] == {"source": "given"}
    cv2.imwrite(str(plate), room_background(W // 2, H, 0)[..., ::-1])
    res = CliRunner().invoke(app, ["reshape", str(path), "--track", str(track_path), "--weight", "-8",
                                   "--background", str(plate), "-o", str(tmp_path / "bad.mp4")])
    assert res.exit_code != 0 and f"{W // 2}x{H}" in res.output and not (tmp_path / "bad.mp4").exists()
