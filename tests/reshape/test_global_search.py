"""The global search for limbs the local tracker loses (a fast arm swing)."""

from __future__ import annotations

from fractions import Fraction

import numpy as np
import pytest

from vizcraft.body.fit import FitSettings
from vizcraft.body.model import KEYPOINTS, POSE_JOINTS
from vizcraft.synthetic.humans import make_synthetic_clip, standing_pose
from vizcraft.reshape.global_search import chain_errors
from vizcraft.reshape.track import track_video
from vizcraft.reshape.track_file import Track
from vizcraft.video import FrameSource, write_video
from vizcraft.video.io import VideoInfo

N, W, H, SWING = 6, 320, 400, 3


@pytest.fixture(scope="module")
def swing(tmp_path_factory):
    """Standing still, then from frame SWING on the left arm raised high at once."""
    j = {n: i for i, n in enumerate(POSE_JOINTS)}
    poses = np.stack([standing_pose(0)] * N)
    poses[SWING:, j["upperarm01.L"]] = [0.0, 0.0, 1.5]
    poses[SWING:, j["lowerarm01.L"]] = 0.0
    clip = make_synthetic_clip(N, W, H, poses=poses)
    path = tmp_path_factory.mktemp("swing") / "swing.mp4"
    write_video(path, clip.frames, VideoInfo(path, Fraction(12), W, H, N, False, "video"))
    return clip, path


def _wrist_errors(track, clip):
    w = KEYPOINTS.index("left_wrist")
    return np.array([np.linalg.norm(track.fit(k).keypoints_2d[w] - clip.keypoints_2d[k, w]) for k in range(N)])


def test_a_limb_the_local_tracker_loses_is_found_again(swing, tmp_path, record_property):
    clip, path = swing
    settings = FitSettings(n_silhouette_vertices=2000, n_boundary_points=300)
    # the short per-frame schedule alone, then with the global search alone
    # (the silhouette polish left out too: it would catch part of the arm by itself)
    local = track_video(FrameSource(path), shape_frames=3, settings=settings, search_threshold=None,
                        recover_threshold=None, polish_threshold=None)
    out = tmp_path / "t.npz"
    searched = track_video(FrameSource(path), output=out, shape_frames=3, settings=settings,
                           recover_threshold=None, polish_threshold=None)
    e_local, e_search = _wrist_errors(local, clip), _wrist_errors(searched, clip)
    record_property("run_summary", f"global search: left wrist error after the swing "
                    f"{e_local[SWING:].mean():.0f} px local only, {e_search[SWING:].mean():.1f} px with the search")
    assert e_local[SWING] > 40                     # the short local schedule stays behind
    assert e_search[SWING:].max() < 10             # the search finds the arm
    assert e_search[:SWING].max() < 10 and not any(f < SWING for f in searched.searched)
    assert searched.searched.get(SWING) == ["left arm"]
    assert Track.load(out).searched == searched.searched
    assert chain_errors(searched.fit(SWING), _observation(clip, SWING))["left arm"] < 0.05


def _observation(clip, k):
    from vizcraft.body.detect import detect_person

    return detect_person(clip.frames[k])


def test_a_frame_left_behind_is_refitted_with_the_longer_schedule(swing):
    """Without the search, the keypoint energy after the short schedule flags the swing and
    the longer schedule catches the arm."""
    clip, path = swing
    settings = FitSettings(n_silhouette_vertices=2000, n_boundary_points=300)
    track = track_video(FrameSource(path), shape_frames=3, settings=settings, search_threshold=None)
    e = _wrist_errors(track, clip)
    assert SWING in track.recovered and not any(f < SWING for f in track.recovered)
    assert e.max() < 10
