"""The Live page: the live mirror (:mod:`vizcraft.live`) with the Reshape page's sliders and
locks. The stream itself is a small page of the same process on its own localhost port
(:class:`~vizcraft.live.stream.StreamServer`: viser serves only its own client), shown here
in a frame; the sliders, locks, "measure me", "record" and the frame rate and latency are
viser controls. A thin layer: every algorithm lives in :mod:`vizcraft.live`."""

from __future__ import annotations

import logging
import threading
from pathlib import Path

from ..body.attributes import DEFAULT
from ..live.inputs import open_input
from ..live.mirror import LiveSettings
from ..live.stream import LiveSession, StreamServer
from .reshape_page import slider_specs
from .edit_sliders import EditSliders
from .widgets import ResultLink

log = logging.getLogger(__name__)

STATUS_EVERY_S = 0.5


class LivePage(EditSliders):
    """Builds its controls into the current GUI container of ``server`` (a tab).

    ``camera`` (an OpenCV camera index) or ``source`` (a video, played in real time): a
    server-side input; neither: the browser's camera (getUserMedia, in the page's frame).
    ``host``: where the stream's server listens (127.0.0.1: this machine only).
    """

    def __init__(self, server, out_dir: Path = Path("vizcraft-ui-output"), camera: int | None = None,
                 source: Path | None = None, host: str = "127.0.0.1", stream_port: int = 0):
        self.server = server
        self.out_dir = Path(out_dir)
        self.session = LiveSession(self.out_dir)
        self.stream = StreamServer(self.session, host=host, port=stream_port)
        self.input = open_input(self.session, camera, source)
        self.stream_url = self.stream.url + ("?input=server" if self.input is not None else "")
        self._auto_locks: set[str] = set()
        gui = server.gui
        where = ("the browser's camera" if self.input is None else
                 f"camera {camera}" if camera is not None else f"`{source}` (played in real time)")
        gui.add_markdown(f"Input: {where}. Stand back so the camera sees all of you; the first "
                         f"{LiveSettings().measure_seconds:g} s "
                         "measure your shape. Nothing is saved unless you press **record**. "
                         f"[Open the mirror full size]({self.stream_url})")
        self.frame = gui.add_html(
            f'<iframe src="{self.stream_url}" allow="camera" title="live mirror" '
            'style="width:100%;height:430px;border:0;background:#000"></iframe>')
        self.status = gui.add_markdown("Waiting for the first frame...")
        self.sliders = {}
        self.locks = {}
        with gui.add_folder("Body (offsets)"):
            for attr, label, lo, hi, step in slider_specs():
                s = gui.add_slider(label, min=lo, max=hi, step=step, initial_value=0.0)
                s.on_update(lambda ev, a=attr: self._slider_moved(a))
                self.sliders[attr] = s
        with gui.add_folder("Locks"):
            for attr in DEFAULT.names():
                c = gui.add_checkbox(f"lock {attr}", False)
                c.on_update(lambda ev, a=attr: self._lock_toggled(a))
                self.locks[attr] = c
        self.measure_button = gui.add_button("measure me")
        self.measure_button.on_click(lambda ev: self.session.mirror.measure())
        self.reset = gui.add_button("reset")
        self.reset.on_click(lambda ev: self._reset())
        self.record_button = gui.add_button("record")
        self.record_button.on_click(lambda ev: self.toggle_recording())
        self.error = gui.add_markdown("", visible=False)
        self.result_link = ResultLink(gui, "download the recording")
        self.last_recording: Path | None = None
        self._writing = threading.Lock()
        self._stopped = threading.Event()
        threading.Thread(target=self._status_loop, daemon=True, name="live-status").start()

    # -- the edit ----------------------------------------------------------------------------
    def _edit_changed(self) -> None:
        self.send_edit()

    def send_edit(self) -> int:
        """Pass the sliders and locks to the mirror (the next frame shows them)."""
        offsets = self.offsets()
        return self.session.mirror.set_edit(offsets, [a for a in self.locked() if a not in offsets])

    # -- recording ---------------------------------------------------------------------------
    def toggle_recording(self) -> None:
        if not self.session.recording:
            self.session.start_recording()
            self.record_button.label = "stop recording"
            return
        self.record_button.label = "record"
        threading.Thread(target=self._write_recording, daemon=True).start()

    def _write_recording(self):
        with self._writing:
            try:
                path = self.session.stop_recording()
                if path is None:
                    self.show_error("record: no frame arrived while recording")
                    return
                self.last_recording = path
                self.result_link.show(path, "Recorded")
                self.error.visible = False
            except Exception as e:
                log.exception("live recording")
                self.show_error(f"record: {e}")

    def wait_written(self) -> None:
        """Wait for a recording being written."""
        with self._writing:
            pass

    def show_error(self, message: str):
        self.error.content = f"**Error:** {message}"
        self.error.visible = True

    # -- status ------------------------------------------------------------------------------
    def _status_loop(self):
        while not self._stopped.wait(STATUS_EVERY_S):
            try:
                s = self.session.stats()
                text = (f"**{s['fps']:.1f} fps**, latency {s['latency_ms'] or 0:.0f} ms (capture to "
                        f"result), {s['process_ms'] or 0:.0f} ms a frame, {s['dropped']} frames dropped")
                if s["notice"]:
                    text += f"  \n{s['notice']}"
                measured = self.session._mirror.measured if self.session._mirror is not None else None
                if measured:
                    text += "  \nMeasured: " + ", ".join(
                        f"{a} {measured[a]:.1f} {DEFAULT.get(a).unit}" for a in ("height", "weight", "waist"))
                if s["recording"]:
                    text += "  \n**Recording**"
                if text != self.status.content:
                    self.status.content = text
            except Exception:
                log.exception("live status")

    def stop(self):
        self._stopped.set()
        if self.input is not None:
            self.input.stop()
        self.stream.stop()
        self.session.close()
