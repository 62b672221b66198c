"""``vizcraft ui``: one local web app (viser) with a page per tool.

The pages are thin: every algorithm lives in the tool packages. Without arguments the app
opens on built-in demo data: a synthetic photo to reshape, the procedural corpus to blend,
a procedural car to give materials from a procedural database, and a small augmented set.
"""

from __future__ import annotations

import logging
import threading
from dataclasses import dataclass
from pathlib import Path

import viser

from ..augment.demo import run_augment_demo
from ..images import read_rgb
from ..synthetic.humans import make_synthetic_photo
from .augment_page import AugmentPage
from .blend_page import BlendPage
from .live_page import LivePage
from .materials_page import MaterialsPage
from .reshape_page import ReshapePage
from .scene import SceneOwner

log = logging.getLogger(__name__)


def _read_photo(path: Path):
    return read_rgb(path, "photo")


@dataclass
class UiSources:
    """What the app shows. None means the built-in demo data where there is one."""
    photo: Path | None = None
    video: Path | None = None
    track: Path | None = None
    samples: Path | None = None
    images: Path | None = None
    out_dir: Path = Path("vizcraft-ui-output")
    corpus: Path | None = None
    query: Path | str | None = None
    pages: tuple[str, ...] = ("reshape", "live", "blend", "materials", "augment")
    camera: int | None = None       # the Live page's input: a local camera, a video played
    live_source: Path | None = None  # in real time, or (neither) the browser's camera


class UiApp:
    """The running app: ``server`` (viser), ``reshape``, ``live``, ``blend``, ``materials``
    and ``augment`` pages, and ``scene`` (which page the shared 3D view shows)."""

    def __init__(self, sources: UiSources | None = None, host: str = "127.0.0.1", port: int = 8080):
        self.sources = s = sources or UiSources()
        if s.photo is not None:       # checked before the server starts
            self._photo = _read_photo(s.photo)
        self.server = viser.ViserServer(host=host, port=port, verbose=False)
        self.server.gui.configure_theme(control_width="large", show_share_button=False)
        self.server.gui.set_panel_label("vizcraft")
        self.port = self.server.get_port()
        # glTF models are Y up; the first view is a three-quarter front view, close enough
        # that a model scaled to ~2 units (see scene.view_transform) fills the view
        self.server.scene.set_up_direction("+y")
        self.server.initial_camera.position = (1.7, 1.3, 2.5)
        self.server.initial_camera.look_at = (0.0, 0.0, 0.0)
        self.scene = SceneOwner(self.server)
        tabs = self.server.gui.add_tab_group()
        self.reshape = self.live = self.augment = self.blend = self.materials = None
        if "reshape" in s.pages:
            with tabs.add_tab("Reshape"):
                self.reshape = self._reshape_page(s)
                self.scene.claim("reshape")        # the first tab is the one open
        if "live" in s.pages:
            with tabs.add_tab("Live"):
                self.live = LivePage(self.server, s.out_dir, s.camera, s.live_source, host=host)
        if "blend" in s.pages:
            with tabs.add_tab("Blend"):
                self.blend = BlendPage(self.server, s.corpus, s.out_dir, self.scene)
        if "materials" in s.pages:
            with tabs.add_tab("Materials"):
                self.materials = MaterialsPage(self.server, s.corpus, s.query, s.out_dir, self.scene)
        if "augment" in s.pages:
            with tabs.add_tab("Augment"):
                self.augment = self._augment_page(s)

    @property
    def url(self) -> str:
        return f"http://127.0.0.1:{self.port}"

    def _reshape_page(self, s: UiSources):
        if s.video is not None:
            return ReshapePage(self.server, self.scene, video=s.video, track=s.track, out_dir=s.out_dir,
                               name=str(s.video))
        if s.photo is not None:
            return ReshapePage(self.server, self.scene, photo=self._photo, out_dir=s.out_dir, name=str(s.photo))

        return ReshapePage(self.server, self.scene, photo=make_synthetic_photo(width=960, height=720).image,
                           out_dir=s.out_dir, name="built-in synthetic photo")

    def _augment_page(self, s: UiSources):
        if s.samples is not None:
            return AugmentPage(self.server, s.samples, s.images)
        page = AugmentPage(self.server, None)
        demo_dir = s.out_dir / "augment-demo"
        if (demo_dir / "augment" / "samples.json").exists():
            page.samples_dir = demo_dir / "augment"
            page.load()
            return page

        def build():
            page.status.content = "Making the built-in augmented set (three synthetic people)..."
            try:
                run_augment_demo(demo_dir)
                page.samples_dir = demo_dir / "augment"
                page.load()
            except Exception as e:     # noqa: BLE001 - shown in the page
                log.exception("augment demo")
                page.error.content = f"**Error:** {e}"
                page.error.visible = True

        threading.Thread(target=build, daemon=True).start()
        return page

    def stop(self):
        if self.live is not None:
            self.live.stop()
        self.server.stop()
