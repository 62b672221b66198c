"""Reshaping real footage's hard cases on clips the project renders: a small, distant person
seen from behind, walking away and passing behind a post, is never passed through; a frame
without them says why."""

from __future__ import annotations

import copy
from fractions import Fraction

import cv2
import numpy as np
import pytest
from typer.testing import CliRunner

from vizcraft.body.detect import detect_person
from vizcraft.body.touching import clothes_histogram
from vizcraft.cli import app
from vizcraft.reshape.detection_pass import (
    CAUSES,
    BoxPredictor,
    _find_by_look,
    carry_observation,
    detect_clip,
)
from vizcraft.reshape.track import bridge_hidden_runs, fill_short_gaps, seen_whole, track_video
from vizcraft.reshape.track_file import mask_to_png
from vizcraft.reshape.video import reshape_video
from vizcraft.reshape.warp_quality import detection_accuracy, far_background_psnr
from vizcraft.synthetic.humans import (
    make_crossing_clip,
    make_distant_walker_clip,
    make_two_person_clip,
    room_background,
)
from vizcraft.video import FrameSource, write_video
from vizcraft.video.io import VideoInfo

N, W, H, PERSON_PX = 9, 640, 360, 90
POST = (0.47, 0.5)       # the post the walker passes behind: frames 2-4 hide part of them


@pytest.fixture(scope="module")
def walker(tmp_path_factory):
    """The walker clip (90 px tall in 640x360: mediapipe sees nobody in the whole frame)."""
    clip = make_distant_walker_clip(N, W, H, PERSON_PX, occluder=POST)
    path = tmp_path_factory.mktemp("walker") / "walker.mp4"
    write_video(path, clip.frames, VideoInfo(path, Fraction(12), W, H, N, False, "video"))
    return clip, path


def _iou(a: np.ndarray, b: np.ndarray) -> float:
    return float((a & b).sum() / max((a | b).sum(), 1))


@pytest.fixture(scope="module")
def walker_track(walker):
    return track_video(FrameSource(walker[1]), shape_frames=4)


def test_a_small_walker_behind_a_post_is_tracked_and_reshaped_in_every_frame(walker, walker_track, tmp_path):
    """Mediapipe sees nobody in these frames whole (the pass before the crops passed every
    frame through, ``benchmarks/reshape_footage.py``): every frame is tracked now, the ones behind
    the post carried and then bridged from the frames either side, and the fit lies on the
    walker in every frame, behind the post too (the bound fails with the bridging off; the
    walker crosses the frame in 9 frames here, faster than the benchmark's 15-frame walk,
    which meets issue #25's 0.85: benchmarks/RESULTS.md)."""
    clip, path = walker
    track = copy.deepcopy(walker_track)
    assert track.ok.all(), track.reasons
    assert track.carried, "the frames behind the post are carried along the features"
    assert set(track.carried) <= set(track.interpolated), "and bridged from the frames seen whole"
    for k in range(N):
        true = clip.true_fit(k).silhouette()
        assert _iou(track.fit(k).silhouette(), true) > 0.76, k
    report = reshape_video(FrameSource(path), track, {"weight": 15.0}, tmp_path / "out.mp4")
    assert report["passed_through"] == []
    assert report["carried"] == track.carried
    # far from the walker the output is the input up to the codec's noise (CRF 18)
    before = [f for _, f in FrameSource(path).frames()]
    after = [f for _, f in FrameSource(tmp_path / "out.mp4").frames()]
    truth = [clip.true_fit(k).silhouette() for k in range(N)]
    assert far_background_psnr(before, after, truth) >= 40.0
    # the command line takes --crf (here with the track made above): a coarser one is smaller
    track.save(tmp_path / "walker.track.npz")
    res = CliRunner().invoke(app, ["reshape", str(path), "--track", str(tmp_path / "walker.track.npz"),
                                   "--weight", "15", "--crf", "30", "-o", str(tmp_path / "coarse.mp4"), "--json"])
    assert res.exit_code == 0, res.output
    assert (tmp_path / "coarse.mp4").stat().st_size < 0.7 * (tmp_path / "out.mp4").stat().st_size
    assert far_background_psnr(before, [f for _, f in FrameSource(tmp_path / "coarse.mp4").frames()], truth) < 40.0


