"""Writing H.264 MP4 that keeps a source's fps, size and audio; what every frame source shares.

>>> from vizcraft.video import FrameSource
>>> src = FrameSource("clip.mp4")                       # doctest: +SKIP
>>> frames = (255 - f for _, f in src.frames())          # doctest: +SKIP
>>> write_video("out.mp4", frames, src.info, audio_from=src)   # doctest: +SKIP

Frames are (H, W, 3) uint8 RGB. Writes go to a temporary file beside the destination and are
renamed into place when complete, so an interrupted run never leaves a half-written video and
an existing file is replaced only by a finished one.
"""

from __future__ import annotations

import contextlib
import ctypes
import gc
import io
import itertools
import os
import tempfile
from dataclasses import dataclass
from fractions import Fraction
from pathlib import Path
from typing import Iterable

import av
import numpy as np
from av.video.reformatter import ColorRange

__all__ = ["VideoError", "VideoInfo", "write_video", "encode_segment", "join_segments", "output_format",
           "DEFAULT_CRF", "parse_frame_range", "IMAGE_SUFFIXES", "VIDEO_SUFFIXES", "release_free_memory"]

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".webp")
VIDEO_SUFFIXES = (".mp4", ".mov", ".avi", ".mkv", ".webm", ".m4v", ".mpg", ".mpeg")


class VideoError(ValueError):
    """An unreadable or unwritable video (the message names the file or frame)."""


@dataclass
class VideoInfo:
    """path; fps (frames per second, exact fraction); width, height (pixels); n_frames;
    has_audio; kind: "video" or "images"; pix_fmt: the video's pixel format (FFmpeg's name,
    e.g. "yuv420p"; None for images); color_range: "tv" (limited, 16-235), "pc" (full) or
    None (unspecified: tv)."""
    path: Path
    fps: Fraction
    width: int
    height: int
    n_frames: int
    has_audio: bool
    kind: str
    pix_fmt: str | None = None
    color_range: str | None = None

    def to_dict(self) -> dict:
        return {"path": str(self.path), "fps": float(self.fps), "width": self.width,
                "height": self.height, "frames": self.n_frames, "audio": self.has_audio,
                "kind": self.kind, "pix_fmt": self.pix_fmt, "color_range": self.color_range}


def parse_frame_range(text: str | None, n_frames: int) -> range:
    """``"A:B"`` (B exclusive; either may be empty), ``"A"`` (one frame) or None (all)."""
    if text is None or str(text).strip() in ("", ":"):
        return range(n_frames)
    t = str(text).strip()
    try:
        if ":" in t:
            a, b = t.split(":", 1)
            start = int(a) if a.strip() else 0
            stop = int(b) if b.strip() else n_frames
        else:
            start = int(t)
            stop = start + 1
    except ValueError:
        raise VideoError(f"--frames {text!r}: expected A:B (frame numbers, B exclusive)") from None
    if start < 0 or stop > n_frames or start >= stop:
        raise VideoError(f"--frames {text!r}: the input has frames 0..{n_frames - 1}")
    return range(start, stop)


def release_free_memory() -> None:
    """Free what only young reference cycles hold, then hand the memory the allocator holds
    free back to the system (glibc's ``malloc_trim``; nothing elsewhere).

    The cycles: mediapipe's pose solution builds a new ``SolutionOutputs`` class at every
    call, and until the cyclic collector ran, each frame's outputs (the 8 MB float mask at
    1080p among them) stayed with it: alone, the detection pass over a 1080p clip rose by
    ~8 MB a frame and fell back every ~20 frames, a 160 MB sawtooth. Collecting the youngest
    generation after each frame keeps the pass level (a fraction of a millisecond).

    A clip's frames decoded one after another (6 MB each at 1080p), with small objects kept
    in between, fragment glibc's heap: in the tracker's detection pass over a 1080p clip,
    resident memory rose by ~8 MB a frame, none of it in use, and over 160 frames it kept
    ~1.2 MB a frame of that. Trimming after every frame keeps it level (0.14 MB a frame over
    70 frames), at a price: the pages given back are faulted in again, and the pass took
    0.20 s a 1080p frame instead of 0.16 (two interleaved runs). Trimming only after 64 MB of
    growth cost less but did not hold the level (2.8 MB a frame). Mapping every buffer over
    1 MB on its own (``mallopt``) held it too, but it is process-wide and made the warp's
    per-frame buffers 60 % slower.
    """
    global _libc
    gc.collect(0)
    if _libc is None:
        try:
            _libc = ctypes.CDLL("libc.so.6")
            _libc.malloc_trim.argtypes = [ctypes.c_size_t]
        except (OSError, AttributeError):     # not glibc: its allocator is its own
            _libc = False
    if _libc:
        _libc.malloc_trim(0)


