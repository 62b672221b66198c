"""The constraints file: user point tracks, links, and the tracker following them."""

from __future__ import annotations

import json
from fractions import Fraction

import numpy as np
import pytest
from typer.testing import CliRunner

from vizcraft.cli import app
from vizcraft.synthetic.humans import make_synthetic_clip
from vizcraft.reshape.constraints import ConstraintError, load_constraints
from vizcraft.reshape.track import track_video
from vizcraft.video import FrameSource, write_video
from vizcraft.video.io import VideoInfo

N, W, H = 8, 320, 400
SHIFT = 14.0          # px: where the user says the hand is, against what the detector sees


def _write(tmp_path, data) -> object:
    p = tmp_path / "constraints.json"
    p.write_text(json.dumps(data))
    return p


def test_links_join_broken_tracks_and_errors_name_the_problem(tmp_path):
    c = load_constraints(_write(tmp_path, {"version": 1, "tracks": {
        "a": {"0": [10, 20], "1": [11, 21]}, "b": {"5": [15, 25]}, "c": {"2": [1, 2]}},
        "links": [["b", "a"]]}))
    assert set(c.tracks) == {"a", "c"} and c.merged["a"] == ["a", "b"]
    assert c.tracks["a"] == {0: (10.0, 20.0), 1: (11.0, 21.0), 5: (15.0, 25.0)}
    assert c.at(5) == {"a": (15.0, 25.0)} and c.first_frame("c") == 2
    with pytest.raises(ConstraintError, match="both have a point in frame 1"):
        load_constraints(_write(tmp_path, {"tracks": {"a": {"1": [0, 0]}, "b": {"1": [1, 1]}},
                                           "links": [["a", "b"]]}))
    with pytest.raises(ConstraintError, match="track 'a', frame 3: expected a point"):
        load_constraints(_write(tmp_path, {"tracks": {"a": {"3": [1]}}}))
    with pytest.raises(ConstraintError, match="no track named 'z'"):
        load_constraints(_write(tmp_path, {"tracks": {"a": {"3": [1, 2]}}, "links": [["a", "z"]]}))
    with pytest.raises(ConstraintError, match="not JSON"):
        (tmp_path / "bad.json").write_text("{")
        load_constraints(tmp_path / "bad.json")
    with pytest.raises(ConstraintError, match="outside the 320x400 frame"):
        load_constraints(_write(tmp_path, {"tracks": {"a": {"0": [400, 2]}}})).check_image(W, H)



def test_multiview_file_names_one_body_point_across_cameras(tmp_path):
    from vizcraft.reshape.constraints import load_multiview_constraints

    sizes = {"cam0": (W, H), "cam1": (W, H)}
    # camera 1 saw the piece named "b" first: the linked point is "b" in both cameras
    c = load_multiview_constraints(_write(tmp_path, {"version": 1, "views": {
        "cam0": {"tracks": {"a": {"3": [1, 2]}, "b": {"9": [5, 6]}}},
        "cam1": {"tracks": {"b": {"1": [7, 8]}}}}, "links": [["a", "b"]]}), sizes)
    assert c.names == ["b"] and c.views["cam0"].merged["b"] == ["b", "a"]
    assert c.at(3, "cam0") == {"b": (1.0, 2.0)} and c.at(1, "cam1") == {"b": (7.0, 8.0)} and c.at(1, "cam9") == {}
    with pytest.raises(ConstraintError, match=r"\(camera cam0\): linked tracks a, b both have a point in frame 3"):
        load_multiview_constraints(_write(tmp_path, {"views": {"cam0": {"tracks": {
            "a": {"3": [1, 2]}, "b": {"3": [5, 6]}}}}, "links": [["a", "b"]]}), sizes)
    with pytest.raises(ConstraintError, match="use it with --cameras"):
        load_constraints(_write(tmp_path, {"views": {"cam0": {"tracks": {"a": {"3": [1, 2]}}}}}))
    with pytest.raises(ConstraintError, match=r"camera 'cam2' is not in the camera file \(cameras: cam0, cam1\)"):
        load_multiview_constraints(_write(tmp_path, {"views": {"cam2": {"tracks": {}}}}), sizes)