def test_a_frame_without_the_person_names_its_cause(walker, tmp_path):
    """A shot cut to a scene without the walker is a shot cut; the frames after it, where
    nobody was ever seen, are not found; the walker's own frames are all found or carried."""
    clip, _ = walker
    other = room_background(W, H, 3)[::-1].copy()        # another place, upside down
    frames = list(clip.frames[:5]) + [255 - other] * 3
    path = tmp_path / "cut.mp4"
    write_video(path, frames, VideoInfo(path, Fraction(12), W, H, len(frames), False, "video"))
    dets = detect_clip(FrameSource(path), list(range(len(frames))))
    assert all(o is not None for o in dets.observations[:5])
    assert dets.causes[5] == "shot cut" and "shot cut" in dets.reasons[5]
    assert dets.causes[6] == dets.causes[7] == "not found"
    assert set(dets.causes.values()) <= set(CAUSES)


def test_a_person_who_vanishes_is_not_carried():
    """The carry finds the person's own pixels under the moved mask: an empty room is not
    them, however well its features track."""
    clip = make_distant_walker_clip(2, W, H, PERSON_PX)
    obs = detect_person(clip.frames[0])
    grey0 = cv2.cvtColor(clip.frames[0], cv2.COLOR_RGB2GRAY)
    empty = cv2.cvtColor(room_background(W, H, 0), cv2.COLOR_RGB2GRAY)
    walk = cv2.cvtColor(clip.frames[1], cv2.COLOR_RGB2GRAY)
    v = (float(np.ptp(clip.keypoints_2d[:, :, 0].mean(1))), 0.0)
    assert carry_observation(obs, np.zeros((0, 2)), np.zeros((0, 2)), "x", v, (grey0, walk)) is not None
    assert carry_observation(obs, np.zeros((0, 2)), np.zeros((0, 2)), "x", v, (grey0, empty)) is None


def test_the_box_prediction_keeps_a_partial_detection_from_shrinking_it():
    p = BoxPredictor()
    p.update(0, (100, 50, 40, 90))
    p.update(1, (108, 50, 40, 90))
    p.update(2, (120, 95, 20, 45))          # half the person, beside a post
    x, y, w, h = p.predict(3)
    assert (w, h) == (40, 90) and x == pytest.approx(124) and y == pytest.approx(50)


def test_short_gaps_where_the_person_was_not_found_are_interpolated(walker_track):
    """Two frames the pass found nobody in, between fitted ones, get the fit between theirs;
    frames the person is known to be absent from stay unfitted, as does a longer gap."""
    track = copy.deepcopy(walker_track)
    truth = copy.deepcopy(walker_track)
    for k in (6, 7):
        track.ok[k] = False
        track.rotvecs[k] = 0.0
        track.reasons[k] = f"frame {k}: no person found - not found"
        track.causes[k] = "not found"
    assert fill_short_gaps(track) == [6, 7] and track.ok.all() and track.interpolated[-2:] == [6, 7]
    assert not track.reasons and not track.causes
    # between its neighbours, near the fit tracked there (the walk is smooth)
    ious = [_iou(track.mask(k), truth.fit(k).silhouette()) for k in (6, 7)]
    assert min(ious) > 0.7, ious
    for cause, gap in (("occluded", (5, 6)), ("not found", (2, 3, 4, 5))):
        t = copy.deepcopy(walker_track)
        for k in gap:
            t.ok[k], t.causes[k], t.reasons[k] = False, cause, "x"
        assert fill_short_gaps(t) == [] and not t.ok[list(gap)].any()


