"""The reshape page: a photo or a tracked video frame, one slider per body attribute in its
unit, lock toggles with the suggested locks preselected, a live preview, frame scrubbing and
"render video". A thin layer over :mod:`vizcraft.body.edit` and :mod:`vizcraft.reshape`."""

from __future__ import annotations

import logging
import threading
import time
from pathlib import Path

import cv2
import numpy as np

from ..body.attributes import DEFAULT, AttributeRegistry
from ..body.detect import detect_person
from ..body.edit import Body, edit_body
from ..body.fit import fit_person
from ..fileio import unused_path
from ..reshape.photo import FITTED, PreparedWarp
from ..reshape.track import track_video
from ..reshape.track_file import Track
from ..reshape.video import reshape_video
from ..video import FrameSource
from .edit_sliders import EditSliders
from .widgets import ResultLink
from .worker import LatestOnly

log = logging.getLogger(__name__)

# slider range and step per attribute, in its unit (from the attribute declarations)
SLIDER_RANGES = DEFAULT.slider_ranges()


def slider_specs(registry: AttributeRegistry = DEFAULT) -> list[tuple[str, str, float, float, float]]:
    """(attribute, slider label, lo, hi, step) of each offset slider, in registry order."""
    return [(a.name, f"{a.name} ({a.unit})", *a.slider) for a in registry]


