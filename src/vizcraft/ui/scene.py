"""Which page the shared 3D view shows.

viser has one 3D scene for all tabs and does not tell the server which tab is open. So a page
takes the view when the user works in it (moves a slider, picks a shape, clicks a part), or
presses the page's "show this page in the 3D view" button, which appears while another page
has the view. The page that had the view hides its scene nodes (or its background image).
"""

from __future__ import annotations

import logging
import threading
from dataclasses import dataclass
from typing import Callable

import numpy as np

log = logging.getLogger(__name__)

VIEW_SIZE = 2.0     # models are shown this many units across, centred at the origin


def view_transform(bounds) -> tuple[np.ndarray, float]:
    """(centre (3,), scale) that put a model with ``bounds`` ((3,), (3,)) at the origin,
    ``VIEW_SIZE`` across its diagonal: the same default view whatever the model's units."""
    lo, hi = np.asarray(bounds[0], float), np.asarray(bounds[1], float)
    return (lo + hi) / 2, VIEW_SIZE / max(float(np.linalg.norm(hi - lo)), 1e-9)


@dataclass
class _Page:
    show: Callable[[], None]
    hide: Callable[[], None]
    button: object


class SceneOwner:
    """Hands the shared 3D view from page to page."""

    def __init__(self, server):
        self.server = server
        self.owner: str | None = None
        self._pages: dict[str, _Page] = {}
        self._lock = threading.RLock()

    def register(self, name: str, show: Callable[[], None], hide: Callable[[], None]):
        """Register a page; returns its "show in the 3D view" button, built in the current
        GUI container (call it where the button belongs, at the top of the page's tab)."""
        button = self.server.gui.add_button("show this page in the 3D view", visible=False)
        button.on_click(lambda ev: self.claim(name))
        with self._lock:
            self._pages[name] = _Page(show, hide, button)
        return button

    def owns(self, name: str) -> bool:
        return self.owner == name

    def claim(self, name: str) -> None:
        """Give the view to page ``name`` (no-op when it has it)."""
        with self._lock:
            if self.owner == name:
                return
            previous, self.owner = self.owner, name
            for other, page in self._pages.items():
                page.button.visible = other != name
            try:
                if previous is not None:
                    self._pages[previous].hide()
                self._pages[name].show()
            except Exception:      # noqa: BLE001 - a page that cannot redraw must not stop the others
                log.exception("scene hand-over to %s", name)

    def claim_if_free(self, name: str) -> None:
        """Take the view only if no page has it yet (a page showing its first result)."""
        with self._lock:
            if self.owner is None:
                self.claim(name)
