"""Video and image-sequence I/O (PyAV): frames in as RGB arrays from any
:class:`FrameSource` (video files and image folders built in), H.264 MP4 out with the
source's frame rate, resolution and audio."""

from .io import (
           IMAGE_SUFFIXES,
           VIDEO_SUFFIXES,
           VideoError,
           VideoInfo,
           parse_frame_range,
           write_video,
)
from .sources import (
           SOURCE_TYPES,
           FrameSource,
           ImageFolder,
           VideoFile,
           is_frame_source,
           source_type,
)

__all__ = ["FrameSource", "VideoFile", "ImageFolder", "SOURCE_TYPES", "source_type", "is_frame_source",
           "VideoError", "VideoInfo", "parse_frame_range", "write_video", "IMAGE_SUFFIXES", "VIDEO_SUFFIXES"]