def overlay_outline(image: np.ndarray, silhouette: np.ndarray, color=(0, 255, 120)) -> np.ndarray:
    """``image`` with the outline of a silhouette (H, W) drawn on it."""
    out = image.copy()
    contours, _ = cv2.findContours(silhouette.astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    cv2.drawContours(out, contours, -1, color, max(1, image.shape[0] // 360), cv2.LINE_AA)
    return out


def letterbox(image: np.ndarray, aspect: float, fill: int = 40) -> np.ndarray:
    """``image`` padded (centred) to width / height = ``aspect``."""
    h, w = image.shape[:2]
    if w / h < aspect:
        pad = int(round(h * aspect)) - w
        return cv2.copyMakeBorder(image, 0, 0, pad // 2, pad - pad // 2, cv2.BORDER_CONSTANT, value=(fill,) * 3)
    pad = int(round(w / aspect)) - h
    return cv2.copyMakeBorder(image, pad // 2, pad - pad // 2, 0, 0, cv2.BORDER_CONSTANT, value=(fill,) * 3)


class ReshapePage(EditSliders):
    """Builds its controls into the current GUI container of ``server`` (a tab).

    Parameters
    ----------
    server : viser.ViserServer
    scene : the app's :class:`~vizcraft.ui.scene.SceneOwner` (the 3D view is shared by the tabs)
    photo : (H, W, 3) uint8 RGB, or None
    video : a video file or image folder (tracked on load, or ``track`` given), or None
    out_dir : where tracks and rendered videos go
    """

    def __init__(self, server, scene, photo: np.ndarray | None = None, video: Path | None = None,
                 track: Path | None = None, out_dir: Path = Path("vizcraft-ui-output"),
                 name: str = "photo"):
        self.server, self.scene, self.photo, self.video, self.track_path = server, scene, photo, video, track
        self.out_dir, self.name = Path(out_dir), name
        self.fit = None
        self.mask = None
        self.track = None
        self.source = None
        self.frame_image = photo
        self.last_preview: np.ndarray | None = None
        self.last_latency_s: float | None = None
        self.previews = 0
        self._auto_locks: set[str] = set()
        self._prepared = None       # the warp's per-person part, reused while sliding
        self._measured = None       # (fit, body, its measurements), reused while sliding
        self.exact = False          # whether the shown preview is the exact edit
        gui = server.gui
        self.claim_button = scene.register("reshape", self._show_scene, self._hide_scene)
        self.status = gui.add_markdown("Preparing: detecting and fitting the person...")
        self.progress = gui.add_progress_bar(0.0, animated=True)
        self.error = gui.add_markdown("", visible=False)
        self.sliders = {}
        self.locks = {}
        with gui.add_folder("Body (offsets)"):
            for attr, label, lo, hi, step in slider_specs():
                s = gui.add_slider(label, min=lo, max=hi, step=step, initial_value=0.0, disabled=True)
                s.on_update(lambda ev, a=attr: self._user(lambda: self._slider_moved(a)))
                self.sliders[attr] = s
        with gui.add_folder("Locks"):
            for attr in DEFAULT.names():
                c = gui.add_checkbox(f"lock {attr}", False)
                c.on_update(lambda ev, a=attr: self._user(lambda: self._lock_toggled(a)))
                self.locks[attr] = c
        self.overlay = gui.add_checkbox("show fitted model", False)
        self.overlay.on_update(lambda ev: self._user(self.request_preview))
        self.reset = gui.add_button("reset")
        self.reset.on_click(lambda ev: self._user(self._reset))
        self.frame_slider = None
        self.render_button = None
        self.result_link = None
        if video is not None:
            self.frame_slider = gui.add_slider("frame", min=0, max=1, step=1, initial_value=0, disabled=True)
            self.frame_slider.on_update(lambda ev: self._user(self._frame_changed))
            self.render_button = gui.add_button("render video", disabled=True)
            self.render_button.on_click(lambda ev: threading.Thread(target=self._render_video, daemon=True).start())
            self.render_progress = gui.add_progress_bar(0.0, visible=False)
            self.result_link = ResultLink(gui, "download the video")
        self._worker = LatestOnly(self._preview)
        threading.Thread(target=self._prepare, daemon=True).start()

    # -- loading -------------------------------------------------------------------------
    def _prepare(self):
        try:
            if self.video is not None:
                self._prepare_video()
            else:
                self._prepare_photo()
        except Exception as e:     # noqa: BLE001 - shown in the page
            log.exception("reshape page")
            self.show_error(f"{self.name}: {e}")
            self.status.content = "Could not prepare the person (see the error)."
            return
        for s in self.sliders.values():
            s.disabled = False
        if self.frame_slider is not None:
            self.frame_slider.disabled = False
            self.render_button.disabled = False
        self.progress.visible = False
        self.status.content = "Move a slider: the preview follows (offsets in cm, kg and %)."
        self.request_preview()

    def _prepare_photo(self):
        self._show(self.photo)
        obs = detect_person(self.photo, None, self.name)
        self.mask = obs.mask
        self.status.content = "Fitting the body model..."
        self.fit = fit_person(obs, progress=lambda d, t: setattr(self.progress, "value", 100.0 * d / t))

    def _prepare_video(self):
        self.source = FrameSource(self.video)
        if self.track_path is not None and Path(self.track_path).exists():
            self.track = Track.load(self.track_path)
        else:
            path = self.out_dir / f"{Path(self.video).stem}.track.npz"
            self.status.content = f"Tracking {Path(self.video).name} (saved to {path})..."
            self.track = track_video(self.source, output=path,
                                     progress=lambda d, t: setattr(self.progress, "value", 100.0 * d / max(t, 1)))
        n = len(self.track.frames)
        self.frame_slider.max = max(1, n - 1)
        self._load_frame(0)

    def _load_frame(self, k: int):
        idx = int(self.track.frames[k])
        self.frame_image = next(iter(self.source.frames([idx])))[1]
        self.fit = self.track.fit(k) if self.track.ok[k] else None
        self.mask = self.track.mask(k)

    # -- interaction ---------------------------------------------------------------------
    def _user(self, action):
        """A user action on this page: the 3D view shows this page, then the action runs."""
        self.scene.claim("reshape")
        action()

    def _edit_changed(self) -> None:
        self.request_preview()

    def _frame_changed(self):
        if self.track is None:
            return
        self._load_frame(int(self.frame_slider.value))
        self.request_preview()

    def request_preview(self):
        """Ask for a new preview; while one is being made, only the latest request waits.

        Two passes: a quick one (the thesis's linear attribute map, no refinement on the mesh:
        within ~0.5 cm / kg) answers the slider at once; when no newer request is waiting, the
        exact edit (what "render video" and the command line produce) replaces it."""
        self._worker.submit((time.perf_counter(), False))

    def _preview(self, request):
        requested_at, exact = request
        if self.frame_image is None:
            return
        image = self.frame_image
        try:
            if self.fit is not None:
                offsets = self.offsets()
                locks = [a for a in self.locked() if a not in offsets]
                if offsets:
                    body, before = self._body()
                    # the quick pass evaluates no body model: linear map, predicted measurements
                    edit = edit_body(body, offsets, locks, max_iter=12 if exact else 0, before=before,
                                     measure_result=exact)
                    if self._prepared is None or self._prepared.fit is not self.fit:
                        self._prepared = PreparedWarp(self.fit, self.mask)
                    image = self._prepared.warp(image, edit.body.coefficients).image
                    self.status.content = ("After: " + ", ".join(
                        f"{a} {edit.after[a]:.1f} {DEFAULT.get(a).unit}" for a in ("height", "weight", "waist")))
                    for note in edit.warnings(self.track.shape_source() if self.track is not None else FITTED):
                        self.status.content += f". Note: {note}."
                if self.overlay.value:
                    image = overlay_outline(image, self.fit.silhouette())
            elif self.track is not None:
                self.status.content = "This frame was not tracked."
            self.error.visible = False
        except ValueError as e:
            self.show_error(str(e))
        self._show(image)
        if not exact:
            self.last_latency_s = time.perf_counter() - requested_at
            if self._worker.idle_but_me():
                self._worker.submit((requested_at, True))
        self.exact = exact
        self.previews += 1

    def _body(self):
        """The person's body and its measurements (measured once per fit)."""
        if self._measured is None or self._measured[0] is not self.fit:
            body = Body.from_pca(self.track.lam) if self.track is not None else Body(self.fit.coefficients)
            self._measured = (self.fit, body, body.measure())
        return self._measured[1], self._measured[2]

    def _show(self, image: np.ndarray):
        self.last_preview = image
        if self.scene.owns("reshape"):
            self._show_scene()

    def _show_scene(self):
        if self.last_preview is None:
            return
        aspect = 16 / 10
        for client in self.server.get_clients().values():
            try:
                aspect = float(client.camera.aspect) or aspect
            except Exception:      # noqa: BLE001 - a client without a camera yet
                pass
            break
        # the background fills the viewport: pad the frame to its shape so it is not stretched
        self.server.scene.set_background_image(letterbox(self.last_preview, aspect), format="jpeg",
                                               jpeg_quality=85)

    def _hide_scene(self):
        self.server.scene.set_background_image(None)

    def show_error(self, message: str):
        self.error.content = f"**Error:** {message}"
        self.error.visible = True

    def _render_video(self):
        offsets = self.offsets()
        if not offsets:
            self.show_error("move a slider first: there is no edit to render")
            return
        out = unused_path(self.out_dir / f"{Path(self.video).stem}_reshaped.mp4")
        self.render_progress.visible = True
        self.render_button.disabled = True
        try:
            reshape_video(self.source, self.track, offsets, out,
                          [a for a in self.locked() if a not in offsets],
                          progress=lambda d, t: setattr(self.render_progress, "value", 100.0 * d / max(t, 1)))
            self.result_link.show(out, "Rendered")
        except Exception as e:     # noqa: BLE001 - shown in the page
            log.exception("render video")
            self.show_error(f"render video: {e}")
        finally:
            self.render_button.disabled = False
            self.render_progress.visible = False
