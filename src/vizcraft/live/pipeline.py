"""The live stream's plumbing: frames dropped, never queued, when processing falls behind.

A camera delivers frames at its own rate; the mirror takes as long as it takes. Between them
sits :class:`LatestFrame`, a one-frame slot: a new frame replaces one not yet taken (counted
as dropped), so the worker always starts on the newest frame and the latency from capture
to display stays one processing time (plus the wait for the next frame), however slow the
machine. :class:`LiveWorker` is the thread that takes from the slot, processes and hands the
result on; :class:`RateMeter` measures the displayed frame rate.
"""

from __future__ import annotations

import logging
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

__all__ = ["CapturedFrame", "LatestFrame", "LiveWorker", "RateMeter"]

log = logging.getLogger(__name__)


@dataclass
class CapturedFrame:
    """A frame (H, W, 3) uint8 RGB, its capture time ``t`` (s, ``time.monotonic()`` unless
    the producer keeps another clock), its sequence number, anything the producer tags
    it with (``tag``: e.g. the browser's own capture time) and when it was put in its slot
    (``offered``, s, ``time.monotonic()``: the time it then waits there is the slot's)."""
    image: np.ndarray
    t: float
    seq: int
    tag: Any = None
    offered: float = 0.0


class LatestFrame:
    """A one-frame slot between a producer and the worker (thread-safe)."""

    def __init__(self):
        self._cond = threading.Condition()
        self._frame: CapturedFrame | None = None
        self._seq = 0
        self._closed = False
        self.dropped = 0       # frames replaced before anyone took them
        self.offered = 0

    def put(self, image: np.ndarray, t: float | None = None, tag: Any = None) -> int:
        """Offer a frame; returns its sequence number. A frame still waiting is dropped."""
        with self._cond:
            if self._frame is not None:
                self.dropped += 1
            self._seq += 1
            self.offered += 1
            now = time.monotonic()
            self._frame = CapturedFrame(image, now if t is None else t, self._seq, tag, now)
            self._cond.notify_all()
            return self._seq

    def take(self, timeout: float | None = None) -> CapturedFrame | None:
        """The newest frame not taken yet (waits up to ``timeout`` s); None on timeout or close."""
        with self._cond:
            end = None if timeout is None else time.monotonic() + timeout
            while self._frame is None and not self._closed:
                left = None if end is None else end - time.monotonic()
                if left is not None and left <= 0:
                    return None
                self._cond.wait(left)
            frame, self._frame = self._frame, None
            return frame

    def close(self) -> None:
        with self._cond:
            self._closed = True
            self._cond.notify_all()

    @property
    def closed(self) -> bool:
        return self._closed


class RateMeter:
    """Frames per second over the last ``window`` seconds."""

    def __init__(self, window: float = 2.0):
        self.window = window
        self._times: deque = deque()

    def tick(self, t: float | None = None) -> float:
        t = time.monotonic() if t is None else t
        self._times.append(t)
        while self._times and self._times[0] < t - self.window:
            self._times.popleft()
        return self.rate

    @property
    def rate(self) -> float:
        if len(self._times) < 2:
            return 0.0
        span = self._times[-1] - self._times[0]
        return (len(self._times) - 1) / span if span > 0 else 0.0


class LiveWorker:
    """One thread: takes the newest frame from ``slot``, runs ``process(frame)`` and passes
    its result to ``deliver(frame, result)``. An exception in ``process`` is logged and passed
    to ``on_error`` (the stream goes on with the next frame)."""

    def __init__(self, slot: LatestFrame, process: Callable[[CapturedFrame], Any],
                 deliver: Callable[[CapturedFrame, Any], None], on_error: Callable[[Exception], None] | None = None):
        self.slot, self.process, self.deliver, self.on_error = slot, process, deliver, on_error
        self.processed = 0
        self._thread = threading.Thread(target=self._loop, daemon=True, name="live-worker")
        self._thread.start()

    def _loop(self) -> None:
        while not self.slot.closed:
            frame = self.slot.take(timeout=0.5)
            if frame is None:
                continue
            try:
                result = self.process(frame)
            except Exception as e:
                log.exception("live frame %d", frame.seq)
                if self.on_error:
                    self.on_error(e)
                continue
            self.processed += 1
            self.deliver(frame, result)

    def stop(self, timeout: float = 5.0) -> None:
        self.slot.close()
        self._thread.join(timeout)