@pytest.fixture(scope="module")
def clip_and_hand(tmp_path_factory):
    """The clip, its file, and the user's track of a point on the left hand: its true
    position in frames 0-2, then shifted SHIFT px outwards (the user moves the hand)."""
    clip = make_synthetic_clip(N, W, H)
    path = tmp_path_factory.mktemp("clip") / "walk.mp4"
    write_video(path, clip.frames, VideoInfo(path, Fraction(12), W, H, N, False, "video"))
    from vizcraft.body.model import KEYPOINTS

    wrist = clip.keypoints_2d[:, KEYPOINTS.index("left_wrist")]
    points = wrist + np.where(np.arange(N)[:, None] >= 3, [SHIFT, 0.0], [0.0, 0.0])
    return clip, path, points


def _follow_error(track, points, vertex):
    """Per frame >= 1: pixels between the user's point and the model ``vertex``."""
    return np.array([np.linalg.norm(track.fit(k).project(track.fit(k).vertices[vertex:vertex + 1])[0] - points[k])
                     for k in range(1, N)])


def test_tracking_follows_the_users_linked_point_track(clip_and_hand, tmp_path, record_property):
    from vizcraft.body.fit import FitSettings

    _, path, points = clip_and_hand
    # the user's track broke after frame 3 and continues under another name: linked
    data = {"version": 1, "tracks": {"hand": {str(k): points[k].tolist() for k in range(0, 4)},
                                     "hand_again": {str(k): points[k].tolist() for k in range(4, N)}},
            "links": [["hand", "hand_again"]]}
    constraints = load_constraints(_write(tmp_path, data))
    settings = FitSettings(n_silhouette_vertices=2000, n_boundary_points=300)
    free = track_video(FrameSource(path), shape_frames=3, settings=settings)
    steered = track_video(FrameSource(path), shape_frames=3, settings=settings, constraints=constraints)
    assert set(steered.attached) == {"hand"}            # the link continues the same track
    vertex = steered.attached["hand"]
    # the vertex under the user's first point, of the whole mesh (the fitter's sample lies
    # ~3 cm apart, and attaching to its nearest pulled the body by the gap), held there in
    # that frame too: the refit of the shape frames used to throw the arm 14-20 px off it
    first = steered.fit(0)
    assert np.linalg.norm(first.project(first.vertices[vertex:vertex + 1])[0] - points[0]) < 1.0
    e_free, e_steered = _follow_error(free, points, vertex), _follow_error(steered, points, vertex)
    record_property("run_summary", f"constraints: hand vertex to the user's point, frames 3-7: "
                    f"{np.median(e_free[2:]):.1f} px without, {np.median(e_steered[2:]):.1f} px with")
    assert steered.ok.all()
    assert np.median(e_free[2:]) > 0.6 * SHIFT            # the detector keeps the hand where it is
    assert np.median(e_steered[2:]) < 0.35 * SHIFT        # the user's track moves it
    assert e_steered[3:].max() < 0.5 * SHIFT              # also after the link
    assert e_steered.max() < 2.0                          # in every frame, the shape frames' too


def test_cli_track_takes_a_constraints_file(clip_and_hand, tmp_path):
    _, path, points = clip_and_hand
    good = _write(tmp_path, {"tracks": {"hand": {"0": points[0].tolist(), "1": points[1].tolist()}}})
    runner = CliRunner()
    res = runner.invoke(app, ["track", str(path), "-o", str(tmp_path / "t.npz"), "--frames", "0:2",
                              "--constraints", str(good), "--json"])
    assert res.exit_code == 0, res.output
    assert json.loads(res.stdout)["tracked"] == 2
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"tracks": {"hand": {"0": [1e4, 5]}}}))
    res = runner.invoke(app, ["track", str(path), "-o", str(tmp_path / "u.npz"), "--constraints", str(bad)])
    assert res.exit_code == 1 and "outside the 320x400 frame" in res.output
    # the message keeps its bracketed parts (rich would take "[x, y]" for markup)
    short = tmp_path / "short.json"
    short.write_text(json.dumps({"tracks": {"hand": {"0": [100]}}}))
    res = runner.invoke(app, ["track", str(path), "-o", str(tmp_path / "v.npz"), "--constraints", str(short)])
    assert res.exit_code == 1 and "expected a point [x, y], got [100]" in res.output
    assert not (tmp_path / "v.npz").exists()
