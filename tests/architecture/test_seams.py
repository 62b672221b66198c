"""The extension seams: a new frame source and a new ``.npz`` kind are each one declaration,
made here through the public API alone and run end to end."""

from __future__ import annotations

import hashlib
import json
from fractions import Fraction
from pathlib import Path

import numpy as np
import pytest

from vizcraft.npzfile import NpzError, NpzKind, peek, read_npz
from vizcraft.reshape.track import track_video
from vizcraft.reshape.track_file import TRACK, Track, is_track_file
from vizcraft.reshape.video import reshape_video
from vizcraft.synthetic.humans import make_synthetic_clip
from vizcraft.video import SOURCE_TYPES, FrameSource, VideoInfo, source_type


def _memory_clip_class():
    """A toy source: frames held in memory, opened from a ``("memory", frames)`` tuple. Made
    inside the test: defining the class enters it in the process-wide table."""

    class MemoryClip(FrameSource):
        kind = "memory"

        @classmethod
        def matches(cls, location) -> bool:
            return isinstance(location, tuple) and len(location) == 2 and location[0] == "memory"

        def __init__(self, location):
            self.images = [np.asarray(f, np.uint8) for f in location[1]]
            h, w = self.images[0].shape[:2]
            self.path = Path("memory-clip")
            self.info = VideoInfo(self.path, Fraction(12), w, h, len(self.images), False, "memory")

        @property
        def key(self) -> list:
            return [hashlib.sha256(b"".join(f.tobytes() for f in self.images)).hexdigest()]

        def frames(self, indices=None):
            for i in self._wanted(indices, len(self)):
                yield i, self.images[i]

    return MemoryClip


@pytest.fixture
def memory_clip_class():
    cls = _memory_clip_class()
    yield cls
    SOURCE_TYPES.remove(cls)


def test_a_new_frame_source_is_one_class_and_runs_tracking_and_reshaping(memory_clip_class, tmp_path):
    clip = make_synthetic_clip(n_frames=3, width=240, height=300)
    location = ("memory", clip.frames)
    assert source_type(location) is memory_clip_class and source_type("a.mp4").kind == "video"
    source = FrameSource(location)               # chosen from the table, like a file or a folder
    assert isinstance(source, memory_clip_class) and len(source) == 3

    track = track_video(source, output=tmp_path / "t.npz", shape_frames=2)
    assert track.ok.all() and Track.load(tmp_path / "t.npz").source == "memory-clip"
    report = reshape_video(source, track, {"weight": 10.0}, tmp_path / "out.mp4")
    assert report["passed_through"] == [] and report["frames"] == 3
    warped = FrameSource(tmp_path / "out.mp4")
    moved = [float(np.abs(a.astype(int) - b.astype(int)).mean())
             for (_, a), (_, b) in zip(source.frames(), warped.frames())]
    assert len(warped) == 3 and min(moved) > 0.5      # every frame was edited


def test_a_new_npz_kind_is_one_declaration(tmp_path):
    toy = NpzKind("toy-points", version=2, arrays=("xyz",))
    path = toy.write(tmp_path / "p.npz", {"unit": "m"}, {"xyz": np.arange(6.0).reshape(2, 3)})
    f = toy.read(path)
    assert (f.kind, f.version, f.meta, f.legacy) == ("toy-points", 2, {"unit": "m"}, False)
    np.testing.assert_array_equal(f.arrays["xyz"], np.arange(6.0).reshape(2, 3))
    assert toy.matches(path) and not TRACK.matches(path) and not is_track_file(path)
    assert peek(path).kind == "toy-points" and peek(tmp_path / "missing.npz") is None

    with pytest.raises(NpzError, match="toy-points version 2, expected 3"):
        NpzKind("toy-points", version=3, arrays=("xyz",)).read(path)
    with pytest.raises(NpzError, match="a vizcraft toy-points file, not a track file"):
        read_npz(path, "track")
    with pytest.raises(ValueError, match="needs the arrays xyz"):
        toy.write(tmp_path / "q.npz", {}, {})
    assert not (tmp_path / "q.npz").exists()
    (tmp_path / "junk.npz").write_text("not an archive")
    with pytest.raises(NpzError, match="junk.npz: not a readable vizcraft .npz file"):
        toy.read(tmp_path / "junk.npz")


def test_files_written_before_the_container_still_load(tmp_path):
    """A track saved with its JSON in a string entry ``meta`` (the layout before
    :mod:`vizcraft.npzfile`) loads as the same track and still counts as a track file."""
    from vizcraft.body.shape_space import shape_space

    n = 2
    track = Track("clip.mp4", {"width": 64, "height": 80}, np.arange(n), np.array([True, False]),
                  np.zeros(shape_space().n_components), np.zeros((n, 13, 3)), np.ones(n), np.zeros((n, 2)),
                  np.full(n, 70.0), [b"", b""], {1: "frame 1: no person found"}, n)
    track.save(tmp_path / "new.npz")
    f = TRACK.read(tmp_path / "new.npz")
    old_meta = {"version": f.version, **f.meta}
    np.savez_compressed(tmp_path / "old.npz", meta=np.array(json.dumps(old_meta)), **f.arrays)

    old = Track.load(tmp_path / "old.npz")
    assert is_track_file(tmp_path / "old.npz") and TRACK.read(tmp_path / "old.npz").legacy
    assert old.reasons == track.reasons and old.done == n and np.array_equal(old.ok, track.ok)
    np.testing.assert_array_equal(old.height_px, track.height_px)
