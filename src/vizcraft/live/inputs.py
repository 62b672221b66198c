"""Server-side inputs of the live mirror: a local camera (OpenCV) or a video played in real
time, fed into a :class:`~vizcraft.live.stream.LiveSession` on a thread."""

from __future__ import annotations

import logging
import threading
import time
from pathlib import Path

import cv2

from ..video import FrameSource

__all__ = ["CameraInput", "InputError", "VideoInput", "open_input"]

log = logging.getLogger(__name__)


class InputError(ValueError):
    """A camera or video that cannot be read (the message names it and why)."""


class _Feeder:
    def __init__(self, session):
        self.session = session
        self._stop = threading.Event()
        self.frames = 0
        self.error: str | None = None
        self._thread = threading.Thread(target=self._run, daemon=True, name=f"live-{type(self).__name__}")

    def start(self):
        self._thread.start()
        return self

    def _run(self):
        try:
            self.feed()
        except Exception as e:
            log.exception("live input")
            self.error = str(e)
            self.session.error = str(e)

    def stop(self, timeout: float = 3.0) -> None:
        self._stop.set()
        self._thread.join(timeout)


class CameraInput(_Feeder):
    """Camera ``index`` (OpenCV's numbering: 0 is the first) at its own frame rate."""

    def __init__(self, session, index: int, width: int = 640, height: int = 480):
        super().__init__(session)
        self.index = index
        self.cap = cv2.VideoCapture(index)
        if not self.cap.isOpened():
            raise InputError(f"camera {index}: cannot open it (no such camera, or it is in use)")
        self.cap.set(cv2.CAP_PROP_FRAME_WIDTH, width)
        self.cap.set(cv2.CAP_PROP_FRAME_HEIGHT, height)

    def feed(self):
        try:
            while not self._stop.is_set():
                ok, bgr = self.cap.read()
                if not ok:
                    raise InputError(f"camera {self.index}: it stopped sending frames")
                self.session.offer(bgr[..., ::-1].copy(), time.monotonic())
                self.frames += 1
        finally:
            self.cap.release()


class VideoInput(_Feeder):
    """A video file (or image folder) played at its frame rate, over and over, as a camera
    would deliver it (frames the mirror has no time for are dropped, not slowed down)."""

    def __init__(self, session, path: Path, loop: bool = True):
        super().__init__(session)
        self.path = Path(path)
        try:
            self.source = FrameSource(self.path)
        except (ValueError, OSError) as e:
            raise InputError(f"{self.path}: cannot read it as a video ({e})") from e
        self.fps = float(self.source.info.fps) or 25.0
        self.loop = loop

    def feed(self):
        period = 1.0 / self.fps
        while not self._stop.is_set():
            start = time.monotonic()
            for k, (_, image) in enumerate(self.source.frames()):
                due = start + k * period
                wait = due - time.monotonic()
                if wait > 0 and self._stop.wait(wait):
                    return
                self.session.offer(image, time.monotonic())
                self.frames += 1
            if not self.loop:
                return


def open_input(session, camera: int | None = None, source: Path | None = None):
    """The started server-side input (a :class:`CameraInput` or :class:`VideoInput`), or
    None for the browser's camera. Raises :class:`InputError` for an unusable one."""
    if camera is not None and source is not None:
        raise InputError("give --camera or --source, not both")
    if camera is not None:
        return CameraInput(session, camera).start()
    if source is not None:
        if not Path(source).exists():
            raise InputError(f"{source}: no such file or folder")
        return VideoInput(session, source).start()
    return None
