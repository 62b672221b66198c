"""Video and image-sequence I/O (PyAV): frames in as RGB arrays, H.264 MP4 out with the
source's frame rate, resolution and audio."""

from .io import FrameSource, VideoError, VideoInfo, parse_frame_range, write_video

__all__ = ["FrameSource", "VideoError", "VideoInfo", "parse_frame_range", "write_video"]