_libc = None

RANGES = {"tv": ColorRange.MPEG, "pc": ColorRange.JPEG}


# H.264's constant rate factor by default: 18 is the customary "visually lossless" (0 is
# lossless, 23 libx264's default; each 6 up halves the bitrate)
DEFAULT_CRF = 18
# the input pixel formats libx264 encodes as they are (others become 4:2:0, or 4:4:4 where
# the size is odd); the JPEG "yuvj" formats are these at full range
X264_PIX_FMTS = {"yuv420p": "yuv420p", "yuv422p": "yuv422p", "yuv444p": "yuv444p",
                 "yuvj420p": "yuv420p", "yuvj422p": "yuv422p", "yuvj444p": "yuv444p",
                 "yuv420p10le": "yuv420p10le", "yuv422p10le": "yuv422p10le", "yuv444p10le": "yuv444p10le"}


def output_format(info: VideoInfo) -> tuple[str, str]:
    """``(pixel format, colour range)`` a video like ``info`` is written in: the input's
    where libx264 takes them, else 4:2:0 (4:4:4 for an odd size, which 4:2:x cannot hold)
    at limited ("tv") range.

    >>> from fractions import Fraction
    >>> output_format(VideoInfo("a.mp4", Fraction(25), 640, 360, 1, False, "video", "yuvj420p", None))
    ('yuv420p', 'pc')
    >>> output_format(VideoInfo("a", Fraction(25), 641, 360, 1, False, "images"))
    ('yuv444p', 'tv')
    """
    even = info.width % 2 == 0 and info.height % 2 == 0
    fmt = X264_PIX_FMTS.get(info.pix_fmt or "")
    if fmt is None or (not even and not fmt.startswith("yuv444")):
        fmt = "yuv420p" if even else "yuv444p"
    full = info.color_range == "pc" or (info.pix_fmt or "").startswith("yuvj")
    return fmt, "pc" if full else "tv"


def write_video(path, frames: Iterable[np.ndarray], info: VideoInfo, audio_from=None,
                frame_range: range | None = None, crf: int = DEFAULT_CRF, progress=None) -> Path:
    """Encode ``frames`` to H.264 MP4 at ``info``'s fps and size, atomically.

    ``crf``: H.264's constant rate factor, 0 (lossless) to 51 (:data:`DEFAULT_CRF`: visually
    lossless); the pixel format and colour range are the input's where libx264 allows
    (:func:`output_format`). ``audio_from``: a frame source
    (:class:`~vizcraft.video.sources.FrameSource`): copy its audio track (cut to
    ``frame_range`` when given, so it stays in sync). ``progress(done, total)`` after each
    frame. Returns the path.
    """
    _check_crf(path, crf)
    total = len(frame_range) if frame_range is not None else info.n_frames
    with _atomic_mp4(path) as out:
        vs = _h264_stream(out, info, crf)
        with _audio_track(out, audio_from) as copy_audio:
            for n, frame in enumerate(frames, 1):
                _encode_frame(out, vs, frame, info, path, n - 1)
                if progress:
                    progress(n, total)
            for packet in vs.encode():
                out.mux(packet)
            copy_audio(frame_range, info.fps)
    return Path(path)


def encode_segment(frames: Iterable[np.ndarray], info: VideoInfo, crf: int = DEFAULT_CRF,
                   name: str = "segment") -> bytes:
    """``frames`` (H, W, 3) uint8 RGB encoded as :func:`write_video` does (same codec,
    pixel format, range and ``crf``) to an MP4 of their own, in memory, with timestamps from
    0: one piece of a clip for :func:`join_segments`. The encoder runs on one thread (a
    cluster worker has one core). ``name`` names the piece in messages."""
    _check_crf(name, crf)
    buffer = io.BytesIO()
    with av.open(buffer, "w", format="mp4") as out:
        vs = _h264_stream(out, info, crf, threads=1)
        for k, frame in enumerate(frames):
            _encode_frame(out, vs, frame, info, name, k)
        for packet in vs.encode():
            out.mux(packet)
    return buffer.getvalue()


