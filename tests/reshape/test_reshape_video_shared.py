"""Real clips (../shared/data/video): track a few frames and reshape them end to end, writing
the overlay and output videos. Skipped when the shared data is absent."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest
from typer.testing import CliRunner

from vizcraft.body.edit import Body, edit_body
from vizcraft.cli import app
from vizcraft.reshape.photo import warp_person
from vizcraft.reshape.warp_quality import edit_consistency, far_background_psnr
from vizcraft.video import FrameSource, write_video

from tests.helpers import SHARED_DATA

VIDEO = SHARED_DATA / "video"
CLIPS = ["romp_sample_video2.mp4", "mmhuman3d_single_person_demo.mp4", "mmpose_demo.mp4"]


@pytest.mark.skipif(not VIDEO.is_dir(), reason=f"shared videos not found at {VIDEO}")
@pytest.mark.parametrize("name", CLIPS)
def test_real_clip_tracks_and_reshapes(name, tmp_path, record_property):
    src = VIDEO / name
    runner = CliRunner()
    res = runner.invoke(app, ["track", str(src), "-o", str(tmp_path / "t.npz"), "--frames", "0:4",
                              "--overlay", str(tmp_path / "overlay.mp4"), "--json"])
    assert res.exit_code == 0, res.output
    notes = json.loads(res.stdout)["notes"]
    if name == "mmpose_demo.mp4":      # a crowd: the user hears who was taken, once
        assert len([n for n in notes if "people seen" in n]) == 1 and "--person" in notes[0], notes
    else:                              # one person, though the people detector boxes romp's twice
        assert not [n for n in notes if "people seen" in n], notes
    res = runner.invoke(app, ["reshape", str(src), "--track", str(tmp_path / "t.npz"),
                              "--weight", "+8kg", "-o", str(tmp_path / "out.mp4"), "--json"])
    assert res.exit_code == 0, res.output
    inp, out = FrameSource(src), FrameSource(tmp_path / "out.mp4")
    assert (out.info.width, out.info.height, out.info.fps, len(out)) == (
        inp.info.width, inp.info.height, inp.info.fps, 4)
    assert out.info.has_audio == inp.info.has_audio
    assert len(FrameSource(tmp_path / "overlay.mp4")) == 4
    changed = [np.abs(a.astype(int) - b.astype(int)).max(-1).__gt__(40).mean()
               for (_, a), (_, b) in zip(inp.frames(range(4)), out.frames())]
    summary = (f"{name}: {inp.info.width}x{inp.info.height}, share of pixels changed per frame "
               f"{', '.join(f'{c:.3f}' for c in changed)}")
    # every frame warped: none passed through, and each changed where the same pipeline with
    # an identity edit changes no pixel by more than 40 levels (the person in the crowded
    # mmpose clip is ~170 px tall, so +8 kg moves a few hundred edge pixels)
    report = json.loads((tmp_path / "out.report.json").read_text())
    assert report["passed_through"] == []
    assert all(c > 0.0002 for c in changed)
    # one person throughout: the tracked body does not jump to someone else (in the crowded
    # mmpose clip the largest person changes between frames; the tracker follows its own)
    from vizcraft.reshape.track_file import Track

    track = Track.load(tmp_path / "t.npz")
    centres = np.array([np.argwhere(track.fit(k).silhouette()).mean(0) for k in range(4)])
    steps = np.linalg.norm(np.diff(centres, axis=0), axis=1) / max(inp.info.width, inp.info.height)
    assert steps.max() < 0.05, steps
    # the fit covers the person the detector segments, in every frame (0.79-0.85 on these
    # clips: hair and loose clothes lie outside the body). On romp's frame 0 the detector
    # used to search a box round the upper body only, lost the legs, dropped the mask and the
    # fit stood with straight legs between the person's spread feet.
    ious = []
    for k in range(4):
        mask = track.mask(k)
        assert mask is not None, f"{name} frame {k}: no person mask"
        sil = track.fit(k).silhouette()
        ious.append(float((mask & sil).sum() / (mask | sil).sum()))
    assert min(ious) >= 0.7, ious
    # away from the person the output is the input up to the codec's noise (issue #25: >= 40 dB
    # at the default CRF); the input | output video for a look is kept with the test's files
    inputs = [f for _, f in inp.frames(range(4))]
    outputs = [f for _, f in out.frames()]
    masks = [track.fit(k).silhouette() | track.mask(k) for k in range(4)]
    psnr = far_background_psnr(inputs, outputs, masks, heights_px=track.height_px[:4])
    write_video(tmp_path / "input_output.mp4", [np.hstack([a, b]) for a, b in zip(inputs, outputs)],
                replace(inp.info, width=2 * inp.info.width, has_audio=False))
    # the same edit looks the same in every frame (issue #25: the apparent edit's coefficient
    # of variation <= 0.15, the background's warp steady to 0.5 px between frames)
    coefficients = edit_body(Body.from_pca(track.lam), {"weight": 8.0}).body.coefficients
    maps = [warp_person(f, track.fit(k), coefficients, track.mask(k)).maps for k, f in enumerate(inputs)]
    consistency = edit_consistency(maps, [track.fit(k).silhouette() for k in range(4)], track.height_px[:4])
    record_property("run_summary", f"{summary}; far-background PSNR {psnr:.1f} dB; IoU of fit and mask "
                    f"{min(ious):.2f}-{max(ious):.2f}; edit consistency {consistency.to_dict()}; "
                    f"input|output video {tmp_path / 'input_output.mp4'}")
    assert psnr >= 40.0, psnr
    assert consistency.cv <= 0.15 and consistency.background_change_px.max() <= 0.5, consistency.to_dict()


@pytest.mark.skipif(not (VIDEO / "mmhuman3d_single_person_demo.mp4").is_file(),
                    reason=f"shared videos not found at {VIDEO}")
def test_the_fit_keeps_to_a_real_persons_outline_for_20_frames(record_property):
    """mmhuman3d's basketball player bending over to dribble: without the silhouette polish
    the fit's torso leaned off his (IoU with his mask 0.63 at frame 18); with it no frame of
    the first 20 falls below 0.79."""
    from vizcraft.reshape.schedules import silhouette_miss
    from vizcraft.reshape.track import track_video

    track = track_video(FrameSource(VIDEO / "mmhuman3d_single_person_demo.mp4"), range(20))
    ious = [1 - silhouette_miss(track.fit(k), track.mask(k), max_height=10_000) for k in range(20)]
    record_property("run_summary", f"mmhuman3d 20 frames: fit-to-mask IoU min {min(ious):.3f} "
                    f"mean {np.mean(ious):.3f}; polished frames {track.polished}")
    assert track.ok.all() and track.polished
    assert min(ious) >= 0.75, ious


@pytest.mark.skipif(not VIDEO.is_dir(), reason=f"shared videos not found at {VIDEO}")
def test_a_small_person_beside_a_larger_one_is_looked_for_where_they_are_expected():
    """mmpose_demo.mp4 frame 4: the man with a backpack (``--person 4``, 123 px tall) walks
    beside a taller woman whose people box overlaps his predicted one. Her box's crop shows
    nobody to mediapipe; the crop round where he is expected shows him. The whole frame (the
    next try) shows a third person at the frame's right edge."""
    from vizcraft.body.detect import detect_person

    frame = next(FrameSource(VIDEO / "mmpose_demo.mp4").frames([4]))[1]
    expected = (448.0, 159.0, 40.0, 123.0)          # the tracker's prediction from frames 0-3
    obs = detect_person(frame, None, "mmpose_demo.mp4 frame 4", near=expected)
    seen = obs.keypoints[obs.confidence > 0.3]
    assert np.all((seen[:, 0] > 430) & (seen[:, 0] < 505)), seen[:, 0].round()
