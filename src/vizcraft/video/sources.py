"""Frame sources: where a clip's frames come from, behind one small protocol.

A :class:`FrameSource` has ``info`` (:class:`~vizcraft.video.io.VideoInfo`), a length,
``frames(indices)`` yielding ``(index, (H, W, 3) uint8 RGB)`` in ascending order,
``read(index)``, a ``name`` for messages and a ``key`` that changes whenever its content
may have (caches of per-frame work, such as the tracker's detection pass, are keyed by it).
Tracking, reshaping, the multi-view rig and the UI take any source.

``FrameSource(location)`` opens the right kind from one table, :data:`SOURCE_TYPES`, in which
every subclass that names a ``kind`` enters itself (the first whose :meth:`~FrameSource.matches`
accepts the location wins)::

    >>> [t.kind for t in SOURCE_TYPES[:2]]          # the built-in kinds
    ['images', 'video']
    >>> source_type("clip.mpg").kind, source_type("photo.jpg") is None
    ('video', True)

A new kind of source (a camera, a numbered image pattern, a stream) is one subclass: give
it a ``kind``, a ``matches`` classmethod (or ``suffixes``) and the methods above.
"""

from __future__ import annotations

from fractions import Fraction
from pathlib import Path
from typing import ClassVar, Iterable, Iterator

import av
import cv2
import numpy as np

from ..images import read_rgb
from .io import IMAGE_SUFFIXES, VIDEO_SUFFIXES, VideoError, VideoInfo

__all__ = ["FrameSource", "VideoFile", "ImageFolder", "Timeline", "SOURCE_TYPES", "source_type",
           "is_frame_source", "file_identity"]

SOURCE_TYPES: list[type["FrameSource"]] = []


def file_identity(path: Path) -> list:
    """A file's resolved path, size and modification time (its path alone when missing):
    what a cache keyed by it sees change when the file is replaced or edited."""
    if not path.exists():
        return [str(path)]
    st = path.stat()
    return [str(path.resolve()), st.st_size, st.st_mtime_ns]


def source_type(location) -> type["FrameSource"] | None:
    """The :data:`SOURCE_TYPES` entry that opens ``location``; None when none does (a photo,
    say)."""
    for cls in SOURCE_TYPES:
        if cls.matches(location):
            return cls
    return None


def is_frame_source(location) -> bool:
    """Whether ``location`` opens as a clip (a video file, an image folder, ...)."""
    return source_type(location) is not None


class FrameSource:
    """A clip's frames (the protocol; see the module docstring). ``FrameSource(location)``
    returns the subclass from :data:`SOURCE_TYPES` that opens it; an existing file no entry
    claims is tried as a video, whose decoder then says whether it is one."""

    kind: ClassVar[str] = ""                  # the table's name for it ("" keeps a class out)
    suffixes: ClassVar[tuple[str, ...]] = ()  # file suffixes it opens (with the default matches)
    path: Path
    info: VideoInfo

    def __init_subclass__(cls, **kwargs):
        super().__init_subclass__(**kwargs)
        if cls.kind:
            SOURCE_TYPES.append(cls)

    def __new__(cls, location=None, *args, **kwargs):
        if cls is FrameSource:
            cls = source_type(location) or VideoFile
        return super().__new__(cls)

    @classmethod
    def matches(cls, location) -> bool:
        """Whether this kind opens ``location`` (default: a path with one of ``suffixes``)."""
        return isinstance(location, (str, Path)) and Path(location).suffix.lower() in cls.suffixes

    def __len__(self) -> int:
        return self.info.n_frames

    def frames(self, indices: Iterable[int] | None = None) -> Iterator[tuple[int, np.ndarray]]:
        """Yield ``(index, frame)`` for ``indices`` (ascending, each once; default all)."""
        raise NotImplementedError

    def read(self, index: int) -> np.ndarray:
        """One frame (a video decodes from the keyframe before it: use :meth:`frames` for many)."""
        for _, f in self.frames([index]):
            return f
        raise VideoError(f"{self.path}: no frame {index}")

    @property
    def name(self) -> str:
        """How messages name the source ("clip.mp4 frame 6: ...")."""
        return self.path.name

    @property
    def key(self) -> list:
        """What identifies the source's content for caches (JSON-able): default, the file's
        resolved path, size and modification time."""
        return file_identity(self.path)

    @property
    def audio_path(self) -> Path | None:
        """A media file whose audio stream goes with the frames (None: no audio)."""
        return None

    @staticmethod
    def _wanted(indices, n: int) -> list[int]:
        return list(range(n)) if indices is None else sorted(set(int(i) for i in indices))


