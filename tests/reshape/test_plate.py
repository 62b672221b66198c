"""The clip's background plate under a panning camera (issue #26)."""

from __future__ import annotations

from fractions import Fraction

import cv2
import numpy as np
import pytest

from vizcraft.body.edit import Body, edit_body
from vizcraft.reshape.line_warp import detect_lines
from vizcraft.reshape.plate import _median_of, agreeing, background_homography, build_plate
from vizcraft.reshape.track import track_video
from vizcraft.reshape.video import warp_frame
from vizcraft.reshape.warp_quality import fill_error
from vizcraft.synthetic.humans import make_panning_clip, room_background
from vizcraft.video import FrameSource, write_video
from vizcraft.video.io import VideoInfo

N, W, H = 8, 320, 400


@pytest.fixture(scope="module")
def panning(tmp_path_factory):
    clip = make_panning_clip(N, W, H, pan_px=4)
    path = tmp_path_factory.mktemp("pan") / "pan.mp4"
    write_video(path, clip.frames, VideoInfo(path, Fraction(12), W, H, N, False, "video"))
    return clip, FrameSource(path), track_video(FrameSource(path), shape_frames=4)


def test_the_plate_follows_a_panning_camera_and_fills_from_other_frames(panning):
    clip, src, track = panning
    plate = build_plate(src, track)
    assert not plate.still and plate.canvas.shape[1] >= W + (N - 1) * 4
    # the view moves 4 px right a frame: frame k's pixels lie 4 k px further right on the canvas
    # (frame 0's place), and nothing else changes
    shift = plate.to_canvas[:, 0, 2] - plate.to_canvas[0, 0, 2]
    assert np.abs(shift - 4.0 * np.arange(N)).max() < 0.25, shift
    assert np.abs(plate.to_canvas[:, :2, :2] - np.eye(2)).max() < 2e-3
    coefficients = edit_body(Body.from_pca(track.lam), {"weight": -10.0, "waist": -6.0}).body.coefficients
    for k, (_, frame) in enumerate(src.frames()):
        view = plate.view(k)
        region = clip.masks[k] & view.known
        assert fill_error(view.background, clip.backgrounds[k], region) <= 3.0     # the codec's noise is ~2
        w = warp_frame(frame, track.fit(k), track.mask(k), coefficients, "lines", True, view)
        person = cv2.remap(clip.masks[k].astype(np.float32), *w.maps, cv2.INTER_LINEAR) > 0.5
        uncovered = clip.masks[k] & ~(cv2.dilate(person.astype(np.uint8), np.ones((5, 5), np.uint8)) > 0)
        assert uncovered.sum() > 200
        assert fill_error(w.image, clip.backgrounds[k], uncovered) <= 3.0


def test_the_plates_lines_follow_the_camera_into_each_frame(panning):
    clip, src, track = panning
    plate = build_plate(src, track)
    assert len(plate.lines()) > 10 and plate.lines() is plate.lines()          # found once
    for k, (_, frame) in enumerate(src.frames()):
        view = plate.view(k)
        person = cv2.dilate(clip.masks[k].astype(np.uint8), np.ones((9, 9), np.uint8)) > 0
        own = detect_lines(frame, person)
        mid = (view.lines[:, :2] + view.lines[:, 2:]) / 2
        inside = (mid[:, 0] > 8) & (mid[:, 0] < W - 8) & (mid[:, 1] > 8) & (mid[:, 1] < H - 8)
        inside &= ~person[mid[:, 1].astype(int).clip(0, H - 1), mid[:, 0].astype(int).clip(0, W - 1)]
        # each mapped line's midpoint lies on a line the frame itself shows (the pan moves
        # them 4 px a frame: mapped the wrong way they would miss by 8 k px)
        a, b = own[:, :2], own[:, 2:]
        d = b - a
        t = np.clip(((mid[inside, None] - a) * d).sum(-1) / np.maximum((d * d).sum(-1), 1e-9), 0, 1)
        gap = np.linalg.norm(mid[inside, None] - (a + t[..., None] * d), axis=-1).min(1)
        assert inside.sum() > 10 and np.median(gap) < 0.5 and np.mean(gap < 1.5) > 0.8, (k, np.sort(gap)[-5:])