class _Areas:
    """A track's stand-in for :func:`seen_whole`: fitted frames and their masks' areas."""

    def __init__(self, areas):
        self.ok = np.array([a is not None for a in areas])
        self.areas = areas

    def mask(self, k):
        m = np.zeros(200 * 200, bool)
        m[:self.areas[k] or 0] = True
        return m.reshape(200, 200)


def test_a_mask_that_suddenly_shrinks_is_part_of_the_person():
    """A person walking away shrinks steadily: seen whole in every frame; a post cutting off
    a third of them in two frames, and the frames carried, are not seen whole."""
    steady = [int(20000 - 700 * k) for k in range(12)]
    assert seen_whole(_Areas(steady), ["mediapipe"] * 12).all()
    hidden = list(steady)
    hidden[5], hidden[6] = int(0.65 * steady[5]), int(0.8 * steady[6])
    sources = ["mediapipe"] * 12
    sources[7] = "carried"
    whole = seen_whole(_Areas(hidden), sources)
    assert np.flatnonzero(~whole).tolist() == [5, 6, 7]
    # a hand behind the post in the frame before: a little short, beside a hidden frame
    hidden[4] = int(0.95 * steady[4])
    assert np.flatnonzero(~seen_whole(_Areas(hidden), sources)).tolist() == [4, 5, 6, 7]
    steady[2] = int(0.95 * steady[2])         # ... and as short, away from any: seen whole
    assert seen_whole(_Areas(steady), ["mediapipe"] * 12).all()


def test_frames_seen_whole_before_a_post_at_the_clips_start_are_seen_whole():
    """The wider post's walker: four frames seen whole, then a post hides more and more of
    them (the carried frames have no mask). The trend through the shrinking masks after them
    must not make the first frames look too small for it: they keep their own fits."""
    areas = [1444, 1448, 1360, 1360, 1398, 1086, 887, 812] + [None] * 7 + [877, 1028, 1177] \
        + [int(1250 - 3 * k) for k in range(12)]
    sources = ["mediapipe" if a is not None else "carried" for a in areas]
    whole = seen_whole(_Areas(areas), sources)
    assert whole[:5].all() and not whole[5:17].any() and whole[18:].all()
    # coming out from behind a post at the clip's start: no frame before is seen whole
    out = [int(20000 * f) for f in (0.21, 0.35, 0.5, 0.65, 0.8, 0.95)] + [20000] * 14
    assert np.flatnonzero(~seen_whole(_Areas(out), ["mediapipe"] * 20)).tolist() == [0, 1, 2, 3, 4, 5]
    # a run of masks too large (a shadow taken in) hides nothing, nor the frames beside it
    for run, area in ((slice(8, 13), 24000), (slice(8, 12), 27000)):
        large = [20000] * 20
        large[run] = [area] * (run.stop - run.start)
        assert seen_whole(_Areas(large), ["mediapipe"] * 20).all()