class ImageFolder(FrameSource):
    """The images of a folder (:data:`~vizcraft.video.io.IMAGE_SUFFIXES`), sorted by name,
    one frame each, all of the first one's size; ``fps`` defaults to 25."""

    kind = "images"

    @classmethod
    def matches(cls, location) -> bool:
        return isinstance(location, (str, Path)) and Path(location).is_dir()

    def __init__(self, path, fps: float | None = None):
        self.path = Path(path)
        if not self.path.is_dir():
            raise VideoError(f"{self.path}: no such folder")
        files = sorted(p for p in self.path.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)
        if not files:
            raise VideoError(f"{self.path}: no images ({', '.join(IMAGE_SUFFIXES)}) in the folder")
        first = cv2.imread(str(files[0]), cv2.IMREAD_COLOR)
        if first is None:
            raise VideoError(f"{files[0]}: cannot read the image")
        self.files = files
        self.info = VideoInfo(self.path, Fraction(fps or 25).limit_denominator(1001),
                              first.shape[1], first.shape[0], len(files), False, "images")

    @property
    def key(self) -> list:
        """Every image's path, size and modification time (an image replaced in place counts)."""
        return [file_identity(p) for p in self.files]

    def frames(self, indices: Iterable[int] | None = None) -> Iterator[tuple[int, np.ndarray]]:
        for i in self._wanted(indices, len(self)):
            try:
                img = read_rgb(self.files[i], f"frame {i}")
            except ValueError as e:
                raise VideoError(str(e)) from None
            if img.shape[:2] != (self.info.height, self.info.width):
                raise VideoError(f"{self.files[i]}: frame {i} is {img.shape[1]}x{img.shape[0]}, "
                                 f"the first frame {self.info.width}x{self.info.height}")
            yield i, img