def join_segments(path, segments: Iterable[tuple[int, bytes]], info: VideoInfo, audio_from=None,
                  frame_range: range | None = None, progress=None) -> Path:
    """One MP4 at ``path`` (atomically) of :func:`encode_segment` pieces, their H.264
    packets copied, not decoded or encoded again. ``segments``: ``(first frame, MP4 bytes)``
    in order, first frames counted from the output's first frame (0, then the sum of the
    lengths before); each piece's timestamps are moved there. Audio, ``frame_range`` and
    ``progress(done frames, total)`` as :func:`write_video`. Raises :class:`VideoError` when
    the pieces were not encoded alike (their codec headers differ) or do not follow one
    another."""
    total = len(frame_range) if frame_range is not None else info.n_frames
    with _atomic_mp4(path) as out:
        last_dts, done = None, 0
        segments = iter(segments)
        first, data = next(segments, (None, None))
        if data is None:
            raise VideoError(f"{path}: no pieces to join")
        with av.open(io.BytesIO(data)) as piece:        # the first piece's stream, added before the audio's
            vs = out.add_stream_from_template(piece.streams.video[0])
            header = bytes(piece.streams.video[0].codec_context.extradata or b"")
        with _audio_track(out, audio_from) as copy_audio:
            for first, data in itertools.chain([(first, data)], segments):
                with av.open(io.BytesIO(data)) as piece:
                    stream = piece.streams.video[0]
                    if bytes(stream.codec_context.extradata or b"") != header:
                        raise VideoError(f"{path}: the piece from frame {first} was encoded with other settings "
                                         "(its H.264 headers differ from the first piece's)")
                    shift = int(round(Fraction(first) / info.fps / stream.time_base))
                    for packet in piece.demux(stream):
                        if packet.dts is None:          # the demuxer's end-of-stream marker
                            continue
                        packet.pts += shift
                        packet.dts += shift
                        dts = packet.dts * stream.time_base
                        if last_dts is not None and dts <= last_dts:
                            raise VideoError(f"{path}: the piece from frame {first} overlaps the one before it")
                        last_dts = dts
                        packet.stream = vs
                        out.mux(packet)
                        done += 1
                        if progress:
                            progress(done, total)
            copy_audio(frame_range, info.fps)
    return Path(path)


def _check_crf(name, crf: int) -> None:
    if not 0 <= int(crf) <= 51:
        raise VideoError(f"{name}: crf {crf} is outside H.264's 0 (lossless) to 51")


@contextlib.contextmanager
def _atomic_mp4(path):
    """An MP4 output container writing a temporary file beside ``path``, renamed into place
    when the block ends without error (removed otherwise)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.stem}.", suffix=".mp4", dir=path.parent)
    os.close(fd)
    try:
        with av.open(tmp, "w", format="mp4") as out:
            yield out
        os.chmod(tmp, 0o644)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def _h264_stream(out, info: VideoInfo, crf: int, threads: int = 0):
    """The libx264 stream of ``out`` for frames like ``info``'s (``threads`` 0: x264 picks)."""
    vs = out.add_stream("libx264", rate=info.fps)
    vs.width, vs.height = info.width, info.height
    pix_fmt, color_range = output_format(info)
    vs.pix_fmt = pix_fmt
    vs.codec_context.color_range = RANGES[color_range]
    if threads:
        vs.thread_count = threads
    vs.options = {"crf": str(int(crf)), "preset": "medium"}
    return vs


def _encode_frame(out, vs, frame, info: VideoInfo, name, n: int) -> None:
    """Frame ``n`` (H, W, 3) uint8 RGB through ``vs``'s encoder into ``out``."""
    frame = np.asarray(frame)
    if frame.shape != (info.height, info.width, 3) or frame.dtype != np.uint8:
        raise VideoError(f"{name}: frame {n} is {frame.shape} {frame.dtype}, expected "
                         f"({info.height}, {info.width}, 3) uint8")
    pix_fmt, color_range = output_format(info)
    rgb = av.VideoFrame.from_ndarray(np.ascontiguousarray(frame), format="rgb24")
    # converted here, not by the encoder, to name the range the pixels go to
    yuv = rgb.reformat(format=pix_fmt, dst_color_range=RANGES[color_range])
    for packet in vs.encode(yuv):
        out.mux(packet)


@contextlib.contextmanager
def _audio_track(out, audio_from):
    """A function ``copy(frame_range, fps)`` that copies ``audio_from``'s audio track into
    ``out``, cut to the frames of ``frame_range`` when given (it does nothing without
    audio). The stream is added now, before any packet is written."""
    if audio_from is None or not audio_from.info.has_audio or audio_from.audio_path is None:
        yield lambda frame_range, fps: None
        return
    with av.open(str(audio_from.audio_path)) as src:
        a_in = src.streams.audio[0]
        a_out = out.add_stream_from_template(a_in)

        def copy(frame_range: range | None, fps) -> None:
            start_t = float(frame_range.start / fps) if frame_range is not None else 0.0
            stop_t = float(frame_range.stop / fps) if frame_range is not None else float("inf")
            tb = a_in.time_base
            shift = int(round(start_t / tb)) if tb else 0
            for packet in src.demux(a_in):
                if packet.dts is None or packet.pts is None:
                    continue
                t = float(packet.pts * tb)
                if t < start_t or t >= stop_t:
                    continue
                packet.pts -= shift
                packet.dts -= shift
                packet.stream = a_out
                out.mux(packet)
        yield copy