def test_frames_where_part_of_the_person_is_hidden_are_bridged(walker_track):
    """A run of frames whose fit fell behind (moved here by 12 px) while the person was
    partly hidden gets the fit between the frames seen whole either side; their masks stay
    what was seen; a run at the clip's end or start gets the fit of the frames seen whole on
    its one side."""
    track = copy.deepcopy(walker_track)
    truth = copy.deepcopy(walker_track)
    for k in range(N):      # every frame seen whole and fitted
        track.masks[k] = mask_to_png(truth.fit(k).silhouette())
    sources = ["mediapipe"] * N
    for k in (3, 4):
        track.offset[k] = np.asarray(track.offset[k]) + [12.0, 0.0]
        sources[k] = "carried"
    kept_mask = track.masks[3]
    bridged = bridge_hidden_runs(track, sources)
    # the carried run and the frame after it, fitted from the lagging carried fit
    assert bridged == [3, 4, 5] and track.interpolated[-3:] == [3, 4, 5]
    assert track.masks[3] == kept_mask
    for k in (3, 4):
        assert _iou(track.fit(k).silhouette(), truth.fit(k).silhouette()) > 0.7, k
    # a run at the clip's end (or start) has one side only: held from the frames seen whole
    # there, on their trend, where the fit would squeeze into the part that shows
    for held_frames, sources in (([N - 2, N - 1], ["mediapipe"] * (N - 2) + ["carried"] * 2),
                                 ([0, 1], ["carried"] * 2 + ["mediapipe"] * (N - 2))):
        edge = copy.deepcopy(walker_track)
        edge.masks = [mask_to_png(truth.fit(k).silhouette()) for k in range(N)]
        for k in held_frames:
            edge.offset[k] = np.asarray(edge.offset[k]) + [12.0, 0.0]
        leaving = copy.deepcopy(edge)
        assert bridge_hidden_runs(edge, sources) == held_frames
        for k in held_frames:
            assert _iou(edge.fit(k).silhouette(), truth.fit(k).silhouette()) > 0.7, k
        # ... unless the person is at the image's edge there: leaving the frame, fitted beyond it
        for k in held_frames:
            mask = truth.fit(k).silhouette()
            mask[:, -1] = True
            leaving.masks[k] = mask_to_png(mask)
        assert bridge_hidden_runs(leaving, sources) == []