def test_the_median_is_taken_where_the_warp_reads_the_plate():
    # three samples of a still camera; a passer-by (255) in the first over the whole width
    h, w = 6, 40
    samples = {k: np.full((h, w, 3), v, np.uint8) for k, v in ((0, 255), (1, 100), (2, 120))}
    people = {k: np.zeros((h, w), bool) for k in samples}
    people[2][:, :2] = True                   # the tracked person in one sample (grown by 6 px: columns 0-7)
    read = np.zeros((h, w), bool)
    read[:, :20] = True                       # where some frame's warp reads the plate
    to_canvas = np.repeat(np.eye(3)[None], 3, axis=0)
    canvas, known = _median_of(samples, people, to_canvas, (w, h), True, read)
    assert known.all()
    # within the read region the median of the samples that show it: 120 of (255, 100, 120),
    # and 100 of (255, 100) where the person hid the third (the lower of an even count)
    assert (canvas[:, 10:20] == 120).all() and (canvas[:, :2] == 100).all()
    # elsewhere the first sample that shows the pixel, the passer-by included
    assert (canvas[:, 20:] == 255).all()
    whole, _ = _median_of(samples, people, to_canvas, (w, h), True)
    assert (whole[:, 10:] == 120).all()       # no read region: the median everywhere


def test_a_still_camera_measures_still_and_a_blank_wall_gives_no_motion():
    wall = cv2.cvtColor(room_background(W, H, 0), cv2.COLOR_RGB2GRAY)
    noisy = np.clip(wall.astype(int) + np.random.default_rng(0).integers(-2, 3, wall.shape), 0, 255).astype(np.uint8)
    assert np.array_equal(background_homography(wall, noisy, None), np.eye(3))
    blank = np.full((H, W), 128, np.uint8)
    assert np.array_equal(background_homography(blank, blank, None), np.eye(3))
    moved = np.roll(wall, 3, axis=1)
    m = background_homography(wall, moved, None)
    assert abs(m[0, 2] - 3.0) < 0.2 and abs(m[1, 2]) < 0.2


def test_the_plate_is_not_used_where_it_disagrees_with_the_frame_around_the_person():
    """The person's own shadow moves with them: a plate from other frames shows the floor
    lit there. Next to the shadow the plate is not trusted (the fill comes from around);
    elsewhere around the person it is."""
    plate = room_background(W, H, 0)
    person = np.zeros((H, W), bool)
    person[100:330, 140:180] = True
    frame = plate.copy()
    frame[person] = (60, 90, 160)
    shadow = np.zeros((H, W), np.uint8)
    cv2.ellipse(shadow, (200, 330), (45, 10), 0, 0, 360, 1, -1)
    frame[shadow > 0] = (frame[shadow > 0] * 0.5).astype(np.uint8)
    noisy = np.clip(frame.astype(int) + np.random.default_rng(1).integers(-3, 4, frame.shape), 0, 255).astype(np.uint8)
    known = agreeing(noisy, plate, np.ones((H, W), bool), person)
    assert not known[325:331, 175:180].any()            # the person's edge beside the shadow
    assert known[150:250, 130:140].all() and known[150:250, 180:190].all()     # the shadowless sides
    assert known[:50].all()                              # far away: untouched


def test_a_still_clips_lines_stay_straight_where_the_plate_never_saw_a_shelfs_end(tmp_path):
    """The still clip of benchmarks/warp_lines_video.py at the slimming edit: in frame 1 the
    slimmer arm uncovers the end of a shelf that the person hides in 23 of the 24 frames, so
    the plate does not know it. The shelf is seen at its full width up to the hole there, so
    it is not ended at the hole's edge, 4-7 px short of its true end: every frame's lines
    within 0.5 px of straight up to 2 px from the person."""
    from vizcraft.reshape.warp_quality import segment_straightness
    from vizcraft.synthetic.humans import make_synthetic_clip, room_lines

    n, w, h = 24, 480, 600
    clip = make_synthetic_clip(n, w, h)
    path = tmp_path / "still.mp4"
    write_video(path, clip.frames, VideoInfo(path, Fraction(12), w, h, n, False, "video"))
    src = FrameSource(path)
    track = track_video(src, shape_frames=4)
    plate = build_plate(src, track)
    coefficients = edit_body(Body.from_pca(track.lam), {"weight": -10.0, "waist": -6.0}).body.coefficients
    truth, segments = room_background(w, h, 0), room_lines(w, h)
    worst = {}
    for k, frame in src.frames():
        if not track.ok[k]:
            continue
        out = warp_frame(frame, track.fit(k), track.mask(k), coefficients, "lines", True, plate.view(k))
        person = cv2.remap(clip.masks[k].astype(np.float32), *out.maps, cv2.INTER_LINEAR) > 0.5
        worst[k] = max(r["deviation"] for r in segment_straightness(out.image, truth, segments, person)
                       if r["deviation"] is not None)
    assert len(worst) == n
    assert max(worst.values()) <= 0.5, {k: round(v, 2) for k, v in worst.items() if v > 0.5}
