"""Several people of one clip, each reshaped by their own edit in one output (issue #25)."""

from __future__ import annotations

import json
from fractions import Fraction

import numpy as np
import pytest
from typer.testing import CliRunner

from vizcraft.body.edit import Body, edit_body
from vizcraft.cli import app
from vizcraft.reshape.photo import PersonToWarp, warp_people
from vizcraft.reshape.track_file import Track
from vizcraft.reshape.video import warp_frame, warp_frame_people
from vizcraft.reshape.warp_quality import far_background_psnr, maps_closure
from vizcraft.synthetic.humans import make_two_person_clip
from vizcraft.video import FrameSource, write_video
from vizcraft.video.io import VideoInfo

N, W, H = 6, 480, 320


def _changed(a: np.ndarray, b: np.ndarray, grey: int = 30) -> np.ndarray:
    return np.abs(a.astype(int) - b.astype(int)).max(-1) > grey


def test_the_person_in_front_stays_in_front_of_the_edited_one_behind():
    """The one behind, made 25 kg heavier, widens behind the one in front: none of the front
    person's pixels change, where warping the one behind alone paints over them."""
    clip = make_two_person_clip(1, W, H, gap_m=0.5)
    frame, masks = clip.frames[0], clip.groups[0].masks          # drawn order: the one behind first
    behind = PersonToWarp(clip.true_fit(0, 0), masks[0],
                          edit_body(clip.bodies[0], {"weight": 25.0}, ["height"]).body.coefficients)
    front = PersonToWarp(clip.true_fit(1, 0), masks[1], clip.bodies[1].coefficients)   # no edit
    together, warps = warp_people(frame, [front, behind])       # the order given does not matter
    alone, _ = warp_people(frame, [behind])
    assert _changed(alone, frame)[masks[1]].sum() > 100          # the heavier body reaches the front one
    assert _changed(together, frame)[masks[1]].sum() == 0
    assert _changed(together, frame)[masks[0]].sum() > 200       # and the one behind did change
    assert len(warps) == 2 and warps[0].image is together       # the one in front is warped last


@pytest.fixture(scope="module")
def two_people(tmp_path_factory):
    """The two-person clip reshaped from the command line, each person by their own edit."""
    clip = make_two_person_clip(N, W, H)
    folder = tmp_path_factory.mktemp("people")
    path = folder / "two.mp4"
    write_video(path, clip.frames, VideoInfo(path, Fraction(12), W, H, N, False, "video"))
    out = folder / "out.mp4"
    res = CliRunner().invoke(app, ["reshape", str(path), "--edit", "0:weight=+15kg", "--edit", "1:height=+10cm",
                                   "-o", str(out), "--json"])
    assert res.exit_code == 0, res.output
    return clip, path, out, json.loads(res.stdout)


def test_each_person_of_a_clip_gets_their_own_edit(two_people, record_property):
    clip, path, out, report = two_people
    people = report["people"]
    assert [p["person"] for p in people] == [0, 1]           # as the photo report names them
    assert people[0]["after"]["weight"] - people[0]["before"]["weight"] == pytest.approx(15, abs=1)
    assert people[1]["after"]["height"] - people[1]["before"]["height"] == pytest.approx(10, abs=1)
    assert all(not p["passed_through"] for p in people)
    tracks = [Track.load(t) for t in report["tracks"]]
    # --person 0 is the larger person, the one in front (drawn second); 1 the one behind
    truth_of = [1, 0]
    for track, i in zip(tracks, truth_of):
        for k in range(N):
            m, true = track.mask(k), clip.groups[k].masks[i]
            assert (m & true).sum() / (m | true).sum() > 0.85
    coefficients = [edit_body(Body.from_pca(t.lam), p["requested"], p["locks"]).body.coefficients
                    for t, p in zip(tracks, people)]
    closures = {0: [], 1: []}
    for k in range(N):
        _, warps = warp_frame_people(clip.frames[k], [PersonToWarp(t.fit(k), t.mask(k), c)
                                                      for t, c in zip(tracks, coefficients)], "lines", True)
        for n, (t, p, i) in enumerate(zip(tracks, people, truth_of)):
            truth = edit_body(clip.bodies[i], p["requested"], p["locks"]).body
            together = maps_closure(clip.bodies[i], truth, clip.rotvecs[i, k], clip.translations[i, k], clip.camera,
                                    clip.frames[k], clip.groups[k].masks[i], warps[n].maps)
            if k in (0, N // 2):
                alone = maps_closure(clip.bodies[i], truth, clip.rotvecs[i, k], clip.translations[i, k],
                                     clip.camera, clip.frames[k], clip.groups[k].masks[i],
                                     warp_frame(clip.frames[k], t.fit(k), t.mask(k), coefficients[n], "lines",
                                                True).maps)
                # the other person's warp takes nothing from this one's edit
                assert together == pytest.approx(alone, abs=0.02)
            closures[n].append(together)
    record_property("run_summary", "two people, closure per frame: " + "; ".join(
        f"person {n} min {min(c):.3f} mean {np.mean(c):.3f}" for n, c in closures.items()))
    assert all(min(c) >= 0.65 and np.mean(c) >= 0.7 for c in closures.values()), closures
    # away from both people the output is the input up to the codec's noise; each changed
    outputs = [f for _, f in FrameSource(out).frames(range(N))]
    inputs = [f for _, f in FrameSource(path).frames(range(N))]
    both = [clip.groups[k].masks[0] | clip.groups[k].masks[1] for k in range(N)]
    assert far_background_psnr(inputs, outputs, both) >= 40
    for i in (0, 1):
        near = [clip.groups[k].masks[i] for k in range(N)]
        assert all(_changed(outputs[k], inputs[k])[near[k]].sum() > 50 for k in range(N))


def test_clip_edits_that_cannot_be_done_say_why(two_people, tmp_path):
    clip, path, out, report = two_people
    res = CliRunner().invoke(app, ["reshape", str(path), "--edit", "0:weight=+1kg", "--person", "1",
                                   "-o", str(tmp_path / "x.mp4")])
    assert res.exit_code == 2 and "without --person" in " ".join(res.output.split())
    res = CliRunner().invoke(app, ["reshape", str(path), "--edit", "0:weight=+1kg", "--edit", "0:height=+1cm",
                                   "-o", str(tmp_path / "x.mp4")])
    assert res.exit_code == 2 and "edited twice" in res.output
    # a person the first frame does not have: an error, not whoever is largest
    res = CliRunner().invoke(app, ["reshape", str(path), "--edit", "5:weight=+1kg", "-o", str(tmp_path / "x.mp4")])
    assert res.exit_code == 1 and "--person 5 asked for, but 2 people" in " ".join(res.output.split())
    assert not (tmp_path / "x.mp4").exists()
