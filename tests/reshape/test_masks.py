"""Person masks without the learned segmenter: chroma key, background subtraction, GrabCut."""

from __future__ import annotations

import json
from fractions import Fraction

import cv2
import numpy as np
import pytest
from typer.testing import CliRunner

from vizcraft.body.edit import Body
from vizcraft.cli import app
from vizcraft.synthetic.humans import make_synthetic_clip, render_person, room_background, standing_pose
from vizcraft.reshape.masks import (background_mask, chroma_key_mask, clean_mask, grabcut_refine,
                                    median_background)
from vizcraft.video import write_video
from vizcraft.video.io import VideoInfo


def _iou(a, b):
    return (a & b).sum() / (a | b).sum()


@pytest.fixture(scope="module")
def clip():
    return make_synthetic_clip(6)


def test_chroma_key_on_a_green_screen(clip):
    screen = np.zeros_like(clip.frames[0])
    screen[:] = (0, 177, 64)
    r, _, _ = render_person(Body.default(), standing_pose(3), clip.camera, screen)
    assert _iou(chroma_key_mask(r.image), r.mask) >= 0.93


def test_background_subtraction_with_a_clean_plate(clip):
    plate = room_background(320, 400, 0)
    for frame, truth in zip(clip.frames, clip.masks):
        assert _iou(background_mask(frame, plate), truth) >= 0.9
    with pytest.raises(ValueError, match="background is"):
        background_mask(clip.frames[0], plate[:10])


def test_median_background_of_a_moving_person():
    frames = []
    bg = room_background(160, 120, 1)
    for i in range(9):
        f = bg.copy()
        cv2.rectangle(f, (10 + 15 * i, 30), (30 + 15 * i, 90), (20, 40, 200), -1)
        frames.append(f)
    assert np.abs(median_background(frames).astype(int) - bg.astype(int)).max() <= 1


def test_grabcut_tightens_a_rough_mask(clip):
    truth = clip.masks[2]
    rough = cv2.dilate(truth.astype(np.uint8), np.ones((9, 9), np.uint8)) > 0
    refined = grabcut_refine(clip.frames[2], rough)
    assert _iou(refined, truth) > _iou(rough, truth) + 0.1 and _iou(refined, truth) >= 0.9


def test_clean_mask_drops_specks_and_fills_holes():
    m = np.zeros((200, 200), bool)
    m[40:160, 60:140] = True
    m[100, 100] = False            # a hole
    m[5:7, 5:7] = True             # a speck
    out = clean_mask(m)
    assert out[100, 100] and not out[5, 5]


def test_track_with_background_subtraction_cli(clip, tmp_path):
    path = tmp_path / "c.mp4"
    write_video(path, clip.frames, VideoInfo(path, Fraction(12), 320, 400, 6, False, "video"))
    cv2.imwrite(str(tmp_path / "plate.png"), room_background(320, 400, 0)[..., ::-1])
    res = CliRunner().invoke(app, ["track", str(path), "-o", str(tmp_path / "t.npz"), "--frames", "0:2",
                                   "--mask-source", "background", "--background", str(tmp_path / "plate.png"),
                                   "--json"])
    assert res.exit_code == 0, res.output
    assert json.loads(res.stdout)["tracked"] == 2
    res = CliRunner().invoke(app, ["track", str(path), "-o", str(tmp_path / "t2.npz"), "--mask-source", "magic"])
    assert res.exit_code == 2 and "choose from" in res.output


def test_reshape_with_background_subtraction_cli(clip, tmp_path):
    """``reshape`` takes the mask options too: a video tracked on its clean plate's masks,
    and a photo whose mask is the plate's difference."""
    from vizcraft.reshape.track_file import Track

    path = tmp_path / "c.mp4"
    write_video(path, clip.frames, VideoInfo(path, Fraction(12), 320, 400, 6, False, "video"))
    plate = tmp_path / "plate.png"
    cv2.imwrite(str(plate), room_background(320, 400, 0)[..., ::-1])
    res = CliRunner().invoke(app, ["reshape", str(path), "--frames", "0:2", "--weight", "+5kg",
                                   "--mask-source", "background", "--background", str(plate),
                                   "-o", str(tmp_path / "out.mp4"), "--json"])
    assert res.exit_code == 0, res.output
    track = Track.load(tmp_path / "out.track.npz")
    assert _iou(track.mask(0), clip.masks[0]) >= 0.9
    photo = tmp_path / "frame0.png"
    cv2.imwrite(str(photo), clip.frames[0][..., ::-1])
    res = CliRunner().invoke(app, ["reshape", str(photo), "--weight", "+5kg", "--mask-source", "background",
                                   "--background", str(plate), "-o", str(tmp_path / "out.png")])
    assert res.exit_code == 0, res.output
    res = CliRunner().invoke(app, ["reshape", str(photo), "--weight", "+5kg", "--mask-source", "background",
                                   "-o", str(tmp_path / "out2.png")])
    assert res.exit_code == 2 and "needs --background" in res.output and not (tmp_path / "out2.png").exists()
