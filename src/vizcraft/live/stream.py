"""The live mirror's stream: a small HTTP server on localhost beside the app.

viser serves only its own client, so the camera page lives on a second port of the same
process, bound to 127.0.0.1 unless told otherwise (the person in front of the camera stays
on this machine). The page (``mirror.html``) takes the browser's camera with getUserMedia,
posts each frame as a JPEG (``POST /frame``, with the browser's capture time), and long-polls
``GET /result`` for the newest reshaped frame, which it shows with the frame rate and the
capture-to-display latency it measures itself. A posted frame is answered once it has been
through detection, and the page sends the next one only then (and while fewer than two are
on their way): each frame finds the detector free. With a server-side input (``--camera`` or
``--source``) it only polls. Nothing is written to disk here.

:class:`LiveSession` ties the pieces: the :class:`~vizcraft.live.pipeline.LatestFrame` slot,
the :class:`~vizcraft.live.mirror.LiveMirror` on its worker thread, the newest result, the
statistics, and the recorder (frames kept as JPEG in memory until :meth:`LiveSession.stop_recording`
writes the MP4 atomically).
"""

from __future__ import annotations

import json
import logging
import threading
import time
from dataclasses import dataclass
from fractions import Fraction
from http import HTTPStatus
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from importlib import resources
from pathlib import Path
from urllib.parse import parse_qs, quote, urlparse

import cv2
import numpy as np

from ..fileio import unused_path
from ..video.io import VideoInfo, write_video
from .mirror import LiveFrame, LiveMirror, LiveSettings
from .pipeline import CapturedFrame, LatestFrame, LiveWorker, RateMeter

__all__ = ["LiveResult", "LiveSession", "StreamServer", "decode_jpeg", "encode_jpeg"]

log = logging.getLogger(__name__)

MAX_FRAME_BYTES = 8 * 1024 * 1024
JPEG_QUALITY = 90


def encode_jpeg(image: np.ndarray, quality: int = JPEG_QUALITY) -> bytes:
    """JPEG bytes of an (H, W, 3) uint8 RGB image."""
    ok, buf = cv2.imencode(".jpg", image[..., ::-1], [cv2.IMWRITE_JPEG_QUALITY, quality])
    if not ok:
        raise ValueError(f"cannot encode a {image.shape} frame as JPEG")
    return buf.tobytes()


def decode_jpeg(data: bytes) -> np.ndarray:
    """(H, W, 3) uint8 RGB of JPEG (or PNG) bytes; ValueError when they are not an image."""
    bgr = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
    if bgr is None:
        raise ValueError(f"the {len(data)} bytes posted are not a JPEG or PNG image")
    return np.ascontiguousarray(bgr[..., ::-1])


@dataclass
class LiveResult:
    """The newest reshaped frame: its JPEG, its number, its input's capture time and tag
    (the browser's clock, for the latency it measures), and the frame's statistics."""
    seq: int
    jpeg: bytes
    frame: LiveFrame
    captured: CapturedFrame
    done: float          # time.monotonic() when ready