def test_frames_held_at_the_clips_end_are_moved_onto_what_shows_of_the_person(walker_track):
    """The trend a held run is placed on drifts when the person's motion changes: here they
    speed up over the last three frames (up to 6 px off the trend), half hidden. The held
    frames are moved onto the outline of what shows; the one with nothing seen takes the
    move between those either side."""
    track = copy.deepcopy(walker_track)
    truth = copy.deepcopy(walker_track)
    held = [N - 3, N - 2, N - 1]
    for j, k in enumerate(held, 1):
        truth.offset[k] = np.asarray(truth.offset[k], float) + [2.0 * j, 0.0]
    sources = ["mediapipe"] * (N - 3) + ["carried"] * 3
    for k in range(N):
        seen = truth.fit(k).silhouette()
        if k in held:                       # the left half behind something in front
            cols = np.flatnonzero(seen.any(0))
            seen[:, :(cols[0] + cols[-1]) // 2] = False
        track.masks[k] = mask_to_png(seen)
    track.masks[N - 3] = mask_to_png(None)
    assert bridge_hidden_runs(track, sources) == held
    for k in held:
        assert _iou(track.fit(k).silhouette(), truth.fit(k).silhouette()) > 0.85, k


def test_a_person_turning_sideways_is_not_bridged(walker_track):
    """A mask that shrinks because the person turns sideways looks like one a post cuts; the
    fits are right there, and the bodies of the frames either side, turned away, would not
    cover what shows: the run is left as fitted."""
    from scipy.spatial.transform import Rotation

    track = copy.deepcopy(walker_track)
    turned = range(3, 6)
    for k in turned:
        root = Rotation.from_rotvec(np.asarray(track.rotvecs[k][0], float))
        track.rotvecs[k][0] = (Rotation.from_euler("y", 80, degrees=True) * root).as_rotvec()
    fits = {k: track.fit(k).silhouette() for k in range(N)}
    track.masks = [mask_to_png(fits[k]) for k in range(N)]
    assert (~seen_whole(track, ["mediapipe"] * N))[list(turned)].all()     # taken for partly hidden
    assert bridge_hidden_runs(track, ["mediapipe"] * N) == []
    for k in turned:
        assert np.array_equal(track.fit(k).silhouette(), fits[k]), k


@pytest.fixture(scope="module")
def crossing(tmp_path_factory):
    """A person standing while a second walks across in front of them (frames 6-8 hide most of
    the first), both facing the camera, in other clothes."""
    frames, groups = make_crossing_clip(14)
    path = tmp_path_factory.mktemp("crossing") / "crossing.mp4"
    write_video(path, frames, VideoInfo(path, Fraction(12), 640, 400, 14, False, "video"))
    ys, xs = np.nonzero(groups[0].masks[0])
    return path, groups, (float(xs.min()), float(ys.min()), float(np.ptp(xs)), float(np.ptp(ys)))


def test_the_person_keeps_their_identity_when_someone_walks_in_front(crossing):
    path, groups, first_box = crossing
    frames = list(range(len(groups)))

    def who(dets):
        return [None if o is None or o.source == "carried" else
                detection_accuracy(o, g.masks, g.keypoints_2d)["person"] for o, g in zip(dets.observations, groups)]

    kept = who(detect_clip(FrameSource(path), frames, person=first_box))
    assert 1 not in kept, kept                                   # never the one walking past
    assert kept[:5] == [0] * 5 and kept[-5:] == [0] * 5, kept    # and found again once they have passed
    # whoever stands where the person was expected: the one walking in front, for some frames
    switched = who(detect_clip(FrameSource(path), frames, person=first_box, reidentify=False))
    assert 1 in switched, switched


@pytest.fixture(scope="module")
def overlapping(tmp_path_factory):
    """Two people overlapping (the one behind 0.5 m to the side), 12 frames, and the clip
    as encoded."""
    clip = make_two_person_clip(12, 640, 400, gap_m=0.5)
    path = tmp_path_factory.mktemp("overlapping") / "two.mp4"
    write_video(path, clip.frames, VideoInfo(path, Fraction(12), 640, 400, 12, False, "video"))
    return clip, path


def test_a_person_behind_someone_is_found_with_the_one_in_front_hidden(overlapping, monkeypatch):
    """Where the people detector boxes only the one in front and the face detector misses the
    one behind: where the person was expected the pose detector takes the one in front
    (someone else by their clothes); the pose search, with them painted out, finds the person
    behind them, and so does painting them over where the person was expected; each with a
    mask that leaves out the one in front."""
    import vizcraft.reshape.detection_pass as detection_pass

    clip, _ = overlapping
    first, frame, behind = clip.frames[0], clip.frames[5], clip.groups[5].masks[0]
    seen = detect_person(first, 1, "frame 0")           # the one behind, by their face, in frame 0
    look = clothes_histogram(first, seen.keypoints, seen.confidence, seen.mask)
    in_front = detect_person(frame, None, "frame 5")
    ys, xs = np.nonzero(clip.groups[4].masks[0])         # where they were in the frame before
    where = (float(xs.min()), float(ys.min()), float(np.ptp(xs)), float(np.ptp(ys)))

    def iou(mask):
        return (mask & behind).sum() / (mask | behind).sum()
    searched, _ = _find_by_look(frame, "frame 5", look, in_front)      # no people box of theirs
    assert searched is not None and not (searched.mask & in_front.mask).any() and iou(searched.mask) > 0.8
    monkeypatch.setattr(detection_pass, "people_beyond", lambda *args, **kwargs: [])
    assert _find_by_look(frame, "frame 5", look, in_front)[0] is None
    found, _ = _find_by_look(frame, "frame 5", look, in_front, where)
    assert found is not None and not (found.mask & in_front.mask).any()
    assert "found behind them" in found.notices[-1]
    # the pose detector in the same box, the one in front left in view, mixes the two
    assert iou(found.mask) > 0.9 > iou(detect_person(frame, where, "frame 5").mask) + 0.1


def test_a_face_beside_the_one_people_box_is_a_person_of_their_own(overlapping):
    """In the clip as encoded, the people detector boxes the two overlapping people as one,
    round the one in front, and the face of the one behind lies just outside that box: it is
    a person of its own (``--person 1``)."""
    from vizcraft.body.detect import find_people

    clip, path = overlapping
    (_, frame), = FrameSource(path).frames([0])
    assert len(find_people(frame, by_faces=False)) == 1
    assert len(find_people(frame)) == 2
    behind = detect_person(frame, 1, "two.mp4 frame 0")
    mask = clip.groups[0].masks[0]
    assert (behind.mask & mask).sum() / (behind.mask | mask).sum() > 0.75
