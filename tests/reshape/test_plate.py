"""The clip's background plate under a panning camera (issue #26)."""

from __future__ import annotations

from fractions import Fraction

import cv2
import numpy as np
import pytest

from vizcraft.body.edit import Body, edit_body
from vizcraft.reshape.photo import warp_person
from vizcraft.reshape.plate import background_homography, build_plate
from vizcraft.reshape.track import track_video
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
        background, known = plate.for_frame(k)
        region = clip.masks[k] & known
        assert fill_error(background, clip.backgrounds[k], region) <= 3.0     # the codec's noise is ~2
        w = warp_person(frame, track.fit(k), coefficients, track.mask(k), "lines", background=background,
                        background_known=known)
        person = cv2.remap(clip.masks[k].astype(np.float32), *w.maps, cv2.INTER_LINEAR) > 0.5
        uncovered = clip.masks[k] & ~(cv2.dilate(person.astype(np.uint8), np.ones((5, 5), np.uint8)) > 0)
        assert uncovered.sum() > 200
        assert fill_error(w.image, clip.backgrounds[k], uncovered) <= 3.0


def test_a_still_camera_measures_still_and_a_blank_wall_gives_no_motion():
    wall = cv2.cvtColor(room_background(W, H, 0), cv2.COLOR_RGB2GRAY)
    noisy = np.clip(wall.astype(int) + np.random.default_rng(0).integers(-2, 3, wall.shape), 0, 255).astype(np.uint8)
    assert np.array_equal(background_homography(wall, noisy, None), np.eye(3))
    blank = np.full((H, W), 128, np.uint8)
    assert np.array_equal(background_homography(blank, blank, None), np.eye(3))
    moved = np.roll(wall, 3, axis=1)
    m = background_homography(wall, moved, None)
    assert abs(m[0, 2] - 3.0) < 0.2 and abs(m[1, 2]) < 0.2