class VideoFile(FrameSource):
    """A video file (:data:`~vizcraft.video.io.VIDEO_SUFFIXES`) decoded by PyAV; ``fps``
    overrides the stream's rate."""

    kind = "video"
    suffixes = VIDEO_SUFFIXES

    def __init__(self, path, fps: float | None = None):
        self.path = Path(path)
        if not self.path.exists():
            raise VideoError(f"{self.path}: no such file or folder")
        try:
            with av.open(str(self.path)) as c:
                if not c.streams.video:
                    raise VideoError(f"{self.path}: no video stream")
                vs = c.streams.video[0]
                rate = vs.average_rate or vs.guessed_rate or Fraction(25)
                n = vs.frames
                if not n:   # some containers do not store the count: count by decoding
                    n = sum(1 for _ in c.decode(video=0))
                cc = vs.codec_context
                color_range = int(cc.color_range or 0)
                if not color_range:     # many streams tell their range in their frames only
                    c.seek(0)
                    color_range = int(next(c.decode(video=0), None).color_range or 0)
                self.info = VideoInfo(self.path, Fraction(rate) if fps is None else Fraction(fps),
                                      cc.width, cc.height, int(n), bool(c.streams.audio), "video",
                                      cc.pix_fmt, {1: "tv", 2: "pc"}.get(color_range))
        except VideoError:
            raise
        except Exception as e:   # noqa: BLE001 - PyAV raises many error types
            raise VideoError(f"{self.path}: cannot read the video ({e})") from e

    @property
    def audio_path(self) -> Path | None:
        return self.path if self.info.has_audio else None

    def frames(self, indices: Iterable[int] | None = None) -> Iterator[tuple[int, np.ndarray]]:
        """Yield ``(index, frame)`` for ``indices`` (ascending, each once; default all),
        decoding from the last keyframe at or before the first of them (:meth:`timeline`),
        else from the start."""
        wanted = self._wanted(indices, len(self))
        if not wanted:
            return
        timeline = self.timeline() if wanted[0] else None
        start = timeline.seek_point(wanted[0]) if timeline is not None else 0
        if start:
            seeking = self._decode(wanted, timeline, start)
            first = next(seeking, None)
            if first is not None:
                yield first
                yield from seeking
                return
            # the seek did not land on its keyframe (a stream whose packets mislead): decode
            # from the start, which is right wherever it is slow
        yield from self._decode(wanted, None, 0)

    def _decode(self, wanted: list[int], timeline: "Timeline | None", start: int):
        """Frames ``wanted`` (ascending), decoded from the start, or with ``timeline`` from
        keyframe ``start`` (it yields nothing at all if the seek lands after it)."""
        want, last, i = set(wanted), wanted[-1], 0
        try:
            with av.open(str(self.path)) as c:
                stream = c.streams.video[0]
                if timeline is not None:
                    c.seek(timeline.pts[start], stream=stream, backward=True, any_frame=False)
                for n, frame in enumerate(c.decode(stream)):
                    if timeline is None:
                        i = n
                    else:
                        i = timeline.index.get(frame.pts, -1)
                        if n == 0 and not 0 <= i <= start:     # before start: an open GOP's leading frames
                            return
                        if i < 0:
                            raise VideoError(f"{self.path}: a frame at {frame.pts} that its packets do not list")
                    if i in want:
                        yield i, frame.to_ndarray(format="rgb24")
                    if i >= last:
                        break
        except VideoError:
            raise
        except Exception as e:   # noqa: BLE001
            raise VideoError(f"{self.path}: decoding failed near frame {i} ({e})") from e

    def timeline(self) -> "Timeline | None":
        """Every frame's presentation time and the keyframes, from the container's packets
        (read once, nothing decoded); None when they cannot place every frame exactly
        (missing or repeated times, packets the decoder drops, a count that differs from
        the stream's), and :meth:`frames` then decodes from the start."""
        if not hasattr(self, "_timeline"):
            self._timeline = Timeline.of(self.path, len(self))
        return self._timeline


class Timeline:
    """A video stream's frames in presentation order: ``pts`` (the stream's time base) of
    frame ``i`` at ``pts[i]``, ``index`` its inverse, ``keyframes`` the indices of the
    frames a decoder can start from, ascending."""

    def __init__(self, pts: list[int], keyframes: list[int]):
        self.pts, self.keyframes = pts, keyframes
        self.index = {p: i for i, p in enumerate(pts)}

    @classmethod
    def of(cls, path, n_frames: int) -> "Timeline | None":
        """The timeline of the first video stream of ``path``, None where it is not exact
        (see :meth:`VideoFile.timeline`)."""
        try:
            with av.open(str(path)) as c:
                packets = [(p.pts, p.is_keyframe, p.is_discard) for p in c.demux(c.streams.video[0])
                           if p.dts is not None or p.pts is not None]
        except Exception:   # noqa: BLE001 - an unreadable file fails where its frames are decoded
            return None
        if any(pts is None or discard for pts, _, discard in packets) or len(packets) != n_frames:
            return None
        pts = sorted(p for p, _, _ in packets)
        if len(set(pts)) != len(pts):
            return None
        timeline = cls(pts, [])
        timeline.keyframes = sorted(timeline.index[p] for p, key, _ in packets if key)
        return timeline

    def seek_point(self, index: int) -> int:
        """The last keyframe at or before frame ``index`` (0 when there is none)."""
        return max((k for k in self.keyframes if k <= index), default=0)