class LiveSession:
    """One live stream: frames in (:meth:`offer`), reshaped frames out (:meth:`wait_result`).

    ``edit`` and ``measure`` go to the :class:`LiveMirror`; ``stats()`` says how the stream
    goes (frame rate, processing time and capture-to-result latency, dropped frames, the
    notice); ``start_recording`` / ``stop_recording`` make an MP4 of the reshaped frames.
    """

    def __init__(self, out_dir: Path = Path("vizcraft-live-output"), settings: LiveSettings | None = None,
                 mirror: LiveMirror | None = None):
        self.out_dir = Path(out_dir)
        # made on the first frame, on the worker thread: a Live page nobody opens costs nothing
        self._mirror, self._settings = mirror, settings
        self._made = threading.Lock()
        self.slot = LatestFrame()
        self.rate = RateMeter()
        self._cond = threading.Condition()
        self._result: LiveResult | None = None
        self._latencies: list[float] = []
        # the newest input frame (offer's number) the detector is done with: the page sends
        # its next frame then (see wait_detected)
        self._detected_seq = 0
        self._detected_cond = threading.Condition()
        self.error: str | None = None
        self._recording: list[tuple[float, bytes]] | None = None
        self._record_lock = threading.Lock()
        # two stages, each on its thread, a one-frame slot between them: the detector works
        # on the next frame while this one is posed and warped (on two cores, the frame rate
        # of the slower stage instead of their sum; the latency stays their sum)
        self.detected = LatestFrame()
        self.workers = [LiveWorker(self.slot, self._detect, self._detected, self._failed),
                        LiveWorker(self.detected, self._reshape, self._delivered, self._failed)]

    # -- in and out ------------------------------------------------------------------------
    def offer(self, image: np.ndarray, t: float | None = None, tag=None) -> int:
        """A new input frame (H, W, 3) uint8 RGB; a frame not yet taken is dropped."""
        return self.slot.put(image, t, tag)

    @property
    def mirror(self) -> LiveMirror:
        """The session's :class:`LiveMirror` (made on first use: mediapipe and the posers
        take about a second to load)."""
        with self._made:
            if self._mirror is None:
                self._mirror = LiveMirror(self._settings)
            return self._mirror

    def _detect(self, frame: CapturedFrame):
        waited = time.monotonic() - frame.offered
        try:
            return waited, self.mirror.detect(frame.image, frame.t)
        finally:
            with self._detected_cond:
                self._detected_seq = max(self._detected_seq, frame.seq)
                self._detected_cond.notify_all()

    def wait_detected(self, seq: int, timeout: float = 1.0) -> bool:
        """Wait (up to ``timeout`` s) until the detector is done with input frame ``seq``
        (:meth:`offer`'s number) or a later one; whether it is. A client that sends its next
        frame only then has it detected at once, while this one is posed and warped: sent
        sooner, it would wait in the slot for the detector (its latency the longer), sent
        later, the detector would idle."""
        end = time.monotonic() + timeout
        with self._detected_cond:
            while self._detected_seq < seq:
                left = end - time.monotonic()
                if left <= 0:
                    return False
                self._detected_cond.wait(left)
            return True

    def _detected(self, frame: CapturedFrame, waited_and_detection) -> None:
        waited, detection = waited_and_detection
        self.detected.put(detection, frame.t, tag=(frame, waited))

    def _reshape(self, item: CapturedFrame) -> LiveFrame:
        waited_reshape = time.monotonic() - item.offered
        frame = self.mirror.reshape(item.image)
        frame.stats.timings_ms.update(wait_detect=1e3 * item.tag[1], wait_reshape=1e3 * waited_reshape)
        return frame

    def _delivered(self, item: CapturedFrame, frame: LiveFrame) -> None:
        self._deliver(item.tag[0], frame)

    def _failed(self, e: Exception) -> None:
        self.error = f"{type(e).__name__}: {e}"

    def _deliver(self, captured: CapturedFrame, frame: LiveFrame) -> None:
        t0 = time.monotonic()
        jpeg = encode_jpeg(frame.image)
        now = time.monotonic()
        frame.stats.timings_ms["encode"] = 1e3 * (now - t0)
        with self._record_lock:
            if self._recording is not None:
                self._recording.append((captured.t, jpeg))
        with self._cond:
            seq = (self._result.seq if self._result else 0) + 1
            self._result = LiveResult(seq, jpeg, frame, captured, now)
            self.rate.tick(now)
            self._latencies = (self._latencies + [1e3 * (now - captured.t)])[-60:]
            self.error = None
            self._cond.notify_all()

    def wait_result(self, after: int = 0, timeout: float = 2.0) -> LiveResult | None:
        """The newest result with a number above ``after`` (waits up to ``timeout`` s)."""
        end = time.monotonic() + timeout
        with self._cond:
            while self._result is None or self._result.seq <= after:
                left = end - time.monotonic()
                if left <= 0:
                    return None
                self._cond.wait(left)
            return self._result

    @property
    def result(self) -> LiveResult | None:
        return self._result

    def stats(self) -> dict:
        """fps, median latency (ms, capture to result), processing ms, frames dropped,
        the phase, the notice, the edit version shown, whether recording."""
        r = self._result
        lat = sorted(self._latencies)
        s = r.frame.stats if r else None
        return {"fps": round(self.rate.rate, 1),
                "latency_ms": round(lat[len(lat) // 2], 1) if lat else None,
                "process_ms": round(s.process_ms, 1) if s else None,
                "frames": r.seq if r else 0, "dropped": self.slot.dropped + self.detected.dropped,
                "phase": s.phase if s else "waiting", "person": bool(s and s.person),
                "notice": (self.error or (s.notice if s else "Waiting for the first frame...")),
                "edit_version": s.edit_version if s else 0, "recording": self._recording is not None}

    # -- recording ---------------------------------------------------------------------------
    @property
    def recording(self) -> bool:
        return self._recording is not None

    def start_recording(self) -> None:
        """Keep every reshaped frame from now on (JPEG in memory; nothing on disk yet)."""
        with self._record_lock:
            self._recording = []

    def stop_recording(self, path: Path | None = None, progress=None) -> Path | None:
        """Write the frames kept since :meth:`start_recording` as an H.264 MP4 (atomically,
        at their mean frame rate) to ``path`` (default: a free ``live-TIME.mp4`` in
        ``out_dir``). None when no frame was recorded."""
        with self._record_lock:
            frames, self._recording = self._recording, None
        if not frames:
            return None
        span = frames[-1][0] - frames[0][0]
        fps = (len(frames) - 1) / span if len(frames) > 1 and span > 0 else 15.0
        first = decode_jpeg(frames[0][1])
        h, w = first.shape[:2]
        path = Path(path) if path is not None else unused_path(
            self.out_dir / time.strftime("live-%Y%m%d-%H%M%S.mp4"))
        info = VideoInfo(path, Fraction(fps).limit_denominator(1001), w - w % 2, h - h % 2, len(frames), False, "video")
        images = (decode_jpeg(j)[:info.height, :info.width] for _, j in frames)
        return write_video(path, images, info, progress=progress)

    def close(self) -> None:
        for w in self.workers:
            w.stop()


def _page_html() -> bytes:
    return resources.files("vizcraft.live").joinpath("mirror.html").read_bytes()


class StreamServer:
    """The HTTP server of one :class:`LiveSession` on ``host`` (127.0.0.1) and ``port`` (0:
    a free one), on a daemon thread. ``url`` is the page; ``?input=server`` makes it show a
    server-side input instead of taking the browser's camera."""

    def __init__(self, session: LiveSession, host: str = "127.0.0.1", port: int = 0):
        self.session = session
        page = _page_html()

        class Handler(BaseHTTPRequestHandler):
            def log_message(self, fmt, *args):     # requests are not worth a log line each
                log.debug(fmt, *args)

            def _send(self, status, body: bytes = b"", ctype="text/plain; charset=utf-8", headers=None):
                self.send_response(status)
                self.send_header("Content-Type", ctype)
                self.send_header("Content-Length", str(len(body)))
                self.send_header("Cache-Control", "no-store")
                for k, v in (headers or {}).items():
                    self.send_header(k, v)
                self.end_headers()
                if body:
                    self.wfile.write(body)

            def do_GET(self):
                url = urlparse(self.path)
                if url.path in ("/", "/index.html"):
                    return self._send(HTTPStatus.OK, page, "text/html; charset=utf-8")
                if url.path == "/stats":
                    return self._send(HTTPStatus.OK, json.dumps(session.stats()).encode(), "application/json")
                if url.path == "/result":
                    q = parse_qs(url.query)
                    try:
                        after = int(q.get("after", ["0"])[0])
                    except ValueError:
                        return self._send(HTTPStatus.BAD_REQUEST, b"after: expected an integer")
                    r = session.wait_result(after, timeout=2.0)
                    if r is None:
                        return self._send(HTTPStatus.NO_CONTENT)
                    s = r.frame.stats
                    tag = r.captured.tag
                    return self._send(HTTPStatus.OK, r.jpeg, "image/jpeg", {
                        "X-Seq": str(r.seq), "X-Input-Seq": str(r.captured.seq),
                        "X-Capture-Ms": "" if tag is None else str(tag),
                        "X-Server-Latency-Ms": f"{1e3 * (r.done - r.captured.t):.1f}",
                        "X-Edit-Version": str(s.edit_version), "X-Phase": s.phase,
                        "X-Notice": quote(session.stats()["notice"]),
                        "X-Fps": f"{session.rate.rate:.1f}"})
                return self._send(HTTPStatus.NOT_FOUND, b"not found")

            def do_POST(self):
                if urlparse(self.path).path != "/frame":
                    return self._send(HTTPStatus.NOT_FOUND, b"not found")
                n = int(self.headers.get("Content-Length") or 0)
                if not 0 < n <= MAX_FRAME_BYTES:
                    return self._send(HTTPStatus.BAD_REQUEST, f"frame: {n} bytes (1..{MAX_FRAME_BYTES})".encode())
                data = self.rfile.read(n)
                try:
                    image = decode_jpeg(data)
                except ValueError as e:
                    return self._send(HTTPStatus.BAD_REQUEST, str(e).encode())
                tag = self.headers.get("X-Capture-Ms")
                seq = session.offer(image, tag=float(tag) if tag else None)
                # answered once the frame is detected: the page sends its next one then
                session.wait_detected(seq, timeout=1.0)
                return self._send(HTTPStatus.OK, json.dumps({"seq": seq}).encode(), "application/json")

        self.httpd = ThreadingHTTPServer((host, port), Handler)
        self.httpd.daemon_threads = True
        self.port = self.httpd.server_address[1]
        self.host = host
        self._thread = threading.Thread(target=self.httpd.serve_forever, daemon=True, name="live-http")
        self._thread.start()

    @property
    def url(self) -> str:
        return f"http://127.0.0.1:{self.port}/"

    def stop(self) -> None:
        self.httpd.shutdown()
        self.httpd.server_close()
